#!/usr/bin/env python3
"""Compare formica.faults.Rng with protocol::rng::Rng, number for number.

``tests/python.rs`` draws from the Rust generator and pipes the numbers in:

    {"cases": [{"seed": S, "stream": K, "u64": [...], "f64": [...], "normal": [...]}]}

Each case is one fresh ``Rng::stream(S, K)`` drawn three times over: N
``next_u64``, then N ``next_f64``, then N ``normal``. Every number must be
equal bit for bit (the sensor noise of a Python agent is then the Rust
agent's); the mismatches are listed and the exit status is 1.
"""

import json
import pathlib
import struct
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from formica.faults import Rng  # noqa: E402


def bits(x: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", x))[0]


def main() -> int:
    rust = json.load(sys.stdin)
    problems = []
    numbers = 0
    for case in rust["cases"]:
        r = Rng.stream(case["seed"], case["stream"])
        for kind, draw, same in (
            ("u64", r.next_u64, lambda a, b: a == b),
            ("f64", r.next_f64, lambda a, b: bits(a) == bits(b)),
            ("normal", r.normal, lambda a, b: bits(a) == bits(b)),
        ):
            for i, want in enumerate(case[kind]):
                got = draw()
                numbers += 1
                if not same(got, want):
                    problems.append(f"seed {case['seed']} stream {case['stream']} {kind}[{i}]: {got!r}, Rust {want!r}")
    for p in problems[:20]:
        print(p)
    print(f"{numbers} numbers: {'ok' if not problems else str(len(problems)) + ' mismatches'}")
    return 1 if problems or numbers == 0 else 0


if __name__ == "__main__":
    sys.exit(main())
