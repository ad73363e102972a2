"""The services a Python agent opens, as data: names, limits and QoS of
``node/src/services.rs`` and the iceoryx2 configuration of its ``RunSpec``.

Both ends of a service must ask for the same limits, or whichever opens
second is refused (or, opening first, makes the service too small for the
other). ``formica layout`` prints the Rust side — opened for real and read
back from iceoryx2 — and ``python/tests/check_layout.py`` compares this
module with it, so the two cannot drift. Standard library only.
"""

from dataclasses import dataclass
from typing import List, Optional

from .names import FILE_PREFIX, WAKE_AGENT_BASE

# A dead port's slot is freed only once its node is cleaned up, so a
# restarted process briefly needs a second one.
RESTART_SLACK = 2

# What RunSpec::new changes of iceoryx2's default configuration: no process
# of a run looks for dead nodes by itself (the orchestrator removes a dead
# node's resources before it restarts anything), and a subscriber keeps
# room for 4 expired connections, not 128.
CONFIG = {
    "cleanup_dead_nodes_on_creation": False,
    "cleanup_dead_nodes_on_destruction": False,
    "cleanup_dead_nodes_on_open": False,
    "subscriber_expired_connection_buffer": 4,
}


@dataclass(frozen=True)
class Swarm:
    """The swarm's shape, as both ends of every service size it: the number
    of agents (and each one's leader, which the agent follows)."""

    agents: int
    leader: List[Optional[int]]

    @staticmethod
    def from_scenario(scenario: dict) -> "Swarm":
        if "swarm" in scenario:
            raise ValueError("a [swarm] generator's scenario: Python agents need [[agents]] and edges")
        ids = sorted(int(a["id"]) for a in scenario.get("agents", []))
        n = len(ids)
        leader: List[Optional[int]] = [None] * n
        for l, f in scenario.get("edges", []):
            leader[int(f)] = int(l)
        return Swarm(agents=n, leader=leader)


@dataclass(frozen=True)
class PubSub:
    """A publish-subscribe service: its name suffix, payload and limits."""

    suffix: str
    payload: str  # the wire type's name (formica.wire)
    publishers: int
    subscribers: int
    history: int
    buffer: int

    @property
    def max_publishers(self) -> int:
        return self.publishers + RESTART_SLACK

    @property
    def max_subscribers(self) -> int:
        return self.subscribers + RESTART_SLACK

    @property
    def max_nodes(self) -> int:
        return self.publishers + self.subscribers + 2 * RESTART_SLACK + 1

    safe_overflow = True

    def limits(self) -> dict:
        """As ``formica layout`` lists a service."""
        return {
            "kind": "publish_subscribe",
            "payload": self.payload,
            "max_publishers": self.max_publishers,
            "max_subscribers": self.max_subscribers,
            "max_nodes": self.max_nodes,
            "history_size": self.history,
            "subscriber_max_buffer_size": self.buffer,
            "safe_overflow": self.safe_overflow,
        }


@dataclass(frozen=True)
class Event:
    """An event service: its name suffix and limits."""

    suffix: str
    notifiers: int
    listeners: int
    max_event_id: int

    @property
    def max_notifiers(self) -> int:
        return self.notifiers + RESTART_SLACK

    @property
    def max_listeners(self) -> int:
        return self.listeners + RESTART_SLACK

    @property
    def max_nodes(self) -> int:
        return self.notifiers + self.listeners + 2 * RESTART_SLACK + 1

    def limits(self) -> dict:
        return {
            "kind": "event",
            "max_notifiers": self.max_notifiers,
            "max_listeners": self.max_listeners,
            "max_nodes": self.max_nodes,
            "event_id_max_value": self.max_event_id,
        }


def service_name(run_id: str, suffix: str) -> str:
    return f"formica/{run_id}/{suffix}"


def file_prefix(run_id: str) -> str:
    return f"{FILE_PREFIX}{run_id}_"


class Services:
    """The services of one swarm an agent opens (RunSpec's builders)."""

    def __init__(self, swarm: Swarm):
        self.swarm = swarm

    def measurement(self, agent: int) -> PubSub:
        return PubSub(f"agent/{agent}/measurement", "Measurement", 1, 2, 1, 4)

    def setpoint(self, agent: int) -> PubSub:
        return PubSub(f"agent/{agent}/setpoint", "Setpoint", 1, 2, 0, 8)

    def obstacles(self, agent: int) -> PubSub:
        return PubSub(f"agent/{agent}/obstacles", "Obstacles", 1, 2, 1, 4)

    def agent_wake(self, agent: int) -> Event:
        return Event(f"agent/{agent}/wake", 3, 1, 16)

    def plant_wake(self) -> Event:
        n = self.swarm.agents
        return Event("plant/wake", n + 2, 1, WAKE_AGENT_BASE + n)

    def all(self):
        """Every service of the swarm a Python agent may open."""
        out = []
        for i in range(self.swarm.agents):
            out += [self.measurement(i), self.setpoint(i), self.obstacles(i), self.agent_wake(i)]
        out.append(self.plant_wake())
        return out
