"""formica's Python agent API: join a formica swarm as one of its agents.

    from formica import Agent, Command

    agent = Agent()
    for obs in agent:
        agent.send(Command(velocity_mps=(0.1, 0.0)))

The wire types (``formica.wire``) are ctypes structures laid out exactly as
``protocol/src/wire.rs``'s (``formica layout`` prints those; a test compares).
The agent speaks the protocol of ``node/src/agent.rs`` over the iceoryx2
Python package (``pip install iceoryx2==0.10.0``), with the services of
``formica.qos`` (checked against ``formica layout`` too), and does what the
Rust agent does besides: the run's chaos sensor faults (``formica.faults``)
and a latency book in the run directory (``formica.latency``).
"""

from . import wire

__all__ = ["wire", "Agent", "Command", "Observation", "Identity"]


def __getattr__(name):
    # The agent needs iceoryx2; the wire types alone do not (the layout check).
    if name in ("Agent", "Command", "Observation"):
        from . import agent

        return getattr(agent, name)
    if name == "Identity":
        from .services import Identity

        return Identity
    raise AttributeError(name)
