"""Two commits side by side in one session: is a change slower or faster end to end?

    .venv/bin/python bench/compare_commits.py OLD NEW [--runs 2] [--duration 30] [--scenario FILE]

Checks out both commits as temporary git worktrees and runs ``fleet-gcs up --lockstep`` of the
scenario with each, alternating OLD, NEW, OLD, NEW… so that the machine's drift falls on both.
Prints JSON: per commit and run, each role's mean CPU seconds (the processes' own REPORT lines),
the whole fleet's CPU seconds (every process the run started, the supervisor's included, from
the OS's accounting of children), the rest (fleet minus the reports: the supervisor, start-up and
shut-down) and the stepping real-time factor; then NEW ÷ OLD of their medians. Numbers from different
sessions are not comparable on this machine; ratios from one run of this script are.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _one_run(tree: Path, scenario: str, duration: float, out: Path, extra: list[str]) -> dict[str, float]:
    cmd = [sys.executable, "-m", "fleet_gcs.cli", "up", scenario, "--lockstep", "--out", str(out), "--quiet", "--duration", repr(duration)]
    before = _children_cpu_s()
    subprocess.run([*cmd, *extra], cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)), capture_output=True, timeout=1800)
    fleet = _children_cpu_s() - before  # the supervisor and every process it waited for
    summary = json.loads((out / "summary.json").read_text())
    cpu: dict[str, list[float]] = {}
    for p in summary["processes"]:
        cpu.setdefault(p["role"], []).append(float((p.get("report") or {}).get("cpu_s", 0.0)))
    row = {f"{role}_cpu_s": statistics.fmean(v) for role, v in cpu.items()}
    row["fleet_cpu_s"] = fleet
    # The supervisor, start-up and shut-down included (and any process without a report).
    row["rest_cpu_s"] = fleet - sum(sum(v) for v in cpu.values())
    row["stepping_real_time_factor"] = float(summary.get("stepping_real_time_factor") or 0.0)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--scenario", default="scenarios/paper_sim2.toml")
    ap.add_argument("--transport-floor", action="store_true", help="run `up --transport-floor` (no law, no hull: the transport alone)")
    args = ap.parse_args()
    extra = ["--transport-floor"] if args.transport_floor else []
    rows: dict[str, list[dict[str, float]]] = {args.old: [], args.new: []}
    with tempfile.TemporaryDirectory(prefix="compare-commits-") as tmp:
        trees = {}
        for rev in (args.old, args.new):
            tree = Path(tmp) / f"tree-{len(trees)}"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(tree), rev], check=True)
            trees[rev] = tree
        try:
            for k in range(args.runs):
                for rev in (args.old, args.new):
                    rows[rev].append(_one_run(trees[rev], args.scenario, args.duration, Path(tmp) / f"run-{rev}-{k}", extra))
        finally:
            for tree in trees.values():
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)
    keys = sorted(set(rows[args.old][0]) & set(rows[args.new][0]))
    ratio = {k: statistics.median(r[k] for r in rows[args.new]) / statistics.median(r[k] for r in rows[args.old]) for k in keys}
    print(json.dumps({"scenario": args.scenario, "duration_s": args.duration, "runs": rows, "new_over_old": ratio}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
