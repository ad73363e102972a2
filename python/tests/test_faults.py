#!/usr/bin/env python3
"""Unit tests of the Python agent's sensor faults, spec reading and latency
book (``python/formica/faults.py``, ``latency.py``): the cases of
``agents/src/faults.rs``'s tests. Standard library only:

    python3 python/tests/test_faults.py

That the generator draws the Rust numbers bit for bit is checked by
``check_rng.py`` against ``protocol::rng`` (``tests/python.rs``).
"""

import json
import math
import os
import pathlib
import sys
import tempfile
import unittest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from formica import faults, latency  # noqa: E402
from formica.faults import Delay, Dropout, Noise, SensorFaults, Stuck  # noqa: E402


def run(f: SensorFaults, ticks: int):
    """Leader at (k, 0), velocity (k, 0) on tick k (dt 0.1 s): the x seen."""
    out = []
    for k in range(ticks):
        r = f.apply(k * 0.1, (float(k), 0.0, 0.0), (float(k), 0.0))
        out.append(r.leader_rel[0])
    return out


class SensorFaultsTest(unittest.TestCase):
    def test_outside_its_window_a_fault_does_nothing(self):
        f = SensorFaults([(5.0, 1.0, Stuck())], 1, 0)
        for k, x in enumerate(run(f, 40)):
            t = k * 0.1
            if not 4.999 <= t < 6.0:
                self.assertEqual(x, float(k), f"tick {k}")

    def test_stuck_freezes_then_releases(self):
        xs = run(SensorFaults([(1.0, 0.5, Stuck())], 1, 0), 20)
        self.assertEqual(xs[10:15], [10.0] * 5)
        self.assertEqual(xs[16], 16.0)

    def test_delay_gives_the_reading_of_delay_ago(self):
        xs = run(SensorFaults([(1.0, 1.0, Delay(0.3))], 1, 0), 30)
        self.assertEqual(xs[15], 12.0)
        self.assertEqual(xs[25], 25.0)

    def test_dropout_holds_the_last_good_reading_and_is_seeded(self):
        spec = [(0.0, 10.0, Dropout(0.5))]
        a = run(SensorFaults(spec, 3, 1), 100)
        b = run(SensorFaults(spec, 3, 1), 100)
        c = run(SensorFaults(spec, 3, 2), 100)
        self.assertEqual(a, b)
        self.assertNotEqual(a, c, "another agent draws another stream")
        held = sum(1 for k, x in enumerate(a) if x != float(k))
        self.assertTrue(20 <= held < 80, f"{held} of 100 held")
        self.assertTrue(all(x <= k for k, x in enumerate(a)), "a held reading is an earlier one")

    def test_noise_has_the_asked_spread_on_position_and_velocity(self):
        f = SensorFaults([(0.0, 1e9, Noise(0.1))], 9, 0)
        pos, vel = [], []
        for k in range(4000):
            r = f.apply(k * 0.1, (0.0, 0.0, 0.25), (0.0, 0.0))
            self.assertEqual(r.leader_rel[2], 0.25, "the yaw is not noised")
            pos.append(r.leader_rel[0])
            vel.append(r.leader_velocity[1])
        for xs in (pos, vel):
            sd = math.sqrt(sum(x * x for x in xs) / len(xs))
            self.assertLess(abs(sd - 0.1), 0.01, f"σ {sd}")

    def test_no_fault_no_draw(self):
        f = SensorFaults([], 1, 0)
        r = f.apply(1.0, (1.0, 2.0, 3.0), (4.0, 5.0))
        self.assertEqual((r.leader_rel, r.leader_velocity), ((1.0, 2.0, 3.0), (4.0, 5.0)))
        self.assertEqual(len(f.history), 0)


class SpecTest(unittest.TestCase):
    def test_the_sensor_faults_of_one_agent_in_order(self):
        spec = (
            "kill agent 2 at 10s; noise agent 1 0.05m at 10s for 5s; dropout agent 1 0.3 at 1s for 2s; "
            "stuck agent 0 at 3s for 1s; delay agent 1 0.2s at 0s for 9s; random 0.5/s seed 7 agents"
        )
        self.assertEqual(
            faults.sensor_faults(spec, 1),
            [(10.0, 5.0, Noise(0.05)), (1.0, 2.0, Dropout(0.3)), (0.0, 9.0, Delay(0.2))],
        )
        self.assertEqual(faults.sensor_faults(spec, 0), [(3.0, 1.0, Stuck())])
        self.assertEqual(faults.sensor_faults(spec, 2), [])

    def test_the_scenario_tables_come_before_the_run_spec(self):
        scenario = {"chaos": [{"fault": "stuck agent 2 at 5s for 1s"}, {"fault": "kill agent 2 at 1s"}]}
        got = faults.plan_for(scenario, "noise agent 2 0.1m at 1s for 1s", 2)
        self.assertEqual(got, [(5.0, 1.0, Stuck()), (1.0, 1.0, Noise(0.1))])
        self.assertEqual(faults.plan_for({}, None, 2), [])

    def test_a_bad_sensor_fault_is_refused(self):
        for bad in ("noise agent 1 lots at 1s for 1s", "stuck agent 1 at 1s", "dropout agent 1 1.5 at 1s for 1s"):
            with self.assertRaises(ValueError, msg=bad):
                faults.sensor_faults(bad, 1)


class LatencyTest(unittest.TestCase):
    def test_buckets_hold_three_significant_digits(self):
        for ns in [1, 7, 2047, 2048, 2049, 12_345, 7_000_000, 59_999_999_999]:
            b = latency.bucket(ns)
            self.assertGreaterEqual(b, ns)
            self.assertLessEqual(b - ns, ns / 1024, ns)
            self.assertEqual(latency.bucket(b), b, "a bucket's value lands in the same bucket")
        self.assertEqual(latency.bucket(2047), 2047)
        self.assertEqual(latency.bucket(2048), 2049)

    def test_the_file_is_the_rust_format_and_written_atomically(self):
        book = latency.LatencyBook()
        for ns in (900, 12_345, 12_345):
            book.record("measurement", 0, ns)
        book.record("obstacles", 10, 5)  # out of order clocks: the floor
        book.record("obstacles", 0, 10**15)  # beyond 60 s: the ceiling
        with tempfile.TemporaryDirectory() as d:
            sub = os.path.join(d, "latency")
            book.write(sub, "agent-3")
            files = os.listdir(sub)
            self.assertEqual(files, [f"agent-3-{os.getpid()}.json"])
            with open(os.path.join(sub, files[0])) as fh:
                f = json.load(fh)
        self.assertEqual(f["process"], "agent-3")
        self.assertGreater(f["cpu_s"], 0.0)
        links = dict(f["links"])
        self.assertEqual([name for name, _ in f["links"]], list(latency.LINKS))
        self.assertEqual(links["measurement"], [[900, 1], [latency.bucket(12_345), 2]])
        self.assertEqual(links["obstacles"], [[1, 1], [latency.bucket(latency.MAX_NS), 1]])
        self.assertEqual(links["loop"], [])

    def test_checkpoints_are_due_once_per_interval(self):
        book = latency.LatencyBook()
        with tempfile.TemporaryDirectory() as d:
            sub = os.path.join(d, "latency")
            c = latency.Checkpoints(sub, "agent-1", 1.0, 0.5, 0)
            c.maybe_write(book, 1_400_000_000)
            self.assertFalse(os.path.exists(sub), "not due before 1.5 s")
            c.maybe_write(book, 1_500_000_000)
            self.assertEqual(len(os.listdir(sub)), 1)
            self.assertEqual(c.next_ns, 2_500_000_000)
        self.assertEqual(latency.checkpoint_interval_s(8), 1.0)
        self.assertEqual(latency.checkpoint_interval_s(256), 10.0)


if __name__ == "__main__":
    unittest.main()
