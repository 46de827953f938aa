"""The in-process engine: every plant and every vessel's law stepped in one process.

It runs exactly what the SITL processes run: the plant core (`sitl_plant.plant.Plant`) and the
agent core (`vessel_agent.law.control_step`) with all vessels as "own". Control runs at the
scenario's rate and its output is held between ticks; each vessel's law sees every vessel's
state as of the same tick.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Callable

import numpy as np

from protocols.mavlink import quantize_state
from sitl_plant.plant import Plant
from vessel_agent.law import FilterState, LawConfig, control_step

from .scenario import Scenario

ProgressFn = Callable[[float, float], None]  # (sim time, wall time)
TicksFn = Callable[[dict, int, int], None]  # (trajectory so far, first tick, last tick) of a finished chunk
CHUNK_TICKS = 250  # ticks per telemetry chunk (5 s of sim at 50 Hz)

def law_config(scn: Scenario) -> LawConfig:
    return LawConfig(
        hull=scn.hull,
        gains=scn.gains,
        safe=scn.safe,
        options=scn.options,
        obstacles=scn.obstacles,
        dt=scn.timing.control_period_s,
    )


def with_overrides(scn: Scenario, *, seed: int | None = None, duration_s: float | None = None) -> Scenario:
    """The scenario with the CLI's --seed / --duration applied (validated like the file)."""
    if seed is not None:
        if not 0 <= seed < 2**32:
            raise ValueError(f"--seed must be in 0 … 2**32 - 1, got {seed}")
        scn = replace(scn, seed=seed)
    if duration_s is not None:
        ticks = duration_s * scn.timing.control_rate_hz
        if not (duration_s > 0 and round(ticks) >= 1 and abs(ticks - round(ticks)) <= 1e-9 * max(1.0, ticks)):
            raise ValueError(
                f"--duration must be > 0 and a whole number of control periods (1/{scn.timing.control_rate_hz:g} s), got {duration_s}"
            )
        scn = replace(scn, duration_s=duration_s)
    return scn


def simulate(
    scn: Scenario, *, progress: ProgressFn | None = None, on_ticks: TicksFn | None = None
) -> tuple[dict[str, np.ndarray], float]:
    """Run the scenario; returns the trajectory (ticks 0…K, arrays below) and the wall time.

    Every array has the tick as its first axis; per-vessel arrays have the vessel as second axis
    in scenario order. ``tau`` at tick k is the command computed from the tick-k states and held
    over [t_k, t_k+1) (the last row is computed but not applied); ``tau_applied`` is what the plant
    applied after its actuator limits (zero in the last row).
    """
    cfg = law_config(scn)
    dt = cfg.dt
    ids = scn.vessel_ids
    n = len(ids)
    K = scn.ticks
    plant = Plant(
        hull=scn.hull,
        limits=scn.limits,
        disturbance=scn.disturbance,
        seed=scn.seed,
        vessel_ids=ids,
        initial_state=scn.initial_states(),
        step_s=scn.timing.integration_step_s,
    )
    own = np.arange(n)
    filt = FilterState.initial(n)
    rec = {
        "t": np.zeros(K + 1),
        "state": np.zeros((K + 1, n, 6)),
        "tau": np.zeros((K + 1, n, 2)),
        "tau_applied": np.zeros((K + 1, n, 2)),
        "target": np.zeros((K + 1, 3)),
        "target_dot": np.zeros((K + 1, 3)),
        "e_h": np.zeros((K + 1, n, 3)),
        "grad": np.zeros((K + 1, n, 2)),
        "pdot_d": np.zeros((K + 1, n, 2)),
        "xi": np.zeros((K + 1, n, 3)),
        "pair_clamps": np.zeros((K + 1, n), dtype=np.int32),
        "obstacle_clamps": np.zeros((K + 1, n), dtype=np.int32),
    }
    for name in ("theta", "speed", "speed_d", "surge_d", "psi_d", "s1", "s2"):
        rec[name] = np.zeros((K + 1, n))

    wall0 = time.perf_counter()
    last_report = wall0
    with np.errstate(all="ignore"):  # a diverging run is reported by the summary, not by warnings
        _loop(scn, cfg, plant, own, filt, rec, K, dt, progress, wall0, on_ticks)
    wall = time.perf_counter() - wall0
    return rec, wall


def _loop(scn, cfg, plant, own, filt, rec, K, dt, progress, wall0, on_ticks):  # type: ignore[no-untyped-def]
    last_report = wall0
    chunk_start = 0
    for k in range(K + 1):
        t = k * dt
        state = plant.state
        x_h, x_h_dot = scn.orders.target(t)
        # The law sees each state as an agent decodes it from ODOMETRY (float32 fields), so this
        # engine and `fleet-gcs up --lockstep` compute the same thing.
        seen = np.array([quantize_state(s) for s in state])
        tau, internals, filt = control_step(cfg, seen, own, x_h, x_h_dot, filt)
        rec["t"][k] = t
        rec["state"][k] = state
        rec["tau"][k] = tau
        rec["target"][k] = x_h
        rec["target_dot"][k] = x_h_dot
        rec["e_h"][k] = internals.e_h[None, :]
        rec["grad"][k] = internals.grad
        rec["pdot_d"][k] = internals.pdot_d
        rec["pair_clamps"][k] = internals.pair_clamps
        rec["obstacle_clamps"][k] = internals.obstacle_clamps
        for name in ("theta", "speed", "speed_d", "surge_d", "psi_d", "s1", "s2"):
            rec[name][k] = getattr(internals, name)
        if k < K:
            plant.advance(tau, dt)
            rec["tau_applied"][k] = plant.applied_tau
            rec["xi"][k] = plant.last_xi
        if on_ticks is not None and (k - chunk_start + 1 >= CHUNK_TICKS or k == K):
            on_ticks(rec, chunk_start, k)
            chunk_start = k + 1
        if progress is not None:
            now = time.perf_counter()
            if now - last_report >= 0.5 or k == K:
                progress(t, now - wall0)
                last_report = now
