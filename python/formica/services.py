"""The run's identity (environment) and formica's services over iceoryx2.

Names, limits and QoS are those of ``node/src/services.rs``: both ends of a
service must ask for the same limits, or whichever opens second is refused.
The environment variable names are ``node/src/identity.rs``'s.
"""

import os
import tomllib
from dataclasses import dataclass
from typing import Optional

import iceoryx2 as iox2

from . import wire

from .names import (  # noqa: F401  (re-exported)
    ENV_AGENT_ID,
    ENV_CHAOS,
    ENV_IPC_PREFIX,
    ENV_IPC_ROOT,
    ENV_RUN_DIR,
    ENV_RUN_ID,
    ENV_SCENARIO,
    FILE_PREFIX,
    WAKE_AGENT_BASE,
    WAKE_HELLO,
    WAKE_MEASUREMENT,
    WAKE_OBSTACLES,
    WAKE_SENSE_DONE,
    WAKE_STOP,
)

# A dead port's slot is freed only once its node is cleaned up, so a
# restarted process briefly needs a second one.
RESTART_SLACK = 2


class IdentityError(RuntimeError):
    """The process was not started by `formica run` (or lacks a variable)."""


@dataclass(frozen=True)
class Identity:
    """Who this process is in which run, from the FORMICA_* variables."""

    run_id: str
    agent_id: int
    scenario: str
    run_dir: str
    chaos: Optional[str]
    ipc_root: str
    ipc_prefix: str

    @staticmethod
    def from_env(env=None) -> "Identity":
        env = os.environ if env is None else env

        def need(k):
            v = env.get(k)
            if not v:
                raise IdentityError(
                    f"{k} is not set: start this program from a scenario's agents[].program (formica run)"
                )
            return v

        try:
            agent_id = int(need(ENV_AGENT_ID))
        except ValueError:
            raise IdentityError(f"{ENV_AGENT_ID}={env.get(ENV_AGENT_ID)!r} is not an agent id") from None
        return Identity(
            run_id=need(ENV_RUN_ID),
            agent_id=agent_id,
            scenario=need(ENV_SCENARIO),
            run_dir=need(ENV_RUN_DIR),
            chaos=env.get(ENV_CHAOS) or None,
            ipc_root=need(ENV_IPC_ROOT),
            ipc_prefix=need(ENV_IPC_PREFIX),
        )


@dataclass(frozen=True)
class Swarm:
    """The swarm's shape, as both ends of every service size it: the number
    of agents, each one's leader and how many follow each."""

    agents: int
    leader: list
    followers: list

    @staticmethod
    def from_scenario(scenario: dict) -> "Swarm":
        if "swarm" in scenario:
            raise ValueError("a [swarm] generator's scenario: Python agents need [[agents]] and edges")
        ids = sorted(int(a["id"]) for a in scenario.get("agents", []))
        n = len(ids)
        leader = [None] * n
        followers = [0] * n
        for l, f in scenario.get("edges", []):
            leader[int(f)] = int(l)
            followers[int(l)] += 1
        return Swarm(agents=n, leader=leader, followers=followers)


def load_scenario(path: str) -> dict:
    with open(path, "rb") as f:
        return tomllib.load(f)


@dataclass(frozen=True)
class _Qos:
    publishers: int
    subscribers: int
    history: int
    buffer: int


class Bus:
    """One run's iceoryx2 node and service builders (services.rs's RunSpec)."""

    def __init__(self, ident: Identity, swarm: Swarm, node_name: str):
        self.ident = ident
        self.swarm = swarm
        cfg = iox2.config.default()
        cfg.global_cfg.root_path = iox2.Path.new(ident.ipc_root)
        cfg.global_cfg.prefix = iox2.FileName.new(ident.ipc_prefix)
        self.config = cfg
        self.node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(node_name))
            .config(cfg)
            # Python's own SIGTERM handler decides when to stop.
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )

    def service_name(self, suffix: str) -> str:
        return f"formica/{self.ident.run_id}/{suffix}"

    def _pubsub(self, suffix: str, t, q: _Qos):
        name = iox2.ServiceName.new(self.service_name(suffix))
        return (
            self.node.service_builder(name)
            .publish_subscribe(t)
            .max_publishers(q.publishers + RESTART_SLACK)
            .max_subscribers(q.subscribers + RESTART_SLACK)
            .max_nodes(q.publishers + q.subscribers + 2 * RESTART_SLACK + 1)
            .history_size(q.history)
            .subscriber_max_buffer_size(q.buffer)
            .enable_safe_overflow(True)
            .open_or_create()
        )

    def _event(self, suffix: str, notifiers: int, listeners: int, max_event_id: int):
        name = iox2.ServiceName.new(self.service_name(suffix))
        return (
            self.node.service_builder(name)
            .event()
            .max_notifiers(notifiers + RESTART_SLACK)
            .max_listeners(listeners + RESTART_SLACK)
            .max_nodes(notifiers + listeners + 2 * RESTART_SLACK + 1)
            .event_id_max_value(max_event_id)
            .open_or_create()
        )

    def measurement(self, agent: int):
        return self._pubsub(f"agent/{agent}/measurement", wire.Measurement, _Qos(1, 2, 1, 4))

    def setpoint(self, agent: int):
        return self._pubsub(f"agent/{agent}/setpoint", wire.Setpoint, _Qos(1, 2, 0, 8))

    def agent_state(self, agent: int):
        f = self.swarm.followers[agent]
        return self._pubsub(f"agent/{agent}/state", wire.AgentState, _Qos(1, f + 2, 1, 4))

    def obstacles(self, agent: int):
        return self._pubsub(f"agent/{agent}/obstacles", wire.Obstacles, _Qos(1, 2, 1, 4))

    def agent_wake(self, agent: int):
        return self._event(f"agent/{agent}/wake", 3, 1, 16)

    def plant_wake(self):
        n = self.swarm.agents
        return self._event("plant/wake", n + 2, 1, WAKE_AGENT_BASE + n)
