//! `formica run --in-process`: the same scenario stepped in one process with
//! the same libraries, the same wire conversions and the same one-tick leader
//! and camera delays as the multi-process lockstep run. It is the reference the
//! determinism check compares against, and the benchmarks' baseline.
//!
//! One tick loop, [`fly`], serves two callers: [`run`] records every tick
//! (trajectory and camera journals, as the processes do) and [`fly_tally`]
//! keeps only the safety figures in memory, for the property test and
//! `formica bench --safety` (thousands of flights, no files).

use formica_node::run_dir::RunDir;
use std::ops::ControlFlow;
use std::path::Path;

use agents::faults::SensorFaults;
use agents::{AgentNode, NiController};
use anyhow::{Context, Result};
use formica_node::clock::monotonic_ns;
use plant_sim::node::PlantNode;
use plant_sim::record::{Applied, Recorder};
use protocol::scenario::{Clock, Scenario};
use protocol::wire::{Header, Mode, Obstacles, PUBLISHER_PLANT, RobotState};
use sensing::footprint::PreparedFootprint;
use sensing::node::SenseNode;

use crate::metrics::Counters;
use crate::safety::SafetyTally;

/// What one tick of a flight shows its caller, before the world steps.
#[derive(Debug)]
pub struct Tick<'a> {
    pub k: u64,
    /// Every robot's true state at tick k.
    pub states: &'a [RobotState],
    /// The set point each agent answered tick k with, as the plant applies it.
    pub applied: &'a [Applied],
    /// The true obstacle footprints at tick k (empty without obstacles).
    pub footprints: &'a [PreparedFootprint],
    /// What each camera published at tick k (agents read it at k + 1); all
    /// `None` without obstacles.
    pub seen: &'a [Option<Obstacles>],
}

/// Step `s` for `ticks` ticks (or until `observe` breaks or the process is
/// told to stop), handing every tick to `observe`.
pub fn fly(
    s: &Scenario,
    ticks: u64,
    mut observe: impl FnMut(&Tick) -> Result<ControlFlow<()>>,
) -> Result<()> {
    let n = s.n_agents();
    // The same plant and agent nodes the processes step, fed by hand.
    let mut plant = PlantNode::new(s, Clock::Lockstep)?;
    let mut agents: Vec<AgentNode<NiController>> = (0..n)
        .map(|i| {
            let faults = SensorFaults::new(&s.chaos.sensor_faults(i), s.seed, i);
            AgentNode::new(s, i, NiController::from_scenario(s, i), faults)
        })
        .collect();
    // The cameras: obstacles of the previous tick, as the detector process
    // publishes them and agents read them.
    let mut sense = SenseNode::new(s)?;
    let mut seen: Vec<Option<Obstacles>> = vec![None; n];
    for k in 0..ticks {
        if formica_node::signals::terminated() {
            break;
        }
        plant.begin(k);
        // The plant relays each leader's broadcast of the previous tick
        // inside its followers' measurements, as it does between processes.
        for (i, agent) in agents.iter_mut().enumerate() {
            if let Some(o) = &seen[i] {
                agent.offer_obstacles(o);
            }
            let m = plant.measurement(i, Header::new(k, k, PUBLISHER_PLANT, 0));
            anyhow::ensure!(
                agent.accepts(&m),
                "agent {i}: tick {k}'s measurement is not finite"
            );
            let answer = agent.tick(&m);
            plant.offer(i, &answer.setpoint, None);
        }
        let (states, applied) = plant.end(true);
        let footprints: &[PreparedFootprint] = if sense.is_empty() {
            &[]
        } else {
            let (frames, _) = sense.tick(k, states);
            for (out, frame) in seen.iter_mut().zip(frames) {
                *out = Some(*frame);
            }
            sense.footprints()
        };
        let tick = Tick {
            k,
            states,
            applied,
            footprints,
            seen: &seen,
        };
        if observe(&tick)?.is_break() {
            break;
        }
        plant.step(0);
    }
    Ok(())
}

/// `formica run --in-process`: fly and journal every tick into `out_dir`
/// (`trajectory.bin`, and `obstacles.bin` with obstacles) as the plant and
/// the detector process do.
pub fn run(s: &Scenario, ticks: u64, out_dir: &Path) -> Result<Counters> {
    let n = s.n_agents();
    let path = RunDir::new(out_dir).trajectory();
    let mut recorder =
        Recorder::create(&path, n, s.dt_s).with_context(|| format!("create {}", path.display()))?;
    let path = RunDir::new(out_dir).obstacles();
    let mut obstacle_log = if s.obstacles.is_empty() {
        None
    } else {
        let _ = std::fs::remove_file(&path);
        Some(
            sensing::record::ObstacleRecorder::open(&path, n)
                .with_context(|| format!("create {}", path.display()))?,
        )
    };
    let started = monotonic_ns();
    fly(s, ticks, |t| {
        if let Some(log) = obstacle_log.as_mut() {
            log.begin(t.k);
            for o in t.seen.iter().flatten() {
                log.push(o);
            }
            log.end().context("write obstacles.bin")?;
        }
        recorder
            .write(t.k, t.states, t.applied)
            .context("write trajectory")?;
        Ok(ControlFlow::Continue(()))
    })?;
    recorder.finish().context("flush trajectory")?;
    Ok(Counters {
        wall_s: (monotonic_ns() - started) as f64 * 1e-9,
        ..Default::default()
    })
}

/// What an in-memory flight did, judged as `metrics.json` judges a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Tally {
    pub ticks: u64,
    /// Ticks on which some robot's circle overlapped a true obstacle footprint.
    pub contacts: u64,
    /// Ticks on which two robots' circles overlapped.
    pub overlaps: u64,
    /// Smallest robot-circle-to-footprint gap (`None` without obstacles).
    pub min_clearance_m: Option<f64>,
    /// Smallest gap between two robots' circles (`None` for one robot).
    pub min_separation_m: Option<f64>,
    /// The master finished its route (goal reached, laps done).
    pub goal_reached: bool,
}

impl Tally {
    /// No contact, no overlap, goal reached.
    pub fn clean(&self) -> bool {
        self.contacts == 0 && self.overlaps == 0 && self.goal_reached
    }
}

/// Fly `s` for its whole duration in memory and tally its safety.
pub fn fly_tally(s: &Scenario) -> Result<Tally> {
    let mut safety = SafetyTally::new(s);
    let mut goal_reached = false;
    let mut ticks = 0;
    fly(s, s.ticks(), |t| {
        safety.tick(t.states, t.footprints, t.applied);
        goal_reached |= t.applied[s.master].slot.mode == Mode::Done as u32;
        ticks += 1;
        Ok(ControlFlow::Continue(()))
    })?;
    let f = safety.finish();
    Ok(Tally {
        ticks,
        contacts: f.contacts,
        overlaps: f.overlaps,
        min_clearance_m: f.min_clearance_m,
        min_separation_m: f.min_separation_m,
        goal_reached,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> Scenario {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios")
            .join(name);
        // paper-test1-rust names the example's release binary, which a
        // fresh clone has not built; everything else about it is checked.
        crate::validate::load_unbuilt(&path).unwrap_or_else(|e| panic!("{name}: {e:#}"))
    }

    #[test]
    fn every_shipped_scenario_passes_validation() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios");
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".toml"))
            .collect();
        names.sort();
        assert!(names.len() >= 14, "{names:?}");
        for n in &names {
            shipped(n);
        }
    }

    /// The scenarios issue 11 added, one per failure class it found: each
    /// reaches its goal with no contact and no overlap.
    #[test]
    fn the_safety_scenarios_reach_their_goals_without_contact() {
        let mut failed = Vec::new();
        for name in [
            "sector-camera.toml",
            "column.toml",
            "moving-obstacle.toml",
            "queue-five.toml",
            "two-in-a-row.toml",
        ] {
            let t = fly_tally(&shipped(name)).unwrap();
            if !t.clean() {
                failed.push(format!("{name}: {t:?}"));
            }
        }
        assert!(failed.is_empty(), "{}", failed.join("\n"));
    }

    /// The in-memory flight and the recorded run are one loop: the same
    /// scenario gives the same trajectory and the same safety figures.
    #[test]
    fn the_tally_judges_as_the_metrics_do() {
        let s = shipped("paper-test3.toml");
        let dir = std::env::temp_dir().join(format!("formica-tally-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let result = (|| {
            let counters = run(&s, s.ticks(), &dir)?;
            let rec = plant_sim::record::Recording::read(&dir.join("trajectory.bin"))?;
            Ok::<_, anyhow::Error>(crate::metrics::compute(
                &s,
                &rec,
                protocol::scenario::Clock::Lockstep,
                true,
                false,
                &counters,
            ))
        })();
        let _ = std::fs::remove_dir_all(&dir);
        let m = result.unwrap();
        let t = fly_tally(&s).unwrap();
        assert_eq!(t.ticks, m.ticks);
        assert_eq!(
            (t.contacts, t.overlaps),
            (m.safety.contacts, m.safety.overlaps)
        );
        assert_eq!(t.min_clearance_m, m.safety.min_clearance_m);
        assert_eq!(t.min_separation_m, m.safety.min_separation_m);
        assert_eq!(t.goal_reached, m.goal_reached);
    }
}
