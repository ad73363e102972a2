//! Latency profiling inside every run: HDR histograms per link kind, kept by
//! each receiving process, written to the run directory when it exits and
//! merged by the orchestrator into `metrics.json`'s `latency_us`.
//!
//! A hop is measured from the sample header's `publish_ns` (CLOCK_MONOTONIC
//! of the same host) to the moment the receiver takes it — so it includes
//! the wake-up, which is what a control loop pays. The plant also records
//! the whole loop: a measurement published → the set point answering it
//! received. Recording makes no syscall (the clock is the vDSO), and into
//! the links a process flies it does not allocate: their histograms are
//! created at start, whole; any other link's on its first sample.

use std::path::Path;

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// What a latency is measured over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// Plant → agent: its measurement.
    Measurement,
    /// Detector → agent: its obstacles.
    Obstacles,
    /// Agent → plant: the set point.
    Setpoint,
    /// Plant: measurement published → the set point answering it received.
    Loop,
    /// Gateway → gateway across hosts, one way: half of the home gateway's
    /// round trip less the time the other host held the tick (no shared
    /// clock needed).
    Hop,
}

impl Link {
    pub const ALL: [Link; 5] = [
        Link::Measurement,
        Link::Obstacles,
        Link::Setpoint,
        Link::Loop,
        Link::Hop,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Link::Measurement => "measurement",
            Link::Obstacles => "obstacles",
            Link::Setpoint => "setpoint",
            Link::Loop => "loop",
            Link::Hop => "hop",
        }
    }
}

/// Longest latency a histogram holds (longer ones are recorded as this).
pub const MAX_NS: u64 = 60_000_000_000;
/// What a new histogram has room for before it grows.
const INITIAL_MAX_NS: u64 = 1_000_000;

/// One process's histograms, one per link that has any.
#[derive(Debug, Clone)]
pub struct LatencyBook {
    /// `None` until the link's first sample (or, for a link the process
    /// flies, from the start): an agent records one or two of the five
    /// links, and four empty histograms were ~400 kB of zeros written at
    /// its start and walked again at every checkpoint.
    hists: [Option<Histogram<u64>>; Link::ALL.len()],
}

impl Default for LatencyBook {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyBook {
    pub fn new() -> Self {
        Self {
            hists: std::array::from_fn(|_| None),
        }
    }

    /// A book for a process that records `links` while it flies: those
    /// sized for the whole 60 s range from the start (the others have no
    /// histogram until a sample comes). A compact one grows while it records, and
    /// in a realtime swarm every agent's books grew in the same first ticks
    /// (fresh pages for each longer latency), slowing them all at once:
    /// followers of 64- and 256-agent swarms then missed their leader's
    /// broadcast (sent by the leader itself then) for more than the stale
    /// limit around tick 7 (2–11 "leader silent" holds per start-up bench,
    /// none with books sized up front). The cost stays in
    /// the process's start-up, before the barrier, where it does no harm —
    /// and only for the links it records: 220 kB of zeros each, a tenth of
    /// an agent's start-up CPU when every link was sized.
    pub fn for_flight(links: &[Link]) -> Self {
        let mut book = Self::new();
        for &link in links {
            book.hists[Self::index(link)] = Some(Self::histogram_for(MAX_NS));
        }
        book
    }

    /// 1 ns to 60 s at 3 significant digits: ~0.1 % resolution. A link
    /// not flown starts with room for 1 ms and grows (auto-resize) as
    /// longer latencies come, up to MAX_NS: the same buckets, without a
    /// megabyte of zeros for the orchestrator to write for every file it
    /// reads back.
    fn compact() -> Histogram<u64> {
        Self::histogram_for(INITIAL_MAX_NS)
    }

    fn histogram_for(high_ns: u64) -> Histogram<u64> {
        let mut h = Histogram::new_with_bounds(1, high_ns, 3).expect("valid bounds");
        h.auto(true);
        h
    }

    fn index(link: Link) -> usize {
        Link::ALL.iter().position(|l| *l == link).expect("listed")
    }

    /// Record the latency from `published_ns` to `now_ns` (0 if the clock
    /// readings are out of order).
    pub fn record(&mut self, link: Link, published_ns: u64, now_ns: u64) {
        let ns = now_ns.saturating_sub(published_ns).clamp(1, MAX_NS);
        let h = self.hists[Self::index(link)].get_or_insert_with(Self::compact);
        // Grows the histogram if need be (saturating_record would clamp).
        if h.record(ns).is_err() {
            h.saturating_record(ns);
        }
    }

    /// The link's histogram, if it has had a sample (or is flown).
    pub fn histogram(&self, link: Link) -> Option<&Histogram<u64>> {
        self.hists[Self::index(link)].as_ref()
    }

    /// Add another book's counts to this one.
    pub fn merge(&mut self, other: &LatencyBook) {
        for (a, b) in self.hists.iter_mut().zip(&other.hists) {
            if let Some(b) = b {
                a.get_or_insert_with(Self::compact)
                    .add(b)
                    .expect("same precision; grown as needed");
            }
        }
    }

    /// The percentile summary of every link with samples.
    pub fn summary(&self) -> Vec<(&'static str, LinkSummary)> {
        Link::ALL
            .iter()
            .filter_map(|l| Some((l.name(), self.histogram(*l).filter(|h| !h.is_empty())?)))
            .map(|(name, h)| (name, LinkSummary::of(h)))
            .collect()
    }

    /// The file a process leaves: its histograms and CPU time.
    pub fn to_file(&self, process: &str, cpu_s: f64) -> LatencyFile {
        LatencyFile {
            process: process.to_string(),
            cpu_s,
            links: Link::ALL
                .iter()
                .map(|l| {
                    let recorded = self.histogram(*l).filter(|h| !h.is_empty());
                    (
                        l.name().to_string(),
                        recorded.map_or_else(Vec::new, |h| {
                            h.iter_recorded()
                                .map(|v| (v.value_iterated_to(), v.count_at_value()))
                                .collect()
                        }),
                    )
                })
                .collect(),
        }
    }

    pub fn from_file(f: &LatencyFile) -> Self {
        let mut book = Self::new();
        for (name, values) in &f.links {
            if let Some(l) = Link::ALL.iter().find(|l| l.name() == name) {
                if values.is_empty() {
                    continue;
                }
                let h = book.hists[Self::index(*l)].get_or_insert_with(Self::compact);
                for &(v, n) in values {
                    let v = v.clamp(1, MAX_NS);
                    if h.record_n(v, n).is_err() {
                        h.saturating_record_n(v, n);
                    }
                }
            }
        }
        book
    }

    /// Write this process's file into `dir` (created if missing) as
    /// `<process>-<pid>.json`, so a restarted process does not overwrite it.
    /// Atomic (a temporary file renamed over it): a process killed while
    /// writing leaves its previous checkpoint whole, never half a file.
    pub fn write(&self, dir: &Path, process: &str) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        self.write_into(dir, process)
    }

    /// [`Self::write`] into a directory that exists.
    fn write_into(&self, dir: &Path, process: &str) -> std::io::Result<()> {
        let f = self.to_file(process, cpu_time_s());
        let name = format!("{process}-{}.json", std::process::id());
        let tmp = dir.join(format!("{name}.tmp"));
        std::fs::write(&tmp, serde_json::to_string(&f).expect("serialises"))?;
        std::fs::rename(&tmp, dir.join(name))
    }
}

/// Whether `path` is a finished latency file (not a checkpoint being written).
pub fn is_latency_file(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "json")
}

/// Rewrites a process's latency file every so often while it runs, so a
/// process killed on purpose still leaves its histograms up to its last
/// checkpoint (a file written only at exit dies with a SIGKILL).
#[derive(Debug)]
pub struct Checkpoints {
    dir: std::path::PathBuf,
    process: String,
    every_ns: u64,
    next_ns: u64,
    /// The directory exists (made by the first checkpoint).
    made_dir: bool,
}

impl Checkpoints {
    /// Every `every_s` seconds, the first after `(1 + phase) × every_s`:
    /// processes started together pass different phases in [0, 1), or
    /// they would all write in the same tick (256 agents doing so missed
    /// 10 % of their deadlines in the bench).
    pub fn new(dir: &Path, process: &str, every_s: f64, phase: f64, now_ns: u64) -> Self {
        let every_ns = (every_s * 1e9) as u64;
        Self {
            dir: dir.to_path_buf(),
            process: process.to_string(),
            every_ns,
            next_ns: now_ns + ((1.0 + phase.clamp(0.0, 1.0)) * every_ns as f64) as u64,
            made_dir: false,
        }
    }

    /// An agent's interval, one of `processes` writing at once: 5 s, longer
    /// for big swarms so that all of them together write at most ~26 files
    /// a second. A checkpoint costs ~1 ms of CPU on a loaded 2-vCPU VM
    /// (walking the histograms, then a file written and renamed): every
    /// second it was 14 % of an 8-agent swarm's agent CPU (perf), every 5 s
    /// it is under 3 %. 256 agents writing every second missed 10 % of
    /// their deadlines in the bench, every 10 s 0.36 % (as without). What a
    /// SIGKILL costs is the samples since the last checkpoint (a stop by
    /// SIGTERM writes the whole file).
    pub fn interval_s(processes: usize) -> f64 {
        (processes as f64 / 25.6).max(5.0)
    }

    /// Write the file if a checkpoint is due.
    pub fn maybe_write(&mut self, book: &LatencyBook, now_ns: u64) -> std::io::Result<()> {
        if now_ns < self.next_ns {
            return Ok(());
        }
        self.next_ns = now_ns + self.every_ns;
        if !self.made_dir {
            std::fs::create_dir_all(&self.dir)?;
            self.made_dir = true;
        }
        book.write_into(&self.dir, &self.process)
    }
}

/// What one process leaves in `DIR/latency/`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LatencyFile {
    pub process: String,
    /// User + system CPU time of the process, s.
    pub cpu_s: f64,
    /// Per link: (value ns, count) of every recorded bucket.
    pub links: Vec<(String, Vec<(u64, u64)>)>,
}

/// One link's percentiles, in µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct LinkSummary {
    pub count: u64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl LinkSummary {
    pub fn of(h: &Histogram<u64>) -> Self {
        let us = |ns: u64| ns as f64 / 1e3;
        Self {
            count: h.len(),
            p50: us(h.value_at_quantile(0.5)),
            p90: us(h.value_at_quantile(0.9)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
        }
    }
}

/// User + system CPU time of this process so far, s.
pub fn cpu_time_s() -> f64 {
    // SAFETY: getrusage writes into the struct we pass; zeroed is valid.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_SELF with a valid pointer.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_spread() {
        let mut b = LatencyBook::new();
        for us in 1..=1000u64 {
            b.record(Link::Loop, 0, us * 1000);
        }
        let s = LinkSummary::of(b.histogram(Link::Loop).unwrap());
        assert_eq!(s.count, 1000);
        // Three significant digits: within 0.1 % of the exact ranks.
        assert!((s.p50 - 500.0).abs() <= 0.6, "{s:?}");
        assert!((s.p99 - 990.0).abs() <= 1.0, "{s:?}");
        assert!((s.max - 1000.0).abs() <= 1.0, "{s:?}");
    }

    #[test]
    fn a_book_grows_to_what_it_records_with_the_buckets_of_a_full_sized_one() {
        let mut b = LatencyBook::new();
        let mut full = Histogram::<u64>::new_with_bounds(1, MAX_NS, 3).unwrap();
        for ns in [
            1,
            900,
            12_345,
            999_999,
            7_000_000,
            30_000_000_000,
            90_000_000_000,
        ] {
            b.record(Link::Obstacles, 0, ns);
            full.saturating_record(ns);
        }
        let h = b.histogram(Link::Obstacles).unwrap();
        let buckets = |h: &Histogram<u64>| -> Vec<(u64, u64)> {
            h.iter_recorded()
                .map(|v| (v.value_iterated_to(), v.count_at_value()))
                .collect()
        };
        assert_eq!(buckets(h), buckets(&full));
        assert_eq!(h.max(), full.max(), "clamped at 60 s like the full one");
        let mut compact = LatencyBook::new();
        assert!(
            compact.histogram(Link::Loop).is_none(),
            "nothing until a sample"
        );
        compact.record(Link::Loop, 0, 5_000);
        assert!(compact.histogram(Link::Loop).unwrap().high() < MAX_NS);
        // A flying book has its whole range from the start: nothing grows
        // inside a control loop.
        let mut flying = LatencyBook::for_flight(&[Link::Setpoint, Link::Loop]);
        let high = |b: &LatencyBook, l| b.histogram(l).map(|h: &Histogram<u64>| h.high());
        assert_eq!(high(&flying, Link::Loop), Some(MAX_NS));
        assert_eq!(high(&flying, Link::Setpoint), Some(MAX_NS));
        assert_eq!(high(&flying, Link::Obstacles), None, "not flown: not made");
        let before = flying.histogram(Link::Loop).unwrap().distinct_values();
        flying.record(Link::Loop, 0, 30_000_000_000);
        assert_eq!(
            flying.histogram(Link::Loop).unwrap().distinct_values(),
            before
        );
    }

    #[test]
    fn merging_adds_counts_and_keeps_the_tails() {
        let mut a = LatencyBook::new();
        let mut b = LatencyBook::new();
        for _ in 0..99 {
            a.record(Link::Measurement, 0, 10_000);
        }
        b.record(Link::Measurement, 0, 5_000_000);
        a.merge(&b);
        let s = LinkSummary::of(a.histogram(Link::Measurement).unwrap());
        assert_eq!(s.count, 100);
        assert!((s.p50 - 10.0).abs() < 0.1);
        assert!((s.max - 5000.0).abs() < 5.0);
    }

    #[test]
    fn checkpoints_rewrite_one_file_when_due() {
        let dir = std::env::temp_dir().join(format!("fm-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut book = LatencyBook::new();
        let mut c = Checkpoints::new(&dir, "agent-3", 1.0, 0.0, 0);
        c.maybe_write(&book, 500_000_000).unwrap();
        assert!(!dir.exists(), "not due yet");
        book.record(Link::Loop, 0, 2_000);
        c.maybe_write(&book, 1_000_000_000).unwrap();
        book.record(Link::Loop, 0, 4_000);
        c.maybe_write(&book, 1_500_000_000).unwrap();
        let files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .collect();
        assert_eq!(files.len(), 1, "one file, rewritten: {files:?}");
        assert!(is_latency_file(&files[0]));
        let f: LatencyFile =
            serde_json::from_str(&std::fs::read_to_string(&files[0]).unwrap()).unwrap();
        let loops = &f.links.iter().find(|l| l.0 == "loop").unwrap().1;
        assert_eq!(
            loops.iter().map(|b| b.1).sum::<u64>(),
            1,
            "the checkpoint at 1 s"
        );
        assert!(!is_latency_file(&dir.join("agent-3-1.json.tmp")));
        assert_eq!(Checkpoints::interval_s(8), 5.0);
        assert_eq!(Checkpoints::interval_s(256), 10.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_round_trip_keeps_every_bucket() {
        let mut a = LatencyBook::new();
        for ns in [900, 12_345, 12_345, 7_000_000, 80_000_000_000] {
            a.record(Link::Setpoint, 0, ns);
        }
        let text = serde_json::to_string(&a.to_file("plant", 1.5)).unwrap();
        let back = LatencyBook::from_file(&serde_json::from_str(&text).unwrap());
        assert_eq!(
            LinkSummary::of(back.histogram(Link::Setpoint).unwrap()),
            LinkSummary::of(a.histogram(Link::Setpoint).unwrap())
        );
        assert!(
            back.histogram(Link::Loop).is_none(),
            "an empty link stays empty"
        );
        // Out of order clocks record the floor, not a wrapped huge value.
        a.record(Link::Obstacles, 10, 5);
        assert_eq!(a.histogram(Link::Obstacles).unwrap().max(), 1);
    }
}
