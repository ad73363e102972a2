//! The sense node: every robot's camera at one tick, with no transport.
//! The `formica sense` process (`formica_node::sense`) and the in-process
//! runner both step it.
//!
//! Stateless but for the sensor-noise generators and moving obstacles'
//! positions: a restarted detector only needs the next world state. A world
//! state of a tick already processed (a restarted plant resumes at one) is
//! refused by [`SenseNode::accepts`].
//!
//! Pure: no IPC, no clock. Headers leave with `publish_ns = 0`; the
//! transport stamps them as it sends.

use glam::DVec2;
use protocol::scenario::Scenario;
use protocol::wire::{Freshness, Header, Obstacles, PUBLISHER_SENSE, RobotState, SenseDone};

use crate::detector::DetectorError;
use crate::footprint::PreparedFootprint;
use crate::fov::Pose;
use crate::scene::{self, RobotSensors, Scene, SceneError};

/// Why the cameras of a scenario cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SenseError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error("sensing: {0}")]
    Detector(#[from] DetectorError),
}

/// Every robot's camera.
#[derive(Debug)]
pub struct SenseNode {
    scene: Scene,
    detectors: Vec<RobotSensors>,
    frames: Vec<Obstacles>,
    fresh: Freshness,
    seq: u64,
}

impl SenseNode {
    pub fn new(s: &Scenario) -> Result<Self, SenseError> {
        let detectors = scene::detectors(s)?;
        Ok(Self {
            scene: Scene::new(s)?,
            frames: vec![Obstacles::default(); detectors.len()],
            detectors,
            fresh: Freshness::default(),
            seq: 0,
        })
    }

    /// No obstacles: nothing to see (and no detector process runs).
    pub fn is_empty(&self) -> bool {
        self.scene.is_empty()
    }

    /// Look at a world state's header: whether its tick is still to sense.
    pub fn accepts(&mut self, h: &Header) -> bool {
        self.fresh.is_new(h)
    }

    /// What every camera sees at tick `k` of robots at `robots` (robot
    /// frame, one [`Obstacles`] per robot), and the tick's summary for the
    /// plant.
    pub fn tick(&mut self, k: u64, robots: &[RobotState]) -> (&[Obstacles], SenseDone) {
        let footprints = self.scene.at_tick(k);
        let mut circles = 0u32;
        for (i, det) in self.detectors.iter_mut().enumerate() {
            let r = robots[i];
            let pose = Pose::new(DVec2::from_array(r.position_m), r.yaw_rad);
            let out = &mut self.frames[i];
            det.sense(pose, footprints, out);
            self.seq += 1;
            out.header = Header::new(k, self.seq, PUBLISHER_SENSE, 0);
            circles += out.len;
        }
        self.fresh.take(k);
        let rejected = self.detectors.iter().map(|d| d.rejected()).sum::<u64>();
        self.seq += 1;
        let done = SenseDone {
            header: Header::new(k, self.seq, PUBLISHER_SENSE, 0),
            circles,
            rejected: rejected.min(u32::MAX as u64) as u32,
        };
        (&self.frames, done)
    }

    /// The true obstacle footprints of the last tick sensed.
    pub fn footprints(&self) -> &[PreparedFootprint] {
        self.scene.prepared()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario(name: &str) -> Scenario {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../scenarios")
            .join(name);
        Scenario::load(&path).unwrap()
    }

    #[test]
    fn each_robot_gets_its_own_frame_of_the_tick_and_a_tick_is_sensed_once() {
        let s = scenario("paper-test3.toml");
        let mut node = SenseNode::new(&s).unwrap();
        assert!(!node.is_empty());
        let robots: Vec<RobotState> = s
            .agents
            .iter()
            .map(|a| RobotState {
                position_m: a.start_m,
                yaw_rad: a.start_yaw_rad,
                ..Default::default()
            })
            .collect();
        let h = Header::new(4, 1, 0, 0);
        assert!(node.accepts(&h));
        let (frames, done) = node.tick(4, &robots);
        assert_eq!(frames.len(), s.n_agents());
        assert!(frames.iter().all(|f| f.header.tick == 4 && f.is_valid()));
        assert_eq!(done.circles, frames.iter().map(|f| f.len).sum::<u32>());
        assert!(!node.accepts(&h), "tick 4 was sensed");
    }
}
