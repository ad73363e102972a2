//! A lost batch is sent again: lockstep across hosts outlives a partition.
//!
//! A partition (`partition host b at 10s for 2s`) drops every batch to and
//! from a host on purpose, and nothing sent during it arrives later. In
//! realtime that costs the ticks it lasts, since the next tick brings new
//! samples. In lockstep there is no next tick: the plant waits, up to its
//! deadline, for answers that were dropped, then flies on with held set
//! points, and the run is no longer the run it would have been at home.
//!
//! So while a remote agent owes the answer to the newest measurement sent
//! to it, the home gateway sends that measurement (and its newest camera
//! frame) again every [`RESEND`]. The away gateway tells a repeat from new
//! traffic by its header ([`Forwarded`]). A repeat is never handed to its
//! agent a second time, since the agent would take it for a restarted
//! plant's and answer it again from a state that has moved on. It is
//! answered from the set point the agent gave for that tick, if the
//! gateway holds one ([`replay`]). Which of the two batches was lost, the
//! one going out or the one coming back, does not matter.
//!
//! Pure: no IPC, no clock.

use std::time::Duration;

use protocol::wire::{Header, Setpoint};

/// How long a remote agent's answer may be owed before its measurement is
/// sent again. Far longer than a tick's round trip across hosts (a few ms),
/// so in realtime, where a batch goes every tick anyway, nothing is resent;
/// far shorter than a lockstep deadline (seconds).
pub const RESEND: Duration = Duration::from_millis(250);

/// Home: whether an agent whose newest measurement is of tick `sent` still
/// owes its answer, given the newest tick it answered.
pub fn owes(sent: Option<u64>, answered: Option<u64>) -> bool {
    sent.is_some_and(|s| answered.is_none_or(|a| a < s))
}

/// Home: whether measurement `new` comes from a plant restarted since
/// `last` was sent: it resumes from its world sample at a tick already
/// sent (a running plant publishes each tick once). Whatever the agent
/// answered for that tick before counts for nothing then: it answers again.
pub fn plant_went_back(last: Option<&Header>, new: &Header) -> bool {
    last.is_some_and(|l| new.tick <= l.tick)
}

/// Away: per agent, the last sample forwarded on one link (measurements,
/// or camera frames), to tell a resent sample from a new one.
///
/// A repeat is the very sample forwarded last: the same sequence number and
/// the same home publish time. A restarted plant's samples are new even at
/// a tick already seen, since their sequence number goes back or their
/// publish time differs (`protocol::wire::Freshness` reads them the same
/// way).
#[derive(Debug, Clone, Default)]
pub struct Forwarded(Vec<Option<(u64, u64)>>);

impl Forwarded {
    pub fn new(agents: usize) -> Self {
        Self(vec![None; agents])
    }

    /// Whether agent `i`'s sample with header `h` is the one forwarded
    /// last.
    pub fn is_repeat(&self, i: usize, h: &Header) -> bool {
        self.0[i] == Some((h.seq, h.publish_ns))
    }

    /// Agent `i`'s sample with header `h` reached it. Only then: one that
    /// could not be published must not pass for a repeat when it is sent
    /// again.
    pub fn forwarded(&mut self, i: usize, h: &Header) {
        self.0[i] = Some((h.seq, h.publish_ns));
    }
}

/// Away: the answer to a repeated measurement of `tick`, from the agent's
/// newest set point (`cached`), if that is its answer to this tick. `None`
/// when the agent has not answered it yet: its answer goes home when it
/// comes.
pub fn replay(cached: Option<&Setpoint>, tick: u64) -> Option<Setpoint> {
    cached.filter(|sp| sp.header.tick == tick).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(tick: u64, seq: u64, publish_ns: u64) -> Header {
        Header::new(tick, seq, u32::MAX, publish_ns)
    }

    #[test]
    fn an_answer_is_owed_until_the_newest_tick_is_answered() {
        assert!(!owes(None, None), "nothing sent, nothing owed");
        assert!(owes(Some(0), None));
        assert!(owes(Some(7), Some(6)));
        assert!(!owes(Some(7), Some(7)));
        // An answer to a later tick than the cached one (a batch still on
        // its way) settles it too.
        assert!(!owes(Some(7), Some(8)));
    }

    #[test]
    fn a_measurement_at_a_tick_already_sent_is_a_restarted_plants() {
        assert!(!plant_went_back(None, &header(0, 1, 10)));
        assert!(!plant_went_back(Some(&header(4, 5, 10)), &header(5, 6, 20)));
        assert!(plant_went_back(Some(&header(4, 5, 10)), &header(4, 5, 30)));
        assert!(plant_went_back(Some(&header(4, 5, 10)), &header(3, 4, 30)));
    }

    #[test]
    fn a_repeat_is_the_sample_forwarded_last_and_a_restart_is_not_one() {
        let mut f = Forwarded::new(2);
        let h = header(5, 6, 1000);
        assert!(!f.is_repeat(0, &h), "nothing forwarded yet");
        f.forwarded(0, &h);
        assert!(f.is_repeat(0, &h), "sent again");
        assert!(f.is_repeat(0, &h), "and again");
        // Another agent's link is its own.
        assert!(!f.is_repeat(1, &h));
        assert!(!f.is_repeat(0, &header(6, 7, 2000)), "the next tick");
        // A plant restarted from the scenario sends tick 0 with the same
        // sequence number as before, at another time: new.
        let mut g = Forwarded::new(1);
        g.forwarded(0, &header(0, 1, 1000));
        assert!(!g.is_repeat(0, &header(0, 1, 5000)));
        // One restarted from its world sample goes back in sequence.
        assert!(!g.is_repeat(0, &header(0, 0, 1000)));
        // A sample that did not reach its agent is not a repeat when it
        // comes again.
        let lost = header(7, 8, 3000);
        assert!(!f.is_repeat(0, &lost));
        assert!(!f.is_repeat(0, &lost), "never marked forwarded");
    }

    #[test]
    fn a_repeat_is_answered_only_with_the_answer_to_its_own_tick() {
        let sp = Setpoint {
            header: header(9, 10, 77),
            ..Setpoint::default()
        };
        assert_eq!(replay(Some(&sp), 9), Some(sp));
        assert_eq!(replay(Some(&sp), 10), None, "not answered yet");
        assert_eq!(replay(Some(&sp), 8), None, "answered a later tick");
        assert_eq!(replay(None, 9), None);
    }
}
