"""The run scorecard (``summary.json``), computed the same way for every engine.

Input is a trajectory: per control tick k = 0…K (t_k = k/f_c) the state of every vessel, the
command it computed, and the target X_h. Pair distances and obstacle clearances are evaluated at
the control ticks (the instants the law sees).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from protocols.obstacles import Obstacle, clearance

from protocols.scenario import Scenario

STALL_SPEED = 0.2  # [m/s] centroid speed below which the swarm counts as stalled (trap 16)
STALL_DISTANCE = 10.0  # [m] …while the centroid is farther than this from the target
SETTLE_THRESHOLD = 2.0  # [m] centroid error that counts as settled on a waypoint
REACHED_RADIUS = 3.0  # [m] a waypoint counts as reached once the centroid comes this close (issue 11)


def min_pair_distance(positions: np.ndarray) -> np.ndarray:
    """(K,) minimum distance between any two vessels at each tick, for (K, n, 2) positions.

    NaN positions (a vessel not present at that tick) are left out; inf if fewer than two remain.
    """
    n = positions.shape[1]
    if n < 2:
        return np.full(positions.shape[0], math.inf)
    iu, ju = np.triu_indices(n, 1)
    diff = positions[:, iu, :] - positions[:, ju, :]
    d = np.hypot(diff[..., 0], diff[..., 1])
    return np.where(np.isnan(d), np.inf, d).min(axis=1)


def obstacle_clearances(scn: Scenario, positions: np.ndarray) -> np.ndarray:
    """(K, n, m) signed clearance of each vessel to each obstacle's true outline [m]."""
    K, n, _ = positions.shape
    flat = positions.reshape(-1, 2)
    cols = [clearance(obs, flat).reshape(K, n) for obs in scn.obstacles]
    return np.stack(cols, axis=2) if cols else np.zeros((K, n, 0))


def _chattering_index(tau: np.ndarray, dt: float) -> float:
    """Total variation of a command per second divided by its RMS [1/s], mean over vessels.

    A smooth command that follows the manoeuvres scores O(1); a command that reverses every
    tick scores about 2/dt.
    """
    tv = np.abs(np.diff(tau, axis=0)).sum(axis=0) / (dt * (tau.shape[0] - 1))
    rms = np.sqrt(np.mean(tau * tau, axis=0))
    return float(np.mean(np.where(rms > 0, tv / np.where(rms > 0, rms, 1.0), 0.0)))


def plausibility(scn: Scenario, traj: dict[str, np.ndarray], present: np.ndarray) -> dict[str, Any]:
    """Could a real hull have done this? Peaks of what the hull received and did, and the share
    of applied ticks with each actuator at its limit (issue 11). Without a limit the share is 0."""
    state = traj["state"]
    applied = traj["tau_applied"][:-1] if "tau_applied" in traj else traj["tau"][:-1]
    commanded = traj["tau"][:-1]
    live = present[: len(applied)]
    n_live = max(int(live.sum()), 1)

    def peak(values: np.ndarray, mask: np.ndarray) -> float | None:
        vals = np.abs(np.where(mask, np.nan_to_num(values), 0.0))
        return float(vals.max()) if vals.size else None

    out: dict[str, Any] = {
        "tau_u_peak_n": peak(applied[:, :, 0], live),
        "tau_r_peak_nm": peak(applied[:, :, 1], live),
        "u_peak_ms": peak(state[:, :, 3], present),
        "r_peak_rads": peak(state[:, :, 5], present),
        "tau_u_limit_n": scn.limits.tau_u_max,
        "tau_r_limit_nm": scn.limits.tau_r_max,
    }
    for name, col, limit in (("tau_u", 0, scn.limits.tau_u_max), ("tau_r", 1, scn.limits.tau_r_max)):
        if limit is None:
            out[f"{name}_saturated_share"] = 0.0
            continue
        at_limit = (np.abs(np.nan_to_num(commanded[:, :, col])) >= limit * (1.0 - 1e-9)) & live
        out[f"{name}_saturated_share"] = float(at_limit.sum()) / n_live
    return out


def settling_time(t: np.ndarray, err: np.ndarray, t0: float, t1: float, threshold: float) -> float | None:
    """First time in [t0, t1] after which ``err`` stays below ``threshold`` until t1 (from t0)."""
    sel = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    tt, ee = t[sel], err[sel]
    if len(ee) == 0 or ee[-1] >= threshold:
        return None
    above = np.nonzero(ee >= threshold)[0]
    first = 0 if len(above) == 0 else above[-1] + 1
    return float(tt[first] - t0)


def summarize(
    scn: Scenario,
    traj: dict[str, np.ndarray],
    *,
    engine: str,
    seed: int,
    wall_time_s: float,
    extra: dict[str, Any] | None = None,
    lost_grace_s: float = 0.0,
    obstacles_in_force: Sequence[tuple[Obstacle, int, int]] | None = None,
) -> dict[str, Any]:
    """The scorecard. ``obstacles_in_force``: (obstacle, first row, end row) for each obstacle and
    the rows of ``traj`` it was in force (obstacles added or removed at run time); by default
    the scenario's obstacles over the whole run."""
    t = traj["t"]
    state = traj["state"]
    # ``present`` (K, n): the vessel was in the fleet at that tick (a multi-process run loses a
    # vessel whose agent dies). Absent rows are NaN in the trajectory and left out of every metric.
    present = traj.get("present")
    present = np.ones(state.shape[:2], dtype=bool) if present is None else present.astype(bool)
    pos = np.where(present[:, :, None], state[:, :, :2], np.nan)
    dt = scn.timing.control_period_s
    sim_time = float(t[-1] - t[0])
    # A run that blew up (e.g. a control rate too low for the boundary layer, trap 14) is
    # reported as diverged at the first tick with a non-finite or absurd state of a present vessel.
    with np.errstate(invalid="ignore"):
        bad = ((~np.isfinite(state).all(axis=2) | (np.abs(state[:, :, :2]) > 1e7).any(axis=2)) & present).any(axis=1)
    diverged_at = float(t[np.argmax(bad)]) if bad.any() else None
    with np.errstate(invalid="ignore"):
        dmin = min_pair_distance(np.where(bad[:, None, None], 0.0, pos))  # a diverged tick counts as a collision
    r_r = scn.safe.r_r

    out: dict[str, Any] = {
        "engine": engine,
        "diverged_at_s": diverged_at,
        "scenario": scn.name,
        "scenario_file": scn.path,
        "law_preset": scn.law_preset,
        "link_faults": scn.link_faults.as_dict() if scn.link_faults.active else None,
        "swarm_faults": scn.swarm_faults.as_dict() if scn.swarm_faults.active else None,
        "law_options": {f: getattr(scn.options, f) for f in scn.options.__slots__},  # type: ignore[attr-defined]
        "seed": int(seed),
        "vessels": len(scn.vessels),
        "control_rate_hz": scn.timing.control_rate_hz,
        "sim_time_s": sim_time,
        "wall_time_s": float(wall_time_s),
        "real_time_factor": float(sim_time / wall_time_s) if wall_time_s > 0 else None,
        "min_pair_distance_m": float(dmin.min()) if math.isfinite(dmin.min()) else None,
        "pair_violations": int(np.count_nonzero(dmin < r_r)),
        # The value the minimum pair distance settles at: its median over the second half of the run.
        "pair_distance_settled_m": float(np.median(dmin[len(dmin) // 2 :])) if math.isfinite(dmin.min()) else None,
    }
    spans = list(obstacles_in_force) if obstacles_in_force is not None else [(o, 0, len(t)) for o in scn.obstacles]
    if spans:
        K, n = present.shape
        valid = present & np.isfinite(pos).all(axis=2)  # a diverged state is scored as a collision above, not here
        flat = np.where(valid[:, :, None], pos, 0.0).reshape(-1, 2)
        violated = np.zeros(K, dtype=bool)
        by_min: dict[str, float] = {}
        by_ticks: dict[str, np.ndarray] = {}
        for obs, k0, k1 in spans:
            in_force = np.zeros(K, dtype=bool)
            in_force[max(k0, 0) : max(k1, 0)] = True
            with np.errstate(invalid="ignore"):
                clr = clearance(obs, flat).reshape(K, n)
            # Only present vessels, only while the obstacle was in force, count.
            clr = np.where(valid & in_force[:, None], clr, np.inf)
            hit = (clr < obs.r_o).any(axis=1)
            violated |= hit
            by_min[obs.id] = min(by_min.get(obs.id, np.inf), float(clr.min()))
            by_ticks[obs.id] = by_ticks.get(obs.id, np.zeros(K, dtype=bool)) | hit
        low = min(by_min.values())
        out["min_obstacle_clearance_m"] = low if math.isfinite(low) else None  # None: no vessel ever near one in force
        out["obstacle_violations"] = int(np.count_nonzero(violated))
        out["min_obstacle_clearance_by_obstacle_m"] = {k: (v if math.isfinite(v) else None) for k, v in by_min.items()}
        out["obstacle_violations_by_obstacle"] = {k: int(np.count_nonzero(v)) for k, v in by_ticks.items()}
    else:
        out["min_obstacle_clearance_m"] = None
        out["obstacle_violations"] = 0

    n_present = np.maximum(present.sum(axis=1), 1)
    centroid = np.nansum(pos, axis=1) / n_present[:, None]
    dev = pos - centroid[:, None, :]
    sigma = np.nansum(dev * dev, axis=(1, 2)) / n_present**2
    target = traj["target"]
    cerr = np.hypot(*(centroid - target[:, :2]).T)

    waypoints = []
    leg_start = 0.0
    starts = scn.orders.leg_starts(sim_time)
    for (tc, tgt), leg_t0 in zip(scn.orders.checkpoints(sim_time), starts):
        k = int(round(tc / dt))
        if k >= len(t):
            continue
        dist = np.hypot(*(centroid - tgt[None, :2]).T)
        settle = settling_time(t, dist, leg_start, tc, SETTLE_THRESHOLD)
        # Late, never unsafe: the first time after the leg starts that the centroid came within
        # REACHED_RADIUS, whenever that was (also after the checkpoint's time); due at ``tc``.
        after = np.nonzero((t >= leg_t0 - 1e-9) & (dist < REACHED_RADIUS))[0]
        reached = float(t[after[0]]) if after.size else None
        waypoints.append(
            {
                "time_s": float(tc),
                "target": [float(tgt[0]), float(tgt[1]), float(tgt[2])],
                "centroid": [float(centroid[k, 0]), float(centroid[k, 1])],
                "centroid_error_m": float(np.hypot(*(centroid[k] - tgt[:2]))),
                "sigma": float(sigma[k]),
                "sigma_error": float(sigma[k] - tgt[2]),
                "settling_time_s": settle,
                "leg_start_s": float(leg_t0),
                "reached_at_s": reached,
                "arrival_delay_s": None if reached is None else reached - float(tc),
            }
        )
        leg_start = tc
    out["waypoints"] = waypoints
    out["waypoints_reached"] = sum(w["reached_at_s"] is not None for w in waypoints)
    delays = [w["arrival_delay_s"] for w in waypoints if w["arrival_delay_s"] is not None]
    out["max_arrival_delay_s"] = max(delays) if delays else None
    out["settle_threshold_m"] = SETTLE_THRESHOLD
    out["reached_radius_m"] = REACHED_RADIUS
    out["centroid_error_rms_m"] = float(np.sqrt(np.mean(cerr * cerr)))
    out["sigma_error_rms"] = float(np.sqrt(np.mean((sigma - target[:, 2]) ** 2)))

    # Trap 16: a stall is a slow centroid while far from the goal (reported, not fixed).
    cspeed = np.hypot(*np.gradient(centroid, dt, axis=0).T)
    stalled = (cspeed < STALL_SPEED) & (cerr > STALL_DISTANCE) & (t > 2.0)
    out["stall_s"] = float(np.count_nonzero(stalled) * dt)

    # Control effort is what the hull received (after actuator limits), over the applied ticks.
    tau = traj["tau_applied"][:-1] if "tau_applied" in traj else traj["tau"]
    tau = np.where(present[: len(tau), :, None], np.nan_to_num(tau), 0.0)
    out["control"] = {
        "tau_u_rms_n": float(np.sqrt(np.mean(tau[:, :, 0] ** 2))),
        "tau_r_rms_nm": float(np.sqrt(np.mean(tau[:, :, 1] ** 2))),
        "tau_u_max_abs_n": float(np.abs(tau[:, :, 0]).max()),
        "tau_r_max_abs_nm": float(np.abs(tau[:, :, 1]).max()),
        "chattering_u_per_s": _chattering_index(tau[:, :, 0], dt),
        "chattering_r_per_s": _chattering_index(tau[:, :, 1], dt),
    }
    out["plausibility"] = plausibility(scn, traj, present)
    if "pair_clamps" in traj:
        out["law_pair_clamp_events"] = int(traj["pair_clamps"].sum())
        out["law_obstacle_clamp_events"] = int(traj["obstacle_clamps"].sum())
    last = [int(np.nonzero(present[:, i])[0][-1]) if present[:, i].any() else 0 for i in range(state.shape[1])]
    out["final_states"] = {
        str(vid): dict(zip(("x", "y", "psi", "u", "v", "r"), (float(c) for c in state[last[i], i]))) for i, vid in enumerate(scn.vessel_ids)
    }
    out["lost_vessels"] = [
        {"id": int(vid), "last_tick": last[i], "last_time_s": float(t[last[i]])}
        for i, vid in enumerate(scn.vessel_ids)
        if not present[max(0, len(t) - 1 - round(lost_grace_s / dt)) :, i].any()
    ]
    if extra:
        out.update(extra)
    return out
