#!/usr/bin/env python3
"""Compare formica's ctypes wire types with the Rust ones.

    formica layout | python3 python/tests/check_layout.py

Every Rust wire type must exist in ``formica.wire`` with the same iceoryx2
type name, size, alignment and fields (names, offsets, sizes, in order),
and every constant must have the same value; anything else is listed and
the exit status is 1. Needs only the standard library.
"""

import ctypes
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from formica import names, wire  # noqa: E402


def main() -> int:
    rust = json.load(sys.stdin)
    problems = []
    for t in rust["types"]:
        name = t["name"]
        py = wire.TYPES.get(name)
        if py is None:
            problems.append(f"{name}: missing from formica.wire")
            continue
        if py.type_name() != t["type_name"]:
            problems.append(f"{name}: type name {py.type_name()!r}, Rust registers {t['type_name']!r}")
        if ctypes.sizeof(py) != t["size"]:
            problems.append(f"{name}: size {ctypes.sizeof(py)}, Rust {t['size']}")
        if ctypes.alignment(py) != t["align"]:
            problems.append(f"{name}: alignment {ctypes.alignment(py)}, Rust {t['align']}")
        fields = [(f, getattr(py, f).offset, getattr(py, f).size) for f, _ in py._fields_]
        want = [(f["name"], f["offset"], f["size"]) for f in t["fields"]]
        if fields != want:
            problems.append(f"{name}: fields {fields}, Rust {want}")
    extra = set(wire.TYPES) - {t["name"] for t in rust["types"]}
    if extra:
        problems.append(f"formica.wire has types Rust does not: {sorted(extra)}")
    for k, v in rust["constants"].items():
        have = getattr(wire, k, getattr(names, k, None))
        if have != v:
            problems.append(f"constant {k}: {have!r}, Rust {v!r}")
    for p in problems:
        print(p)
    print(f"{len(rust['types'])} types, {len(rust['constants'])} constants: "
          f"{'ok' if not problems else str(len(problems)) + ' mismatches'}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
