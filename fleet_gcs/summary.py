"""The run scorecard (``summary.json``), computed the same way for every engine.

Input is a trajectory: per control tick k = 0…K (t_k = k/f_c) the state of every vessel, the
command it computed, and the target X_h. Pair distances and obstacle clearances are evaluated at
the control ticks (the instants the law sees).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

import numpy as np

from model.contacts import POINT_HULL_M, TrafficTrack, hull_clearance
from model.obstacles import EDGE_CHUNK, Obstacle, Polygon, box_distance, clearance
from model.passages import OUTER_SPREAD, banks_r_o, chord_widths
from model.scenario import Scenario

from . import package_version
from .encounters import excuse_stand_on_acting_for_others, judge
from .trajectory_store import MemStore

STALL_WINDOW_S = 5.0  # [s] a stall: over this much sim time the centroid advanced ...
STALL_ADVANCE_M = 2.0  # [m] ... less than this towards the goal in force ...
STALL_NEAR_M = 3.0  # [m] ... while that goal is farther than this (issue 15)
MAX_STALL_EVENTS = 100  # summary.json lists at most this many stall events (stalled_s counts them all)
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


def _box_distance(boxes: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k,) the distance from each point to the nearest of ``boxes`` (m, 4: x0, y0, x1, y1), in blocks."""
    out = np.empty(len(points))
    step = max(1, 200_000 // len(boxes))
    for i in range(0, len(points), step):
        out[i : i + step] = box_distance(boxes, points[i : i + step]).min(axis=1)
    return out


def _clearance_where(obs: Obstacle, points: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The signed clearance of ``points`` (k, 2) from ``obs`` where ``mask``, +inf elsewhere and
    wherever it cannot matter to the scorecard: a point whose distance to the obstacle's bounding
    box exceeds both its r_o (no violation) and the exact clearance of the point nearest the box
    (not the least clearance) is never measured exactly. The scorecard's figures are unchanged;
    its cost follows the points near the obstacle, not the run's length times the outline's size."""
    out = np.full(len(points), np.inf)
    idx = np.nonzero(mask)[0]
    if idx.size == 0:
        return out
    p = points[idx]
    lb = _box_distance(np.array([obs.bbox]), p)
    if isinstance(obs, Polygon) and len(obs.vertices) > 2 * EDGE_CHUNK:
        # Tighter for a large outline: the nearest of its index's root boxes (a point inside the
        # outline's own box may be inside the outline: it is always measured).
        lb = np.where(lb > 0.0, _box_distance(obs.chunks.levels[-1][0], p), 0.0)
    j = int(np.argmin(lb))
    with np.errstate(invalid="ignore"):
        u = float(clearance(obs, p[j : j + 1])[0])
        # (a bound may round above the distance it bounds: a margin, and the nearest point itself)
        near = lb <= max(u, obs.r_o) + 1e-6 * (1.0 + abs(u))
        near[j] = True
        out[idx[near]] = clearance(obs, p[near])
    return out


def obstacle_clearances(scn: Scenario, positions: np.ndarray) -> np.ndarray:
    """(K, n, m) signed clearance of each vessel to each obstacle's true outline [m]."""
    K, n, _ = positions.shape
    flat = positions.reshape(-1, 2)
    cols = [clearance(obs, flat).reshape(K, n) for obs in scn.obstacles]
    return np.stack(cols, axis=2) if cols else np.zeros((K, n, 0))


class TrajectoryStore(Protocol):
    """Where the scorecard reads a trajectory from, a window of ticks at a time: the arrays of an
    in-process run (``trajectory_store.MemStore``), or a long run's record on disk
    (``trajectory_store.DiskStore``), so scoring a run of days needs memory for one window, not
    for the run."""

    rows: int  # ticks 0…rows-1
    window: int  # ticks per read

    def __contains__(self, name: object) -> bool: ...
    def read(self, name: str, k0: int, k1: int) -> np.ndarray: ...  # rows k0…k1-1
    def scratch(self, name: str, row_shape: tuple[int, ...]) -> None: ...  # a float64 column of its own
    def write(self, name: str, k0: int, values: np.ndarray) -> None: ...  # into a scratch column


def _windows(store: TrajectoryStore, k0: int = 0, k1: int | None = None) -> Iterator[tuple[int, int]]:
    k1 = store.rows if k1 is None else k1
    for a in range(k0, k1, store.window):
        yield a, min(a + store.window, k1)


def _present(store: TrajectoryStore, a: int, b: int, n: int) -> np.ndarray:
    # ``present`` (K, n): the vessel was in the fleet at that tick (a multi-process run loses a
    # vessel whose agent dies). Absent rows are NaN in the trajectory and left out of every metric.
    return store.read("present", a, b).astype(bool) if "present" in store else np.ones((b - a, n), dtype=bool)


def _settling_time(store: TrajectoryStore, dist_of: Any, t0: float, t1: float, threshold: float) -> float | None:
    """First time in [t0, t1] after which the distance stays below ``threshold`` until t1 (from t0)."""
    first_t = last_above_t = None
    last = math.inf
    after_last_above = False
    for a, b in _windows(store):
        t = store.read("t", a, b)
        sel = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
        if not sel.any():
            continue
        tt, ee = t[sel], dist_of(a, b)[sel]
        first_t = float(tt[0]) if first_t is None else first_t
        above = np.nonzero(ee >= threshold)[0]
        if len(above):
            last_above_t, after_last_above = None, True
            if above[-1] + 1 < len(tt):
                last_above_t, after_last_above = float(tt[above[-1] + 1]), False
        elif after_last_above:
            last_above_t, after_last_above = float(tt[0]), False
        last = float(ee[-1])
    if first_t is None or last >= threshold:
        return None
    return (first_t if last_above_t is None else last_above_t) - t0


SCHEMA_VERSION = 1  # of summary.json (docs/summary-format.md): raised when a key changes meaning or goes


def summarize(scn: Scenario, traj: dict[str, np.ndarray], **kw: Any) -> dict[str, Any]:
    """The scorecard of a trajectory held in memory (the keywords of :func:`score`)."""
    return score(scn, MemStore(len(traj["t"]), arrays=traj), **kw)


def score(
    scn: Scenario,
    store: TrajectoryStore,
    *,
    engine: str,
    seed: int,
    wall_time_s: float,
    extra: dict[str, Any] | None = None,
    lost_grace_s: float = 0.0,
    obstacles_in_force: Sequence[tuple[Obstacle, int, int]] | None = None,
    contacts_in_force: Sequence[tuple[TrafficTrack, int, int]] | None = None,
    assigned: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The scorecard, read a window of ticks at a time (one window for a run held in memory,
    with the same numbers as a single pass over the arrays). ``obstacles_in_force``: (obstacle,
    first row, end row) for each obstacle and the rows it was in force (obstacles added or
    removed at run time); by default the scenario's obstacles over the whole run.
    ``contacts_in_force``: likewise for scripted ships (``fleet-gcs contact add|remove``).
    ``assigned``: the encounter class the swarm's rules layer gave each ship (by id), where the
    run recorded it (:mod:`fleet_gcs.encounters`)."""
    K = store.rows
    n = len(scn.vessel_ids)
    dt = scn.timing.control_period_s
    t_first, t_last = float(store.read("t", 0, 1)[0]), float(store.read("t", K - 1, K)[0])
    sim_time = t_last - t_first
    r_r = scn.safe.r_r
    spans = list(obstacles_in_force) if obstacles_in_force is not None else [(o, 0, K) for o in scn.obstacles]
    has_applied = "tau_applied" in store
    control_rows = K - 1 if has_applied else K  # the effort of a tick is applied until the next one
    applied_name = "tau_applied" if has_applied else "tau"
    for name, shape in (("dmin", ()), ("centroid", (2,)), ("sigma", ()), ("cerr", ())):
        store.scratch(name, shape)

    diverged_at = None
    dmin_low, pair_violations = math.inf, 0
    violated = 0
    by_min: dict[str, float] = {}
    by_ticks: dict[str, int] = {}
    contact_hit = 0
    ships = list(contacts_in_force) if contacts_in_force is not None else [(tr, 0, K) for tr in scn.contacts]
    contact_min: dict[str, float] = {tr.id: math.inf for tr, _, _ in ships}
    contact_ticks: dict[str, int] = {tr.id: 0 for tr, _, _ in ships}
    cerr_sq = sig_sq = 0.0
    eff_sq = [0.0, 0.0]
    eff_max = [0.0, 0.0]
    tv = np.zeros((2, n))
    sq = np.zeros((2, n))
    prev_tau: np.ndarray | None = None
    peaks: dict[str, float | None] = {"tau_u": None, "tau_r": None, "u": None, "r": None}
    saturated = [0, 0]
    n_live = 0
    clamps = [0, 0]
    last_present = np.full(n, -1)
    for a, b in _windows(store):
        t = store.read("t", a, b)
        state = store.read("state", a, b)
        present = _present(store, a, b, n)
        pos = np.where(present[:, :, None], state[:, :, :2], np.nan)
        # A run that blew up (e.g. a control rate too low for the boundary layer, trap 14) is
        # reported as diverged at the first tick with a non-finite or absurd state of a present vessel.
        with np.errstate(invalid="ignore"):
            bad = ((~np.isfinite(state).all(axis=2) | (np.abs(state[:, :, :2]) > 1e7).any(axis=2)) & present).any(axis=1)
        if diverged_at is None and bad.any():
            diverged_at = float(t[np.argmax(bad)])
        with np.errstate(invalid="ignore"):
            dmin = min_pair_distance(np.where(bad[:, None, None], 0.0, pos))  # a diverged tick counts as a collision
        store.write("dmin", a, dmin)
        dmin_low = min(dmin_low, float(dmin.min()))
        pair_violations += int(np.count_nonzero(dmin < r_r))

        if spans:
            valid = present & np.isfinite(pos).all(axis=2)  # a diverged state is scored as a collision above, not here
            flat = np.where(valid[:, :, None], pos, 0.0).reshape(-1, 2)
            hit_any = np.zeros(b - a, dtype=bool)
            hit_by: dict[str, np.ndarray] = {}
            ks = np.arange(a, b)
            for obs, k0, k1 in spans:
                in_force = (ks >= max(k0, 0)) & (ks < max(k1, 0))
                # Only present vessels, only while the obstacle was in force, count.
                clr = _clearance_where(obs, flat, (valid & in_force[:, None]).reshape(-1)).reshape(b - a, n)
                hit = (clr < obs.r_o).any(axis=1)
                hit_any |= hit
                by_min[obs.id] = min(by_min.get(obs.id, np.inf), float(clr.min()))
                hit_by[obs.id] = hit_by.get(obs.id, np.zeros(b - a, dtype=bool)) | hit
            violated += int(np.count_nonzero(hit_any))
            for oid, hit in hit_by.items():
                by_ticks[oid] = by_ticks.get(oid, 0) + int(np.count_nonzero(hit))

        window_hit = np.zeros(b - a, dtype=bool)  # a vessel inside some contact's r_o
        if ships:
            # Every hull on the water counts, each ship at its true scripted place while in force.
            valid = present & np.isfinite(pos).all(axis=2)
            ks = np.arange(a, b)
            for tr, k0, k1 in ships:
                in_force = (ks >= max(k0, 0)) & (ks < max(k1, 0))
                if not in_force.any():
                    continue
                where = tr.positions(t)
                with np.errstate(invalid="ignore"):
                    clr = hull_clearance(where[:, :2], where[:, 2], tr.length, tr.beam, np.where(valid[:, :, None], pos, 0.0))
                clr = np.where(valid & in_force[:, None] & np.isfinite(clr), clr, np.inf)
                hit = (clr < tr.r_o).any(axis=1)
                window_hit |= hit
                contact_min[tr.id] = min(contact_min[tr.id], float(clr.min()))
                contact_ticks[tr.id] += int(np.count_nonzero(hit))
        if "adrift" in store:
            # Lost vessels' hulls after the loss (adrift): kept clear of by r_r, like any pair.
            adrift = store.read("adrift", a, b)
            valid = present & np.isfinite(pos).all(axis=2)
            for j in np.nonzero(adrift.any(axis=0))[0]:
                hull = np.where(adrift[:, j, None], state[:, j, :2], np.nan)
                with np.errstate(invalid="ignore"):
                    clr = np.hypot(*(pos - hull[:, None, :]).transpose(2, 0, 1)) - 0.5 * POINT_HULL_M
                clr = np.where(valid & np.isfinite(clr), clr, np.inf)
                name = f"vessel-{scn.vessel_ids[j]}"
                hit = (clr < r_r).any(axis=1)
                window_hit |= hit
                contact_min[name] = min(contact_min.get(name, np.inf), float(clr.min()))
                contact_ticks[name] = contact_ticks.get(name, 0) + int(np.count_nonzero(hit))
        contact_hit += int(np.count_nonzero(window_hit))

        n_present = np.maximum(present.sum(axis=1), 1)
        centroid = np.nansum(pos, axis=1) / n_present[:, None]
        dev = pos - centroid[:, None, :]
        sigma = np.nansum(dev * dev, axis=(1, 2)) / n_present**2
        target = store.read("target", a, b)
        cerr = np.hypot(*(centroid - target[:, :2]).T)
        store.write("centroid", a, centroid)
        store.write("sigma", a, sigma)
        store.write("cerr", a, cerr)
        cerr_sq += float(np.sum(cerr * cerr))
        sig_sq += float(np.sum((sigma - target[:, 2]) ** 2))

        # Control effort is what the hull received (after actuator limits), over the applied ticks.
        c1 = min(b, control_rows)
        if c1 > a:
            live = present[: c1 - a]
            tau = np.where(live[:, :, None], np.nan_to_num(store.read(applied_name, a, c1)), 0.0)
            for j in (0, 1):
                eff_sq[j] += float(np.sum(tau[:, :, j] ** 2))
                eff_max[j] = max(eff_max[j], float(np.abs(tau[:, :, j]).max()))
                col = tau[:, :, j] if prev_tau is None else np.concatenate([prev_tau[None, :, j], tau[:, :, j]])
                tv[j] += np.abs(np.diff(col, axis=0)).sum(axis=0)
                sq[j] += np.sum(tau[:, :, j] * tau[:, :, j], axis=0)
            prev_tau = tau[-1]
            # Could a real hull have done this? Peaks of what the hull received and did, and the
            # share of applied ticks with each actuator at its limit (issue 11).
            applied = store.read(applied_name, a, c1)
            commanded = store.read("tau", a, c1)
            n_live += int(live.sum())
            for j, (key, limit) in enumerate((("tau_u", scn.limits.tau_u_max), ("tau_r", scn.limits.tau_r_max))):
                peaks[key] = _peak(peaks[key], applied[:, :, j], live)
                if limit is not None:
                    saturated[j] += int(((np.abs(np.nan_to_num(commanded[:, :, j])) >= limit * (1.0 - 1e-9)) & live).sum())
        peaks["u"] = _peak(peaks["u"], state[:, :, 3], present)
        peaks["r"] = _peak(peaks["r"], state[:, :, 5], present)
        if "pair_clamps" in store:
            clamps[0] += int(store.read("pair_clamps", a, b).sum())
            clamps[1] += int(store.read("obstacle_clamps", a, b).sum())
        rows_present = present.any(axis=0)
        last_present = np.where(rows_present, a + (b - a - 1) - np.argmax(present[::-1], axis=0), last_present)

    out: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "package_version": package_version(),
        "engine": engine,
        "diverged_at_s": diverged_at,
        "scenario": scn.name,
        "scenario_file": scn.path,
        "scenario_sha256": scn.source_sha256,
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
        "min_pair_distance_m": dmin_low if math.isfinite(dmin_low) else None,
        "pair_violations": pair_violations,
        # The value the minimum pair distance settles at: its median over the second half of the run.
        "pair_distance_settled_m": _settled_median(store, K) if math.isfinite(dmin_low) else None,
    }
    if spans:
        low = min(by_min.values())
        out["min_obstacle_clearance_m"] = low if math.isfinite(low) else None  # None: no vessel ever near one in force
        out["obstacle_violations"] = violated
        out["min_obstacle_clearance_by_obstacle_m"] = {k: (v if math.isfinite(v) else None) for k, v in by_min.items()}
        out["obstacle_violations_by_obstacle"] = by_ticks
    else:
        out["min_obstacle_clearance_m"] = None
        out["obstacle_violations"] = 0
    # Contacts (hulls that are not the swarm's): the closest any vessel came to any hull's outline,
    # and the ticks with a vessel inside a contact's r_o (None and 0: no contact in the run).
    low = min(contact_min.values(), default=math.inf)
    out["min_contact_clearance_m"] = low if math.isfinite(low) else None
    out["contact_violations"] = contact_hit
    if contact_min:
        out["min_contact_clearance_by_contact_m"] = {k: (v if math.isfinite(v) else None) for k, v in contact_min.items()}
        out["contact_violations_by_contact"] = contact_ticks

    waypoints = []
    leg_start = 0.0
    starts = scn.orders.leg_starts(sim_time)
    for (tc, tgt), leg_t0 in zip(scn.orders.checkpoints(sim_time), starts):
        k = int(round(tc / dt))
        if k >= K:
            continue

        def dist_of(a: int, b: int, tgt: np.ndarray = tgt) -> np.ndarray:
            return np.hypot(*(store.read("centroid", a, b) - tgt[None, :2]).T)

        settle = _settling_time(store, dist_of, leg_start, tc, SETTLE_THRESHOLD)
        # Late, never unsafe: the first time after the leg starts that the centroid came within
        # REACHED_RADIUS, whenever that was (also after the checkpoint's time); due at ``tc``.
        reached = None
        for a, b in _windows(store):
            t = store.read("t", a, b)
            after = np.nonzero((t >= leg_t0 - 1e-9) & (dist_of(a, b) < REACHED_RADIUS))[0]
            if after.size:
                reached = float(t[after[0]])
                break
        approach = _approach(store, tgt[:2], leg_t0, reached)
        c_k, s_k = store.read("centroid", k, k + 1)[0], float(store.read("sigma", k, k + 1)[0])
        waypoints.append(
            {
                "time_s": float(tc),
                "target": [float(tgt[0]), float(tgt[1]), float(tgt[2])],
                "centroid": [float(c_k[0]), float(c_k[1])],
                "centroid_error_m": float(np.hypot(*(c_k - tgt[:2]))),
                "sigma": s_k,
                "sigma_error": float(s_k - tgt[2]),
                "settling_time_s": settle,
                "leg_start_s": float(leg_t0),
                "reached_at_s": reached,
                "arrival_delay_s": None if reached is None else reached - float(tc),
                **approach,
            }
        )
        leg_start = tc
    out["waypoints"] = waypoints
    out["waypoints_reached"] = sum(w["reached_at_s"] is not None for w in waypoints)
    delays = [w["arrival_delay_s"] for w in waypoints if w["arrival_delay_s"] is not None]
    out["max_arrival_delay_s"] = max(delays) if delays else None
    out["settle_threshold_m"] = SETTLE_THRESHOLD
    out["reached_radius_m"] = REACHED_RADIUS
    out["centroid_error_rms_m"] = float(np.sqrt(cerr_sq / K))
    out["sigma_error_rms"] = float(np.sqrt(sig_sq / K))

    out["stalled_s"], out["stall_events"] = _stalls(scn, store, waypoints, dt, K)
    out["passages"] = _passages(scn, store, spans, dt, K)
    out["passage_s"] = float(sum(p["duration_s"] for p in out["passages"]))
    for w in waypoints:  # why each waypoint not reached was missed (issue 31)
        w["missed_because"] = _missed_because(w, out["stall_events"])
        del w["_circled_rad"], w["_overshoot_m"], w["_closing_m"]
    out["encounters"] = _encounters(scn, store, waypoints, ships, contact_min, assigned or {}, dt)

    rms = np.sqrt(sq / max(control_rows, 1))
    chatter = tv / (dt * (control_rows - 1)) if control_rows > 1 else np.zeros_like(tv)
    index = np.where(rms > 0, chatter / np.where(rms > 0, rms, 1.0), 0.0)
    n_eff = max(control_rows * n, 1)
    out["control"] = {
        "tau_u_rms_n": float(np.sqrt(eff_sq[0] / n_eff)),
        "tau_r_rms_nm": float(np.sqrt(eff_sq[1] / n_eff)),
        "tau_u_max_abs_n": eff_max[0],
        "tau_r_max_abs_nm": eff_max[1],
        "chattering_u_per_s": float(np.mean(index[0])),
        "chattering_r_per_s": float(np.mean(index[1])),
    }
    plaus: dict[str, Any] = {
        "tau_u_peak_n": peaks["tau_u"],
        "tau_r_peak_nm": peaks["tau_r"],
        "u_peak_ms": peaks["u"],
        "r_peak_rads": peaks["r"],
        "tau_u_limit_n": scn.limits.tau_u_max,
        "tau_r_limit_nm": scn.limits.tau_r_max,
    }
    for j, (name, limit) in enumerate((("tau_u", scn.limits.tau_u_max), ("tau_r", scn.limits.tau_r_max))):
        plaus[f"{name}_saturated_share"] = 0.0 if limit is None else float(saturated[j]) / max(n_live, 1)
    out["plausibility"] = plaus
    if "pair_clamps" in store:
        out["law_pair_clamp_events"] = clamps[0]
        out["law_obstacle_clamp_events"] = clamps[1]
    last = [int(k) if k >= 0 else 0 for k in last_present]
    out["final_states"] = {
        str(vid): dict(zip(("x", "y", "psi", "u", "v", "r"), (float(c) for c in store.read("state", last[i], last[i] + 1)[0, i])))
        for i, vid in enumerate(scn.vessel_ids)
    }
    out["lost_vessels"] = [
        {"id": int(vid), "last_tick": last[i], "last_time_s": float(store.read("t", last[i], last[i] + 1)[0])}
        for i, vid in enumerate(scn.vessel_ids)
        if last_present[i] < max(0, K - 1 - round(lost_grace_s / dt))
    ]
    if extra:
        out.update(extra)
    return out


def _encounters(
    scn: Scenario,
    store: TrajectoryStore,
    waypoints: list[dict[str, Any]],
    ships: list[tuple[TrafficTrack, int, int]],
    cpa: dict[str, float],
    assigned: dict[str, str],
    dt: float,
) -> list[dict[str, Any]]:
    """Each scripted ship's encounter with the swarm (:func:`fleet_gcs.encounters.judge`), from
    the centroid and the ship sampled once a second over the rows it was in force."""
    if not ships:
        return []
    stride = max(int(round(1.0 / dt)), 1)
    ts, cs = [], []
    for a, b in _windows(store):
        first = -(-a // stride) * stride
        rows = np.arange(first, b, stride) - a
        if rows.size:
            ts.append(store.read("t", a, b)[rows])
            cs.append(store.read("centroid", a, b)[rows])
    times, centroid = np.concatenate(ts), np.concatenate(cs)
    goals = _goals(scn, waypoints, times)
    # What "holding its course" means in speed: what the swarm cruises at (the 90th percentile of
    # its centroid's speed over the run), at most its reference's pace.
    speed = np.hypot(*np.nan_to_num(np.gradient(centroid, times, axis=0)).T) if len(times) > 2 else np.zeros(1)
    planned = min(_planned_speed(scn), max(float(np.percentile(speed, 90)), 0.5))
    out = []
    for tr, k0, k1 in ships:
        rows = (np.arange(times.size) * stride >= max(k0, 0)) & (np.arange(times.size) * stride < max(k1, 0))
        low = cpa.get(tr.id, math.inf)
        c = np.where(rows[:, None], centroid, np.nan)
        out.append(judge(tr, times, c, goals, low if math.isfinite(low) else None, planned_speed=planned, assigned=assigned.get(tr.id)))
    return excuse_stand_on_acting_for_others(out)


def _planned_speed(scn: Scenario) -> float:
    """The speed the swarm's reference cruises at [m/s]: the late-orders pace within the envelope
    (vessel_agent.law.step.order_reference), else the law's speed cap."""
    if scn.options.late_orders and scn.limits.tau_u_max is not None and scn.limits.tau_r_max is not None:
        from model.envelope import Envelope

        env = Envelope.of(scn.hull, scn.limits, scn.realistic, v_max=scn.gains.v_max, xi_r_max=scn.gains.xi_r_max)
        return scn.realistic.ref_speed_share * env.cruise_speed
    return scn.gains.v_max


def _goals(scn: Scenario, waypoints: list[dict[str, Any]], t: np.ndarray) -> np.ndarray:
    """(k, 2) the goal in force at each time ``t``: for waypoints, the first one whose leg has
    started and that the centroid has not reached yet (a late swarm is still going to it), NaN
    while every started one has been reached (holding station is not a stall); for a track, its
    target on the clock."""
    orders = scn.orders
    if orders.kind == "track":  # piecewise linear on the clock, held at both ends: Orders.target's X_h
        xs, ys = zip(*orders.points)
        return np.column_stack([np.interp(t, orders.times, xs), np.interp(t, orders.times, ys)]).reshape(-1, 2)
    goals = np.full((len(t), 2), np.nan)
    pending = np.ones(len(t), dtype=bool)
    for w in waypoints:
        started = t >= w["leg_start_s"] - 1e-9
        unreached = np.ones(len(t), dtype=bool) if w["reached_at_s"] is None else t < w["reached_at_s"]
        take = pending & started & unreached
        goals[take] = w["target"][:2]
        pending &= ~take
    return goals


def _stalls(
    scn: Scenario, store: TrajectoryStore, waypoints: list[dict[str, Any]], dt: float, K: int
) -> tuple[float, list[dict[str, Any]]]:
    """Issue 15's stall: a tick at which the centroid advanced less than STALL_ADVANCE_M towards
    the goal in force over the last STALL_WINDOW_S, while that goal is farther than STALL_NEAR_M.
    Displacement, not speed: hulls spinning in place keep the centroid's speed up, not its
    progress. Returns (stalled sim time [s], the stall events: maximal runs of stalled ticks)."""
    W = max(int(round(STALL_WINDOW_S / dt)), 1)
    stalled = 0
    events: list[dict[str, Any]] = []
    run_start: int | None = None
    goal_at_start: np.ndarray | None = None

    def close(k_end: int) -> None:
        nonlocal run_start
        if run_start is not None and len(events) < MAX_STALL_EVENTS:
            t0 = float(store.read("t", run_start, run_start + 1)[0])
            t1 = float(store.read("t", k_end - 1, k_end)[0]) + dt
            c0 = store.read("centroid", run_start, run_start + 1)[0]
            events.append(
                {
                    "start_s": t0,
                    "end_s": t1,
                    "duration_s": t1 - t0,
                    "centroid": [float(c0[0]), float(c0[1])],
                    "goal": [float(goal_at_start[0]), float(goal_at_start[1])] if goal_at_start is not None else None,
                }
            )
        run_start = None

    for a, b in _windows(store):
        lo = max(a - W, 0)
        cen = store.read("centroid", lo, b)
        t = store.read("t", a, b)
        here = cen[a - lo :]
        ks = np.arange(a, b)
        back = cen[np.maximum(ks - W, 0) - lo]
        goals = _goals(scn, waypoints, t)
        to_goal = goals - back
        dist_back = np.hypot(to_goal[:, 0], to_goal[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            advance = np.einsum("ij,ij->i", here - back, to_goal) / dist_back
        with np.errstate(invalid="ignore"):
            far = np.hypot(*(goals - here).T) > STALL_NEAR_M
            flag = (ks >= W) & far & np.isfinite(advance) & (advance < STALL_ADVANCE_M)
        stalled += int(np.count_nonzero(flag))
        # Where a run of stalled ticks starts (+1) or ends (-1), the window's first tick compared
        # with the run carried over from the window before.
        change = np.diff(np.concatenate(([int(run_start is not None)], flag.astype(np.int8))))
        for i in np.flatnonzero(change):
            if change[i] > 0:
                run_start, goal_at_start = a + int(i), goals[i]
            else:
                close(a + int(i))
    close(K)
    return float(stalled * dt), events


# Why a waypoint was missed (issue 31): the centroid went round it at least this much within
# CIRCLING_NEAR_M of it (three quarters of a turn), ...
CIRCLING_RAD = 1.5 * math.pi
CIRCLING_NEAR_M = 4.0 * REACHED_RADIUS
# ... or it was still closing on it by at least STALL_ADVANCE_M over the run's last STALL_WINDOW_S.


def _approach(store: TrajectoryStore, target: np.ndarray, t0: float, reached: float | None) -> dict[str, Any]:
    """How the centroid came at a checkpoint from ``t0`` until it reached it (or the run's end):
    its closest distance and when; and, kept for :func:`_missed_because`, how far it went past
    the target along its way in (from where it was at ``t0``), how far the centroid's bearing from
    the target turned while within CIRCLING_NEAR_M of it (the most in one stay), and how much
    nearer it got over the last STALL_WINDOW_S."""
    closest, closest_at = math.inf, None
    origin: np.ndarray | None = None
    past = -math.inf
    swept, run_lo, run_hi, prev = 0.0, math.inf, -math.inf, None  # the bearing's unwrapped span per stay
    tail: deque[tuple[float, float]] = deque()  # (t, distance) over the last STALL_WINDOW_S
    for a, b in _windows(store):
        t = store.read("t", a, b)
        sel = (t >= t0 - 1e-9) & (t <= (math.inf if reached is None else reached) + 1e-9)
        if not sel.any():
            continue
        c = store.read("centroid", a, b)[sel]
        tt = t[sel]
        ok = np.isfinite(c).all(axis=1)
        c, tt = c[ok], tt[ok]
        if not len(c):
            continue
        rel = c - target[None, :]
        d = np.hypot(rel[:, 0], rel[:, 1])
        i = int(np.argmin(d))
        if d[i] < closest:
            closest, closest_at = float(d[i]), float(tt[i])
        if origin is None:
            origin = c[0]
        way = target - origin
        norm = math.hypot(float(way[0]), float(way[1]))
        if norm > 0.0:
            past = max(past, float(np.max(rel @ (way / norm))))
        bearing = np.arctan2(rel[:, 1], rel[:, 0])
        near = np.flatnonzero(d < CIRCLING_NEAR_M)
        if near.size and near[0] != 0:
            prev = None  # the stay carried from the window before ended
        for run in np.split(near, np.flatnonzero(np.diff(near) > 1) + 1) if near.size else ():
            if run[0] != 0:
                prev, run_lo, run_hi = None, math.inf, -math.inf
            seg = bearing[run]
            first = float(seg[0]) if prev is None else prev + math.remainder(float(seg[0]) - prev, 2.0 * math.pi)
            turns = np.mod(np.diff(seg) + math.pi, 2.0 * math.pi) - math.pi  # each tick's turn of the bearing
            unwrapped = first + np.concatenate(([0.0], np.cumsum(turns)))
            run_lo, run_hi = min(run_lo, float(unwrapped.min())), max(run_hi, float(unwrapped.max()))
            swept = max(swept, run_hi - run_lo)
            prev = float(unwrapped[-1])
        if not near.size or near[-1] != len(d) - 1:
            prev, run_lo, run_hi = None, math.inf, -math.inf
        step = float(tt[-1] - tt[0]) / (len(tt) - 1) if len(tt) > 1 else 0.0
        keep = len(tt) if step <= 0.0 else min(len(tt), int(STALL_WINDOW_S / step) + 2)  # enough for the last window
        tail.extend(zip(tt[-keep:].tolist(), d[-keep:].tolist()))
        horizon = tail[-1][0] - STALL_WINDOW_S
        while len(tail) > 1 and tail[1][0] <= horizon:
            tail.popleft()
    closing = tail[0][1] - tail[-1][1] if len(tail) > 1 and tail[-1][0] - tail[0][0] >= STALL_WINDOW_S - 1e-6 else 0.0
    return {
        "closest_m": None if closest_at is None else closest,
        "closest_at_s": closest_at,
        "_overshoot_m": past,
        "_circled_rad": swept,
        "_closing_m": closing,
    }


def _missed_because(w: dict[str, Any], stalls: list[dict[str, Any]]) -> list[str] | None:
    """Why the centroid never came within the reached radius of a checkpoint (None: it did), in
    the scorecard's words: ``overshoot`` (it went more than the radius past the target along its
    way in), ``circling`` (it went round the target, three quarters of a turn or more, close to it),
    ``stalled`` (a stall towards it, :func:`_stalls`), ``still_closing`` (the run ended while it was
    getting nearer), or ``held_off`` (none of these: it stopped short)."""
    if w["reached_at_s"] is not None:
        return None
    why = []
    if w["_overshoot_m"] > REACHED_RADIUS:
        why.append("overshoot")
    if w["_circled_rad"] >= CIRCLING_RAD:
        why.append("circling")
    goal = w["target"][:2]
    if any(
        e["goal"] is not None and math.hypot(e["goal"][0] - goal[0], e["goal"][1] - goal[1]) < 1e-6 and e["end_s"] > w["leg_start_s"]
        for e in stalls
    ):
        why.append("stalled")
    if w["_closing_m"] >= STALL_ADVANCE_M:
        why.append("still_closing")
    return why or ["held_off"]


# The passages a run went through (issue 31): where the narrowest chord of free water through the
# centroid (model.passages) was narrower than the formation asked for, sampled every
# PASSAGE_STEP_S; at most MAX_PASSAGES listed.
PASSAGE_STEP_S = 0.5
PASSAGE_EXIT = 1.2  # a passage ends where the water is this much wider than the formation's width
MAX_PASSAGES = 100


def _passages(scn: Scenario, store: TrajectoryStore, spans: list[tuple[Obstacle, int, int]], dt: float, K: int) -> list[dict[str, Any]]:
    """Each stretch of the run in a passage: water across the centroid narrower than the
    formation's width, 2·OUTER_SPREAD·√(n·σ_d) (its outer hulls round its RMS radius, Eq. 2; σ_d of the scenario's orders at that
    time) plus twice the r_o of the banks (model.passages.banks_r_o). When it was entered and left, the narrowest water and the width asked
    for there, and the pairs inside: the closest pair and the ticks with a pair under r_r."""
    if not spans:
        return []
    n = len(scn.vessel_ids)
    step = max(1, int(round(PASSAGE_STEP_S / dt)))
    ks = np.arange(0, K, step)
    # Every step-th row (the first row of a window at or after a is a + (−a mod step)).
    cen = np.concatenate([store.read("centroid", a, b)[(-a) % step :: step] for a, b in _windows(store)]) if K else np.zeros((0, 2))
    t_s = np.concatenate([store.read("t", a, b)[(-a) % step :: step] for a, b in _windows(store)]) if K else np.zeros(0)
    # The formation the orders ask for (the reference asks a smaller one in narrow water: that
    # it fits is the point, not a reason to call the water wide).
    sig_d = np.array([scn.orders.sigma_d(float(t)) for t in t_s.tolist()])
    width, need = np.full(len(ks), np.inf), np.full(len(ks), 0.0)
    # The obstacles in force at each sample (usually the same set all run): one measure per set.
    sets: dict[tuple[int, ...], list[int]] = {}
    for i, k in enumerate(ks.tolist()):
        sets.setdefault(tuple(j for j, (_, k0, k1) in enumerate(spans) if k0 <= k < k1), []).append(i)
    for members, rows in sets.items():
        if not members:
            continue
        obs = [spans[j][0] for j in members]
        idx = np.array(rows)
        ok = np.isfinite(cen[idx]).all(axis=1)
        here = idx[ok]
        width[here] = chord_widths(cen[here], obs)
        need[here] = 2.0 * OUTER_SPREAD * np.sqrt(n * np.maximum(sig_d[here], 0.0)) + 2.0 * banks_r_o(cen[here], obs, width[here])
    # In a passage from where the water is narrower than asked for until it is PASSAGE_EXIT wider
    # again (a wavy bank does not cut one channel into many passages).
    narrow = np.zeros(len(ks), dtype=bool)
    inside = False
    for i, (wi, ni) in enumerate(zip(width.tolist(), need.tolist())):
        inside = wi < (PASSAGE_EXIT * ni if inside else ni)
        narrow[i] = inside
    out: list[dict[str, Any]] = []
    edges = np.diff(np.concatenate(([0], narrow.astype(np.int8), [0])))
    for i0, i1 in zip(np.flatnonzero(edges > 0), np.flatnonzero(edges < 0)):
        if len(out) >= MAX_PASSAGES:
            break
        k0, k1 = int(ks[i0]), min(int(ks[i1 - 1]) + step, K)
        j = i0 + int(np.argmin(width[i0:i1]))
        dmin = np.concatenate([store.read("dmin", a, b) for a, b in _windows(store, k0, k1)])
        t0 = float(store.read("t", k0, k0 + 1)[0])
        out.append(
            {
                "entered_s": t0,
                "left_s": t0 + (k1 - k0) * dt,
                "duration_s": (k1 - k0) * dt,
                "narrowest_m": float(width[j]),
                "needed_m": float(need[j]),
                "where": [float(cen[j, 0]), float(cen[j, 1])],
                "min_pair_distance_m": float(np.nanmin(dmin)) if np.isfinite(dmin).any() else None,
                "pair_violations": int(np.count_nonzero(dmin < scn.safe.r_r)),
            }
        )
    return out


def _peak(current: float | None, values: np.ndarray, mask: np.ndarray) -> float | None:
    """The larger of ``current`` and the largest |value| where ``mask`` (None while nothing was seen)."""
    if not values.size:
        return current
    peak = float(np.abs(np.where(mask, np.nan_to_num(values), 0.0)).max())
    return peak if current is None else max(current, peak)


MEDIAN_MAX_SAMPLES = 1 << 22  # a longer half-run is sampled evenly (every s-th tick) for the median


def _settled_median(store: TrajectoryStore, K: int) -> float:
    """Median of the minimum pair distance over the second half of the run (exact up to
    MEDIAN_MAX_SAMPLES ticks, evenly sampled beyond: memory stays bounded for a run of days)."""
    h = K // 2
    stride = max(1, -(-(K - h) // MEDIAN_MAX_SAMPLES))
    parts = []
    for a, b in _windows(store, h, K):
        first = a + (-(a - h)) % stride  # the next sampled tick at or after a
        if first < b:
            parts.append(store.read("dmin", first, b)[::stride])
    return float(np.median(np.concatenate(parts)))
