#!/usr/bin/env python3
"""A misbehaving agent for the tests: every set point is NaN (the plant must
reject and count them, never fly them)."""

import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from formica import Agent, Command  # noqa: E402

agent = Agent()
for obs in agent:
    agent.send(Command(velocity_mps=(float("nan"), 0.0)))
