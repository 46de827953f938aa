"""One fleet over several hosts (issue 17), each host a Linux network namespace on one bridge.

Host s runs the supervisor alone (``up --vessels none --zenoh-router --router-listen`` on its
bridge address), hosts a and b run their share of the vessels (``join --zenoh-router
--router-connect`` s's router): three routers, one per host, joined; every process a client of
its own host's router. Skipped, saying why, where namespaces cannot be made (not root, no
iproute2).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fleet_gcs.engine import simulate, with_overrides
from protocols.scenario import load_scenario
from tools import netns_hosts

ROOT = Path(__file__).resolve().parents[1]
SIM1 = ROOT / "scenarios" / "paper_sim1.toml"
GCS = [sys.executable, "-m", "fleet_gcs.cli"]
WHY_NOT = netns_hosts.unavailable()
needs_netns = pytest.mark.skipif(WHY_NOT is not None, reason=f"cannot make network namespaces here: {WHY_NOT}")


def _wait_run_json(out: Path, proc: subprocess.Popen, deadline_s: float = 60.0) -> dict:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if (out / "run.json").exists():
            run = json.loads((out / "run.json").read_text())
            if run.get("zenoh", {}).get("endpoints"):
                return run
        if proc.poll() is not None:
            raise AssertionError(f"the supervisor exited ({proc.returncode}): {proc.stderr.read()[-2000:] if proc.stderr else ''}")
        time.sleep(0.1)
    raise AssertionError("no run.json with the router's endpoint")


@needs_netns
def test_a_lockstep_fleet_over_three_hosts_runs_as_on_one(tmp_path: Path) -> None:
    duration = "6"
    with netns_hosts.Hosts(["s", "a", "b"]) as hosts:
        router = f"tcp/{hosts.addr('s')}:7447"
        sup_out = tmp_path / "s"
        # A command line, option beside value: the formatter would put one token per line.
        sup = hosts.popen("s", [*GCS, "up", str(SIM1), "--lockstep", "--duration", duration, "--vessels", "none", "--zenoh-router",
                                "--router-listen", router, "--out", str(sup_out), "--quiet"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        _wait_run_json(sup_out, sup)
        joins = {}
        for host, ids in (("a", "1-3"), ("b", "4-6")):
            # A command line, option beside value: the formatter would put one token per line.
            joins[host] = hosts.popen(host, [*GCS, "join", str(SIM1), "--vessels", ids, "--duration", duration, "--zenoh-router",
                                             "--router-connect", router, "--fleet-key-file", str(sup_out / "fleet.key"),
                                             "--out", str(tmp_path / host)],
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        for host, proc in joins.items():
            _, err = proc.communicate(timeout=180)
            assert proc.returncode == 0, (host, err[-3000:])
        _, err = sup.communicate(timeout=120)
        assert sup.returncode == 0, err[-3000:]
    summary = json.loads((sup_out / "summary.json").read_text())
    assert summary["outcome"] == "complete" and summary["vessels_left_fleet"] == [] and summary["pair_violations"] == 0
    assert {p["role"] for p in summary["processes"]} == {"router"}  # host s started no vessel
    for host, ids in (("a", [1, 2, 3]), ("b", [4, 5, 6])):
        rep = json.loads((tmp_path / host / "host.json").read_text())
        assert rep["exit_code"] == 0 and rep["vessels"] == ids
        assert sorted((p["role"], p["vessel_id"]) for p in rep["processes"]) == sorted(
            [("router", 0)] + [("agent", i) for i in ids] + [("plant", i) for i in ids]
        )
    ref, _ = simulate(with_overrides(load_scenario(SIM1), duration_s=float(duration)))
    with np.load(sup_out / "trajectory.npz") as got:
        assert got["present"].all()
        d = np.hypot(*(got["state"][:, :, :2] - ref["state"][:, :, :2]).transpose(2, 0, 1))
    assert float(d.max()) < 0.05, float(d.max())


def test_the_suite_says_whether_it_could_make_hosts() -> None:
    """Not a skip hidden in a summary line: what this machine allows is printed with the results."""
    print(f"network namespaces: {'available' if WHY_NOT is None else 'not available: ' + WHY_NOT}")
