"""A Python agent's latency book: the file ``node/src/latency.rs`` writes,
so the orchestrator merges its hops into ``metrics.json``'s ``latency_us``
and its CPU time into ``cpu`` like a Rust agent's.

A hop is the sample header's ``publish_ns`` (CLOCK_MONOTONIC) to the moment
this process takes the sample. The agent records what the Rust agent
records: every measurement received (the leader's broadcast comes inside
it), and each camera frame it accepts. Values are kept in the buckets of the Rust side's HDR
histograms (1 ns to 60 s, three significant digits), each bucket by its
highest equivalent value, as ``LatencyBook::to_file`` lists them.

The file is ``<run dir>/latency/<process>-<pid>.json``, written atomically
(a temporary file renamed over it) at checkpoints while the process runs and
when it stops, so a process killed on purpose leaves its last checkpoint.
Standard library only.
"""

import json
import os
import resource
from typing import Dict

# protocol's Link::ALL, by name, in order (checked against `formica layout`).
LINKS = ("measurement", "obstacles", "setpoint", "loop", "hop")
# Longest latency a histogram holds (longer ones are recorded as this).
MAX_NS = 60_000_000_000
# Three significant digits: 2048 sub-buckets of one unit, then each bucket
# of 1024 at twice the unit of the one before.
_SUB_BUCKET_BITS = 11


def bucket(ns: int) -> int:
    """The highest value ``ns``'s HDR bucket holds."""
    shift = max(0, ns.bit_length() - _SUB_BUCKET_BITS)
    return ((ns >> shift) << shift) + (1 << shift) - 1


class LatencyBook:
    """One process's histograms, one per link."""

    def __init__(self):
        self.links: Dict[str, Dict[int, int]] = {name: {} for name in LINKS}

    def record(self, link: str, published_ns: int, now_ns: int):
        ns = min(max(now_ns - published_ns, 1), MAX_NS)
        h = self.links[link]
        b = bucket(ns)
        h[b] = h.get(b, 0) + 1

    def count(self, link: str) -> int:
        return sum(self.links[link].values())

    def to_file(self, process: str, cpu_s: float) -> dict:
        return {
            "process": process,
            "cpu_s": cpu_s,
            "links": [[name, sorted(self.links[name].items())] for name in LINKS],
        }

    def write(self, directory: str, process: str):
        """Write ``<directory>/<process>-<pid>.json`` (directory created)."""
        os.makedirs(directory, exist_ok=True)
        name = f"{process}-{os.getpid()}.json"
        tmp = os.path.join(directory, name + ".tmp")
        with open(tmp, "w") as f:
            json.dump(self.to_file(process, cpu_time_s()), f, separators=(",", ":"))
        os.replace(tmp, os.path.join(directory, name))


def cpu_time_s() -> float:
    """User + system CPU time of this process so far, s."""
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def checkpoint_interval_s(processes: int) -> float:
    """As ``Checkpoints::interval_s``: a second, longer for big swarms so
    that all agents together write at most ~26 files a second."""
    return max(processes / 25.6, 1.0)


class Checkpoints:
    """Rewrites the file every ``every_s``, the first after
    ``(1 + phase) × every_s`` (``Checkpoints::new``)."""

    def __init__(self, directory: str, process: str, every_s: float, phase: float, now_ns: int):
        self.directory = directory
        self.process = process
        self.every_ns = int(every_s * 1e9)
        self.next_ns = now_ns + int((1.0 + min(max(phase, 0.0), 1.0)) * self.every_ns)

    def maybe_write(self, book: LatencyBook, now_ns: int):
        if now_ns < self.next_ns:
            return
        self.next_ns = now_ns + self.every_ns
        book.write(self.directory, self.process)
