"""A scenario over many seeds, in process and in parallel, with the scorecard's counts per seed
as JSON: the check behind "reached, 0 violations, seeds 1-10" claims.

    python tools/sweep.py scenarios/u_bay.toml --seeds 1-10
    python tools/sweep.py scenarios/u_bay.toml --seeds 1-10 --unlimited   # no actuator limits: the default law

``--unlimited`` drops the scenario's [actuators] and [realistic] tables and runs the default
(paper) law; ``--set law.routes=false`` and the like change one value of the file before it is
read (TOML syntax for the value).
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fleet_gcs import engine
from fleet_gcs.summary import summarize
from model.scenario import parse_scenario

KEYS = (
    "min_pair_distance_m",
    "pair_violations",
    "min_obstacle_clearance_m",
    "obstacle_violations",
    "contact_violations",
    "waypoints_reached",
    "stalled_s",
)


def seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def variant(data: dict[str, Any], unlimited: bool, sets: list[str]) -> dict[str, Any]:
    data = json.loads(json.dumps(data))
    if unlimited:
        data.pop("actuators", None)
        data.pop("realistic", None)
        data.setdefault("law", {})["preset"] = "default"
    for item in sets:
        key, _, value = item.partition("=")
        *tables, name = key.split(".")
        table = data
        for t in tables:
            table = table.setdefault(t, {})
        table[name] = tomllib.loads(f"v = {value}")["v"]
    return data


def one(job: tuple[dict[str, Any], str, int]) -> dict[str, Any]:
    data, path, seed = job
    data = json.loads(json.dumps(data))
    data["scenario"]["seed"] = seed
    scn = parse_scenario(data, path=path)
    traj, wall = engine.simulate(scn)
    s = summarize(scn, traj, engine="inprocess", seed=seed, wall_time_s=wall)
    row = {"seed": seed} | {k: s.get(k) for k in KEYS}
    row["waypoints"] = len(s["waypoints"])
    missed = {f"{k}": w["missed_because"] for k, w in enumerate(s["waypoints"]) if w["missed_because"]}
    if missed:  # why, per waypoint index (the scorecard's waypoints[].missed_because)
        row["missed_because"] = missed
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--seeds", default="1-10", help="e.g. 1-10 or 1,4,7")
    ap.add_argument("--unlimited", action="store_true", help="no actuator limits: the default law")
    ap.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    with open(args.scenario, "rb") as fh:
        data = variant(tomllib.load(fh), args.unlimited, args.set)
    jobs = [(data, args.scenario, s) for s in seeds(args.seeds)]
    rows = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for row in pool.map(one, jobs):
            rows.append(row)
            print(json.dumps(row), flush=True)
    bad = [r["seed"] for r in rows if r["pair_violations"] or r["obstacle_violations"] or r["contact_violations"]]
    short = [r["seed"] for r in rows if r["waypoints_reached"] < r["waypoints"]]
    print(
        json.dumps(
            {
                "scenario": args.scenario,
                "unlimited": args.unlimited,
                "set": args.set,
                "seeds": len(rows),
                "with_violations": bad,
                "not_all_reached": short,
            }
        )
    )
    return 0 if not (bad or short) else 1


if __name__ == "__main__":
    raise SystemExit(main())
