//! The `formica sense` process: every robot's depth camera.
//!
//! Loop: wait for the plant's wake-up; take the newest world state; for each
//! robot, detect the obstacles its camera sees at that tick and publish them
//! in the robot's own frame; then tell the plant the tick is answered. It
//! follows the plant's clock, whichever it is: in lockstep the plant waits
//! for that answer before the next tick, so an agent at tick k always sees
//! the obstacles of tick k − 1 (a one-frame camera latency, deterministic).
//! Agents are not woken for obstacles: they read them with their next
//! measurement, which saves N wake-ups a tick.
//!
//! Stateless but for the sensor-noise generators: a restarted detector only
//! needs the next world state.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use glam::DVec2;
use iceoryx2::prelude::*;
use crate::clock::monotonic_ns;
use protocol::scenario::Scenario;
use crate::services::{self, RunSpec, WAKE_HELLO, WAKE_SENSE_DONE};
use crate::signals;
use protocol::wire::{Freshness, Header, Obstacles, PUBLISHER_SENSE, SenseDone};

use sensing::fov::Pose;
use sensing::record::ObstacleRecorder;
use sensing::scene::{self, Scene};

/// What the detector process is asked to do.
#[derive(Debug, Clone)]
pub struct SenseConfig {
    pub run_id: String,
    pub scenario: Scenario,
    /// The run directory: `obstacles.bin` is written there.
    pub out_dir: PathBuf,
}

/// Run the detector until a termination request.
pub fn run(cfg: SenseConfig) -> Result<()> {
    let s = &cfg.scenario;
    let n = s.n_agents();
    let spec = RunSpec::new(&cfg.run_id, s.follower_counts())?;
    let node = spec.node("sense")?;
    let mut scene = Scene::new(s)?;
    let mut detectors = scene::detectors(s).context("sense: detectors")?;
    let path = cfg.out_dir.join("obstacles.bin");
    let mut recorder = ObstacleRecorder::open(&path, n)
        .with_context(|| format!("sense: open {}", path.display()))?;

    let world = spec
        .world(&node)?
        .subscriber_builder()
        .create()
        .context("sense: world subscriber")?;
    let publishers = (0..n)
        .map(|i| {
            spec.obstacles(&node, i)?
                .publisher_builder()
                .create()
                .with_context(|| format!("sense: agent/{i}/obstacles publisher"))
        })
        .collect::<Result<Vec<_>>>()?;
    let done = spec
        .sense_done(&node)?
        .publisher_builder()
        .create()
        .context("sense: sense/done publisher")?;
    let wake_plant = spec
        .plant_wake(&node)?
        .notifier_builder()
        .create()
        .context("sense: plant/wake notifier")?;
    // Opened last: the plant's start-up barrier waits for this listener.
    let wake_me = spec
        .sense_wake(&node)?
        .listener_builder()
        .create()
        .context("sense: sense/wake listener")?;
    let waitset = services::waitset()?;
    let _guard = waitset
        .attach_notification(&wake_me)
        .context("sense: attach wake listener")?;
    let _ = wake_plant.notify_with_custom_event_id(EventId::new(WAKE_HELLO));

    let mut fresh = Freshness::default();
    let mut seq = 0u64;
    let mut out = Obstacles::default();
    while !signals::terminated() {
        // The newest world state only: an older one is already too late.
        let mut newest = None;
        while let Some(sample) = world.receive().context("sense: receive world")? {
            // A restarted plant resumes at a tick maybe already processed.
            if fresh.is_new(&sample.payload().header) {
                newest = Some(sample);
            }
        }
        if let Some(sample) = newest {
            let w = sample.payload();
            let k = w.header.tick;
            let footprints = scene.at_tick(k);
            let mut circles = 0u32;
            recorder.begin(k);
            for (i, det) in detectors.iter_mut().enumerate() {
                let r = w.robots[i];
                let pose = Pose::new(DVec2::from_array(r.position_m), r.yaw_rad);
                det.sense(pose, footprints, &mut out);
                seq += 1;
                out.header = Header::new(k, seq, PUBLISHER_SENSE, monotonic_ns());
                circles += out.len;
                recorder.push(&out);
                publishers[i]
                    .send_copy(out)
                    .with_context(|| format!("sense: publish agent/{i}/obstacles"))?;
            }
            recorder.end().context("sense: write obstacles.bin")?;
            let rejected = detectors.iter().map(|d| d.rejected()).sum::<u64>();
            seq += 1;
            done.send_copy(SenseDone {
                header: Header::new(k, seq, PUBLISHER_SENSE, monotonic_ns()),
                circles,
                rejected: rejected.min(u32::MAX as u64) as u32,
            })
            .context("sense: publish sense/done")?;
            let _ = wake_plant.notify_with_custom_event_id(EventId::new(WAKE_SENSE_DONE));
            fresh.take(k);
        }
        let _ = waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(200),
        );
        let _ = wake_me.try_wait(|_| {});
    }
    Ok(())
}
