//! `p-follower`: a plain proportional formation follower, the smallest law a
//! user might fly in a formica swarm instead of the built-in NI consensus
//! controller.
//!
//! Slot = leader position + the scenario's offset for this agent (phase 0).
//! With `e = own − leader − offset` (known only as the measured relative
//! position, `leader − own`), the law is `u = v_leader − k·e`, saturated to
//! the vehicle's speed; yaw follows the leader's, `ω = k_yaw·(ψ_l − ψ)`.
//! Without a leader reading (the master, or a silent leader) it holds still.
//!
//! Started by `formica run` from the scenario key
//! `agents[].program = ["../target/release/p-follower"]`; see the README's
//! "Bring your own agent".

use std::process::ExitCode;

use agents::glam::DVec2;
use agents::{AgentContext, Command, Controller, Observation};
use protocol::limits::wrap_angle;

/// Position gain (1/s).
const K_POSITION: f64 = 0.8;
/// Yaw gain (1/s).
const K_YAW: f64 = 1.5;

struct PFollower {
    offset_m: DVec2,
    max_speed_mps: f64,
}

impl PFollower {
    fn new(ctx: AgentContext<'_>) -> Self {
        let offset = ctx
            .scenario
            .phases
            .first()
            .map_or([0.0; 2], |p| p.offsets_m[ctx.id]);
        Self {
            offset_m: DVec2::from_array(offset),
            max_speed_mps: ctx.spec().max_speed_mps,
        }
    }
}

impl Controller for PFollower {
    fn step(&mut self, obs: &Observation) -> Command {
        let Some((leader_rel, leader_rel_yaw)) = obs.leader_rel else {
            return Command::velocity(DVec2::ZERO, 0.0);
        };
        let error = -leader_rel - self.offset_m;
        let u = obs.leader.velocity_mps - K_POSITION * error;
        let speed = u.length();
        let u = if speed > self.max_speed_mps {
            u * (self.max_speed_mps / speed)
        } else {
            u
        };
        let mut cmd = Command::velocity(u, K_YAW * wrap_angle(leader_rel_yaw));
        cmd.offset_m = self.offset_m;
        cmd.tracked_offset_m = self.offset_m;
        cmd
    }
}

fn main() -> ExitCode {
    formica_node::run_agent(PFollower::new)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_law_closes_on_the_slot_and_keeps_the_speed_limit() {
        let mut law = PFollower {
            offset_m: DVec2::new(-1.0, 0.0),
            max_speed_mps: 0.5,
        };
        let obs = |rel: DVec2| Observation {
            leader_rel: Some((rel, 0.0)),
            ..Default::default()
        };
        // In the slot (leader 1 m ahead): no motion.
        assert_eq!(
            law.step(&obs(DVec2::new(1.0, 0.0))).velocity_mps,
            DVec2::ZERO
        );
        // 0.25 m behind the slot: forward, proportionally.
        let u = law.step(&obs(DVec2::new(1.25, 0.0))).velocity_mps;
        assert!((u - DVec2::new(0.2, 0.0)).length() < 1e-12, "{u}");
        // Far off: saturated.
        let u = law.step(&obs(DVec2::new(9.0, 0.0))).velocity_mps;
        assert!((u.length() - 0.5).abs() < 1e-12);
        // No leader: hold.
        assert_eq!(law.step(&Observation::default()).velocity_mps, DVec2::ZERO);
    }
}
