"""Does the supervisor's memory grow with the length of the run? (issue 14: an endless run goes on
for days.)

    .venv/bin/python bench/endless_memory.py [--seconds 240] [--commit REV] [--scenario FILE]

Runs ``fleet-gcs up SCENARIO --realtime --duration 0`` (no fixed end: real time only) for
``--seconds`` of wall time, samples the supervisor's resident memory (VmRSS) every 2 s, and that
of its children (the plants and agents, summed), then stops it with SIGINT. ``--commit`` runs
another commit instead, from a temporary git worktree, so the same script measures before and
after a change. Prints JSON: the samples, the vessel-ticks run, the growth of VmRSS from the
first quarter of the run (or from ``--baseline-s``) to its end, in MiB and per 100 000
vessel-ticks, and the recording's files at the end.

``--rerun-only`` measures the recording alone, in this process: RerunTelemetry (the supervisor's
Rerun file sink) fed ``--vessel-ticks`` of a short in-process run's ticks, 25 ticks a flush, as
the supervisor feeds it, with the same growth figure. It tells the SDK's share of the growth
apart from the supervisor's own.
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
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _children_kib(pid: int) -> int:
    """The summed VmRSS of ``pid``'s children (a fleet's plants and agents)."""
    try:
        kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return 0
    return sum(_kib(int(k), "VmRSS") for k in kids)


def measure(tree: Path, scenario: str, seconds: float, out: Path, baseline_s: float | None = None) -> dict[str, object]:
    cmd = [sys.executable, "-m", "fleet_gcs.cli", "up", scenario, "--realtime", "--duration", "0", "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, cwd=tree, env=dict(os.environ, PYTHONPATH=str(tree)), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    samples: list[tuple[float, int]] = []
    children: list[int] = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < seconds and proc.poll() is None:
            time.sleep(2.0)
            samples.append((round(time.monotonic() - t0, 1), _kib(proc.pid, "VmRSS")))
            children.append(_children_kib(proc.pid))
        if proc.poll() is not None:
            raise RuntimeError(f"fleet-gcs up ended by itself (exit {proc.returncode}): {proc.stderr.read().decode()[-500:]}")
        peak = _kib(proc.pid, "VmHWM")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    summary = json.loads((out / "summary.json").read_text())
    ticks = round(summary["sim_time_s"] * summary["control_rate_hz"]) * summary["vessels"]
    b = len(samples) // 4 if baseline_s is None else next((k for k, (t, _) in enumerate(samples) if t >= baseline_s), len(samples) - 1)
    base, share = samples[b][1], 1.0 - samples[b][0] / samples[-1][0]  # the share of the run after the baseline
    return {
        "exit_code": proc.returncode,
        "vessel_ticks": ticks,
        "rss_kib_samples": samples,
        "children_rss_kib_samples": children,
        "baseline_s": samples[b][0],
        "rss_baseline_mib": base / 1024,
        "rss_end_mib": samples[-1][1] / 1024,
        "growth_mib": (samples[-1][1] - base) / 1024,
        "children_rss_baseline_mib": children[b] / 1024,
        "children_rss_end_mib": children[-1] / 1024,
        "peak_rss_mib": peak / 1024,
        "growth_mib_per_100k_vessel_ticks": (samples[-1][1] - base) / 1024 / max(ticks * share / 1e5, 1e-9),
        "recordings": summary.get("recordings"),
        "recording_mib": sum(p.stat().st_size for p in out.glob("telemetry*.rrd")) / 2**20,
        "stderr_tail": err.decode(errors="replace")[-300:],
    }


def rerun_only(vessel_ticks: int) -> dict[str, object]:
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from fleet_gcs.engine import simulate, with_overrides
    from fleet_gcs.telemetry import RerunTelemetry
    from model.scenario import load_scenario

    scn = with_overrides(load_scenario(ROOT / "scenarios" / "paper_sim2.toml"), duration_s=1.0)
    traj, _ = simulate(scn)
    traj = dict(traj, present=np.ones(traj["state"].shape[:2], dtype=bool))
    n = len(scn.vessel_ids)
    with tempfile.TemporaryDirectory(prefix="endless-memory-rrd-") as tmp:
        tele = RerunTelemetry(scn, Path(tmp) / "telemetry.rrd", engine="bench", seed=scn.seed)
        samples, k = [], 0
        while k * n < vessel_ticks:
            chunk = {name: v[:25].copy() for name, v in traj.items()}
            chunk["t"] = (k + np.arange(25)) * scn.timing.control_period_s
            tele.send_ticks(chunk, 0, 24)
            tele.sync()
            k += 25
            if not samples or k * n - samples[-1][0] >= vessel_ticks // 20:
                samples.append((k * n, _kib(os.getpid(), "VmRSS")))
        tele.close()
    quarter = samples[len(samples) // 4]
    return {
        "vessel_ticks": k * n,
        "rss_kib_samples": samples,
        "growth_mib_per_100k_vessel_ticks": (samples[-1][1] - quarter[1]) / 1024 / max((samples[-1][0] - quarter[0]) / 1e5, 1e-9),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--seconds", type=float, default=240.0)
    ap.add_argument("--rerun-only", action="store_true", help="the Rerun recording alone, in this process")
    ap.add_argument("--vessel-ticks", type=int, default=60_000, help="with --rerun-only: how much to record")
    ap.add_argument("--commit", default=None, help="measure this commit (a temporary git worktree) instead of the working tree")
    ap.add_argument("--scenario", default="scenarios/paper_sim2.toml")
    ap.add_argument("--keep", default=None, help="keep the run folder here (to open its recording afterwards)")
    ap.add_argument(
        "--baseline-s", type=float, default=None, help="growth from the sample at this many seconds (default: a quarter of the run)"
    )
    args = ap.parse_args()
    if args.rerun_only:
        print(json.dumps({"rerun_only": True, **rerun_only(args.vessel_ticks)}, indent=1))
        return 0
    with tempfile.TemporaryDirectory(prefix="endless-memory-") as tmp:
        tree = ROOT
        if args.commit:
            tree = Path(tmp) / "tree"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), args.commit], check=True, capture_output=True)
        try:
            run = Path(args.keep).resolve() if args.keep else Path(tmp) / "run"
            result = measure(tree, args.scenario, args.seconds, run, args.baseline_s)
        finally:
            if args.commit:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)
    print(json.dumps({"commit": args.commit or "working tree", "scenario": args.scenario, "seconds": args.seconds, **result}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
