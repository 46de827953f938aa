"""Real-time factor of the in-process engine (fleet_gcs.engine.simulate).

Each scenario is simulated ``--repeats`` times (runs interleaved across scenarios); the real-time
factor is sim time / wall time, with the wall time that ``simulate`` returns (the stepping loop
only: scenario loading and plant construction are excluded).

Usage: .venv/bin/python bench/bench_engine.py [--repeats K] [--scenario NAME ...]
Prints one JSON document to stdout.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from typing import Any

import _util

_util.ensure_project_importable()

from fleet_gcs.engine import simulate  # noqa: E402
from fleet_gcs.scenario import load_scenario  # noqa: E402

SCENARIOS = ("paper_sim2", "paper_sim1")


def run(scenarios: tuple[str, ...] = SCENARIOS, *, repeats: int = 3) -> dict[str, Any]:
    loaded = {name: load_scenario(_util.SCENARIOS / f"{name}.toml") for name in scenarios}
    walls: dict[str, list[float]] = {name: [] for name in scenarios}
    sim_time: dict[str, float] = {}
    for _ in range(repeats):
        for name, scn in loaded.items():
            rec, wall = simulate(scn)
            walls[name].append(wall)
            sim_time[name] = float(rec["t"][-1])
    rows = []
    for name, scn in loaded.items():
        w = walls[name]
        ticks = scn.ticks + 1  # simulate runs ticks 0…K
        best, med = min(w), statistics.median(w)
        rows.append(
            {
                "scenario": name,
                "vessels": len(scn.vessels),
                "obstacles": len(scn.obstacles),
                "sim_time_s": sim_time[name],
                "control_ticks": ticks,
                "control_rate_hz": scn.timing.control_rate_hz,
                "rk4_steps_per_tick": scn.timing.substeps,
                "wall_s": w,
                "wall_min_s": best,
                "wall_median_s": med,
                "rtf_best": sim_time[name] / best,
                "rtf_median": sim_time[name] / med,
                "wall_per_tick_us_best": best / ticks * 1e6,
            }
        )
    return {
        "benchmark": "engine",
        "what": "real-time factor (sim time / wall time) of fleet_gcs.engine.simulate",
        "method": {
            "wall_time": "as returned by simulate (time.perf_counter around the stepping loop)",
            "repeats": repeats,
            "interleaved_repeats": True,
        },
        "results": rows,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per scenario (default 3)")
    ap.add_argument("--scenario", action="append", help=f"scenario name under scenarios/ (default: {', '.join(SCENARIOS)})")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    json.dump(run(tuple(args.scenario) if args.scenario else SCENARIOS, repeats=args.repeats), sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
