//! Which agents fly on which host: `formica run --hosts hosts.toml`.
//!
//! ```toml
//! [[host]]
//! name = "b"                          # what faults and messages call it
//! endpoint = "tcp/10.231.0.2:7447"    # where its `formica host` listens
//! agents = "2"                        # ids and ranges: "32-63", "2,5,7-9"
//! ```
//!
//! The orchestrator's own host (`home`) keeps the plant, the detector and
//! every agent not placed elsewhere. A placement is not part of the
//! scenario: the same scenario flies on one host or several, to the same
//! trajectory in lockstep.

use serde::Deserialize;

/// Most hosts a run may use besides its own.
pub const MAX_HOSTS: usize = 16;

/// The name of the orchestrator's own host.
pub const HOME: &str = "home";

/// One other host and the agents it flies.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Host {
    pub name: String,
    /// A Zenoh endpoint, `tcp/ADDRESS:PORT`, with a concrete address.
    pub endpoint: String,
    pub agents: Vec<usize>,
}

/// A run's placement: for each agent, the index of its host in `hosts`
/// (`None`: home).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Placement {
    pub hosts: Vec<Host>,
    pub host_of: Vec<Option<usize>>,
}

impl Placement {
    /// Every agent at home.
    pub fn home(agents: usize) -> Self {
        Self {
            hosts: Vec::new(),
            host_of: vec![None; agents],
        }
    }

    pub fn is_remote(&self, agent: usize) -> bool {
        self.host_of.get(agent).copied().flatten().is_some()
    }

    /// The host called `name` (its index).
    pub fn find(&self, name: &str) -> Option<usize> {
        self.hosts.iter().position(|h| h.name == name)
    }

    /// Read `text` (the file `file`) for a run with `agents` agents; one
    /// line naming the field otherwise.
    pub fn parse(text: &str, file: &str, agents: usize) -> Result<Self, String> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Raw {
            #[serde(default)]
            host: Vec<RawHost>,
        }
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct RawHost {
            name: String,
            endpoint: String,
            agents: String,
        }
        let raw: Raw = toml::from_str(text).map_err(|e| {
            format!(
                "{file}: {}",
                e.message().lines().next().unwrap_or("not TOML")
            )
        })?;
        if raw.host.is_empty() {
            return Err(format!("{file}: no [[host]]: name at least one other host"));
        }
        if raw.host.len() > MAX_HOSTS {
            return Err(format!(
                "{file}: {} hosts; at most {MAX_HOSTS} besides this one",
                raw.host.len()
            ));
        }
        let mut p = Self::home(agents);
        for (k, h) in raw.host.into_iter().enumerate() {
            let field = |f: &str| format!("{file}: host[{k}].{f}");
            check_name(&h.name).map_err(|e| format!("{}: {e}", field("name")))?;
            if h.name == HOME || p.find(&h.name).is_some() {
                return Err(format!(
                    "{}: {:?} is taken (\"home\" is this host; names are unique)",
                    field("name"),
                    h.name
                ));
            }
            check_endpoint(&h.endpoint).map_err(|e| format!("{}: {e}", field("endpoint")))?;
            let ids =
                parse_ids(&h.agents, agents).map_err(|e| format!("{}: {e}", field("agents")))?;
            for &i in &ids {
                if let Some(other) = p.host_of[i] {
                    return Err(format!(
                        "{}: agent {i} is already on host {:?}",
                        field("agents"),
                        p.hosts[other].name
                    ));
                }
                p.host_of[i] = Some(k);
            }
            p.hosts.push(Host {
                name: h.name,
                endpoint: h.endpoint,
                agents: ids,
            });
        }
        Ok(p)
    }
}

/// A host name: 1–32 of `a-z 0-9 -`, as it appears in Zenoh keys.
pub fn check_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 32
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(format!("{name:?}: give 1–32 characters of a-z, 0-9 and -"))
    }
}

/// `tcp/ADDRESS:PORT` with a concrete address: a gateway never listens on
/// or reaches every interface by default.
pub fn check_endpoint(ep: &str) -> Result<(), String> {
    let Some(rest) = ep.strip_prefix("tcp/") else {
        return Err(format!(
            "{ep:?}: give tcp/ADDRESS:PORT (formica's Zenoh is built with TCP only)"
        ));
    };
    let addr: std::net::SocketAddr = rest
        .parse()
        .map_err(|_| format!("{ep:?}: {rest:?} is not ADDRESS:PORT (an IP address, not a name)"))?;
    if addr.ip().is_unspecified() {
        return Err(format!(
            "{ep:?}: {} is every interface; give the one address to use",
            addr.ip()
        ));
    }
    if addr.port() == 0 {
        return Err(format!("{ep:?}: give a port (not 0)"));
    }
    Ok(())
}

/// `"2"`, `"32-63"`, `"2,5,7-9"`: agent ids, each below `agents`, sorted,
/// each once.
pub fn parse_ids(text: &str, agents: usize) -> Result<Vec<usize>, String> {
    let mut ids = Vec::new();
    for part in text.split(',').map(str::trim) {
        let num = |s: &str| {
            s.trim()
                .parse::<usize>()
                .map_err(|_| format!("{s:?} in {text:?} is not an agent id"))
        };
        let (a, b) = match part.split_once('-') {
            Some((a, b)) => (num(a)?, num(b)?),
            None => {
                let a = num(part)?;
                (a, a)
            }
        };
        if a > b {
            return Err(format!("{part:?}: a range goes up"));
        }
        if b >= agents {
            return Err(format!(
                "agent {b} does not exist (the scenario has {agents}: 0–{})",
                agents.saturating_sub(1)
            ));
        }
        ids.extend(a..=b);
    }
    ids.sort_unstable();
    let before = ids.len();
    ids.dedup();
    if ids.len() != before {
        return Err(format!("{text:?} names an agent twice"));
    }
    Ok(ids)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO: &str = r#"
[[host]]
name = "b"
endpoint = "tcp/10.231.0.2:7447"
agents = "2"

[[host]]
name = "c-1"
endpoint = "tcp/[fd00::3]:7447"
agents = "4-5, 7"
"#;

    #[test]
    fn a_placement_reads_hosts_and_their_agents() {
        let p = Placement::parse(TWO, "hosts.toml", 8).unwrap();
        assert_eq!(p.hosts.len(), 2);
        assert_eq!(p.hosts[1].agents, vec![4, 5, 7]);
        assert_eq!(
            p.host_of,
            vec![None, None, Some(0), None, Some(1), Some(1), None, Some(1)]
        );
        assert!(p.is_remote(2) && !p.is_remote(3));
        assert_eq!(p.find("c-1"), Some(1));
    }

    #[test]
    fn bad_placements_name_the_field() {
        let host = |name: &str, ep: &str, agents: &str| {
            format!("[[host]]\nname = {name:?}\nendpoint = {ep:?}\nagents = {agents:?}\n")
        };
        let cases = [
            (
                host("b", "tcp/0.0.0.0:7447", "1"),
                "host[0].endpoint",
                "every interface",
            ),
            (
                host("b", "udp/10.0.0.2:7447", "1"),
                "host[0].endpoint",
                "tcp/ADDRESS:PORT",
            ),
            (
                host("b", "tcp/robot.local:7447", "1"),
                "host[0].endpoint",
                "not ADDRESS:PORT",
            ),
            (
                host("b", "tcp/10.0.0.2:0", "1"),
                "host[0].endpoint",
                "give a port",
            ),
            (host("B!", "tcp/10.0.0.2:7447", "1"), "host[0].name", "a-z"),
            (
                host("home", "tcp/10.0.0.2:7447", "1"),
                "host[0].name",
                "is taken",
            ),
            (
                host("b", "tcp/10.0.0.2:7447", "9"),
                "host[0].agents",
                "agent 9 does not exist",
            ),
            (
                host("b", "tcp/10.0.0.2:7447", "3-1"),
                "host[0].agents",
                "goes up",
            ),
            (
                host("b", "tcp/10.0.0.2:7447", "1,1"),
                "host[0].agents",
                "twice",
            ),
            (
                host("b", "tcp/10.0.0.2:7447", "x"),
                "host[0].agents",
                "not an agent id",
            ),
            (
                host("b", "tcp/10.0.0.2:7447", "1") + &host("c", "tcp/10.0.0.3:7447", "0-1"),
                "host[1].agents",
                "already on host \"b\"",
            ),
            (
                host("b", "tcp/10.0.0.2:7447", "1") + &host("b", "tcp/10.0.0.3:7447", "2"),
                "host[1].name",
                "is taken",
            ),
            (String::new(), "hosts.toml", "no [[host]]"),
            (
                "[[host]]\nname = \"b\"\n".to_string(),
                "hosts.toml",
                "missing field",
            ),
        ];
        for (text, field, want) in cases {
            let e = Placement::parse(&text, "hosts.toml", 4).unwrap_err();
            assert!(
                e.contains(field) && e.contains(want),
                "{e:?}: want {field} / {want}"
            );
            assert!(!e.contains('\n'), "{e:?}");
        }
    }
}
