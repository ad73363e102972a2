//! `formica layout`: the wire contract as data — every wire type's iceoryx2
//! type name, size, alignment and each field's offset and size, and the
//! constants a program on the bus needs (capacities, flags, event ids, mode
//! codes). Printed as JSON, from the compiled types themselves
//! (`size_of`, `align_of`, `offset_of!`), so it cannot drift from them; the
//! Python package's ctypes structures are tested against it
//! (`tests/python.rs`).

use std::mem::{MaybeUninit, align_of, offset_of, size_of};

use formica_node::{identity, services};
use iceoryx2::prelude::ZeroCopySend;
use protocol::wire::*;
use serde::Serialize;

/// One field of a wire type.
#[derive(Debug, Clone, Serialize)]
pub struct Field {
    pub name: &'static str,
    pub offset: usize,
    pub size: usize,
}

/// One wire type.
#[derive(Debug, Clone, Serialize)]
pub struct Type {
    pub name: &'static str,
    /// What iceoryx2 compares between the two ends of a service.
    pub type_name: &'static str,
    pub size: usize,
    pub align: usize,
    pub fields: Vec<Field>,
}

/// `size_of` the place a pointer points to, without reading it.
fn pointee_size<F>(_: *const F) -> usize {
    size_of::<F>()
}

macro_rules! layout {
    ($t:ident { $($f:ident),* $(,)? }) => {{
        let probe = MaybeUninit::<$t>::uninit();
        let base = probe.as_ptr();
        Type {
            name: stringify!($t),
            // SAFETY: `type_name` only returns a string; iceoryx2 marks it
            // unsafe because a wrong name would let mismatched ends connect.
            type_name: unsafe { <$t as ZeroCopySend>::type_name() },
            size: size_of::<$t>(),
            align: align_of::<$t>(),
            fields: vec![$(Field {
                name: stringify!($f),
                offset: offset_of!($t, $f),
                // SAFETY: addr_of! on a field of an uninitialised value
                // takes its address without reading it.
                size: pointee_size(unsafe { core::ptr::addr_of!((*base).$f) }),
            }),*],
        }
    }};
}

/// Every wire type, fields in declaration order.
pub fn types() -> Vec<Type> {
    vec![
        layout!(Header {
            tick,
            seq,
            publish_ns,
            publisher,
            host
        }),
        layout!(RobotState {
            position_m,
            velocity_mps,
            yaw_rad,
            yaw_rate_radps
        }),
        layout!(WorldState {
            header,
            sim_time_s,
            len,
            _pad,
            robots
        }),
        layout!(Neighbour {
            agent,
            _pad,
            rel_position_m,
            rel_yaw_rad
        }),
        layout!(Nearby {
            agent,
            _pad,
            rel_position_m,
            rel_velocity_mps,
            radius_m
        }),
        layout!(PlantStatus {
            header,
            len,
            _pad,
            ticks,
            deadline_misses,
            stale_setpoints,
            rejected_samples,
            late_ticks,
            last_answer_tick,
        }),
        layout!(AgentLive {
            formation_error_m,
            loop_us,
            restarts,
            mode,
            alive
        }),
        layout!(LiveStatus {
            header,
            len,
            clock,
            ticks_total,
            sim_time_s,
            wall_s,
            loop_p50_us,
            loop_p99_us,
            deadline_misses,
            restarts,
            alive,
            agents,
        }),
        layout!(ChaosApplied { header }),
        layout!(ChaosRequest {
            header,
            len,
            _pad,
            text
        }),
        layout!(ChaosReply {
            header,
            answers,
            accepted,
            len,
            text
        }),
        layout!(Measurement {
            header,
            agent,
            flags,
            velocity_mps,
            yaw_rad,
            yaw_rate_radps,
            absolute_position_m,
            neighbours_len,
            _pad,
            neighbours,
            slot,
            nearby_len,
            _pad2,
            nearby,
        }),
        layout!(Slot {
            tracked_offset_m,
            waypoint,
            lap,
            phase,
            mode,
            done,
            valid,
            progress,
            _pad
        }),
        layout!(Setpoint {
            header,
            answers_ns,
            velocity_mps,
            yaw_rate_radps,
            formation_offset_m,
            slot,
            filter_correction_mps,
        }),
        layout!(AgentState {
            header,
            velocity_mps,
            yaw_rate_radps,
            waypoint,
            lap,
            phase,
            mode,
            turning,
            done,
            formation_offset_m,
            avoid_shift_m,
            corridor_half_width_m,
            _pad,
            course_unit,
        }),
        layout!(ObstacleCircle {
            center_m,
            radius_m,
            members,
            sensor
        }),
        layout!(Obstacles {
            header,
            len,
            _pad,
            circles
        }),
        layout!(SenseDone {
            header,
            circles,
            rejected
        }),
    ]
}

/// The constants of the contract, by their Rust names.
pub fn constants() -> serde_json::Map<String, serde_json::Value> {
    let mut m = serde_json::Map::new();
    let mut put = |k: &str, v: u64| {
        m.insert(k.to_string(), v.into());
    };
    put("MAX_AGENTS", MAX_AGENTS as u64);
    put("MAX_NEIGHBOURS", MAX_NEIGHBOURS as u64);
    put("MAX_CIRCLES", MAX_CIRCLES as u64);
    put("MAX_NEARBY", MAX_NEARBY as u64);
    put("MEAS_HAS_ABSOLUTE", MEAS_HAS_ABSOLUTE.into());
    put("MEAS_HAS_LEADER", MEAS_HAS_LEADER.into());
    put("SENSOR_CAMERA", SENSOR_CAMERA.into());
    put("SENSOR_RING", SENSOR_RING.into());
    put("PUBLISHER_PLANT", PUBLISHER_PLANT.into());
    put("PUBLISHER_SENSE", PUBLISHER_SENSE.into());
    put("PUBLISHER_TOOL", PUBLISHER_TOOL.into());
    put("NEVER", NEVER);
    put("WAKE_MEASUREMENT", services::WAKE_MEASUREMENT as u64);
    put("WAKE_OBSTACLES", services::WAKE_OBSTACLES as u64);
    put("WAKE_STOP", services::WAKE_STOP as u64);
    put("WAKE_HELLO", services::WAKE_HELLO as u64);
    put("WAKE_SENSE_DONE", services::WAKE_SENSE_DONE as u64);
    put("WAKE_AGENT_BASE", services::WAKE_AGENT_BASE as u64);
    for mode in Mode::ALL {
        put(
            &format!("MODE_{}", mode.name().replace('-', "_").to_uppercase()),
            mode as u64,
        );
    }
    m.insert("FILE_PREFIX".into(), services::FILE_PREFIX.into());
    // The run's identity: `ENV_RUN_ID` = "FORMICA_RUN_ID", …
    for name in identity::ALL {
        let key = format!("ENV_{}", name.trim_start_matches("FORMICA_"));
        m.insert(key, name.into());
    }
    m
}

/// The whole contract as pretty JSON.
pub fn json() -> String {
    let v = serde_json::json!({ "types": types(), "constants": constants() });
    serde_json::to_string_pretty(&v).expect("layout serialises")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every field is listed: the fields tile each type without gaps (every
    /// wire type spells its padding out as `_pad` fields), so a field added
    /// to a type and forgotten here leaves a hole this finds.
    #[test]
    fn the_fields_tile_every_type() {
        for t in types() {
            let mut at = 0;
            for f in &t.fields {
                assert_eq!(f.offset, at, "{}.{}: a gap before it", t.name, f.name);
                at += f.size;
            }
            assert_eq!(
                at, t.size,
                "{}: fields end at {at}, not at its size",
                t.name
            );
        }
    }
}
