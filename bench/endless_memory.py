"""Does the supervisor's memory grow with the length of the run? (issue 14: an endless run goes on
for days.)

    .venv/bin/python bench/endless_memory.py [--seconds 240] [--commit REV] [--scenario FILE]

Runs ``fleet-gcs up SCENARIO --lockstep --duration 0`` (endless, as fast as the machine steps it)
for ``--seconds`` of wall time, samples the supervisor's resident memory (VmRSS) every 2 s, then
stops it with SIGINT. ``--commit`` runs another commit instead, from a temporary git worktree, so
the same script measures before and after a change. Prints JSON: the samples, the vessel-ticks
run, and the growth of VmRSS from the first quarter of the run to its end per 100 000
vessel-ticks (with every tick's telemetry held in memory, about 90 MB).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _kib(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def measure(tree: Path, scenario: str, seconds: float, out: Path) -> dict[str, object]:
    cmd = [sys.executable, "-m", "fleet_gcs.cli", "up", scenario, "--lockstep", "--duration", "0", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    samples: list[tuple[float, int]] = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < seconds and proc.poll() is None:
            time.sleep(2.0)
            samples.append((round(time.monotonic() - t0, 1), _kib(proc.pid, "VmRSS")))
        peak = _kib(proc.pid, "VmHWM")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    summary = json.loads((out / "summary.json").read_text())
    ticks = round(summary["sim_time_s"] * summary["control_rate_hz"]) * summary["vessels"]
    quarter = samples[len(samples) // 4][1]
    return {
        "exit_code": proc.returncode,
        "vessel_ticks": ticks,
        "rss_kib_samples": samples,
        "rss_first_quarter_mib": quarter / 1024,
        "rss_end_mib": samples[-1][1] / 1024,
        "peak_rss_mib": peak / 1024,
        "growth_mib_per_100k_vessel_ticks": (samples[-1][1] - quarter) / 1024 / max(ticks * 0.75 / 1e5, 1e-9),
        "stderr_tail": err.decode(errors="replace")[-300:],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--seconds", type=float, default=240.0)
    ap.add_argument("--commit", default=None, help="measure this commit (a temporary git worktree) instead of the working tree")
    ap.add_argument("--scenario", default="scenarios/paper_sim2.toml")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="endless-memory-") as tmp:
        tree = ROOT
        if args.commit:
            tree = Path(tmp) / "tree"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), args.commit], check=True, capture_output=True)
        try:
            result = measure(tree, args.scenario, args.seconds, Path(tmp) / "run")
        finally:
            if args.commit:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)
    print(json.dumps({"commit": args.commit or "working tree", "scenario": args.scenario, "seconds": args.seconds, **result}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
