//! `formica layout`: the wire contract as data — every wire type's iceoryx2
//! type name, size, alignment and each field's offset and size, and the
//! constants a program on the bus needs (capacities, flags, event ids, mode
//! codes), the services a program opens with their limits and QoS, and the
//! latency file's links. Printed as JSON, from the compiled types themselves
//! (`size_of`, `align_of`, `offset_of!`) and from the services as iceoryx2
//! holds them once `formica_node::services` opened them, so it cannot drift
//! from them; the Python package's ctypes structures, service limits and
//! latency links are tested against it (`tests/python.rs`).

use std::mem::{MaybeUninit, align_of, offset_of, size_of};

use anyhow::{Context, Result};
use formica_node::identity;
use formica_node::latency::{self, Link};
use formica_node::services::{self, Ipc, RunSpec};
use iceoryx2::node::Node;
use iceoryx2::prelude::{SemanticString, ZeroCopySend};
use iceoryx2::service::port_factory::PortFactory;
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
            flags,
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
            leader_state,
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
            broadcast,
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

/// One service as iceoryx2 holds it after formica's builder opened it.
#[derive(Debug, Clone, Serialize)]
pub struct Service {
    /// `formica/<run>/agent/3/setpoint`.
    pub name: String,
    #[serde(flatten)]
    pub limits: Limits,
}

/// What both ends of a service must ask for alike.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Limits {
    PublishSubscribe {
        /// The payload's iceoryx2 type name.
        payload: String,
        max_publishers: usize,
        max_subscribers: usize,
        max_nodes: usize,
        history_size: usize,
        subscriber_max_buffer_size: usize,
        safe_overflow: bool,
    },
    Event {
        max_notifiers: usize,
        max_listeners: usize,
        max_nodes: usize,
        event_id_max_value: usize,
    },
}

fn pubsub<T: core::fmt::Debug + ZeroCopySend>(f: &services::PubSub<T>) -> Service {
    let c = f.static_config();
    Service {
        name: f.name().as_str().to_string(),
        limits: Limits::PublishSubscribe {
            payload: c.message_type_details().payload.type_name().to_string(),
            max_publishers: c.max_publishers(),
            max_subscribers: c.max_subscribers(),
            max_nodes: c.max_nodes(),
            history_size: c.history_size(),
            subscriber_max_buffer_size: c.subscriber_max_buffer_size(),
            safe_overflow: c.has_safe_overflow(),
        },
    }
}

fn event(f: &services::Event) -> Service {
    let c = f.static_config();
    Service {
        name: f.name().as_str().to_string(),
        limits: Limits::Event {
            max_notifiers: c.max_notifiers(),
            max_listeners: c.max_listeners(),
            max_nodes: c.max_nodes(),
            event_id_max_value: c.event_id_max_value(),
        },
    }
}

/// Every service of `spec`'s swarm, opened through `formica_node::services`
/// on `node` and read back.
fn open_all(spec: &RunSpec, node: &Node<Ipc>) -> Result<Vec<Service>> {
    let mut out = vec![pubsub(&spec.world(node)?)];
    for i in 0..spec.agents() {
        out.push(pubsub(&spec.measurement(node, i)?));
        out.push(pubsub(&spec.setpoint(node, i)?));
        out.push(pubsub(&spec.obstacles(node, i)?));
        out.push(event(&spec.agent_wake(node, i)?));
    }
    out.extend([
        pubsub(&spec.plant_status(node)?),
        pubsub(&spec.plant_live(node)?),
        pubsub(&spec.swarm_status(node)?),
        pubsub(&spec.plant_resume(node)?),
        pubsub(&spec.chaos_requests(node)?),
        pubsub(&spec.chaos_replies(node)?),
        pubsub(&spec.chaos_applied(node)?),
        pubsub(&spec.sense_done(node)?),
        event(&spec.plant_wake(node)?),
        event(&spec.sense_wake(node)?),
    ]);
    Ok(out)
}

/// The swarms the services are listed for: limits that depend on the
/// number of agents show at several values.
pub const SWARMS: [usize; 2] = [5, 1];

/// The services of each of [`SWARMS`] and the iceoryx2 configuration of
/// their run, opened for real on a throwaway run (`lay<pid>`) whose files
/// are removed again.
pub fn services() -> Result<serde_json::Value> {
    services::quiet_iceoryx2();
    let run_id = format!("lay{}", std::process::id());
    let listed = (|| -> Result<serde_json::Value> {
        let mut swarms = Vec::new();
        let mut config = serde_json::Value::Null;
        for agents in SWARMS {
            let spec = RunSpec::new(&run_id, agents)?;
            let node = spec.node("layout")?;
            let list = open_all(&spec, &node).context("open the services")?;
            swarms.push(serde_json::json!({ "agents": agents, "services": list }));
            let c = spec.config();
            config = serde_json::json!({
                "prefix": String::from_utf8_lossy(c.global.prefix.as_bytes()),
                "cleanup_dead_nodes_on_creation": c.global.node.cleanup_dead_nodes_on_creation,
                "cleanup_dead_nodes_on_destruction": c.global.node.cleanup_dead_nodes_on_destruction,
                "cleanup_dead_nodes_on_open": c.global.service.cleanup_dead_nodes_on_open,
                "subscriber_expired_connection_buffer":
                    c.defaults.publish_subscribe.subscriber_expired_connection_buffer,
            });
        }
        Ok(serde_json::json!({ "run_id": run_id, "config": config, "swarms": swarms }))
    })();
    // Every port and node is gone; what iceoryx2 keeps of a run on purpose
    // goes too.
    crate::hygiene::sweep(Some(&run_id));
    listed
}

/// The latency file's links (`formica_node::latency`), in their order.
pub fn latency_links() -> serde_json::Value {
    serde_json::json!({
        "links": Link::ALL.iter().map(|l| l.name()).collect::<Vec<_>>(),
        "max_ns": latency::MAX_NS,
    })
}

/// The whole contract as pretty JSON.
pub fn json() -> Result<String> {
    let v = serde_json::json!({
        "types": types(),
        "constants": constants(),
        "services": services()?,
        "latency": latency_links(),
    });
    Ok(serde_json::to_string_pretty(&v).expect("layout serialises"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The services are read back from iceoryx2, limits included, and the
    /// throwaway run leaves nothing behind.
    #[test]
    fn the_services_are_listed_with_their_limits_and_cleaned_up() {
        let v = services().unwrap();
        let run = v["run_id"].as_str().unwrap();
        let swarms = v["swarms"].as_array().unwrap();
        assert_eq!(swarms.len(), SWARMS.len());
        let list = swarms[0]["services"].as_array().unwrap();
        let find = |n: &str| {
            list.iter()
                .find(|s| s["name"] == format!("formica/{run}/{n}"))
                .unwrap_or_else(|| panic!("{n} missing"))
        };
        // The plant and the orchestrator subscribe to a set point, and the
        // restart slack.
        let setpoint = find("agent/4/setpoint");
        assert_eq!(setpoint["kind"], "publish_subscribe");
        assert_eq!(setpoint["max_subscribers"], 2 + 2);
        assert_eq!(setpoint["payload"], "formica::wire::Setpoint");
        assert!(
            list.iter()
                .all(|s| !s["name"].as_str().unwrap().ends_with("/state")),
            "no agent publishes to another"
        );
        // One wake-up id per agent on the plant's event.
        assert_eq!(find("plant/wake")["event_id_max_value"], 16 + 5);
        assert_eq!(v["config"]["prefix"], format!("fm_{run}_"));
        assert!(crate::hygiene::files_of(Some(run)).is_empty());
    }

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
