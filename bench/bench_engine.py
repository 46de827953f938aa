"""Real-time factor of the in-process engine (fleet_gcs.engine.simulate).

Each scenario is simulated ``--repeats`` times (runs interleaved across scenarios); the real-time
factor is sim time / wall time, with the wall time that ``simulate`` returns (the stepping loop
only: scenario loading and plant construction are excluded).

Besides the files under scenarios/, large swarms (``swarm_<n>``, issue 6: 1000 vessels at >= 1×
real time) are built here, not written to scenarios/: paper_sim2's hull, gains, disturbances,
safe distances and timing, n vessels on a square grid ``SWARM_SPACING_M`` apart (well above
R_r, so a valid swarm), no obstacles, and one waypoint ``SWARM_WAYPOINT_OFFSET_M`` ahead of the
centroid with σ_d the grid's own σ (the swarm travels without contracting), for
``SWARM_DURATION_S`` of sim time. Vessel ids are 1…n: only the disturbance streams use them in
process (MAVLink's 1…250 limit applies to `fleet-gcs up`, not here). ``realistic_swarm_<n>`` is
the same swarm on realistic_sim2's hull, actuator limits and realistic law (issue 30: 1000
vessels of the realistic law at >= 1×).

A scenario named ``NAME@PRESET`` is NAME with its law preset switched: ``realistic_sim2@default``
is the paper's law on the realistic scenario, and ``realistic_speed_vs_paper_law`` the realistic
law's speed as a share of it, from the best walls of this run (issue 30 asks for >= 0.8).

Usage: .venv/bin/python bench/bench_engine.py [--repeats K] [--scenario NAME[@PRESET] ...] [--swarm N ...] [--realistic-swarm N ...]
Prints one JSON document to stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from dataclasses import replace
from typing import Any

import _util
import numpy as np

_util.ensure_project_importable()

from fleet_gcs.engine import simulate  # noqa: E402
from model.orders import Orders  # noqa: E402
from model.params import LawOptions  # noqa: E402
from model.scenario import Scenario, VesselInit, load_scenario  # noqa: E402
from vessel_agent.law.flocking import swarm_stats  # noqa: E402
from vessel_agent.law.potentials import neighbour_candidates  # noqa: E402

# ``NAME@PRESET``: the scenario with its law switched to that preset (``realistic_sim2@default``:
# the paper's law on the realistic scenario, the yardstick of the realistic law's speed, issue 30).
SCENARIOS = ("paper_sim2", "paper_sim1", "realistic_sim2", "realistic_sim2@default")
SWARMS = (200, 1000)
SWARM_BASE = "paper_sim2"
# ``realistic_swarm_<n>``: the same swarms on realistic_sim2's hull, limits and law.
REALISTIC_SWARMS = (1000,)
REALISTIC_SWARM_BASE = "realistic_sim2"
SWARM_SPACING_M = 15.0  # 2.5 × R_r of paper_sim2
SWARM_SPEED_MS = 2.0
SWARM_WAYPOINT_OFFSET_M = (150.0, 50.0)
SWARM_DURATION_S = 6.0


def load_named(name: str) -> Scenario:
    """A scenario under scenarios/, or ``NAME@PRESET``: that scenario with its law preset switched."""
    file, _, preset = name.partition("@")
    scn = load_scenario(_util.SCENARIOS / f"{file}.toml")
    return replace(scn, options=LawOptions.preset(preset), law_preset=preset) if preset else scn


def swarm_scenario(n: int, base_name: str = SWARM_BASE) -> Scenario:
    """A valid n-vessel swarm travelling to a waypoint (see the module docstring)."""
    base = load_scenario(_util.SCENARIOS / f"{base_name}.toml")
    side = math.ceil(math.sqrt(n))
    ij = np.array([(i, j) for i in range(side) for j in range(side)][:n], dtype=float)
    pos = (ij - ij.mean(axis=0)) * SWARM_SPACING_M
    if SWARM_SPACING_M <= base.safe.R_r:  # the loader's rule for initial positions
        raise ValueError(f"swarm grid spacing {SWARM_SPACING_M} m must exceed R_r = {base.safe.R_r} m")
    centroid, sigma = swarm_stats(pos)
    target = (float(centroid[0] + SWARM_WAYPOINT_OFFSET_M[0]), float(centroid[1] + SWARM_WAYPOINT_OFFSET_M[1]))
    heading = math.atan2(SWARM_WAYPOINT_OFFSET_M[1], SWARM_WAYPOINT_OFFSET_M[0])
    vessels = tuple(VesselInit(id=k + 1, state=(float(x), float(y), heading, SWARM_SPEED_MS, 0.0, 0.0)) for k, (x, y) in enumerate(pos))
    orders = Orders(kind="waypoints", times=(0.0,), points=(target,), sigma_times=(0.0,), sigma_values=(sigma,))
    return replace(
        base,
        name=f"swarm_{n}" if base_name == SWARM_BASE else f"{base.law_preset}_swarm_{n}",
        description=f"{n} vessels on a {SWARM_SPACING_M:g} m grid to one waypoint, {base_name}'s hull and law (built by bench_engine.py)",
        path="<bench_engine.swarm_scenario>",
        duration_s=SWARM_DURATION_S,
        vessels=vessels,
        orders=orders,
        obstacles=(),
    )


def run(
    scenarios: tuple[str, ...] = SCENARIOS,
    *,
    repeats: int = 3,
    swarms: tuple[int, ...] = SWARMS,
    realistic_swarms: tuple[int, ...] = REALISTIC_SWARMS,
) -> dict[str, Any]:
    loaded = {name: load_named(name) for name in scenarios}
    loaded.update({f"swarm_{n}": swarm_scenario(n) for n in swarms})
    for n in realistic_swarms:
        scn = swarm_scenario(n, REALISTIC_SWARM_BASE)
        loaded[scn.name] = scn
    walls: dict[str, list[float]] = {name: [] for name in loaded}
    sim_time: dict[str, float] = {}
    rec_of: dict[str, dict[str, np.ndarray]] = {}
    for _ in range(repeats):
        for name, scn in loaded.items():
            rec, wall = simulate(scn)
            walls[name].append(wall)
            sim_time[name] = float(rec["t"][-1])
            rec_of[name] = {"state": rec["state"][::10]}  # every 10th tick, for the safety check
    rows = []
    for name, scn in loaded.items():
        w = walls[name]
        ticks = scn.ticks + 1  # simulate runs ticks 0…K
        best, med = min(w), statistics.median(w)
        rows.append(
            {
                "scenario": name,
                "law_preset": scn.law_preset,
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
                "wall_per_tick_per_vessel_us_best": best / ticks / len(scn.vessels) * 1e6,
                "built_in_bench": name not in scenarios,
                "pair_violations": _pair_violations(rec_of[name], scn.safe.r_r),
            }
        )
    # The realistic law's speed against the paper's on the same scenario, in this run (best walls).
    best = {r["scenario"]: r["wall_min_s"] for r in rows}
    twins = {
        name: best[f"{name}@default"] / best[name]
        for name in best
        if "@" not in name and f"{name}@default" in best and loaded[name].options.envelope
    }
    return {
        "benchmark": "engine",
        "realistic_speed_vs_paper_law": twins,
        "what": "real-time factor (sim time / wall time) of fleet_gcs.engine.simulate",
        "method": {
            "wall_time": "as returned by simulate (time.perf_counter around the stepping loop)",
            "repeats": repeats,
            "interleaved_repeats": True,
        },
        "swarm_setup": {
            "base": SWARM_BASE,
            "spacing_m": SWARM_SPACING_M,
            "speed_ms": SWARM_SPEED_MS,
            "waypoint": "centroid + (%g, %g) m, sigma_d = the grid's sigma" % SWARM_WAYPOINT_OFFSET_M,
            "duration_s": SWARM_DURATION_S,
            "obstacles": 0,
        },
        "results": rows,
    }


def _pair_violations(rec: dict[str, np.ndarray], r_r: float) -> int:
    """Vessel pairs closer than r_r, summed over the sampled ticks: a sanity check that the run
    stayed a swarm rather than a pile-up (pairs found with the law's own neighbour grid)."""
    count = 0
    for pos in rec["state"][:, :, :2]:
        pos = pos[np.isfinite(pos).all(axis=1)]  # a diverged vessel is not a pair
        rows, cols = neighbour_candidates(pos, np.arange(pos.shape[0]), r_r)
        d = np.hypot(*(pos[rows] - pos[cols]).T)
        count += int(np.count_nonzero(d < r_r)) // 2  # each pair is found from both ends
    return count


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="runs per scenario (default 3)")
    ap.add_argument(
        "--realistic-swarm",
        action="append",
        type=int,
        metavar="N",
        help=f"a built-in N-vessel swarm of the realistic law (default: {', '.join(map(str, REALISTIC_SWARMS))}; 0 for none)",
    )
    ap.add_argument("--scenario", action="append", help=f"scenario name under scenarios/, or NAME@PRESET (default: {', '.join(SCENARIOS)})")
    ap.add_argument(
        "--swarm",
        action="append",
        type=int,
        metavar="N",
        help=f"a built-in N-vessel swarm (default: {', '.join(map(str, SWARMS))}; 0 for none)",
    )
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    swarms = SWARMS if args.swarm is None else tuple(n for n in args.swarm if n > 0)
    scenarios = tuple(args.scenario) if args.scenario else SCENARIOS
    real = REALISTIC_SWARMS if args.realistic_swarm is None else tuple(n for n in args.realistic_swarm if n > 0)
    json.dump(run(scenarios, repeats=args.repeats, swarms=swarms, realistic_swarms=real), sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
