"""Multi-process lockstep real-time factor, with the in-process engine measured in the same run.

Runs ``fleet-gcs up --lockstep`` (2N OS processes: MAVLink 2 over UDP, Zenoh on loopback) and
``fleet_gcs.engine.simulate`` on the same scenario, and says where the multi-process time goes:
CPU seconds per control tick by role (from each process's getrusage), against the cost of the
pieces measured in isolation in this same run (the law, the plant step, MAVLink and payload
encoding). What is left is Zenoh, UDP, the OS scheduler and Python's thread hand-offs.

Usage: .venv/bin/python bench/bench_lockstep.py [--scenario FILE] [--duration S]   (prints JSON)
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

import numpy as np  # noqa: E402

DEFAULT_SCENARIO = _util.REPO_ROOT / "scenarios" / "paper_sim2.toml"


def _per_call_us(fn: Any, n: int = 2000) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def pieces(scenario: Path) -> dict[str, float]:
    """µs per call of each per-tick piece, measured in this process."""
    import dataclasses

    from model.scenario import load_scenario
    from protocols import mavlink as pm
    from protocols import payloads as P
    from sitl_plant.plant import Plant
    from vessel_agent.law.state import FilterState
    from vessel_agent.law.step import control_step, law_config

    scn = load_scenario(scenario)
    cfg = law_config(scn)
    states = scn.initial_states()
    filt = FilterState.initial(1)
    x_h, x_h_dot = scn.orders.target(0.0)
    plant = Plant(
        hull=scn.hull,
        limits=scn.limits,
        disturbance=scn.disturbance,
        seed=1,
        vessel_ids=(1,),
        initial_state=states[:1],
        step_s=scn.timing.integration_step_s,
    )
    a, b = pm.new_link(1, pm.PLANT_COMPONENT), pm.new_link(1, pm.AGENT_COMPONENT)
    odo = pm.odometry(a, 0, states[0])
    cmd, _ = pm.actuator_controls(b, 0, np.array([1e5, 1e6]), lockstep=True)
    tm = P.TelemetryMsg(1, 1, 1, states[0], np.zeros(2), 0, 0, 0, 0, 0, 0, 0, np.zeros(3), np.zeros(2), np.zeros(2), 0, 0, 6, 0)
    tel = P.encode_telemetry(tm)
    n = len(scn.vessels)
    return {
        "law_one_vessel_us": _per_call_us(lambda: control_step(cfg, states, np.array([0]), x_h, x_h_dot, filt)),
        "law_one_vessel_no_obstacles_us": _per_call_us(
            lambda: control_step(dataclasses.replace(cfg, obstacles=()), states, np.array([0]), x_h, x_h_dot, filt)
        ),
        "plant_period_us": _per_call_us(lambda: plant.advance(np.array([[1e5, 1e6]]), scn.timing.control_period_s), 500),
        "mavlink_odometry_pack_us": _per_call_us(lambda: pm.odometry(a, 0, states[0])),
        "mavlink_odometry_parse_us": _per_call_us(lambda: pm.decode_odometry(pm.parse_datagram(b, odo)[0][0])),
        "mavlink_command_pack_us": _per_call_us(lambda: pm.actuator_controls(b, 0, np.array([1e5, 1e6]), lockstep=True)),
        "mavlink_command_parse_us": _per_call_us(lambda: pm.decode_actuator_controls(pm.parse_datagram(a, cmd)[0][0])),
        "payload_state_encode_decode_us": _per_call_us(lambda: P.decode_state(P.encode_state(1, 1, 1, states[0]))),
        "payload_telemetry_encode_us": _per_call_us(lambda: P.encode_telemetry(tm)),
        "payload_telemetry_decode_us": _per_call_us(lambda: P.decode_telemetry(tel)),  # one tick
        "payload_states_decoded_per_agent_tick": float(n - 1),
    }


def run(scenario: Path = DEFAULT_SCENARIO, duration_s: float | None = None) -> dict[str, Any]:
    from fleet_gcs.engine import simulate, with_overrides
    from model.scenario import load_scenario

    scn = with_overrides(load_scenario(scenario), duration_s=duration_s)
    with tempfile.TemporaryDirectory(prefix="bench-lockstep-") as tmp:
        extra = ["--lockstep"] + (["--duration", repr(duration_s)] if duration_s is not None else [])
        returncode, total_wall, summary = _util.run_up(scenario, Path(tmp) / "run", *extra)
    _, inproc_wall = simulate(scn)
    ticks = scn.ticks
    cpu: dict[str, float] = {}
    for p in summary["processes"]:
        rep = p.get("report") or {}
        cpu[p["role"]] = cpu.get(p["role"], 0.0) + float(rep.get("cpu_s", 0.0))
    sim_time = ticks * scn.timing.control_period_s
    stepping = summary.get("stepping_wall_s")
    res = {
        "scenario": scn.name,
        "vessels": len(scn.vessels),
        "processes": len(summary["processes"]),
        "sim_time_s": sim_time,
        "control_ticks": ticks,
        "exit_code": returncode,
        "outcome": summary.get("outcome"),
        "lockstep_total_wall_s": total_wall,
        "lockstep_stepping_wall_s": stepping,
        "lockstep_rtf_total": sim_time / total_wall,
        "lockstep_rtf_stepping": summary.get("stepping_real_time_factor"),
        "inprocess_wall_s": inproc_wall,
        "inprocess_rtf": sim_time / inproc_wall,
        "inprocess_over_lockstep_stepping": (sim_time / inproc_wall) / summary["stepping_real_time_factor"]
        if summary.get("stepping_real_time_factor")
        else None,
        "cpu_s_by_role": cpu,
        "cpu_us_per_tick_per_process": {role: s / ticks / len(scn.vessels) * 1e6 for role, s in cpu.items()},
        "cpu_cores_busy_while_stepping": (sum(cpu.values()) / stepping) if stepping else None,
        "pieces_us": pieces(scenario),
    }
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(DEFAULT_SCENARIO))
    ap.add_argument("--duration", type=float, default=None)
    args = ap.parse_args(argv)
    json.dump(run(Path(args.scenario), args.duration), sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
