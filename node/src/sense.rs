//! The `formica sense` process: carries the sense node's tick over the bus.
//!
//! Loop: wait for the plant's wake-up; take the newest world state; hand it
//! to the `sensing::node::SenseNode` (every robot's camera, robot frame);
//! publish each robot's frame, then tell the plant the tick is answered. It
//! follows the plant's clock, whichever it is: in lockstep the plant waits
//! for that answer before the next tick, so an agent at tick k always sees
//! the obstacles of tick k − 1 (a one-frame camera latency, deterministic).
//! Agents are not woken for obstacles: they read them with their next
//! measurement, which saves N wake-ups a tick.

use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::prelude::*;
use protocol::scenario::Scenario;
use sensing::node::SenseNode;
use sensing::record::ObstacleRecorder;

use crate::clock::monotonic_ns;
use crate::run_dir::RunDir;
use crate::services::{self, RunSpec, WAKE_HELLO, WAKE_SENSE_DONE};
use crate::signals;

/// What the detector process is asked to do.
#[derive(Debug, Clone)]
pub struct SenseConfig {
    pub run_id: String,
    pub scenario: Scenario,
    /// The run directory: `obstacles.bin` is written there.
    pub out_dir: RunDir,
}

/// Run the detector until a termination request.
pub fn run(cfg: SenseConfig) -> Result<()> {
    let s = &cfg.scenario;
    let n = s.n_agents();
    let spec = RunSpec::new(&cfg.run_id, s.n_agents())?;
    let node = spec.node("sense")?;
    let mut sense = SenseNode::new(s).context("sense")?;
    let path = cfg.out_dir.obstacles();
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
    let done_pub = spec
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

    while !signals::terminated() {
        // The newest world state only: an older one is already too late.
        let mut newest = None;
        while let Some(sample) = world.receive().context("sense: receive world")? {
            if sense.accepts(&sample.payload().header) {
                newest = Some(sample);
            }
        }
        if let Some(sample) = newest {
            let w = sample.payload();
            let k = w.header.tick;
            let (frames, mut done) = sense.tick(k, w.as_slice());
            recorder.begin(k);
            for (i, frame) in frames.iter().enumerate() {
                let mut out = *frame;
                out.header.publish_ns = monotonic_ns();
                recorder.push(&out);
                publishers[i]
                    .send_copy(out)
                    .with_context(|| format!("sense: publish agent/{i}/obstacles"))?;
            }
            recorder.end().context("sense: write obstacles.bin")?;
            done.header.publish_ns = monotonic_ns();
            done_pub
                .send_copy(done)
                .context("sense: publish sense/done")?;
            let _ = wake_plant.notify_with_custom_event_id(EventId::new(WAKE_SENSE_DONE));
        }
        let _ = waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(200),
        );
        let _ = wake_me.try_wait(|_| {});
    }
    Ok(())
}
