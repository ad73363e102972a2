//! `formica run --in-process`: the same scenario stepped in one process with
//! the same libraries, the same wire conversions and the same one-tick leader
//! and camera delays as the multi-process lockstep run. It is the reference the
//! determinism check compares against, and the benchmarks' baseline.

use std::path::Path;

use agents::controller::{Controller, Observation};
use anyhow::{Context, Result};
use glam::DVec2;
use plant_sim::record::{Applied, FLAG_NO_ECHO, Recorder};
use plant_sim::world::World;
use protocol::clock::monotonic_ns;
use protocol::scenario::Scenario;
use protocol::wire::{AgentState, Header, Obstacles, PUBLISHER_PLANT, PUBLISHER_SENSE, RobotState};
use sensing::Pose;

use crate::metrics::Counters;

pub fn run(s: &Scenario, ticks: u64, out_dir: &Path) -> Result<Counters> {
    let n = s.n_agents();
    let mut world = World::new(s)?;
    let mut controllers: Vec<Controller> =
        (0..n).map(|i| Controller::from_scenario(s, i)).collect();
    let path = out_dir.join("trajectory.bin");
    let mut recorder =
        Recorder::create(&path, n, s.dt_s).with_context(|| format!("create {}", path.display()))?;
    // The camera: obstacles of the previous tick, as the detector process
    // publishes them and agents read them.
    let mut scene = sensing::scene::Scene::new(s)?;
    let mut detectors = sensing::scene::detectors(s)?;
    let mut seen: Vec<Option<Obstacles>> = vec![None; n];
    let path = out_dir.join("obstacles.bin");
    let mut obstacle_log = if scene.is_empty() {
        None
    } else {
        let _ = std::fs::remove_file(&path);
        Some(
            sensing::record::ObstacleRecorder::open(&path, n)
                .with_context(|| format!("create {}", path.display()))?,
        )
    };
    // Each agent's broadcast of the previous tick: what its followers read.
    let mut broadcast: Vec<Option<AgentState>> = vec![None; n];
    let mut next: Vec<Option<AgentState>> = vec![None; n];
    let mut states = vec![RobotState::default(); n];
    let mut applied = vec![Applied::default(); n];
    let mut commands = vec![[0.0; 3]; n];
    let started = monotonic_ns();
    for k in 0..ticks {
        if protocol::signals::terminated() {
            break;
        }
        let t_s = k as f64 * s.dt_s;
        for i in 0..n {
            states[i] = world.state(i);
            let m = world.measurement(i, Header::new(k, k, PUBLISHER_PLANT, 0));
            let leader = s.leader[i].and_then(|l| broadcast[l].as_ref());
            let cmd =
                controllers[i].step(&Observation::from_wire(&m, t_s, leader, seen[i].as_ref()));
            next[i] = Some(cmd.state(Header::new(k, k, i as u32, 0)));
            let sp = cmd.setpoint(Header::new(k, k, i as u32, 0), 0);
            commands[i] = [sp.velocity_mps[0], sp.velocity_mps[1], sp.yaw_rate_radps];
            // No slot echo in one process: the controller keeps its own.
            applied[i] = Applied::of(commands[i], &sp, FLAG_NO_ECHO);
        }
        if !scene.is_empty() {
            let footprints = scene.at_tick(k);
            let mut log = obstacle_log.as_mut();
            if let Some(l) = log.as_mut() {
                l.begin(k);
            }
            for (i, det) in detectors.iter_mut().enumerate() {
                let pose = Pose::new(DVec2::from_array(states[i].position_m), states[i].yaw_rad);
                let out = seen[i].get_or_insert_with(Obstacles::default);
                det.sense(pose, footprints, out);
                out.header = Header::new(k, k, PUBLISHER_SENSE, 0);
                if let Some(l) = log.as_mut() {
                    l.push(out);
                }
            }
            if let Some(l) = log {
                l.end().context("write obstacles.bin")?;
            }
        }
        recorder
            .write(k, &states, &applied)
            .context("write trajectory")?;
        world.step(&commands);
        std::mem::swap(&mut broadcast, &mut next);
    }
    recorder.finish().context("flush trajectory")?;
    Ok(Counters {
        wall_s: (monotonic_ns() - started) as f64 * 1e-9,
        ..Default::default()
    })
}
