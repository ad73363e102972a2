"""The run's identity (environment) and formica's services over iceoryx2.

Names, limits and QoS are those of ``node/src/services.rs``, kept as data in
``formica.qos`` (checked against ``formica layout``): both ends of a service
must ask for the same limits, or whichever opens second is refused. The
environment variable names are ``node/src/identity.rs``'s.
"""

import os
import tomllib
from dataclasses import dataclass
from typing import Optional

import iceoryx2 as iox2

from . import wire
from .qos import CONFIG, RESTART_SLACK, Event, PubSub, Services, Swarm, service_name  # noqa: F401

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


def load_scenario(path: str) -> dict:
    with open(path, "rb") as f:
        return tomllib.load(f)


class Bus:
    """One run's iceoryx2 node and service builders (services.rs's RunSpec)."""

    def __init__(self, ident: Identity, swarm: Swarm, node_name: str):
        self.ident = ident
        self.swarm = swarm
        self.services = Services(swarm)
        cfg = iox2.config.default()
        cfg.global_cfg.root_path = iox2.Path.new(ident.ipc_root)
        cfg.global_cfg.prefix = iox2.FileName.new(ident.ipc_prefix)
        cfg.global_cfg.node.cleanup_dead_nodes_on_creation = CONFIG["cleanup_dead_nodes_on_creation"]
        cfg.global_cfg.node.cleanup_dead_nodes_on_destruction = CONFIG["cleanup_dead_nodes_on_destruction"]
        cfg.global_cfg.service.cleanup_dead_nodes_on_open = CONFIG["cleanup_dead_nodes_on_open"]
        cfg.defaults.publish_subscribe.subscriber_expired_connection_buffer = CONFIG[
            "subscriber_expired_connection_buffer"
        ]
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
        return service_name(self.ident.run_id, suffix)

    def _pubsub(self, q: PubSub):
        name = iox2.ServiceName.new(self.service_name(q.suffix))
        return (
            self.node.service_builder(name)
            .publish_subscribe(wire.TYPES[q.payload])
            .max_publishers(q.max_publishers)
            .max_subscribers(q.max_subscribers)
            .max_nodes(q.max_nodes)
            .history_size(q.history)
            .subscriber_max_buffer_size(q.buffer)
            .enable_safe_overflow(q.safe_overflow)
            .open_or_create()
        )

    def _event(self, q: Event):
        name = iox2.ServiceName.new(self.service_name(q.suffix))
        return (
            self.node.service_builder(name)
            .event()
            .max_notifiers(q.max_notifiers)
            .max_listeners(q.max_listeners)
            .max_nodes(q.max_nodes)
            .event_id_max_value(q.max_event_id)
            .open_or_create()
        )

    def measurement(self, agent: int):
        return self._pubsub(self.services.measurement(agent))

    def setpoint(self, agent: int):
        return self._pubsub(self.services.setpoint(agent))

    def obstacles(self, agent: int):
        return self._pubsub(self.services.obstacles(agent))

    def agent_wake(self, agent: int):
        return self._event(self.services.agent_wake(agent))

    def plant_wake(self):
        return self._event(self.services.plant_wake())
