"""Generated channels of the kinds issue 31 names (straight, a 90° bend, an S-bend), of given
widths, for swarms of given sizes, each built on a base scenario (its hull, limits, gains and law):
the swarm starts in front of the channel's mouth, and its waypoints lie at each bend of the
channel (the middle of a straight one) and beyond its far end: the route must take the channel.

    python tools/channels.py --widths 40,30,20 --vessels 6,12 --seeds 1-5          # realistic law
    python tools/channels.py --kinds bend --widths 20 --vessels 12 --dump /tmp/ch   # keep the scenarios

Prints one JSON line per (kind, width, vessels, seed): the scorecard's safety counts, the
waypoints reached (and why one was missed), and the time in passages (the water narrower than
the formation, ``passages`` of summary.json). A last line lists the runs that broke r_r or r_o or
missed the waypoint; exit 1 if any did.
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

from fleet_gcs import engine
from fleet_gcs.summary import summarize
from model.scenario import parse_scenario
from tools.sweep import KEYS, seeds, variant

KINDS = ("straight", "bend", "s-bend")
LEG_M = 90.0  # each straight stretch of a channel's centre line [m]
BANK_M = 25.0  # how far each bank reaches back from the water [m]
MOUTH_M = 45.0  # the swarm's centroid starts this far in front of the mouth [m] ...
BEYOND_M = 35.0  # ... and its waypoint lies this far beyond the far end
SPACING_M = 8.0  # the starting grid's spacing [m]


def centre_line(kind: str) -> np.ndarray:
    """The channel's centre line from its mouth at the origin, heading along +x."""
    if kind == "straight":
        return np.array([[0.0, 0.0], [2 * LEG_M, 0.0]])
    if kind == "bend":  # a 90° turn to the left
        return np.array([[0.0, 0.0], [LEG_M, 0.0], [LEG_M, LEG_M]])
    if kind == "s-bend":  # left 90°, then right 90°
        return np.array([[0.0, 0.0], [LEG_M, 0.0], [LEG_M, LEG_M], [2 * LEG_M, LEG_M]])
    raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")


def _offset(line: np.ndarray, d: float) -> np.ndarray:
    """The polyline moved ``d`` to its left (negative: right), with mitred corners."""
    seg = np.diff(line, axis=0)
    normal = np.stack([-seg[:, 1], seg[:, 0]], axis=1) / np.hypot(seg[:, 0], seg[:, 1])[:, None]
    out = [line[0] + d * normal[0]]
    for i in range(1, len(line) - 1):
        n = normal[i - 1] + normal[i]
        n = n / np.hypot(*n)
        out.append(line[i] + d * n / float(n @ normal[i]))  # the miter: distance d from both segments
    out.append(line[-1] + d * normal[-1])
    return np.array(out)


def banks(kind: str, width: float) -> list[list[list[float]]]:
    """The two banks as polygons: the water between them is ``width`` wide all along."""
    line = centre_line(kind)
    out = []
    for side in (1.0, -1.0):
        inner, outer = _offset(line, side * 0.5 * width), _offset(line, side * (0.5 * width + BANK_M))
        pts = np.vstack([inner, outer[::-1]])
        if side < 0:
            pts = pts[::-1]
        out.append([[round(float(x), 3), round(float(y), 3)] for x, y in pts])
    return out


def scenario(base: dict[str, Any], kind: str, width: float, vessels: int, r_o: float, R_o: float) -> dict[str, Any]:
    data = json.loads(json.dumps(base))
    line = centre_line(kind)
    data["obstacles"] = [
        {"id": f"bank-{i + 1}", "kind": "polygon", "distance": "exact", "points": pts, "R_o": R_o, "r_o": r_o}
        for i, pts in enumerate(banks(kind, width))
    ]
    cols = math.ceil(math.sqrt(vessels))
    rows = math.ceil(vessels / cols)
    ves = []
    for k in range(vessels):
        r, c = divmod(k, cols)
        x = -MOUTH_M + (r - (rows - 1) / 2) * SPACING_M
        y = (c - (cols - 1) / 2) * SPACING_M
        ves.append({"id": k + 1, "x": round(x, 3), "y": round(y, 3), "psi": 0.0})
    data["vessels"] = ves
    # The route must take the channel: a waypoint at each of its bends (the middle of a straight
    # one), and the last beyond its far end.
    end, way = line[-1], line[-1] - line[-2]
    inside = line[1:-1] if len(line) > 2 else 0.5 * (line[:1] + line[1:])
    goals = [*inside, end + BEYOND_M * way / np.hypot(*way)]
    data["orders"] = {
        "kind": "waypoints",
        "points": [{"t": 10.0 * k, "x": round(float(g[0]), 3), "y": round(float(g[1]), 3)} for k, g in enumerate(goals)],
        "sigma": data["orders"]["sigma"][:1],
    }
    data["scenario"]["name"] = f"channel-{kind}-{width:g}m-{vessels}"
    return data


def one(job: tuple[dict[str, Any], str, int]) -> dict[str, Any]:
    data, name, seed = job
    data = json.loads(json.dumps(data))
    data["scenario"]["seed"] = seed
    scn = parse_scenario(data, path=f"<{name}>")
    traj, wall = engine.simulate(scn)
    s = summarize(scn, traj, engine="inprocess", seed=seed, wall_time_s=wall)
    row: dict[str, Any] = {"channel": name, "seed": seed} | {k: s.get(k) for k in KEYS}
    row["waypoints"] = len(s["waypoints"])
    row["passage_s"] = s["passage_s"]
    row["narrowest_m"] = min((p["narrowest_m"] for p in s["passages"]), default=None)
    row["passage_pair_violations"] = sum(p["pair_violations"] for p in s["passages"])
    missed = sorted({r for w in s["waypoints"] for r in (w["missed_because"] or [])})
    if missed:
        row["missed_because"] = missed
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="scenarios/realistic_sim2.toml")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--widths", default="40,30,20", help="water between the banks [m], e.g. 40,30,20")
    ap.add_argument("--vessels", default="6", help="swarm sizes, e.g. 6,12")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--r-o", type=float, default=3.0, help="the banks' r_o [m]")
    ap.add_argument("--R-o", type=float, default=8.0, help="the banks' R_o [m]")
    ap.add_argument("--unlimited", action="store_true", help="no actuator limits: the default law")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--dump", default=None, help="write each channel's scenario as JSON into this folder")
    args = ap.parse_args()
    kinds = [k for k in args.kinds.split(",") if k]
    bad_kind = [k for k in kinds if k not in KINDS]
    if bad_kind:
        ap.error(f"--kinds: unknown {', '.join(bad_kind)} (known: {', '.join(KINDS)})")
    try:
        widths = [float(w) for w in args.widths.split(",")]
        sizes = [int(v) for v in args.vessels.split(",")]
    except ValueError as exc:
        ap.error(f"--widths and --vessels take comma-separated numbers: {exc}")
    if any(not (math.isfinite(w) and w > 0) for w in widths) or any(v < 1 for v in sizes):
        ap.error("--widths must be > 0 and --vessels at least 1")
    with open(args.base, "rb") as fh:
        base = variant(tomllib.load(fh), args.unlimited, [])
    base["scenario"]["duration_s"] = args.duration
    jobs = []
    for kind in kinds:
        for width in widths:
            for n in sizes:
                data = scenario(base, kind, width, n, args.r_o, args.R_o)
                name = f"{kind}/{width:g}m/{n}"
                if args.dump:
                    Path(args.dump).mkdir(parents=True, exist_ok=True)
                    (Path(args.dump) / f"{kind}-{width:g}m-{n}.json").write_text(json.dumps(data, indent=1))
                jobs += [(data, name, s) for s in seeds(args.seeds)]
    bad = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for row in pool.map(one, jobs):
            print(json.dumps(row), flush=True)
            if row["pair_violations"] or row["obstacle_violations"] or row["waypoints_reached"] < row["waypoints"]:
                why = f" (missed: {', '.join(row['missed_because'])})" if row.get("missed_because") else ""
                bad.append(f"{row['channel']}/seed {row['seed']}{why}")
    print(json.dumps({"runs": len(jobs), "unlimited": args.unlimited, "failed": bad}))
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
