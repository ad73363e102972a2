"""A formica agent in Python: the protocol ``node/src/agent.rs`` speaks.

    agent = Agent()                 # identity from the FORMICA_* variables
    for obs in agent:               # one per new measurement (tick)
        agent.send(Command(velocity_mps=(vx, vy), yaw_rate_radps=w))

Each tick: the newest measurement the plant sent (a restarted plant may
resend a tick already answered: it is answered again), the leader's
broadcast (the plant relays it inside the measurement, from the leader's
set point) and the camera's obstacles of an *earlier* tick (in lockstep both
of tick k−1 are always there when tick k starts, so this is deterministic),
then ``send`` publishes the set point, with this agent's own broadcast to
its followers inside, and wakes the plant. The first observation of a process carries
the slot the plant echoes (``obs.measurement.slot``, ``obs.resumed``): a
restarted agent takes its place back from it.

What the Rust agent does besides, this loop does too: the run's chaos sensor
faults on this agent (``formica.faults``: noise, dropout, stuck, delay on the
leader readings, seeded as in Rust) are applied to the observation before
the law sees it, and its latency book (``formica.latency``: the measurement
and camera hops) is written to the run directory's ``latency/``, so
``metrics.json`` counts this agent's links and CPU time.
"""

import ctypes
import math
import os
import signal
import time
from dataclasses import dataclass
from typing import Optional, Sequence

import iceoryx2 as iox2

from . import wire
from .faults import SensorFaults, plan_for
from .latency import Checkpoints, LatencyBook, checkpoint_interval_s
from .services import WAKE_AGENT_BASE, WAKE_HELLO, WAKE_STOP, Bus, Identity, Swarm, load_scenario


def monotonic_ns() -> int:
    """CLOCK_MONOTONIC in ns, the clock every header is stamped with."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


class Freshness:
    """Which of one publisher's samples are new (protocol::wire::Freshness)."""

    def __init__(self):
        self.last_tick: Optional[int] = None
        self.last_seq = 0
        self.last_publish_ns = 0

    def is_new(self, h: wire.Header) -> bool:
        # The publisher restarted and resumes at a tick maybe already seen:
        # its sequence goes back, or repeats with another publish time.
        again = h.seq == self.last_seq and h.publish_ns != self.last_publish_ns
        if h.seq < self.last_seq or again:
            self.last_tick = h.tick - 1 if h.tick > 0 else None
        self.last_seq = h.seq
        self.last_publish_ns = h.publish_ns
        return self.last_tick is None or h.tick > self.last_tick

    def take(self, tick: int):
        self.last_tick = tick


class EarlierBuffer:
    """The last few samples of a peer; tick k uses the newest of a tick < k."""

    def __init__(self, slots: int = 4):
        self.slots: list = [None] * slots

    def push(self, s):
        i = min(range(len(self.slots)), key=lambda i: 0 if self.slots[i] is None else self.slots[i].header.tick + 1)
        self.slots[i] = s

    def before(self, k: int):
        older = [s for s in self.slots if s is not None and s.header.tick < k]
        return max(older, key=lambda s: s.header.tick) if older else None


@dataclass
class Observation:
    """One tick's inputs."""

    tick: int
    t_s: float
    measurement: wire.Measurement
    # The leader's broadcast of an earlier tick; None for a master, before it
    # is heard, or while it is lost.
    leader: Optional[wire.AgentState]
    leader_lost: bool
    obstacles: Optional[wire.Obstacles]
    # The first observation of this process: `measurement.slot` is where a
    # predecessor left off (valid != 0), to resume from.
    resumed: bool


@dataclass
class Command:
    """One tick's answer: the set point and what followers are told."""

    velocity_mps: Sequence[float] = (0.0, 0.0)
    yaw_rate_radps: float = 0.0
    offset_m: Sequence[float] = (0.0, 0.0)
    # The offset actually tracked (None: `offset_m`).
    tracked_offset_m: Optional[Sequence[float]] = None
    mode: int = wire.MODE_FORMATION
    waypoint: int = 0
    lap: int = 0
    progress: int = 0
    phase: int = 0
    turning: bool = False
    done: bool = False
    avoid_shift_m: Sequence[float] = (0.0, 0.0)
    corridor_half_width_m: float = 0.0
    course_unit: Sequence[float] = (0.0, 0.0)
    filter_correction_mps: float = 0.0

    def _slot(self) -> wire.Slot:
        tracked = self.offset_m if self.tracked_offset_m is None else self.tracked_offset_m
        return wire.Slot(
            tracked_offset_m=(tracked[0], tracked[1]),
            waypoint=self.waypoint,
            lap=self.lap,
            phase=self.phase,
            mode=self.mode,
            done=int(bool(self.done)),
            valid=1,
            progress=self.progress,
        )

    def setpoint(self, header: wire.Header, answers_ns: int) -> wire.Setpoint:
        return wire.Setpoint(
            header=header,
            answers_ns=answers_ns,
            velocity_mps=tuple(self.velocity_mps),
            yaw_rate_radps=self.yaw_rate_radps,
            formation_offset_m=tuple(self.offset_m),
            slot=self._slot(),
            filter_correction_mps=self.filter_correction_mps,
            broadcast=self.state(header),
        )

    def state(self, header: wire.Header) -> wire.AgentState:
        return wire.AgentState(
            header=header,
            velocity_mps=tuple(self.velocity_mps),
            yaw_rate_radps=self.yaw_rate_radps,
            waypoint=self.waypoint,
            lap=self.lap,
            phase=self.phase,
            mode=self.mode,
            turning=int(bool(self.turning)),
            done=int(bool(self.done)),
            formation_offset_m=tuple(self.offset_m),
            avoid_shift_m=tuple(self.avoid_shift_m),
            corridor_half_width_m=self.corridor_half_width_m,
            course_unit=tuple(self.course_unit),
        )


def _copy(sample, t):
    """The payload of a received sample, copied out of shared memory."""
    v = t()
    ctypes.memmove(ctypes.byref(v), sample.payload_ptr, ctypes.sizeof(t))
    return v


class Agent:
    """One agent process on a formica run's bus."""

    def __init__(self, ident: Optional[Identity] = None):
        iox2.set_log_level(iox2.LogLevel.Error)
        self.ident = ident or Identity.from_env()
        self.id = self.ident.agent_id
        self.scenario = load_scenario(self.ident.scenario)
        self.swarm = Swarm.from_scenario(self.scenario)
        if not 0 <= self.id < self.swarm.agents:
            raise ValueError(f"agent {self.id}: no such agent (the scenario has {self.swarm.agents})")
        self.spec = next(a for a in self.scenario["agents"] if int(a["id"]) == self.id)
        self.dt_s = float(self.scenario.get("dt_s", 0.01))
        hold_s = float(self.scenario.get("timing", {}).get("hold_s", 0.1))
        # A leader broadcast older than the plant's hold time: the leader is down.
        self._stale_ticks = math.ceil(hold_s / self.dt_s) + 1
        self.leader_id = self.swarm.leader[self.id]
        self._stop = False
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            signal.signal(sig, self._on_signal)

        bus = self.bus = Bus(self.ident, self.swarm, f"agent-{self.id}")
        i = self.id
        # Ports in agent.rs's order; the wake-up listener last: the plant's
        # start-up barrier counts it, so every other port must exist by then.
        self._measurements = bus.measurement(i).subscriber_builder().create()
        self._setpoints = bus.setpoint(i).publisher_builder().create()
        self._obstacle_sub = None
        if self.scenario.get("obstacles"):
            self._obstacle_sub = bus.obstacles(i).subscriber_builder().create()
        self._wake_plant = bus.plant_wake().notifier_builder().create()
        self._wake_me = bus.agent_wake(i).listener_builder().create()
        self._wake_plant.notify_with_custom_event_id(iox2.EventId.new(WAKE_HELLO))

        self._fresh = Freshness()
        self._leader = EarlierBuffer()
        self._seen = EarlierBuffer()
        self._seq = 0
        self._pending: Optional[wire.Measurement] = None
        self._pending_lost = False
        # The run's sensor faults on this agent ([[chaos]], then --chaos).
        seed = int(self.scenario.get("seed", 0))
        self._faults = SensorFaults(plan_for(self.scenario, self.ident.chaos, self.id), seed, self.id)
        self.process = f"agent-{self.id}"
        self.book = LatencyBook()
        self._latency_dir = os.path.join(self.ident.run_dir, "latency")
        n = self.swarm.agents
        self._checkpoints = Checkpoints(
            self._latency_dir, self.process, checkpoint_interval_s(n), self.id / n, monotonic_ns()
        )

    def _on_signal(self, *_):
        self._stop = True

    @property
    def stopped(self) -> bool:
        return self._stop

    def _poll(self) -> Optional[Observation]:
        newest = None
        while (s := self._measurements.receive()) is not None:
            m = _copy(s, wire.Measurement)
            self.book.record("measurement", m.header.publish_ns, monotonic_ns())
            # A restarted plant resumes at a tick maybe already answered.
            if self._fresh.is_new(m.header) and m.is_finite():
                newest = m
        if self._obstacle_sub is not None:
            while (s := self._obstacle_sub.receive()) is not None:
                o = _copy(s, wire.Obstacles)
                if o.is_valid():
                    self._seen.push(o)
                    self.book.record("obstacles", o.header.publish_ns, monotonic_ns())
        if newest is None:
            return None
        k = newest.header.tick
        resumed = self._fresh.last_tick is None
        relayed = newest.leader_state_or_none()
        if self.leader_id is not None and relayed is not None and relayed.is_finite():
            self._leader.push(wire.AgentState.from_buffer_copy(relayed))
        leader = self._leader.before(k)
        lost = (
            self.leader_id is not None
            and k > self._stale_ticks
            and (leader is None or k - leader.header.tick > self._stale_ticks)
        )
        self._pending, self._pending_lost = newest, lost
        seen = None if lost else leader
        if not self._faults.is_empty():
            newest, seen = self._apply_faults(k * self.dt_s, newest, seen)
        return Observation(
            tick=k,
            t_s=k * self.dt_s,
            measurement=newest,
            leader=seen,
            leader_lost=lost,
            obstacles=self._seen.before(k),
            resumed=resumed,
        )

    def _apply_faults(self, t_s: float, m: wire.Measurement, leader: Optional[wire.AgentState]):
        """The sensor faults active at ``t_s`` on copies of the readings
        (``AgentNode::tick``: after leader loss, before the law). A missing
        leader reads as zero velocity, as the Rust agent's default view;
        a faulted velocity of a missing leader has nowhere to go."""
        n = m.leader()
        rel = (n.rel_position_m[0], n.rel_position_m[1], n.rel_yaw_rad) if n is not None else None
        v = (leader.velocity_mps[0], leader.velocity_mps[1]) if leader is not None else (0.0, 0.0)
        r = self._faults.apply(t_s, rel, v)
        m = wire.Measurement.from_buffer_copy(m)
        if r.leader_rel is None:
            m.flags &= ~wire.MEAS_HAS_LEADER
        elif n is not None:
            m.neighbours[0].rel_position_m = r.leader_rel[:2]
            m.neighbours[0].rel_yaw_rad = r.leader_rel[2]
        if leader is not None:
            leader = wire.AgentState.from_buffer_copy(leader)
            leader.velocity_mps = r.leader_velocity
        return m, leader

    def __iter__(self):
        try:
            while not self._stop:
                obs = self._poll()
                if obs is not None:
                    yield obs
                if self._stop:
                    break
                # The timeout only bounds how long a stop can go unnoticed.
                try:
                    events = self._wake_me.timed_wait(iox2.Duration.from_millis(200))
                except iox2.ListenerWaitError:
                    # A signal interrupted the wait (SIGTERM sets the flag).
                    continue
                for e in events:
                    if e.id.as_value == WAKE_STOP:
                        self._stop = True
        finally:
            self.close()

    def send(self, cmd: Command):
        """Answer the tick of the last observation: publish the set point
        (with this agent's broadcast inside), wake the plant. Non-finite numbers are sent as
        they are: the plant rejects (and counts) such a set point."""
        m = self._pending
        if m is None:
            raise RuntimeError("send() answers an observation: iterate over the agent first")
        if self._pending_lost:
            cmd.mode = wire.MODE_HOLD_NO_LEADER
        k = m.header.tick
        self._seq += 1
        now = monotonic_ns()
        self._setpoints.send_copy(cmd.setpoint(self._header(k, now), m.header.publish_ns))
        self._wake_plant.notify_with_custom_event_id(iox2.EventId.new(WAKE_AGENT_BASE + self.id))
        self._fresh.take(k)
        self._pending = None
        self._checkpoints.maybe_write(self.book, now)

    def _header(self, tick: int, now_ns: Optional[int] = None) -> wire.Header:
        stamp = monotonic_ns() if now_ns is None else now_ns
        return wire.Header(tick=tick, seq=self._seq, publish_ns=stamp, publisher=self.id, host=0)

    def close(self):
        """Write the latency book, release every port and the node (also on
        garbage collection)."""
        if getattr(self, "book", None) is not None:
            book, self.book = self.book, None
            book.write(self._latency_dir, self.process)
        for name in ("_wake_me", "_wake_plant", "_obstacle_sub", "_setpoints", "_measurements"):
            p = getattr(self, name, None)
            if p is not None:
                p.delete()
                setattr(self, name, None)
        bus = getattr(self, "bus", None)
        if bus is not None:
            # A node has no delete(): it goes with its last reference.
            bus.node = None

    def __enter__(self):
        return self

    def __exit__(self, *_):
        self.close()
