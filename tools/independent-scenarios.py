#!/usr/bin/env python3
"""A second scenario generator, written apart from formica's own.

`formica bench --safety` flies scenarios from `orchestrator/src/generate.rs`;
a filter tuned on one generator can pass it and fail the next. This one was
written separately from the key reference, the way a new user would: other
formation builders (a wedge whose robots all follow the master, a line
abreast off the master), other obstacles (stars, C and T shapes, circles up
to 0.45 m, boxes up to 0.8 m), robot radii 0.16-0.25 m, the key defaults
left out half the time (max speed 0.3 m/s for all, a UGV stopping to turn,
start heading 0), obstacles 1 m either side of the course, overlapping ones
included. A draw `formica run` refuses (exit 2: a final slot on an obstacle)
is counted and skipped, not redrawn.

    tools/independent-scenarios.py FIRST LAST DIR            # write DIR/s<seed>.toml
    tools/independent-scenarios.py FIRST LAST DIR --fly BIN  # and fly each in-process

Flying prints one line per scenario and a summary: clean, refused, each
failure, and the minimum clearance and separation over the clean ones.
"""
import argparse
import json
import math
import os
import random
import subprocess
import sys
import tempfile


def rot(h, v):
    """Rotate body-frame vector v into the world by heading h."""
    c, s = math.cos(h), math.sin(h)
    return (c*v[0]-s*v[1], s*v[0]+c*v[1])

def fmt(p): return f"[{p[0]:.3f}, {p[1]:.3f}]"

def formation(shape, n, s):
    """Leaders and body-frame offsets of n robots at spacing s."""
    lead, off = [None]*n, [(0.0,0.0)]*n
    if shape == "abreast":
        for i in range(1,n):
            side = 1 if i%2 else -1
            lead[i] = max(i-2,0); off[i] = (0.0, side*s)
    elif shape == "v":
        a = s/math.sqrt(2)
        for i in range(1,n):
            side = 1 if i%2 else -1
            lead[i] = max(i-2,0); off[i] = (-a, side*a)
    elif shape == "wedge":  # all follow master directly, arms
        for i in range(1,n):
            side = 1 if i%2 else -1
            k = (i+1)//2
            lead[i] = 0; off[i] = (-k*s*0.8, side*k*s*0.6)
    elif shape == "column":
        for i in range(1,n):
            lead[i] = i-1; off[i] = (-s, 0.0)
    elif shape == "line-master":  # abreast, all following master
        for i in range(1,n):
            side = 1 if i%2 else -1
            k = (i+1)//2
            lead[i] = 0; off[i] = (0.0, side*k*s)
    return lead, off

def positions(lead, off):
    """Each robot's body-frame position: its offsets summed up the tree."""
    out = []
    for i in range(len(lead)):
        p = [0.0,0.0]; a = i
        while lead[a] is not None:
            p[0] += off[a][0]; p[1] += off[a][1]; a = lead[a]
        out.append(tuple(p))
    return out

def obstacle(r, at):
    """One [[obstacles]] body centred near `at`: circle, box, star or C/bar/T/L."""
    k = r.randrange(4)
    if k == 0:
        return f"circle = {{ center_m = {fmt(at)}, radius_m = {r.uniform(0.1,0.45):.3f} }}\n"
    if k == 1:
        return f"box = {{ center_m = {fmt(at)}, size_m = {fmt((r.uniform(0.15,0.8), r.uniform(0.15,0.8)))}, rotation_rad = {r.uniform(-3.1,3.1):.3f} }}\n"
    # non-convex: star, C, T, or random L
    t = r.uniform(-math.pi, math.pi)
    sz = r.uniform(0.4, 1.0)
    if k == 2:
        npts = r.choice([5,6,7])
        pts = []
        for j in range(2*npts):
            rad = (0.5 if j%2==0 else 0.22)*sz
            a = j*math.pi/npts
            pts.append((rad*math.cos(a), rad*math.sin(a)))
    else:
        shapes = [
          [(-0.5,-0.5),(0.5,-0.5),(0.5,-0.3),(-0.3,-0.3),(-0.3,0.3),(0.5,0.3),(0.5,0.5),(-0.5,0.5)],  # C
          [(-0.5,0.2),(0.5,0.2),(0.5,0.5),(-0.5,0.5)],  # a bar off its centre
          [(-0.5,0.5),(-0.5,0.2),(-0.1,0.2),(-0.1,-0.5),(0.1,-0.5),(0.1,0.2),(0.5,0.2),(0.5,0.5)],  # T
          [(-0.5,-0.5),(0.5,-0.5),(0.5,-0.25),(-0.25,-0.25),(-0.25,0.5),(-0.5,0.5)],  # L
        ]
        pts = [(x*sz,y*sz) for x,y in r.choice(shapes)]
    pts = [rot(t,p) for p in pts]
    return "polygon_m = [" + ", ".join(fmt((at[0]+p[0], at[1]+p[1])) for p in pts) + "]\n"

def gen(seed):
    """The scenario text of one seed."""
    r = random.Random(seed*7919+13)
    shape = r.choice(["abreast","v","wedge","column","line-master"])
    n = r.randint(3,7)
    s = r.uniform(0.55, 1.1)
    rad = r.choice([None, 0.16, 0.2, 0.25])
    h = r.uniform(-math.pi, math.pi)
    dist = r.uniform(7,10)
    start = (r.uniform(-3,3), r.uniform(-3,3))
    fwd = rot(h,(1,0))
    goal = (start[0]+dist*fwd[0], start[1]+dist*fwd[1])
    speeds = r.choice(["default","paper","fast"])
    yaw0 = r.choice(["heading","zero"])
    stop_to_turn = r.choice([None, False])
    kinds = r.choice(["ugv","uav","mixed"])
    lead, off = formation(shape, n, s)
    pos = positions(lead, off)
    t = [f'name = "indep-{seed}"', 'dt_s = 0.01', f'duration_s = {1.6*dist/0.2+40:.0f}', f'seed = {seed}']
    t.append("edges = [" + ", ".join(f"[{lead[i]}, {i}]" for i in range(1,n)) + "]")
    for i in range(n):
        kind = kinds if kinds != "mixed" else r.choice(["ugv","uav"])
        p = rot(h, pos[i])
        t.append(f"\n[[agents]]\nid = {i}\nkind = \"{kind}\"\nstart_m = {fmt((start[0]+p[0], start[1]+p[1]))}")
        if yaw0 == "heading": t.append(f"start_yaw_rad = {h:.3f}")
        if rad: t.append(f"radius_m = {rad}")
        if speeds == "paper":
            t.append(f"max_speed_mps = {0.2 if i==0 else 0.6}")
        elif speeds == "fast":
            t.append(f"max_speed_mps = {0.4 if i==0 else 0.8}")
        if i > 0:
            t.append(f"offset_m = {fmt(rot(h, off[i]))}")
    if stop_to_turn is not None:
        t.append(f"\n[yaw]\nstop_to_turn = {str(stop_to_turn).lower()}")
    t.append(f"\n[goal]\nposition_m = {fmt(goal)}")
    if r.random() < 0.5:
        t.append('\n[sensing]\nfov = "disc"')
    cnt = r.randint(1,3)
    for _ in range(cnt):
        along = r.uniform(2.0, dist-1.8)
        across = r.uniform(-1.0, 1.0)
        w = rot(h,(along, across))
        t.append("\n[[obstacles]]\n" + obstacle(r, (start[0]+w[0], start[1]+w[1])))
    return "\n".join(t) + "\n"



def fly(binary, path):
    """Fly one scenario in-process: (exit code, metrics or None, last line)."""
    with tempfile.TemporaryDirectory(prefix="formica-indep-") as out:
        p = subprocess.run(
            [binary, "run", path, "--in-process", "--out", out, "--force"],
            capture_output=True, text=True, timeout=900,
        )
        lines = (p.stdout + p.stderr).strip().splitlines()
        metrics = None
        try:
            with open(os.path.join(out, "metrics.json")) as f:
                metrics = json.load(f)
        except (OSError, ValueError):
            pass
        return p.returncode, metrics, lines[-1] if lines else ""


def main():
    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("first", type=int)
    a.add_argument("last", type=int, help="one past the last seed")
    a.add_argument("dir")
    a.add_argument("--fly", metavar="BIN", help="the formica binary to fly them with")
    args = a.parse_args()
    if args.first < 0 or args.last < args.first:
        sys.exit("independent-scenarios: seeds: want 0 <= FIRST <= LAST")
    os.makedirs(args.dir, exist_ok=True)
    clean, refused, failed, clearance, separation = 0, 0, [], [], []
    for seed in range(args.first, args.last):
        path = os.path.join(args.dir, f"s{seed}.toml")
        with open(path, "w") as f:
            f.write(gen(seed))
        if not args.fly:
            continue
        code, m, last = fly(args.fly, path)
        if code == 2:
            refused += 1
            print(f"s{seed}: refused: {last}")
            continue
        s = (m or {}).get("safety", {})
        if code == 0:
            clean += 1
            clearance.append(s.get("min_clearance_m", math.inf))
            separation.append(s.get("min_separation_m", math.inf))
            print(f"s{seed}: clean")
        else:
            failed.append(seed)
            print(f"s{seed}: exit {code}: {last} (clearance {s.get('min_clearance_m')}, "
                  f"separation {s.get('min_separation_m')})")
    if args.fly:
        flown = args.last - args.first - refused
        print(f"independent: {clean} of {flown} clean ({refused} refused by validation); "
              f"failed: {failed}")
        for name, xs in (("clearance", clearance), ("separation", separation)):
            xs = sorted(x for x in xs if math.isfinite(x))
            if xs:
                q = lambda p: xs[min(len(xs) - 1, int(p * len(xs)))]
                print(f"  min {name} (m): min {xs[0]:.3f}, p10 {q(0.1):.3f}, median {q(0.5):.3f}")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
