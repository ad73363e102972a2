#!/usr/bin/env python3
"""Compare formica's ctypes wire types with the Rust ones.

    formica layout | python3 python/tests/check_layout.py

Every Rust wire type must exist in ``formica.wire`` with the same iceoryx2
type name, size, alignment and fields (names, offsets, sizes, in order),
and every constant must have the same value. Every service a Python agent
opens (``formica.qos``) must exist among the Rust services, which ``formica
layout`` opened for real and read back from iceoryx2, with the same name,
payload type and limits (publishers, subscribers, nodes, history, buffer,
safe overflow; notifiers, listeners, event ids) for each listed swarm shape;
the iceoryx2 configuration (file prefix, dead-node cleanup, expired
connection buffer) must be the same, and so must the latency file's links
(``formica.latency``). Anything else is listed and the exit status is 1.
Needs only the standard library.
"""

import ctypes
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from formica import latency, names, qos, wire  # noqa: E402


def check_services(rust, problems) -> int:
    """The Python agent's services against Rust's; returns how many were compared."""
    run_id = rust["run_id"]
    config = rust["config"]
    if qos.file_prefix(run_id) != config["prefix"]:
        problems.append(f"file prefix {qos.file_prefix(run_id)!r}, Rust {config['prefix']!r}")
    for k, v in config.items():
        if k != "prefix" and qos.CONFIG.get(k) != v:
            problems.append(f"iceoryx2 config {k}: {qos.CONFIG.get(k)!r}, Rust {v!r}")
    extra = set(qos.CONFIG) - set(config)
    if extra:
        problems.append(f"formica.qos sets iceoryx2 config Rust does not list: {sorted(extra)}")
    compared = 0
    for swarm in rust["swarms"]:
        n = swarm["agents"]
        shape = qos.Swarm(agents=n, leader=[None] * n)
        by_name = {s["name"]: {k: v for k, v in s.items() if k != "name"} for s in swarm["services"]}
        for spec in qos.Services(shape).all():
            name = qos.service_name(run_id, spec.suffix)
            want = by_name.get(name)
            if want is None:
                problems.append(f"swarm of {n}: {name}: no such Rust service")
                continue
            have = spec.limits()
            if "payload" in have:
                have["payload"] = wire.TYPES[have["payload"]].type_name()
            if have != want:
                diff = {k: (have.get(k), want.get(k)) for k in set(have) | set(want) if have.get(k) != want.get(k)}
                problems.append(f"swarm of {n}: {name}: (python, rust) differ in {diff}")
            compared += 1
    return compared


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
    services = check_services(rust["services"], problems)
    links = rust["latency"]
    if list(latency.LINKS) != links["links"]:
        problems.append(f"latency links {list(latency.LINKS)}, Rust {links['links']}")
    if latency.MAX_NS != links["max_ns"]:
        problems.append(f"latency MAX_NS {latency.MAX_NS}, Rust {links['max_ns']}")
    for p in problems:
        print(p)
    print(f"{len(rust['types'])} types, {len(rust['constants'])} constants, {services} services: "
          f"{'ok' if not problems else str(len(problems)) + ' mismatches'}")
    return 1 if problems or services == 0 else 0


if __name__ == "__main__":
    sys.exit(main())
