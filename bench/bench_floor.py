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


def render(doc: dict[str, Any]) -> list[str]:
    """The section of bench/RESULTS.md (bench/run_all.py): the table and what it says."""
    rows = [r for r in doc["rows"] if r["stack_pct_of_floor"] is not None]
    lines = [
        "### The transport floor (`bench/bench_floor.py`, issue 17)",
        "",
        "`up --lockstep --transport-floor` runs the same processes (n plants, n agents, the supervisor), with the same "
        "datagrams, keys, payloads, barriers and recording as the stack. The agents' law and the plants' hull are no-ops "
        "(zero command, a hull that never moves). The floor and the stack run interleaved in this bench; stepping "
        "real-time factors come from summary.json, CPU per tick per process of each role is sampled from /proc over the "
        f"stepping window. `bench_floor.py` took {doc['wall_s']:.0f} s.",
        "",
        markdown(doc),
        "",
    ]
    if not rows:
        return lines
    small, big = rows[0], rows[-1]
    rest = [r["stack_pct_of_floor"] for r in rows[1:]]
    said = (
        f"- **At {small['vessels']} vessels the stack reaches {small['stack_pct_of_floor']:.0f} % of the floor** "
        f"({small['stack_rtf']:.3g}× against {small['floor_rtf']:.3g}×; the issue asks for 50 %)"
    )
    said += f"; at {rows[1]['vessels']}–{big['vessels']} vessels {min(rest):.0f}–{max(rest):.0f} %." if rest else "."
    lines.append(said)
    a0, a1 = small["cpu_us_per_tick"]["agent"]["floor"], big["cpu_us_per_tick"]["agent"]["floor"]
    if a0 and a1 and big["vessels"] > small["vessels"]:
        slope = (a1 - a0) / (big["vessels"] - small["vessels"])
        lines.append(
            f"- **What is left is per-message Python.** An agent with nothing to compute spends {a0 / 1000:.2g} ms of CPU per "
            f"tick at {small['vessels']} vessels and {a1 / 1000:.2g} ms at {big['vessels']} (about {slope:.0f} µs per further "
            "vessel a tick): the receive path of n − 1 STATE samples (Zenoh's channel, decode, HMAC, the roster's lockstep wait)."
        )
    s0, s1 = small["cpu_us_per_tick"]["supervisor"], big["cpu_us_per_tick"]["supervisor"]
    if s0["floor"] and s1["floor"]:
        lines.append(
            f"- **The supervisor's telemetry path** (n TELEMETRY samples a tick, decoded and recorded to Rerun) costs "
            f"{s0['floor'] / 1000:.2g} ms of CPU per tick at {small['vessels']} vessels and {s1['floor'] / 1000:.3g} ms at "
            f"{big['vessels']} in the floor run."
        )
    return [*lines, ""]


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
