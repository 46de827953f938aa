"""Cost of contacts in the control step (issue 15): one vessel's step of each law with 0, 1 and 5
contacts (60 m x 12 m ships, each within the safety layer's reach), on the start of
scenarios/traffic_crossing.toml (realistic law) and the same swarm with the paper's law.

Rounds are interleaved across the points, and the ratios compare numbers of this one run.

Usage: .venv/bin/python bench/bench_contacts.py [--min-time S] [--rounds K]
Prints one JSON document to stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import numpy as np

import _util

_util.ensure_project_importable()

from protocols.contacts import Contact  # noqa: E402
from protocols.params import LawOptions  # noqa: E402
from protocols.scenario import load_scenario  # noqa: E402
from vessel_agent.law import contact_bodies, control_step, law_config  # noqa: E402
from vessel_agent.law_state import FilterState  # noqa: E402

COUNTS = (0, 1, 5)


def _step(scn, k: int):  # type: ignore[no-untyped-def]
    cfg = law_config(scn)
    states = scn.initial_states()
    states[:, 3] = 3.0  # under way at 3 m/s
    x_h = np.array([*states[:, :2].mean(axis=0) + [30.0, 0.0], 8.0])
    me = states[0, :2]
    ships = [
        Contact(f"s{j}", "traffic", 60.0, 12.0, float(me[0]) + 20.0 + 5.0 * j, float(me[1]) - 15.0 + 6.0 * j, math.pi / 2, 6.0, 0.0)
        for j in range(k)
    ]
    filt = FilterState.initial(1)
    own = np.array([0])

    def run() -> None:
        control_step(cfg, states, own, x_h, np.zeros(3), filt, contacts=contact_bodies(ships))

    return run


def run(min_time: float = 0.2, rounds: int = 5) -> dict:
    real = load_scenario(_util.SCENARIOS / "traffic_crossing.toml")
    paper = dataclasses.replace(real, options=LawOptions.preset("default"), law_preset="default")
    points = {(law, k): _step(scn, k) for law, scn in (("realistic", real), ("paper", paper)) for k in COUNTS}
    iters = {key: _util.calibrate(fn, min_time) for key, fn in points.items()}
    times: dict[tuple[str, int], list[float]] = {key: [] for key in points}
    for _ in range(rounds):
        for key, fn in points.items():
            times[key].append(_util.timed_round(fn, iters[key]))
    out: dict = {"benchmark": "contacts in the control step (one vessel, 6 in the roster)", "rounds": rounds, "laws": {}}
    for law in ("realistic", "paper"):
        base = _util.summarise(times[(law, 0)])["median_us"]
        out["laws"][law] = {
            str(k): {**_util.summarise(times[(law, k)]), "ratio_to_no_contact": _util.summarise(times[(law, k)])["median_us"] / base}
            for k in COUNTS
        }
    return out


def render(doc: dict) -> list[str]:
    """The section of bench/RESULTS.md (bench/run_all.py)."""
    lines = [
        "### Contacts in the control step (`bench/bench_contacts.py`, issue 15)",
        "",
        "One vessel's step (6 in the roster) at the start of `scenarios/traffic_crossing.toml`, under way at 3 m/s, "
        f"with {', '.join(map(str, COUNTS))} ships of 60 m × 12 m within the safety layer's reach; medians of "
        f"{doc['rounds']} interleaved rounds. Each contact's outline is built afresh every tick (it moves); the "
        "polygon simplicity check is skipped for these rectangles.",
        "",
        "| law | " + " | ".join(f"{k} contact{'s' if k != 1 else ''} [µs]" for k in COUNTS) + " |",
        "|:---|" + "---:|" * len(COUNTS),
    ]
    for law, row in doc["laws"].items():
        cells = []
        for k in COUNTS:
            r = row[str(k)]
            cells.append(f"{r['median_us']:.0f}" + ("" if k == 0 else f" ({r['ratio_to_no_contact']:.2f}×)"))
        lines.append(f"| {law} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--min-time", type=float, default=0.2, help="seconds per point and round")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    print(json.dumps(run(args.min_time, args.rounds), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
