//! What the home gateway and a host's daemon say to each other (JSON over
//! Zenoh: a few messages per restart, never per tick).

use serde::{Deserialize, Serialize};

/// Largest control message a daemon reads (the scenario text rides in
/// [`Control::Run`]).
pub const MAX_CONTROL_BYTES: usize = protocol::limits::MAX_SCENARIO_BYTES as usize + 64 * 1024;

/// Home → a host's daemon.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Control {
    /// Take part in run `run`: its scenario (the text of the run copy),
    /// the agents this host flies, the chaos spec every agent gets.
    /// Idempotent: a daemon that has the run already only answers Ready.
    Run {
        run: String,
        scenario: String,
        agents: Vec<usize>,
        chaos: Option<String>,
    },
    /// Start agent `agent` (its process is `seq` in events).
    Start {
        run: String,
        seq: u64,
        agent: usize,
        resume: bool,
    },
    /// Send `signal` to agent `agent`'s process.
    Signal {
        run: String,
        agent: usize,
        signal: i32,
    },
    /// The run is over: stop its processes, send their latency files, sweep.
    End { run: String },
    /// Fault `kill host`: kill the run's processes here and exit, as a host
    /// that lost power would.
    Die { run: String },
}

impl Control {
    pub fn run(&self) -> &str {
        match self {
            Control::Run { run, .. }
            | Control::Start { run, .. }
            | Control::Signal { run, .. }
            | Control::End { run }
            | Control::Die { run } => run,
        }
    }
}

/// A host's daemon → home.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Report {
    /// The run is set up here (its gateway started).
    Ready,
    Started {
        seq: u64,
        agent: usize,
        pid: i32,
    },
    /// `status`: the raw wait status.
    Exited {
        seq: u64,
        agent: usize,
        status: i32,
    },
    Failed {
        seq: u64,
        agent: usize,
        why: String,
    },
    /// A latency file of one of its processes, for the run directory.
    File {
        name: String,
        text: String,
    },
    /// Every process of the run has ended and its files were sent.
    Ended,
}

/// Largest latency file a home gateway accepts from a host.
pub const MAX_FILE_BYTES: usize = 4 * 1024 * 1024;

/// A file name a host may send: `<process>-<pid>.json`, nothing that
/// leaves the latency directory.
pub fn is_safe_file_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 96
        && name.ends_with(".json")
        && !name.starts_with('.')
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_messages_read_back() {
        let m = Control::Start {
            run: "r1".into(),
            seq: 3,
            agent: 2,
            resume: true,
        };
        let text = serde_json::to_string(&m).unwrap();
        assert!(text.contains("\"op\":\"start\""), "{text}");
        assert_eq!(serde_json::from_str::<Control>(&text).unwrap(), m);
        assert_eq!(m.run(), "r1");
        let r = Report::Exited {
            seq: 3,
            agent: 2,
            status: 9,
        };
        let text = serde_json::to_string(&r).unwrap();
        assert_eq!(serde_json::from_str::<Report>(&text).unwrap(), r);
        assert!(serde_json::from_str::<Control>(r#"{"op":"format-disk"}"#).is_err());
    }

    #[test]
    fn only_plain_latency_file_names_are_taken() {
        assert!(is_safe_file_name("agent-2-4242.json"));
        for bad in ["../x.json", "a/b.json", ".json", "x.txt", "", "a b.json"] {
            assert!(!is_safe_file_name(bad), "{bad}");
        }
    }
}
