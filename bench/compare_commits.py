"""Two commits side by side in one session: is a change slower or faster end to end?

    .venv/bin/python bench/compare_commits.py OLD NEW [--runs 2] [--duration 30] [--scenario FILE]

Checks out both commits as temporary git worktrees and runs ``fleet-gcs up --lockstep`` of the
scenario with each, alternating OLD, NEW, OLD, NEW… so that the machine's drift falls on both.
Prints JSON: per commit and run, each role's mean CPU seconds (the processes' own REPORT lines)
and the stepping real-time factor; then NEW ÷ OLD of their medians. Numbers from different
sessions are not comparable on this machine; ratios from one run of this script are.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _one_run(tree: Path, scenario: str, duration: float, out: Path) -> dict[str, float]:
    cmd = [sys.executable, "-m", "fleet_gcs.cli", "up", scenario, "--lockstep", "--out", str(out), "--quiet", "--duration", repr(duration)]
    subprocess.run(cmd, cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)), capture_output=True, timeout=1800)
    summary = json.loads((out / "summary.json").read_text())
    cpu: dict[str, list[float]] = {}
    for p in summary["processes"]:
        cpu.setdefault(p["role"], []).append(float((p.get("report") or {}).get("cpu_s", 0.0)))
    row = {f"{role}_cpu_s": statistics.fmean(v) for role, v in cpu.items()}
    row["stepping_real_time_factor"] = float(summary.get("stepping_real_time_factor") or 0.0)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--scenario", default="scenarios/paper_sim2.toml")
    args = ap.parse_args()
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
                    rows[rev].append(_one_run(trees[rev], args.scenario, args.duration, Path(tmp) / f"run-{rev}-{k}"))
        finally:
            for tree in trees.values():
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)
    keys = sorted(set(rows[args.old][0]) & set(rows[args.new][0]))
    ratio = {k: statistics.median(r[k] for r in rows[args.new]) / statistics.median(r[k] for r in rows[args.old]) for k in keys}
    print(json.dumps({"scenario": args.scenario, "duration_s": args.duration, "runs": rows, "new_over_old": ratio}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
