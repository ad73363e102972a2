//! The run directory's path contract: what each process of a run writes
//! there, and under which name — as `services` is the contract of the bus.
//! The plant, the detector and the agents write their journals and
//! histograms through it, the orchestrator its metrics, recording and
//! report, and `formica report` reads them all back through it, so no file
//! name is written twice.

use std::path::{Path, PathBuf};

/// A run's directory (`formica run --out DIR`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The directory held by the file `.lock` (`flock`) for the whole run.
    pub const LOCK: &'static str = ".lock";
    pub const RUN_ID: &'static str = "run_id";
    pub const SCENARIO: &'static str = "scenario.toml";
    pub const TRAJECTORY: &'static str = "trajectory.bin";
    pub const OBSTACLES: &'static str = "obstacles.bin";
    pub const PLANT_STATS: &'static str = "plant.json";
    pub const METRICS: &'static str = "metrics.json";
    pub const REPORT: &'static str = "report.html";
    pub const RECORDING: &'static str = "run.mcap";
    pub const LATENCY: &'static str = "latency";

    /// What a run leaves in its directory: any of them means it holds a run.
    pub const RUN_FILES: [&'static str; 9] = [
        Self::RUN_ID,
        Self::SCENARIO,
        Self::TRAJECTORY,
        Self::OBSTACLES,
        Self::PLANT_STATS,
        Self::METRICS,
        Self::REPORT,
        Self::RECORDING,
        Self::LATENCY,
    ];

    pub fn new(root: impl AsRef<Path>) -> Self {
        Self {
            root: root.as_ref().to_path_buf(),
        }
    }

    pub fn path(&self) -> &Path {
        &self.root
    }

    /// `.lock`: held by the run flying here, naming it.
    pub fn lock(&self) -> PathBuf {
        self.root.join(Self::LOCK)
    }

    /// `run_id`: the run's id (its services are `formica/<id>/…`).
    pub fn run_id(&self) -> PathBuf {
        self.root.join(Self::RUN_ID)
    }

    /// `scenario.toml`: the scenario as flown (overrides applied).
    pub fn scenario(&self) -> PathBuf {
        self.root.join(Self::SCENARIO)
    }

    /// `trajectory.bin`: the plant's journal, one frame per tick.
    pub fn trajectory(&self) -> PathBuf {
        self.root.join(Self::TRAJECTORY)
    }

    /// `obstacles.bin`: the detector's journal of what each robot saw.
    pub fn obstacles(&self) -> PathBuf {
        self.root.join(Self::OBSTACLES)
    }

    /// `plant.json`: the plant's counters and start-up stamps
    /// (`plant_sim::node::PlantStats`).
    pub fn plant_stats(&self) -> PathBuf {
        self.root.join(Self::PLANT_STATS)
    }

    /// `metrics.json`: what the run did.
    pub fn metrics(&self) -> PathBuf {
        self.root.join(Self::METRICS)
    }

    /// `report.html`.
    pub fn report(&self) -> PathBuf {
        self.root.join(Self::REPORT)
    }

    /// `run.mcap`: the whole run in one recording.
    pub fn recording(&self) -> PathBuf {
        self.root.join(Self::RECORDING)
    }

    /// `latency/`: each process's histograms (`crate::latency`).
    pub fn latency_dir(&self) -> PathBuf {
        self.root.join(Self::LATENCY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_run_file_has_its_own_name_under_the_root() {
        let d = RunDir::new("/r");
        let paths = [
            d.run_id(),
            d.scenario(),
            d.trajectory(),
            d.obstacles(),
            d.plant_stats(),
            d.metrics(),
            d.report(),
            d.recording(),
            d.latency_dir(),
        ];
        for (p, name) in paths.iter().zip(RunDir::RUN_FILES) {
            assert_eq!(p, &Path::new("/r").join(name));
        }
        let mut names = RunDir::RUN_FILES.to_vec();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), RunDir::RUN_FILES.len());
        assert!(!names.contains(&RunDir::LOCK));
    }
}
