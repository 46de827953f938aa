"""The transport floor (issue 17): how fast `fleet-gcs up --lockstep` can run with nothing to compute.

For n = 6, 12, 24, 50 vessels, two runs of the same scenario, interleaved, in this one run:

- **the floor**: ``up --lockstep --transport-floor``. The same processes (n plants, n agents,
  the supervisor), the same MAVLink datagrams, Zenoh keys and payloads, the same start barrier
  and lockstep waits, and the supervisor's telemetry and recording. But each agent's law is a
  no-op (a zero command, zero internals) and each plant's hull too (its state never changes).
- **the stack**: plain ``up --lockstep``.

Reported: each run's stepping real-time factor (summary.json, start-up excluded), the stack's as a
percentage of the floor's, and each role's CPU per control tick in both, sampled from /proc over
the stepping window (bench_scale.RunSampler). The gap between the two is what the law and the
hull cost on top of the transport. n = 6 is ``scenarios/paper_sim2.toml``; the others are
bench_scale's generated swarms.

Usage: .venv/bin/python bench/bench_floor.py [--ns 6,12,24,50] [--markdown]   (prints JSON, or a table)
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import _util

_util.ensure_project_importable()

import bench_scale  # noqa: E402

# Sim seconds per run: long enough for a stepping window of several seconds at each n.
DURATION_S = {6: 20.0, 12: 12.0, 24: 6.0, 50: 4.0}
ROLES = ("agent", "plant", "supervisor")


def _row(floor: dict[str, Any], stack: dict[str, Any]) -> dict[str, Any]:
    def cpu(run: dict[str, Any], role: str) -> float | None:
        return (run["roles"].get(role) or {}).get("cpu_us_per_tick")

    f, s = floor["rtf_stepping"], stack["rtf_stepping"]
    return {
        "vessels": stack["vessels"],
        "sim_time_s": stack["sim_time_s"],
        "floor_rtf": f,
        "stack_rtf": s,
        "stack_pct_of_floor": 100.0 * s / f if f and s else None,
        "floor_outcome": floor["outcome"],
        "stack_outcome": stack["outcome"],
        "cpu_us_per_tick": {role: {"floor": cpu(floor, role), "stack": cpu(stack, role)} for role in ROLES},
        "fleet_cpu_us_per_tick": {"floor": floor["fleet_cpu_us_per_tick"], "stack": stack["fleet_cpu_us_per_tick"]},
        "cores_busy": {"floor": floor["cores_busy"], "stack": stack["cores_busy"]},
    }


def run(ns: tuple[int, ...] = (6, 12, 24, 50)) -> dict[str, Any]:
    imports = bench_scale.import_cpu()
    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-floor-") as tmp_s:
        tmp = Path(tmp_s)
        for k, n in enumerate(ns):
            dur = DURATION_S.get(n, 4.0)
            scenario = bench_scale.scenario_for(n, dur, tmp)
            runs: dict[str, dict[str, Any]] = {}
            # Alternate which goes first, so that a drift of the machine favours neither.
            for floor in (True, False) if k % 2 == 0 else (False, True):
                label = f"{'floor' if floor else 'stack'}-{n}"
                print(f"bench_floor: {label} ({dur:g} s sim)", file=sys.stderr, flush=True)
                runs[label.split("-")[0]] = bench_scale.run_up(scenario, n, realtime=False, duration_s=dur, router=False, imports=imports,
                                                               tmp=tmp, label=label, extra=("--transport-floor",) if floor else ())  # fmt: skip
            rows.append(_row(runs["floor"], runs["stack"]))
    return {"benchmark": "transport_floor", "rows": rows, "wall_s": time.perf_counter() - t0}


def markdown(doc: dict[str, Any]) -> str:
    def f(v: float | None, fmt: str = "{:.3g}") -> str:
        return "–" if v is None else fmt.format(v)

    out = [
        "| n | floor RTF | stack RTF | stack ÷ floor | agent CPU µs/tick floor → stack | plant floor → stack | supervisor floor → stack | cores busy floor / stack |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in doc["rows"]:
        c = r["cpu_us_per_tick"]
        cells = [f"{f(c[role]['floor'], '{:.0f}')} → {f(c[role]['stack'], '{:.0f}')}" for role in ROLES]
        cb = r["cores_busy"]
        out.append(f"| {r['vessels']} | {f(r['floor_rtf'])}× | {f(r['stack_rtf'])}× | {f(r['stack_pct_of_floor'], '{:.0f}')} % | "
                   f"{' | '.join(cells)} | {f(cb['floor'], '{:.2f}')} / {f(cb['stack'], '{:.2f}')} |")  # fmt: skip
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ns", default="6,12,24,50", help="comma-separated fleet sizes")
    ap.add_argument("--markdown", action="store_true", help="print the table for bench/RESULTS.md after the JSON")
    args = ap.parse_args(argv)
    doc = run(tuple(int(x) for x in args.ns.split(",")))
    print(json.dumps(doc, indent=2))
    if args.markdown:
        print(markdown(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
