"""Chaos sensor faults on what a Python agent receives, as the Rust agent
applies them (``agents/src/faults.rs``, the language of
``protocol/src/chaos.rs``).

    noise agent 1 0.05m at 10s for 5s      Gaussian noise of σ on the readings
    dropout agent 1 0.3 at 10s for 5s      a reading lost with probability p
    stuck agent 2 at 10s for 3s            the readings frozen
    delay agent 1 0.2s at 10s for 5s       the readings of 0.2 s ago

The readings are the relative position and yaw to the leader (the
measurement's leader neighbour) and the leader's broadcast velocity. A lost
reading is replaced by the last good one. A run's faults are its scenario's
``[[chaos]]`` tables, then its ``--chaos`` spec (``FORMICA_CHAOS``), in that
order; live ``formica chaos`` requests cannot carry sensor faults.

Seeded like the Rust agent: the same generator (SplitMix64,
``protocol/src/rng.rs``) on the same stream (the scenario's ``seed``, stream
2000 + agent id), drawn in the same order with the same floating-point
operations, so a Python agent sees the same faulty readings bit for bit.
Standard library only.
"""

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Optional, Tuple

_M64 = (1 << 64) - 1


class Rng:
    """SplitMix64, bit for bit ``protocol::rng::Rng``."""

    def __init__(self, seed: int):
        self.state = seed & _M64

    @staticmethod
    def stream(seed: int, stream: int) -> "Rng":
        mixer = Rng((seed ^ (stream * 0xD1B5_4A32_D192_ED03)) & _M64)
        return Rng(mixer.next_u64())

    def next_u64(self) -> int:
        self.state = (self.state + 0x9E37_79B9_7F4A_7C15) & _M64
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58_476D_1CE4_E5B9) & _M64
        z = ((z ^ (z >> 27)) * 0x94D0_49BB_1331_11EB) & _M64
        return z ^ (z >> 31)

    def next_f64(self) -> float:
        """Uniform in [0, 1), 53 bits."""
        return (self.next_u64() >> 11) * (1.0 / (1 << 53))

    def chance(self, p: float) -> bool:
        return self.next_f64() < min(max(p, 0.0), 1.0)

    def normal(self) -> float:
        """Standard normal by Box–Muller (one of the pair)."""
        u1 = 1.0 - self.next_f64()
        u2 = self.next_f64()
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(math.tau * u2)


@dataclass(frozen=True)
class Noise:
    sigma_m: float


@dataclass(frozen=True)
class Dropout:
    probability: float


@dataclass(frozen=True)
class Stuck:
    pass


@dataclass(frozen=True)
class Delay:
    delay_s: float


SENSOR_VERBS = ("noise", "dropout", "stuck", "delay")


def _number(word: str, suffix: str, what: str, spec: str) -> float:
    w = word[: -len(suffix)] if suffix and word.endswith(suffix) else word
    try:
        v = float(w)
    except ValueError:
        raise ValueError(f"chaos spec {spec!r}: {what} {word!r} is not a number") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"chaos spec {spec!r}: {what} {word!r} must be finite and >= 0")
    return v


def sensor_faults(spec: str, agent: int):
    """The sensor faults a ``;``-separated chaos spec puts on ``agent``, as
    (at_s, for_s, fault) in the order given (``ChaosPlan::sensor_faults``).
    Process faults (kill, stop, random) are the orchestrator's: skipped.
    The orchestrator validated the spec before it started this process;
    what is read here is refused with the same words if malformed."""
    out = []
    for one in (s.strip() for s in spec.split(";")):
        w = one.split()
        if not w or w[0] not in SENSOR_VERBS:
            continue
        verb = w[0]
        if len(w) < 3 or w[1] != "agent":
            raise ValueError(f"chaos spec {one!r}: sensor faults hit an agent's measurements: use agent N")
        try:
            target = int(w[2])
        except ValueError:
            raise ValueError(f"chaos spec {one!r}: agent id {w[2]!r}") from None
        i = 3

        def arg(what):
            nonlocal i
            if i >= len(w):
                raise ValueError(f"chaos spec {one!r}: expected {what}")
            i += 1
            return w[i - 1]

        if verb == "noise":
            fault = Noise(_number(arg("a σ like 0.05m"), "m", "σ", one))
        elif verb == "dropout":
            p = _number(arg("a probability like 0.3"), "", "probability", one)
            if p > 1.0:
                raise ValueError(f"chaos spec {one!r}: probability {p} is not in [0, 1]")
            fault = Dropout(p)
        elif verb == "delay":
            fault = Delay(_number(arg("a delay like 0.2s"), "s", "delay", one))
        else:
            fault = Stuck()
        at_s, for_s = None, None
        while i < len(w):
            key = arg("a word")
            if key == "at":
                at_s = _number(arg("a time"), "s", "at", one)
            elif key == "for":
                for_s = _number(arg("a duration"), "s", "for", one)
            else:
                raise ValueError(f"chaos spec {one!r}: unexpected {key!r}: use at Ts, for Ts")
        if not for_s:
            raise ValueError(f"chaos spec {one!r}: a sensor fault needs `for Ts` (positive)")
        if target == agent:
            out.append((0.0 if at_s is None else at_s, for_s, fault))
    return out


def plan_for(scenario: dict, chaos: Optional[str], agent: int):
    """Agent ``agent``'s sensor faults in a run: the scenario's ``[[chaos]]``
    tables, then the run's ``--chaos`` spec."""
    faults = []
    for table in scenario.get("chaos", []):
        faults += sensor_faults(table["fault"], agent)
    if chaos:
        faults += sensor_faults(chaos, agent)
    return faults


# The leader's relative position and yaw (x, y, yaw), or None.
LeaderRel = Optional[Tuple[float, float, float]]


@dataclass(frozen=True)
class Reading:
    """What a fault may change."""

    t_s: float
    leader_rel: LeaderRel
    leader_velocity: Tuple[float, float]


class SensorFaults:
    """One agent's sensor faults over the run (``agents::faults::SensorFaults``)."""

    def __init__(self, faults, seed: int, agent: int):
        self.windows = [(at, at + d, f) for at, d, f in faults]
        self.rng = Rng.stream(seed, 2000 + agent)
        self.last_good: Optional[Reading] = None
        self.stuck_at: Optional[Reading] = None
        self.history: deque = deque()
        self.longest_delay_s = 0.0
        for _, _, f in faults:
            if isinstance(f, Delay):
                self.longest_delay_s = max(self.longest_delay_s, f.delay_s)

    def is_empty(self) -> bool:
        return not self.windows

    def active(self, t_s: float) -> bool:
        return any(start <= t_s < end for start, end, _ in self.windows)

    def apply(self, t_s: float, leader_rel: LeaderRel, leader_velocity) -> Reading:
        """The readings at ``t_s`` with the faults active then applied."""
        now = Reading(t_s, leader_rel, (leader_velocity[0], leader_velocity[1]))
        if not self.windows:
            return now
        t = t_s
        if self.longest_delay_s > 0.0:
            self.history.append(now)
            while self.history and self.history[0].t_s < t - self.longest_delay_s - 1e-9:
                self.history.popleft()
        out = now
        stuck = False
        for start, end, fault in self.windows:
            if not (start <= t < end):
                continue
            if isinstance(fault, Delay):
                # The newest reading at least `delay_s` old.
                old = next((r for r in reversed(self.history) if r.t_s <= t - fault.delay_s + 1e-9), None)
                if old is None and self.history:
                    old = self.history[0]
                if old is not None:
                    out = replace(old, t_s=t)
            elif isinstance(fault, Stuck):
                stuck = True
                if self.stuck_at is None:
                    self.stuck_at = out
                out = replace(self.stuck_at, t_s=t)
            elif isinstance(fault, Dropout):
                if self.rng.chance(fault.probability) and self.last_good is not None:
                    out = replace(self.last_good, t_s=t)
            elif isinstance(fault, Noise):
                s = fault.sigma_m
                rel = out.leader_rel
                if rel is not None:
                    nx, ny = self.rng.normal() * s, self.rng.normal() * s
                    rel = (rel[0] + nx, rel[1] + ny, rel[2])
                nx, ny = self.rng.normal() * s, self.rng.normal() * s
                v = out.leader_velocity
                out = Reading(out.t_s, rel, (v[0] + nx, v[1] + ny))
        if not stuck:
            self.stuck_at = None
        self.last_good = out
        return out
