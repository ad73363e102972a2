//! The detector's recording: every robot's virtual circles as published, per
//! tick, in a small little-endian binary format beside the plant's
//! `trajectory.bin` (which `formica run` turns into `run.mcap`).
//!
//! Layout: a 16-byte header `b"FMOB"`, version u32, agents u32, pad u32;
//! then one frame per published tick: its length in bytes u32 (after this
//! field), pad u32, tick u64, then per robot circles u32, pad u32 and per
//! circle centre x y, radius (f64, robot frame), members u32 and sensor u32
//! (0 camera, 1 proximity ring; 0 in files written before the ring).
//!
//! Written unbuffered, one `write` per frame, so a detector killed at any
//! moment leaves every frame it finished (a torn last one is cut when a
//! restarted detector continues the file, and skipped by the reader). A
//! restarted detector may publish a tick its predecessor already did: the
//! reader keeps the last frame of each tick, which is what agents read last.

use std::io::{self, Read, Write};
use std::path::Path;

use protocol::wire::{MAX_CIRCLES, ObstacleCircle, Obstacles};

const MAGIC: &[u8; 4] = b"FMOB";
const VERSION: u32 = 1;
const HEAD: usize = 16;
const CIRCLE_BYTES: usize = 32;

/// Appends frames to `obstacles.bin`.
#[derive(Debug)]
pub struct ObstacleRecorder {
    out: std::fs::File,
    agents: usize,
    buf: Vec<u8>,
    pushed: usize,
}

impl ObstacleRecorder {
    /// Start a recording, or continue the one a dead detector left.
    pub fn open(path: &Path, agents: usize) -> io::Result<Self> {
        let mut out = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)?;
        let len = out.metadata()?.len();
        if len == 0 {
            let mut head = Vec::with_capacity(HEAD);
            head.extend_from_slice(MAGIC);
            head.extend_from_slice(&VERSION.to_le_bytes());
            head.extend_from_slice(&(agents as u32).to_le_bytes());
            head.extend_from_slice(&0u32.to_le_bytes());
            out.write_all(&head)?;
        } else {
            let mut bytes = Vec::new();
            out.read_to_end(&mut bytes)?;
            let (got, _) = parse(&bytes).map_err(|m| bad(path, m))?;
            if got != agents {
                return Err(bad(path, "recorded for another scenario"));
            }
            out.set_len(complete_len(&bytes) as u64)?;
            use std::io::Seek;
            out.seek(io::SeekFrom::End(0))?;
        }
        Ok(Self {
            out,
            agents,
            buf: Vec::with_capacity(16 + agents * (8 + MAX_CIRCLES * CIRCLE_BYTES)),
            pushed: 0,
        })
    }

    /// Begin tick `tick`'s frame; then [`push`](Self::push) each robot's
    /// obstacles in id order and [`end`](Self::end) it.
    pub fn begin(&mut self, tick: u64) {
        self.buf.clear();
        self.buf.extend_from_slice(&0u32.to_le_bytes());
        self.buf.extend_from_slice(&0u32.to_le_bytes());
        self.buf.extend_from_slice(&tick.to_le_bytes());
        self.pushed = 0;
    }

    pub fn push(&mut self, o: &Obstacles) {
        let n = (o.len as usize).min(MAX_CIRCLES);
        self.buf.extend_from_slice(&(n as u32).to_le_bytes());
        self.buf.extend_from_slice(&0u32.to_le_bytes());
        for c in &o.circles[..n] {
            for v in [c.center_m[0], c.center_m[1], c.radius_m] {
                self.buf.extend_from_slice(&v.to_le_bytes());
            }
            self.buf.extend_from_slice(&c.members.to_le_bytes());
            self.buf.extend_from_slice(&c.sensor.to_le_bytes());
        }
        self.pushed += 1;
    }

    pub fn end(&mut self) -> io::Result<()> {
        debug_assert_eq!(self.pushed, self.agents, "one push per robot");
        let len = (self.buf.len() - 8) as u32;
        self.buf[..4].copy_from_slice(&len.to_le_bytes());
        self.out.write_all(&self.buf)
    }
}

/// One published tick: each robot's circles in its own frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ObstacleFrame {
    pub tick: u64,
    pub circles: Vec<Vec<ObstacleCircle>>,
}

/// Read `obstacles.bin` of a scenario with `agents` robots: frames in tick
/// order, the last one of each tick. Frames after a corrupt one are
/// dropped with a warning, as a torn last frame is.
pub fn read(path: &Path, agents: usize) -> io::Result<Vec<ObstacleFrame>> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)?.read_to_end(&mut bytes)?;
    let (got, mut frames) = parse(&bytes).map_err(|m| bad(path, m))?;
    if got != agents {
        return Err(bad(
            path,
            &format!("records {got} robots, the scenario has {agents}"),
        ));
    }
    // Stable: among frames of one tick, the last written comes last.
    frames.sort_by_key(|f| f.tick);
    let mut out: Vec<ObstacleFrame> = Vec::with_capacity(frames.len());
    for f in frames {
        match out.last_mut() {
            Some(last) if last.tick == f.tick => *last = f,
            _ => out.push(f),
        }
    }
    Ok(out)
}

fn bad(path: &Path, m: &(impl std::fmt::Display + ?Sized)) -> io::Error {
    io::Error::new(
        io::ErrorKind::InvalidData,
        format!("{}: {m}", path.display()),
    )
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().expect("8 bytes"))
}

/// Bytes up to the end of the last complete frame.
fn complete_len(bytes: &[u8]) -> usize {
    let mut at = HEAD;
    while at + 8 <= bytes.len() {
        let next = at + 8 + u32_at(bytes, at) as usize;
        if next > bytes.len() {
            break;
        }
        at = next;
    }
    at.min(bytes.len())
}

fn parse(bytes: &[u8]) -> Result<(usize, Vec<ObstacleFrame>), &'static str> {
    if bytes.len() < HEAD || &bytes[..4] != MAGIC {
        return Err("not a formica obstacle recording");
    }
    if u32_at(bytes, 4) != VERSION {
        return Err("unsupported obstacle recording version");
    }
    let agents = u32_at(bytes, 8) as usize;
    if agents > protocol::wire::MAX_AGENTS {
        return Err("a header with more robots than formica supports");
    }
    let mut frames = Vec::new();
    let end = complete_len(bytes);
    let mut at = HEAD;
    'frames: while at < end {
        let next = at + 8 + u32_at(bytes, at) as usize;
        let f = &bytes[at + 8..next];
        let corrupt = |why: &str| {
            tracing::warn!(
                "obstacle recording: {why} at byte {at}: {} bytes after it dropped",
                bytes.len() - at
            );
        };
        if f.len() < 8 {
            corrupt("a frame too short for its tick");
            break;
        }
        let tick = u64::from_le_bytes(f[..8].try_into().expect("8 bytes"));
        let mut p = 8;
        let mut circles = Vec::with_capacity(agents);
        for _ in 0..agents {
            if p + 8 > f.len() {
                corrupt("a frame shorter than its robots");
                break 'frames;
            }
            let n = u32_at(f, p) as usize;
            p += 8;
            if n > MAX_CIRCLES || p + n * CIRCLE_BYTES > f.len() {
                corrupt("a frame's circle count does not fit it");
                break 'frames;
            }
            circles.push(
                (0..n)
                    .map(|c| {
                        let o = p + c * CIRCLE_BYTES;
                        ObstacleCircle {
                            center_m: [f64_at(f, o), f64_at(f, o + 8)],
                            radius_m: f64_at(f, o + 16),
                            members: u32_at(f, o + 24),
                            sensor: u32_at(f, o + 28),
                        }
                    })
                    .collect(),
            );
            p += n * CIRCLE_BYTES;
        }
        frames.push(ObstacleFrame { tick, circles });
        at = next;
    }
    Ok((agents, frames))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obstacles(k: usize) -> Obstacles {
        let mut o = Obstacles {
            len: k as u32,
            ..Default::default()
        };
        for c in 0..k {
            o.circles[c] = ObstacleCircle {
                center_m: [c as f64, -0.5],
                radius_m: 0.25 + c as f64,
                members: 1 + c as u32,
                sensor: (c % 2) as u32,
            };
        }
        o
    }

    #[test]
    fn a_restarted_detector_continues_and_the_last_frame_of_a_tick_wins() {
        let dir = std::env::temp_dir().join(format!("fmob-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("obstacles.bin");
        let _ = std::fs::remove_file(&path);
        let mut r = ObstacleRecorder::open(&path, 2).unwrap();
        for k in 0..3 {
            r.begin(k);
            r.push(&obstacles(k as usize));
            r.push(&obstacles(0));
            r.end().unwrap();
        }
        drop(r);
        // A crash mid-write leaves a torn frame.
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        f.write_all(&[40, 0, 0, 0, 0, 0, 0, 0, 7]).unwrap();
        drop(f);
        assert_eq!(
            read(&path, 2).unwrap().len(),
            3,
            "the torn frame is skipped"
        );
        assert!(ObstacleRecorder::open(&path, 3).is_err());
        // The restart republishes tick 2 with other circles.
        let mut r = ObstacleRecorder::open(&path, 2).unwrap();
        r.begin(2);
        r.push(&obstacles(1));
        r.push(&obstacles(1));
        r.end().unwrap();
        drop(r);
        let frames = read(&path, 2).unwrap();
        assert!(read(&path, 3).is_err(), "another scenario's recording");
        assert_eq!(frames.iter().map(|f| f.tick).collect::<Vec<_>>(), [0, 1, 2]);
        assert_eq!(frames[1].circles[0], obstacles(1).circles[..1].to_vec());
        assert_eq!(frames[2].circles[1].len(), 1, "the restart's frame wins");
        assert!(frames[0].circles[0].is_empty());

        // A corrupt frame in the middle (a zero length): what precedes it is kept.
        let mut bytes = std::fs::read(&path).unwrap();
        let second = HEAD + 8 + u32_at(&bytes, HEAD) as usize;
        bytes[second..second + 4].copy_from_slice(&0u32.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(read(&path, 2).unwrap().len(), 1);
        // A header claiming more robots than formica supports is refused.
        bytes[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        assert!(read(&path, 2).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
