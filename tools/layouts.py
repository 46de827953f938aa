"""Generated obstacle layouts of the kinds issue 15 names (a U-shaped bay at any angle, an L-shaped
wall, an island chain, a channel entered at an angle), each placed across a swarm's way to one
waypoint, built on a base scenario (its hull, limits, gains and law): the check that routes
work for the class of problem and not for one file.

    python tools/layouts.py --base scenarios/u_bay.toml --count 12 --seeds 1-3            # realistic law
    python tools/layouts.py --base scenarios/u_bay.toml --count 12 --seeds 1-3 --unlimited

Prints one JSON line per (layout, seed) and a last line with the ones that broke r_r or r_o or
did not reach the waypoint; exit 1 if any did. The layouts are drawn from ``--layout-seed``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tools.sweep import one, seeds, variant

KINDS = ("bay", "ell", "chain", "channel")


def _place(points: np.ndarray, angle: float, at: np.ndarray) -> list[list[float]]:
    """Points of a shape drawn with the swarm's way along +x, turned by ``angle`` and moved to ``at``."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return [[round(float(x), 3), round(float(y), 3)] for x, y in points @ rot.T + at]


def layout(kind: str, rng: np.random.Generator) -> tuple[list[dict[str, Any]], float, float]:
    """(obstacles, the goal's distance along the way [m], the way's extra lateral offset [m]) for
    a layout drawn in the frame where the swarm starts at the origin and heads along +x."""
    if kind == "bay":  # a U opening towards the swarm, its mouth 50-70 m ahead, maybe askew
        depth, half, wall = rng.uniform(30, 50), rng.uniform(18, 30), rng.uniform(5, 9)
        x0 = rng.uniform(50, 70)
        pts = np.array(
            [
                [0, half],
                [depth, half],
                [depth, -half],
                [0, -half],
                [0, -half - wall],
                [depth + wall, -half - wall],
                [depth + wall, half + wall],
                [0, half + wall],
            ]
        ) + [x0, 0]
        skew = rng.uniform(-0.5, 0.5)
        obs = [{"id": "bay", "kind": "polygon", "points": _place(pts - [x0 + depth / 2, 0], skew, np.array([x0 + depth / 2, 0]))}]
        return obs, x0 + depth + wall + rng.uniform(25, 45), rng.uniform(-10, 10)
    if kind == "ell":  # an L: a wall across the way with a return along it
        x0, span, ret, wall = rng.uniform(50, 70), rng.uniform(40, 70), rng.uniform(20, 40), rng.uniform(5, 8)
        side = rng.choice([-1.0, 1.0])
        lo = -span / 2 + rng.uniform(-10, 10)
        pts = np.array(
            [[x0, lo], [x0 + wall, lo], [x0 + wall, lo + span], [x0 - ret, lo + span], [x0 - ret, lo + span - wall], [x0, lo + span - wall]]
        )
        pts[:, 1] *= side
        if side < 0:
            pts = pts[::-1]
        return [{"id": "ell", "kind": "polygon", "points": _place(pts, 0.0, np.zeros(2))}], x0 + rng.uniform(30, 50), 0.0
    if kind == "chain":  # islets across the way with gaps narrower than the swarm
        k = int(rng.integers(3, 6))
        x0, gap = rng.uniform(50, 80), rng.uniform(14, 22)
        ys = (np.arange(k) - (k - 1) / 2) * gap + rng.uniform(-5, 5)
        obs = [
            {
                "id": f"islet-{i + 1}",
                "kind": "circle",
                "x": round(float(x0 + rng.uniform(-6, 6)), 3),
                "y": round(float(y), 3),
                "radius": round(float(rng.uniform(2, 5)), 3),
            }
            for i, y in enumerate(ys)
        ]
        return obs, x0 + rng.uniform(30, 60), rng.uniform(-10, 10)
    # a channel between two banks, 40-55 m wide, entered at an angle; the goal beyond its far end
    width, length = rng.uniform(40, 55), rng.uniform(40, 70)
    angle = rng.uniform(0.4, 0.8) * rng.choice([-1.0, 1.0])
    x0 = rng.uniform(60, 80)
    bank = np.array([[0, 0], [length, 0], [length, 40], [0, 40]], dtype=float)
    east = _place(bank + [0, width / 2], angle, np.array([x0, 0.0]))  # x north, y east: +y is east
    west = _place(bank * [1, -1] + [0, -width / 2], angle, np.array([x0, 0.0]))
    west = west[::-1]
    end = np.array([x0, 0.0]) + (length + rng.uniform(20, 35)) * np.array([math.cos(angle), math.sin(angle)])
    obs = [{"id": "east-bank", "kind": "polygon", "points": east}, {"id": "west-bank", "kind": "polygon", "points": west}]
    return obs, float(end[0]), float(end[1])


def scenario(base: dict[str, Any], kind: str, rng: np.random.Generator, r_o: float = 5.0, R_o: float = 10.0) -> dict[str, Any]:
    data = json.loads(json.dumps(base))
    obs, gx, gy = layout(kind, rng)
    for o in obs:
        o.update({"R_o": R_o, "r_o": r_o})
        if o["kind"] == "polygon":
            o["distance"] = "exact"
    data["obstacles"] = obs
    # The swarm starts as the base scenario's, moved so that its centroid is at the origin.
    ves = data["vessels"]
    cx = sum(v["x"] for v in ves) / len(ves)
    cy = sum(v["y"] for v in ves) / len(ves)
    for v in ves:
        v["x"], v["y"] = round(v["x"] - cx, 3), round(v["y"] - cy, 3)
    data["orders"] = {
        "kind": "waypoints",
        "points": [{"t": 0.0, "x": round(gx, 3), "y": round(gy, 3)}],
        "sigma": data["orders"]["sigma"][:1],
    }
    data["scenario"]["name"] = f"generated-{kind}"
    return data


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="scenarios/u_bay.toml")
    ap.add_argument("--count", type=int, default=8, help="layouts, cycling through the kinds")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--layout-seed", type=int, default=2026)
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--unlimited", action="store_true", help="no actuator limits: the default law")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--dump", default=None, help="write each layout's scenario as JSON into this folder")
    args = ap.parse_args()
    with open(args.base, "rb") as fh:
        base = variant(tomllib.load(fh), args.unlimited, [])
    if args.duration is not None:
        base["scenario"]["duration_s"] = args.duration
    rng = np.random.default_rng(args.layout_seed)
    kinds = args.kinds.split(",")
    jobs, names = [], []
    for i in range(args.count):
        kind = kinds[i % len(kinds)]
        data = scenario(base, kind, rng)
        if args.dump:
            Path(args.dump).mkdir(parents=True, exist_ok=True)
            (Path(args.dump) / f"{i:02d}-{kind}.json").write_text(json.dumps(data, indent=1))
        for s in seeds(args.seeds):
            jobs.append((data, f"<generated {i} {kind}>", s))
            names.append(f"{i:02d}-{kind}")
    bad = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for name, row in zip(names, pool.map(one, jobs)):
            row = {"layout": name} | row
            print(json.dumps(row), flush=True)
            if row["pair_violations"] or row["obstacle_violations"] or row["waypoints_reached"] < row["waypoints"]:
                why = sorted({r for reasons in row.get("missed_because", {}).values() for r in reasons})
                bad.append(f"{name}/seed {row['seed']}" + (f" (missed: {', '.join(why)})" if why else ""))
    print(json.dumps({"runs": len(jobs), "unlimited": args.unlimited, "failed": bad}))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
