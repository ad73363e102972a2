//! One Zenoh message per host per tick: the samples and events a gateway
//! carries across, packed back to back.
//!
//! Zenoh costs tens of microseconds of CPU per message at these sizes
//! (README *Across hosts*), so a gateway never sends one message per
//! sample: everything that is due for the other host at one wake-up goes in
//! one batch. The format is our own and small: a fixed header, then
//! records of `kind, agent, length, bytes`. Every sample is a `#[repr(C)]`
//! plain-number struct of `protocol::wire` (no pointers, no enums, no
//! bools), so any bit pattern of the right length is a valid value, and a
//! record of the wrong length or for an agent the run does not have is
//! refused with the batch.
//!
//! Pure: no IPC, no clock. The gateways stamp the times they pass in.

use protocol::wire::{Measurement, Obstacles, Setpoint};

const MAGIC: u32 = u32::from_le_bytes(*b"FMB1");
const HEADER: usize = 4 + 4 + 8 + 8 + 8;
const RECORD: usize = 4 + 4 + 4;

/// What a record holds.
// A measurement (936 B) is copied, not boxed: a record is made per sample
// on the tick's path and an allocation would cost more than the copy.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    /// Plant → agent (home → away).
    Measurement(Measurement),
    /// Detector → agent (home → away). Boxed: 2 KiB.
    Obstacles(Box<Obstacles>),
    /// Agent → plant (away → home).
    Setpoint(Setpoint),
    /// Agent `i` listens on the away host (its ports exist): it has just
    /// started or restarted (away → home).
    Hello,
}

impl Record {
    fn kind(&self) -> u32 {
        match self {
            Record::Measurement(_) => 1,
            Record::Obstacles(_) => 2,
            Record::Setpoint(_) => 3,
            Record::Hello => 4,
        }
    }
}

/// A batch's `residence_ns` when it holds only set points the away gateway
/// answered a repeated measurement with ([`crate::resend`]): the home
/// gateway takes no hop sample from it (its round trip began with the
/// first send of that tick, not the repeat).
pub const REPLAYED: u64 = u64::MAX;

/// A batch as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// The newest tick any record belongs to (0 for hellos alone).
    pub tick: u64,
    /// The sender's CLOCK_MONOTONIC when it sent the batch (its own clock:
    /// only differences of two of the sender's times mean anything).
    pub sent_ns: u64,
    /// Away → home: how long the away gateway held tick `tick` (from the
    /// arrival of its measurements to this send). The home gateway takes it
    /// out of its round trip: what is left is twice the one-way hop, with
    /// no need for the two hosts' clocks to agree.
    pub residence_ns: u64,
    pub records: Vec<(u32, Record)>,
}

/// A batch being filled; reused from tick to tick (no allocation once the
/// buffer has grown to a tick's size).
#[derive(Debug, Default)]
pub struct Packer {
    buf: Vec<u8>,
    count: u32,
    tick: u64,
}

impl Packer {
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn push(&mut self, agent: u32, r: &Record) {
        if self.buf.is_empty() {
            self.buf.resize(HEADER, 0);
        }
        let bytes: &[u8] = match r {
            Record::Measurement(m) => {
                self.tick = self.tick.max(m.header.tick);
                plain_bytes(m)
            }
            Record::Obstacles(o) => {
                self.tick = self.tick.max(o.header.tick);
                plain_bytes(&**o)
            }
            Record::Setpoint(s) => {
                self.tick = self.tick.max(s.header.tick);
                plain_bytes(s)
            }
            Record::Hello => &[],
        };
        self.buf.extend_from_slice(&r.kind().to_le_bytes());
        self.buf.extend_from_slice(&agent.to_le_bytes());
        self.buf
            .extend_from_slice(&(bytes.len() as u32).to_le_bytes());
        self.buf.extend_from_slice(bytes);
        self.count += 1;
    }

    /// The batch's bytes, stamped; the packer is empty again after
    /// [`Packer::clear`].
    pub fn seal(&mut self, sent_ns: u64, residence_ns: u64) -> &[u8] {
        if self.buf.is_empty() {
            self.buf.resize(HEADER, 0);
        }
        self.buf[0..4].copy_from_slice(&MAGIC.to_le_bytes());
        self.buf[4..8].copy_from_slice(&self.count.to_le_bytes());
        self.buf[8..16].copy_from_slice(&self.tick.to_le_bytes());
        self.buf[16..24].copy_from_slice(&sent_ns.to_le_bytes());
        self.buf[24..32].copy_from_slice(&residence_ns.to_le_bytes());
        &self.buf
    }

    pub fn clear(&mut self) {
        self.buf.clear();
        self.count = 0;
        self.tick = 0;
    }
}

/// Read a batch of a run with `agents` agents; one line saying what is
/// wrong with it otherwise.
pub fn unpack(bytes: &[u8], agents: usize) -> Result<Batch, String> {
    let word = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
    let long = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
    if bytes.len() < HEADER || word(0) != MAGIC {
        return Err(format!(
            "not a formica batch ({} bytes, no FMB1 header)",
            bytes.len()
        ));
    }
    let count = word(4) as usize;
    // Each agent sends at most a measurement, an obstacle frame, a set point
    // and a hello per tick; a few ticks may queue up behind a slow link.
    if count > 16 * (agents + 1) {
        return Err(format!("batch claims {count} records for {agents} agents"));
    }
    let mut b = Batch {
        tick: long(8),
        sent_ns: long(16),
        residence_ns: long(24),
        records: Vec::with_capacity(count),
    };
    let mut at = HEADER;
    for n in 0..count {
        if bytes.len() < at + RECORD {
            return Err(format!("batch ends inside record {n} of {count}"));
        }
        let (kind, agent, len) = (word(at), word(at + 4), word(at + 8) as usize);
        at += RECORD;
        if agent as usize >= agents {
            return Err(format!(
                "record {n} is for agent {agent}; the run has {agents}"
            ));
        }
        let Some(body) = bytes.get(at..at + len) else {
            return Err(format!("record {n} runs past the end of the batch"));
        };
        let record = match kind {
            1 => Record::Measurement(from_bytes(body, n)?),
            2 => Record::Obstacles(Box::new(from_bytes(body, n)?)),
            3 => Record::Setpoint(from_bytes(body, n)?),
            4 if len == 0 => Record::Hello,
            _ => return Err(format!("record {n} has unknown kind {kind} ({len} bytes)")),
        };
        b.records.push((agent, record));
        at += len;
    }
    if at != bytes.len() {
        return Err(format!(
            "{} bytes after the last of {count} records",
            bytes.len() - at
        ));
    }
    Ok(b)
}

/// The wire types a batch may carry.
///
/// # Safety
/// Implement only for `#[repr(C)]` types made of integers and floats
/// (arrays and structs of them, padding made explicit), for which every bit
/// pattern is a valid value.
unsafe trait Plain: Copy {}
// SAFETY: `protocol::wire` types are `#[repr(C)]`, integers and floats
// only, with explicit padding fields (its module rule: integer codes
// instead of enums and bools).
unsafe impl Plain for Measurement {}
// SAFETY: as above.
unsafe impl Plain for Setpoint {}
// SAFETY: as above.
unsafe impl Plain for Obstacles {}

fn plain_bytes<T: Plain>(v: &T) -> &[u8] {
    // SAFETY: T is plain (no padding bytes of unknown value: the wire types
    // spell their padding out as fields), so all size_of::<T>() bytes are
    // initialised, and the slice lives as long as the borrow of v.
    unsafe { std::slice::from_raw_parts((v as *const T).cast::<u8>(), size_of::<T>()) }
}

fn from_bytes<T: Plain>(body: &[u8], n: usize) -> Result<T, String> {
    if body.len() != size_of::<T>() {
        return Err(format!(
            "record {n} has {} bytes; a {} has {}",
            body.len(),
            std::any::type_name::<T>()
                .rsplit("::")
                .next()
                .unwrap_or("sample"),
            size_of::<T>()
        ));
    }
    // SAFETY: exactly size_of::<T>() bytes, read unaligned; every bit
    // pattern is a valid T (Plain).
    Ok(unsafe { std::ptr::read_unaligned(body.as_ptr().cast::<T>()) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::wire::Header;

    fn measurement(agent: u32, tick: u64) -> Measurement {
        Measurement {
            header: Header::new(tick, tick + 1, u32::MAX, 1234),
            agent,
            ..Measurement::default()
        }
    }

    #[test]
    fn a_batch_reads_back_as_it_was_packed() {
        let mut p = Packer::default();
        let mut o = Box::<Obstacles>::default();
        o.header.tick = 6;
        o.len = 2;
        let sp = Setpoint {
            header: Header::new(7, 3, 1, 99),
            velocity_mps: [0.25, -1.5],
            ..Setpoint::default()
        };
        p.push(1, &Record::Obstacles(o.clone()));
        p.push(1, &Record::Measurement(measurement(1, 7)));
        p.push(2, &Record::Setpoint(sp));
        p.push(2, &Record::Hello);
        let bytes = p.seal(555, 66).to_vec();
        let b = unpack(&bytes, 3).unwrap();
        assert_eq!((b.tick, b.sent_ns, b.residence_ns), (7, 555, 66));
        assert_eq!(
            b.records,
            vec![
                (1, Record::Obstacles(o)),
                (1, Record::Measurement(measurement(1, 7))),
                (2, Record::Setpoint(sp)),
                (2, Record::Hello),
            ]
        );
        // Reused: the next tick starts from nothing.
        p.clear();
        p.push(0, &Record::Hello);
        let b = unpack(p.seal(1, 0), 1).unwrap();
        assert_eq!((b.tick, b.records.len()), (0, 1));
    }

    #[test]
    fn malformed_batches_are_refused_in_one_line() {
        let mut p = Packer::default();
        p.push(2, &Record::Measurement(measurement(2, 1)));
        let good = p.seal(0, 0).to_vec();
        let cases: Vec<(Vec<u8>, usize, &str)> = vec![
            (b"hello".to_vec(), 3, "not a formica batch"),
            (good.clone(), 2, "is for agent 2; the run has 2"),
            (good[..good.len() - 1].to_vec(), 3, "runs past the end"),
            (
                [good.as_slice(), &[0]].concat(),
                3,
                "1 bytes after the last",
            ),
            (
                {
                    let mut g = good.clone();
                    g[HEADER..HEADER + 4].copy_from_slice(&9u32.to_le_bytes());
                    g
                },
                3,
                "unknown kind 9",
            ),
            (
                {
                    let mut g = good.clone();
                    g[4..8].copy_from_slice(&1000u32.to_le_bytes());
                    g
                },
                3,
                "claims 1000 records",
            ),
            (
                {
                    let mut g = good.clone();
                    g[4..8].copy_from_slice(&2u32.to_le_bytes());
                    g
                },
                3,
                "ends inside record 1",
            ),
        ];
        for (bytes, agents, want) in cases {
            let e = unpack(&bytes, agents).unwrap_err();
            assert!(e.contains(want), "{e:?} should say {want:?}");
            assert!(!e.contains('\n'));
        }
        // A record whose length is not its type's.
        let mut g = good;
        let short = (size_of::<Measurement>() - 8) as u32;
        g[HEADER + 8..HEADER + 12].copy_from_slice(&short.to_le_bytes());
        g.truncate(g.len() - 8);
        let e = unpack(&g, 3).unwrap_err();
        assert!(e.contains("a Measurement has"), "{e}");
    }
}
