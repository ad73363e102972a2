//! The trajectory recording: every robot's true state and the set point
//! applied to it, per tick, in a small little-endian binary format.
//!
//! The plant process writes it while it steps (the plant sees every set point
//! it applies, so nothing can be missed), and `formica run --in-process`
//! writes the same bytes, which is what the determinism check compares.
//!
//! Layout: a 24-byte file header `b"FMTR"`, version u32, agents u32, pad u32,
//! dt f64; then one frame per tick: tick u64, then per robot 14 f64
//! (position x y, velocity x y, yaw, yaw rate, set point vx vy ω, formation
//! offset x y, tracked offset x y, safety-filter correction), 8 u32 (mode, waypoint, flags, lap,
//! phase, progress, done, valid) and 2 u32 (loop and hop latency of this
//! tick's answer, ns, saturated; 0 when the set point applied is not this
//! tick's answer) = 152 bytes.
//!
//! The applied set point's whole [`Slot`] is kept because the plant echoes
//! it in the next measurement: with it, every measurement the plant sent is
//! a pure function of the recording (see `World::measurement_of`).

use std::io::{self, Read, Write};
use std::path::Path;

use protocol::wire::{RobotState, Setpoint, Slot};

const MAGIC: &[u8; 4] = b"FMTR";
/// 5: the safety filter's correction (4 had none; 3 no per-sample latency;
/// 2 only mode and waypoint of the slot).
const VERSION: u32 = 5;
/// Bytes per robot per frame.
pub const ROBOT_BYTES: usize = 14 * 8 + 10 * 4;

/// Frame flag: the set point was stale (held or braked) this tick.
pub const FLAG_STALE: u32 = 1 << 0;
/// Frame flag: the robot braked (no fresh set point within the hold time).
pub const FLAG_BRAKED: u32 = 1 << 1;
/// Frame flag: this tick's measurement carried no slot echo (the plant held
/// no set point of the agent's yet: at the start, after a plant restart, in
/// an in-process run). Otherwise the echo is the previous frame's slot.
pub const FLAG_NO_ECHO: u32 = 1 << 2;

/// What was applied to one robot in one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Applied {
    pub command: [f64; 3],
    /// The scenario's offset from the leader.
    pub offset_m: [f64; 2],
    /// What the agent was doing: the offset it tracked (differs while
    /// avoiding an obstacle), its mode, waypoint, lap, phase.
    pub slot: Slot,
    pub flags: u32,
    /// This tick's answer only: measurement published → its set point
    /// received by the plant, ns (the loop), and set point sent → received
    /// (the hop). `None` when the set point applied was held or none.
    pub loop_ns: Option<u64>,
    pub hop_ns: Option<u64>,
    /// |u − u_nominal| of the safety filter (0: the command was the planner's).
    pub filter_correction_mps: f64,
}

impl Applied {
    /// What the plant applies of set point `sp` (velocity already chosen).
    pub fn of(command: [f64; 3], sp: &Setpoint, flags: u32) -> Self {
        Self {
            command,
            offset_m: sp.formation_offset_m,
            slot: sp.slot,
            flags,
            loop_ns: None,
            hop_ns: None,
            filter_correction_mps: sp.filter_correction_mps,
        }
    }
}

/// One tick of the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub tick: u64,
    pub states: Vec<RobotState>,
    pub applied: Vec<Applied>,
}

/// Writes frames to a file: one `write` per frame, unbuffered, so that a
/// plant killed at any moment leaves every frame it recorded (at most a torn
/// last one, which a reader or a resuming plant cuts). A write per tick is
/// one syscall of ~1 µs; the plant's tick budget is milliseconds.
#[derive(Debug)]
pub struct Recorder {
    out: std::fs::File,
    agents: usize,
    buf: Vec<u8>,
}

impl Recorder {
    pub fn create(path: &Path, agents: usize, dt_s: f64) -> io::Result<Self> {
        let mut out = std::fs::File::create(path)?;
        let mut head = Vec::with_capacity(24);
        head.extend_from_slice(MAGIC);
        head.extend_from_slice(&VERSION.to_le_bytes());
        head.extend_from_slice(&(agents as u32).to_le_bytes());
        head.extend_from_slice(&0u32.to_le_bytes());
        head.extend_from_slice(&dt_s.to_le_bytes());
        out.write_all(&head)?;
        Ok(Self {
            out,
            agents,
            buf: Vec::with_capacity(8 + agents * ROBOT_BYTES),
        })
    }

    /// Continue a recording after a plant restart at `first_tick`: frames of
    /// that tick and later (recorded by the dead plant before it died, or
    /// torn by the crash) are cut, so the recording stays one frame per tick.
    pub fn append(path: &Path, agents: usize, dt_s: f64, first_tick: u64) -> io::Result<Self> {
        let bad = |m: String| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!("{}: {m}", path.display()),
            )
        };
        let mut head = [0u8; 24];
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)?;
        f.read_exact(&mut head)?;
        if &head[..4] != MAGIC || u32_at(&head, 4) != VERSION {
            return Err(bad(
                "not a formica trajectory recording of this version".into()
            ));
        }
        if u32_at(&head, 8) as usize != agents || f64_at(&head, 16) != dt_s {
            return Err(bad("recorded for another scenario".into()));
        }
        let frame_len = (8 + agents * ROBOT_BYTES) as u64;
        let frames = (f.metadata()?.len().saturating_sub(24)) / frame_len;
        if frames < first_tick {
            return Err(bad(format!(
                "holds {frames} frames, cannot continue at tick {first_tick}"
            )));
        }
        f.set_len(24 + first_tick * frame_len)?;
        use std::io::Seek;
        f.seek(io::SeekFrom::End(0))?;
        Ok(Self {
            out: f,
            agents,
            buf: Vec::with_capacity(8 + agents * ROBOT_BYTES),
        })
    }

    /// Append one tick. `states` and `applied` have one entry per robot.
    pub fn write(
        &mut self,
        tick: u64,
        states: &[RobotState],
        applied: &[Applied],
    ) -> io::Result<()> {
        debug_assert_eq!(states.len(), self.agents);
        self.buf.clear();
        self.buf.extend_from_slice(&tick.to_le_bytes());
        for (s, a) in states.iter().zip(applied) {
            for v in [
                s.position_m[0],
                s.position_m[1],
                s.velocity_mps[0],
                s.velocity_mps[1],
                s.yaw_rad,
                s.yaw_rate_radps,
                a.command[0],
                a.command[1],
                a.command[2],
                a.offset_m[0],
                a.offset_m[1],
                a.slot.tracked_offset_m[0],
                a.slot.tracked_offset_m[1],
                a.filter_correction_mps,
            ] {
                self.buf.extend_from_slice(&v.to_le_bytes());
            }
            let sl = &a.slot;
            for v in [
                sl.mode,
                sl.waypoint,
                a.flags,
                sl.lap,
                sl.phase,
                sl.progress,
                sl.done,
                sl.valid,
                latency_u32(a.loop_ns),
                latency_u32(a.hop_ns),
            ] {
                self.buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        self.out.write_all(&self.buf)
    }

    pub fn finish(mut self) -> io::Result<()> {
        self.out.flush()
    }
}

/// A latency in the recording's u32: 0 for none, at least 1 ns otherwise,
/// saturated at ~4.3 s.
fn latency_u32(ns: Option<u64>) -> u32 {
    ns.map_or(0, |v| v.clamp(1, u32::MAX as u64) as u32)
}

/// A recording read back.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub agents: usize,
    pub dt_s: f64,
    pub frames: Vec<Frame>,
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

impl Recording {
    pub fn read(path: &Path) -> io::Result<Self> {
        let mut bytes = Vec::new();
        std::fs::File::open(path)?.read_to_end(&mut bytes)?;
        let bad = |m: &str| {
            io::Error::new(
                io::ErrorKind::InvalidData,
                format!("{}: {m}", path.display()),
            )
        };
        if bytes.len() < 24 || &bytes[..4] != MAGIC {
            return Err(bad("not a formica trajectory recording"));
        }
        if u32_at(&bytes, 4) != VERSION {
            return Err(bad("unsupported recording version"));
        }
        let agents = u32_at(&bytes, 8) as usize;
        let dt_s = f64_at(&bytes, 16);
        let frame_len = 8 + agents * ROBOT_BYTES;
        let body = &bytes[24..];
        // A torn last frame (a crash mid-write) is dropped, not an error.
        let frames = body
            .chunks_exact(frame_len)
            .map(|f| {
                let tick = u64::from_le_bytes(f[..8].try_into().expect("8 bytes"));
                let mut states = Vec::with_capacity(agents);
                let mut applied = Vec::with_capacity(agents);
                for r in 0..agents {
                    let o = 8 + r * ROBOT_BYTES;
                    let v = |k: usize| f64_at(f, o + 8 * k);
                    states.push(RobotState {
                        position_m: [v(0), v(1)],
                        velocity_mps: [v(2), v(3)],
                        yaw_rad: v(4),
                        yaw_rate_radps: v(5),
                    });
                    let u = |k: usize| u32_at(f, o + 14 * 8 + 4 * k);
                    applied.push(Applied {
                        command: [v(6), v(7), v(8)],
                        offset_m: [v(9), v(10)],
                        slot: Slot {
                            tracked_offset_m: [v(11), v(12)],
                            mode: u(0),
                            waypoint: u(1),
                            lap: u(3),
                            phase: u(4),
                            progress: u(5),
                            done: u(6),
                            valid: u(7),
                            _pad: 0,
                        },
                        flags: u(2),
                        loop_ns: Some(u64::from(u(8))).filter(|v| *v > 0),
                        hop_ns: Some(u64::from(u(9))).filter(|v| *v > 0),
                        filter_correction_mps: v(13),
                    });
                }
                Frame {
                    tick,
                    states,
                    applied,
                }
            })
            .collect();
        Ok(Self {
            agents,
            dt_s,
            frames,
        })
    }

    /// The bytes of every true state in tick order, for hashing.
    pub fn state_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.frames.len() * (8 + self.agents * 48));
        for f in &self.frames {
            out.extend_from_slice(&f.tick.to_le_bytes());
            for s in &f.states {
                for v in [
                    s.position_m[0],
                    s.position_m[1],
                    s.velocity_mps[0],
                    s.velocity_mps[1],
                    s.yaw_rad,
                    s.yaw_rate_radps,
                ] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let dir = std::env::temp_dir().join(format!("fmtr-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.bin");
        let mut r = Recorder::create(&path, 2, 0.01).unwrap();
        let s = [
            RobotState {
                position_m: [1.0, 2.0],
                velocity_mps: [0.1, 0.2],
                yaw_rad: 0.5,
                yaw_rate_radps: -0.1,
            },
            RobotState::default(),
        ];
        let a = [
            Applied {
                command: [0.3, 0.0, 0.1],
                offset_m: [-1.0, 1.0],
                slot: Slot {
                    tracked_offset_m: [-0.5, 1.0],
                    mode: 3,
                    waypoint: 2,
                    lap: 1,
                    phase: 4,
                    progress: 5,
                    done: 0,
                    valid: 1,
                    _pad: 0,
                },
                flags: FLAG_STALE,
                loop_ns: Some(12_345),
                hop_ns: None,
                filter_correction_mps: 0.125,
            },
            Applied::default(),
        ];
        r.write(0, &s, &a).unwrap();
        r.write(1, &s, &a).unwrap();
        r.finish().unwrap();
        // A restart at tick 1 cuts the dead plant's frame 1 and continues.
        let mut r = Recorder::append(&path, 2, 0.01, 1).unwrap();
        r.write(1, &s, &a).unwrap();
        r.finish().unwrap();
        assert!(Recorder::append(&path, 3, 0.01, 1).is_err());
        assert!(Recorder::append(&path, 2, 0.01, 5).is_err());
        let back = Recording::read(&path).unwrap();
        assert_eq!(back.agents, 2);
        assert_eq!(back.dt_s, 0.01);
        assert_eq!(back.frames.len(), 2);
        assert_eq!(back.frames[1].states[0], s[0]);
        assert_eq!(back.frames[1].applied[0], a[0]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
