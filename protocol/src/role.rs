//! The processes of a run, by what they do: the one name the spawner, the
//! supervisor, the chaos language and the metrics share.

use std::fmt;
use std::str::FromStr;

/// One process of a run: the plant, the obstacle detector, or agent `i`.
/// Written (`Display`, JSON) as `plant`, `sense`, `agent 2`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    Plant,
    Sense,
    Agent(usize),
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Role::Plant => write!(f, "plant"),
            Role::Sense => write!(f, "sense"),
            Role::Agent(i) => write!(f, "agent {i}"),
        }
    }
}

impl FromStr for Role {
    type Err = String;

    /// `plant`, `sense` or `agent N` (one space), as [`Role`] writes them.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "plant" => Ok(Role::Plant),
            "sense" => Ok(Role::Sense),
            _ => s
                .strip_prefix("agent ")
                .and_then(|i| i.parse().ok())
                .map(Role::Agent)
                .ok_or_else(|| format!("{s:?} is not a role: give plant, sense or agent N")),
        }
    }
}

impl serde::Serialize for Role {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for Role {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_role_reads_back_what_it_writes() {
        for r in [Role::Plant, Role::Sense, Role::Agent(0), Role::Agent(1023)] {
            assert_eq!(r.to_string().parse::<Role>(), Ok(r));
            let json = serde_json::to_string(&r).unwrap();
            assert_eq!(serde_json::from_str::<Role>(&json).unwrap(), r);
        }
        assert_eq!(
            serde_json::to_string(&Role::Agent(2)).unwrap(),
            "\"agent 2\""
        );
        for bad in ["agent", "agent x", "agent  2", "Plant", ""] {
            assert!(bad.parse::<Role>().is_err(), "{bad:?}");
        }
    }
}
