#!/usr/bin/env python3
"""The NI consensus slave law of agents/src/controller.rs, in Python.

Fly it as agent 2 of paper-test1:

    formica run scenarios/paper-test1-python.toml

A slave following leader l commands

    u = K_c ∘ (y − y_l − f − v_l·h)        (saturated to max_speed_mps)
    ω = K_yaw_c · (ψ − ψ_l − ω_l·h_yaw)    (clamped to ±2 rad/s)

with y − y_l the measured relative position (minus the leader's step
aside), f the formation offset, v_l the leader's broadcast (commanded)
velocity and h the prediction horizon (1/|K_c| per axis by default:
exact velocity feed-forward). While a UGV's master turns in place, position
consensus pauses (prediction only). This covers a scenario without
obstacles and with one formation (no [[formation.phases]]): avoidance,
phase transitions and the safety filter stay with the Rust controller.
"""

import pathlib
import sys

import numpy as np

# The package lives in the repository's python/ folder: no install needed.
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "python"))

from formica import Agent, Command, wire  # noqa: E402

MAX_YAW_RATE_RADPS = 2.0


def saturate(u, max_speed):
    n = np.sqrt(u[0] * u[0] + u[1] * u[1])  # glam's length(): no hypot
    return u * (max_speed / n) if n > max_speed and n > 0.0 else u


def main():
    agent = Agent()
    s, me = agent.scenario, agent.spec
    if agent.leader_id is None:
        sys.exit(f"agent {agent.id}: ni_agent.py flies a slave; this agent is the master")
    if s.get("obstacles") or s.get("formation", {}).get("phases"):
        sys.exit(f"agent {agent.id}: ni_agent.py covers one formation without obstacles")
    gains, yaw = s.get("gains", {}), s.get("yaw", {})
    k_c = np.array(me.get("k_c", gains.get("k_c", [-0.7, -0.7])), dtype=float)
    h = gains.get("horizon_s", "auto")
    h = 1.0 / np.abs(k_c) if h == "auto" else np.array([h, h], dtype=float)
    f = np.array(me["offset_m"], dtype=float)
    max_speed = float(me.get("max_speed_mps", 0.3))
    yaw_on = yaw.get("enabled", True)
    k_yaw = float(yaw.get("k_c", -1.07))
    h_yaw = 1.0 / abs(k_yaw)
    pause_in_turns = me["kind"] == "ugv"

    for obs in agent:
        l = obs.leader or wire.AgentState()  # not heard yet, or lost: zeros
        n = obs.measurement.leader()
        if n is None:
            hold = dict(mode=wire.MODE_HOLD_NO_LEADER, turning=bool(l.turning), done=bool(l.done))
            agent.send(Command(offset_m=f, waypoint=l.waypoint, **hold))
            continue
        rel = np.array(n.rel_position_m) - np.array(l.avoid_shift_m)
        prediction = np.array(l.velocity_mps) * h
        e = -prediction if (l.turning and pause_in_turns) else -rel - f - prediction
        u = saturate(k_c * e, max_speed)
        w = k_yaw * (-n.rel_yaw_rad - l.yaw_rate_radps * h_yaw) if yaw_on else 0.0
        agent.send(
            Command(
                velocity_mps=u,
                yaw_rate_radps=min(max(w, -MAX_YAW_RATE_RADPS), MAX_YAW_RATE_RADPS),
                offset_m=f,
                mode=wire.MODE_DONE if l.done else wire.MODE_FORMATION,
                waypoint=l.waypoint,
                turning=bool(l.turning),
                done=bool(l.done),
            )
        )


if __name__ == "__main__":
    main()
