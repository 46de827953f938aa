"""Safety layers of the realistic law: exact small solvers and the constraints they solve.

Two exact solvers, both small enough to check against a general one (``tests/test_realistic_core.py``
compares them with SciPy):

* :func:`closest_in_polygon_disc`: the point nearest to a preferred velocity ``p`` inside the
  intersection of half-planes aᵢ·v ≤ bᵢ and a disc |v| ≤ R (a 2-D quadratic programme). Solved
  incrementally (Seidel's argument: if the optimum for the first k − 1 constraints violates the
  k-th, the new optimum lies on the k-th line, where the problem is one-dimensional), O(k²).
* :func:`closest_in_interval`: the same in one dimension, aᵢ·u ≤ cᵢ and lo ≤ u ≤ hi.

When the constraints leave nothing, both return the point that minimises the largest violation
(found by bisection on a uniform relaxation δ of every bᵢ, each step an exact feasibility solve),
and say so.

The constraints (all with the vessel's own velocity as the unknown, earth frame):

* :func:`barrier_terms`: the braking-distance barrier. The closing speed towards a neighbour or
  an obstacle may not exceed √(2·a·h), h the distance left before the safe distance (r +
  margin): a hull that can always decelerate at a stops before it. Inside the margin the barrier
  asks for an opening speed proportional to the intrusion. Between two vessels of the swarm each
  answers for half of the closing speed with its own velocity alone (the decentralised safety
  barrier certificate of Wang, Ames & Egerstedt): the two halves add up to the whole, and a
  vessel is never asked to run from one that closes on it from behind. A body that does not
  cooperate (an obstacle) is answered for in full, its own velocity counted.
* :func:`orca_constraints`: optimal reciprocal collision avoidance (van den Berg et al.): per
  neighbour the half-plane of velocities that leave its truncated velocity obstacle, each side
  taking half of the change; obstacles (zero velocity) take the whole change.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from model.obstacles import Obstacle, within_reach

_EPS = 1e-12
_BISECTION_STEPS = 60

# A body the law keeps clear of: an obstacle's outline and its velocity over ground [m/s] (zero
# for a fixed obstacle; a contact's for a moving one, vessel_agent.law.step.contact_bodies).
Body = tuple[Obstacle, np.ndarray]
_STILL = np.zeros(2)
_STILL.flags.writeable = False


def bodies(static: tuple[Obstacle, ...], moving: tuple[Body, ...] = ()) -> list[Body]:
    """The fixed obstacles (at rest) and the moving bodies, in that order."""
    return [(o, _STILL) for o in static] + list(moving)


def bodies_in_reach(
    static: tuple[Obstacle, ...], moving: tuple[Body, ...], p_own: np.ndarray, look: float, lookahead_s: float, margin_m: float
) -> Iterator[tuple[int, Obstacle, np.ndarray, float, float, np.ndarray, np.ndarray]]:
    """Each body of :func:`bodies` whose outline may lie within ``look`` of ``p_own``, grown by
    what the body itself runs in ``lookahead_s``: (its index, the obstacle, its velocity, its
    speed, the signed distance to its outline, the nearest outline point (from inside: pushed
    out, a metre along the normal) and the clearance radius r_o + ``margin_m`` as a (1,) array)."""
    here = p_own[None, :]
    for k, (obs, vel) in enumerate(bodies(static, moving)):
        speed = math.hypot(vel[0], vel[1])
        if not within_reach(obs, here, look + speed * lookahead_s)[0]:
            continue
        d, normal = obs.nearest(here)
        d0, n0 = float(d[0]), normal[0]
        point = p_own - d0 * n0 if d0 > 0.0 else p_own + n0
        yield k, obs, vel, speed, d0, point, np.array([obs.r_o + margin_m])


# ----------------------------------------------------------------------------------------------
# 2-D: nearest point of a convex polygon ∩ disc
#
# Both solvers work on Python floats: a problem has a few dozen constraints, and numpy's cost per
# call on arrays that small is many times the arithmetic. The operations (+, −, ×, ÷, √, min, max)
# are IEEE's, so the answers are those of the same steps on numpy scalars.


def _in_disc(p: np.ndarray, radius: float) -> np.ndarray:
    """``p`` (..., 2) brought into the disc |v| ≤ radius: the optimum before any constraint."""
    norm = np.hypot(p[..., 0], p[..., 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((norm <= radius)[..., None], p, p * (radius / norm)[..., None])


def _satisfied(a: np.ndarray, b: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(...) whether a·v ≤ b, to the solver's tolerance (``a`` (..., 2), ``v`` broadcastable)."""
    return a[..., 0] * v[..., 0] + a[..., 1] * v[..., 1] <= b + 1e-12 * (1.0 + np.abs(b))


def _feasible_2d(
    px: float, py: float, ax: list[float], ay: list[float], b: list[float], radius: float, start: tuple[float, float]
) -> tuple[float, float] | None:
    """The exact optimum of min |v − p|² s.t. a·v ≤ b, |v| ≤ radius (``start``: p in the disc),
    or None if infeasible."""
    vx, vy = start
    for k in range(len(b)):
        akx, aky, bk = ax[k], ay[k], b[k]
        if akx * vx + aky * vy <= bk + 1e-12 * (1.0 + abs(bk)):
            continue
        # The optimum lies on the line ak·v = bk: v = q + t·d with q = bk·ak, d ⊥ ak.
        disc = radius * radius - bk * bk
        if disc < 0.0:
            return None
        qx, qy = bk * akx, bk * aky
        dx, dy = -aky, akx
        half = math.sqrt(disc)
        t_lo, t_hi = -half, half
        for j in range(k):
            ajx, ajy, bj = ax[j], ay[j], b[j]
            slope = ajx * dx + ajy * dy
            room = bj - (ajx * qx + ajy * qy)
            if abs(slope) < _EPS:
                if room < -1e-12 * (1.0 + abs(bj)):
                    return None  # parallel and on the wrong side
                continue
            if slope > 0.0:
                t_hi = min(t_hi, room / slope)
            else:
                t_lo = max(t_lo, room / slope)
        if t_lo > t_hi + 1e-12:
            return None
        t = min(max(dx * (px - qx) + dy * (py - qy), t_lo), t_hi)
        vx, vy = qx + t * dx, qy + t * dy
    return vx, vy


def closest_in_polygon_disc(p: np.ndarray, a: np.ndarray, b: np.ndarray, radius: float) -> tuple[np.ndarray, float]:
    """Nearest point to ``p`` (2,) with a·v ≤ b (``a`` (k, 2) unit rows, ``b`` (k,)) and |v| ≤ radius.

    Returns (v, δ): δ = 0 when the constraints are feasible; otherwise δ > 0 is the smallest
    uniform relaxation (a·v ≤ b + δ) that is, and v the nearest point for it.
    """
    if radius < 0 or not math.isfinite(radius):
        raise ValueError(f"radius must be finite and >= 0, got {radius!r}")
    px, py = (float(x) for x in np.asarray(p, dtype=float).reshape(2))
    norm = float(np.hypot(px, py))  # numpy's hypot, as _in_disc has it for many problems
    start = (px, py) if norm <= radius else (px * (radius / norm), py * (radius / norm))
    a = np.asarray(a, dtype=float).reshape(-1, 2)
    ax, ay = a[:, 0].tolist(), a[:, 1].tolist()
    bl = np.asarray(b, dtype=float).reshape(-1).tolist()
    v = _feasible_2d(px, py, ax, ay, bl, radius, start)
    if v is not None:
        return np.array(v), 0.0
    # Infeasible: v = 0 satisfies a·v ≤ b + δ for δ ≥ max(−b), so the smallest δ lies in (0, that].
    lo, hi = 0.0, max(max(-x for x in bl), 0.0) + 1e-9
    best = _feasible_2d(px, py, ax, ay, [x + hi for x in bl], radius, start)
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        cand = _feasible_2d(px, py, ax, ay, [x + mid for x in bl], radius, start)
        if cand is None:
            lo = mid
        else:
            hi, best = mid, cand
        if hi - lo <= 1e-9 * (1.0 + hi):
            break
    assert best is not None
    return np.array(best), hi


# ----------------------------------------------------------------------------------------------
# 1-D: nearest point of an interval cut by constraints a·u ≤ c


def _interval(a: list[float], c: list[float], lo: float, hi: float) -> tuple[float, float]:
    for ak, ck in zip(a, c):
        if ak > _EPS:
            hi = min(hi, ck / ak)
        elif ak < -_EPS:
            lo = max(lo, ck / ak)
        elif ck < 0.0:
            return 1.0, 0.0  # a constraint no u can help with, and violated: empty
    return lo, hi


def closest_in_interval(target: float, a: np.ndarray, c: np.ndarray, lo: float, hi: float) -> tuple[float, float]:
    """Nearest u to ``target`` with a·u ≤ c (elementwise) and lo ≤ u ≤ hi (lo ≤ hi required).

    Returns (u, δ) as :func:`closest_in_polygon_disc` does: δ > 0 is the smallest uniform
    relaxation a·u ≤ c + δ that makes the constraints feasible.
    """
    if not lo <= hi:
        raise ValueError(f"need lo <= hi, got {lo!r} > {hi!r}")
    al = np.asarray(a, dtype=float).reshape(-1).tolist()
    cl = np.asarray(c, dtype=float).reshape(-1).tolist()
    target = float(target)
    l, h = _interval(al, cl, lo, hi)
    if l <= h:
        return min(max(target, l), h), 0.0
    lo_d, hi_d = 0.0, max(max(abs(x) for x in al) * max(abs(lo), abs(hi)) - min(cl), 0.0) + 1e-9
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo_d + hi_d)
        l, h = _interval(al, [x + mid for x in cl], lo, hi)
        if l <= h:
            hi_d = mid
        else:
            lo_d = mid
        if hi_d - lo_d <= 1e-9 * (1.0 + hi_d):
            break
    l, h = _interval(al, [x + hi_d for x in cl], lo, hi)
    return min(max(target, l), h), hi_d


# ----------------------------------------------------------------------------------------------
# Many problems at once (one per own vessel, constraints in padded rows)


def closest_in_polygon_disc_many(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, on: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`closest_in_polygon_disc` for m problems: ``p`` (m, 2), ``a`` (m, K, 2), ``b`` (m, K),
    problem k's constraints the rows j with ``on[k, j]``. Returns (v (m, 2), δ (m,)).

    The common case, a preferred velocity that breaks no constraint, is screened for all problems
    at once with the solver's own test; the rest are solved one by one. Each answer is the one
    problem's alone, to the bit."""
    p = np.asarray(p, dtype=float)
    if p.shape[0] <= 2:  # a problem or two: the one-problem solver is cheaper than the screen
        v, delta = np.empty(p.shape), np.empty(p.shape[0])
        for k in range(p.shape[0]):
            v[k], delta[k] = closest_in_polygon_disc(p[k], a[k, on[k]], b[k, on[k]], radius)
        return v, delta
    v = _in_disc(p, radius)
    delta = np.zeros(v.shape[0])
    ok = (_satisfied(a, b, v[:, None, :]) | ~on).all(axis=1)  # the solver's own first test
    for k in np.flatnonzero(~ok):
        v[k], delta[k] = closest_in_polygon_disc(p[k], a[k, on[k]], b[k, on[k]], radius)
    return v, delta


def closest_in_interval_many(
    target: np.ndarray, a: np.ndarray, c: np.ndarray, on: np.ndarray, lo: float, hi: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`closest_in_interval` for m problems: ``target`` (m,), ``a`` and ``c`` (m, K),
    problem k's constraints where ``on[k]``. Returns (u (m,), δ (m,)); each answer is the one
    problem's alone, to the bit (min and max are exact; the infeasible ones are solved one by one)."""
    if not lo <= hi:
        raise ValueError(f"need lo <= hi, got {lo!r} > {hi!r}")
    if target.shape[0] <= 2:  # a problem or two: the one-problem solver is cheaper
        solved = [closest_in_interval(float(t), a[k, on[k]], c[k, on[k]], lo, hi) for k, t in enumerate(target.tolist())]
        return np.array([u for u, _ in solved]).reshape(-1), np.array([d for _, d in solved]).reshape(-1)
    up, down = on & (a > _EPS), on & (a < -_EPS)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = c / a
    h = np.minimum(hi, np.min(np.where(up, q, np.inf), axis=1, initial=np.inf))
    l = np.maximum(lo, np.max(np.where(down, q, -np.inf), axis=1, initial=-np.inf))
    empty = (on & ~up & ~down & (c < 0.0)).any(axis=1)  # a constraint no u can help with, and violated
    fits = ~empty & (l <= h)
    clipped = np.where(l > target, l, target)  # min(max(target, l), h) as Python's min and max do it
    u = np.where(fits, np.where(h < clipped, h, clipped), 0.0)
    delta = np.zeros(u.shape[0])
    for k in np.flatnonzero(~fits):
        u[k], delta[k] = closest_in_interval(float(target[k]), a[k, on[k]], c[k, on[k]], lo, hi)
    return u, delta


# ----------------------------------------------------------------------------------------------
# Constraints


def allowed_closing_speed(h: np.ndarray, decel: float, recovery_rate: float) -> np.ndarray:
    """The barrier's bound on the closing speed at distance-to-go ``h`` [m]: √(2·a·h) for h ≥ 0
    (a hull that decelerates at a stops within h), −k·|h| inside (an opening speed is demanded)."""
    h = np.asarray(h, dtype=float)
    return np.where(h >= 0.0, np.sqrt(2.0 * decel * np.maximum(h, 0.0)), recovery_rate * h)


def barrier_terms(
    p_own: np.ndarray,
    others: np.ndarray,
    others_vel: np.ndarray | None,
    safe_dist: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The braking-distance barrier's geometry against other bodies: (a, base, h).

    ``others`` (..., 2): positions (vessels, or nearest outline points); ``p_own`` (2,) or
    broadcastable against them; ``safe_dist`` (...): the distance to keep. a (..., 2) is the unit
    vector towards each body, h (...) the distance left before the safe distance, and base (...)
    the body's own speed towards us (its velocity projected on a; zero without ``others_vel``).
    The half-planes are then a·v ≤ base + share·√(2·decel·h) (:func:`allowed_closing_speed`).
    Elementwise: a body's terms do not depend on the others in the batch.
    """
    rel = np.asarray(others, dtype=float) - np.asarray(p_own, dtype=float)
    d = np.hypot(rel[..., 0], rel[..., 1])
    near = d <= _EPS
    unit = rel / np.where(near, 1.0, d)[..., None]
    unit[near] = (1.0, 0.0)
    if others_vel is None:
        base = np.zeros(d.shape)
    else:
        vel = np.asarray(others_vel, dtype=float)
        base = vel[..., 0] * unit[..., 0] + vel[..., 1] * unit[..., 1]
    return unit, base, d - np.asarray(safe_dist, dtype=float)


def orca_constraints(
    p_own: np.ndarray,
    v_own: np.ndarray,
    others: np.ndarray,
    others_vel: np.ndarray,
    combined_radius: np.ndarray,
    share: np.ndarray,
    horizon_s: float,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """ORCA half-planes a·v ≤ b on the own velocity (van den Berg et al., "Reciprocal n-body
    collision avoidance", 2011), one per other body.

    The velocity obstacle of body j for the horizon τ is the cone from the origin to the disc of
    radius R/τ centred at p/τ (p the relative position, R the combined radius), capped by that
    disc. w is the smallest change of the relative velocity that leaves it; the own velocity
    must change by at least ``share``·w (½ for a neighbour, 1 for an obstacle), giving the
    half-plane through v_own + share·w with outward normal w/|w|. A pair already closer than R
    uses the horizon ``dt`` (one control period), to separate at once.

    ``others`` (k, 2); ``p_own`` and ``v_own`` (2,), or (k, 2) for one own vessel per row.
    Elementwise over the rows.
    """
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    rel_p = (others - np.asarray(p_own, dtype=float)).tolist()
    own_v = np.broadcast_to(np.asarray(v_own, dtype=float), others.shape)
    rel_v = (own_v - np.asarray(others_vel, dtype=float)).tolist()
    rows = [
        _orca_row(px, py, vx, vy, float(R), float(s), ox, oy, horizon_s, dt)
        for (px, py), (vx, vy), R, s, (ox, oy) in zip(
            rel_p,
            rel_v,
            np.asarray(combined_radius, dtype=float).reshape(-1).tolist(),
            np.asarray(share, dtype=float).reshape(-1).tolist(),
            own_v.tolist(),
        )
    ]
    a = np.array([(ax, ay) for ax, ay, _ in rows]).reshape(-1, 2)
    return a, np.array([b for _, _, b in rows])


def _orca_row(
    px: float, py: float, vx: float, vy: float, R: float, share: float, ox: float, oy: float, horizon_s: float, dt: float
) -> tuple[float, float, float]:
    """One ORCA half-plane (a_x, a_y, b) for the relative position p and velocity v, on Python
    floats (a few dozen operations: numpy's cost per call would be many times theirs)."""
    dist2 = px * px + py * py
    R2 = R * R
    if dist2 > R2:
        inv_tau = 1.0 / horizon_s
        wx, wy = vx - inv_tau * px, vy - inv_tau * py  # from the cutoff disc's centre to the relative velocity
        w2 = wx * wx + wy * wy
        dot = wx * px + wy * py
        if dot < 0.0 and dot * dot > R2 * w2:
            # Project on the cutoff disc.
            wl = math.sqrt(w2)
            if wl > _EPS:
                ux, uy = wx / wl, wy / wl
            else:
                dist = math.sqrt(dist2)
                ux, uy = -px / dist, -py / dist
            nx, ny = ux, uy
            cx, cy = (R * inv_tau - wl) * ux, (R * inv_tau - wl) * uy
        else:
            # Project on a leg of the cone.
            leg = math.sqrt(max(dist2 - R2, 0.0))
            if px * wy - py * wx > 0.0:  # left leg
                dx, dy = (px * leg - py * R) / dist2, (px * R + py * leg) / dist2
            else:  # right leg
                dx, dy = -((px * leg + py * R) / dist2), -((-px * R + py * leg) / dist2)
            along = vx * dx + vy * dy
            cx, cy = along * dx - vx, along * dy - vy
            nx, ny = -dy, dx  # the leg's left normal: out of the cone
    else:
        inv_dt = 1.0 / dt
        wx, wy = vx - inv_dt * px, vy - inv_dt * py
        wl = math.sqrt(wx * wx + wy * wy)
        if wl > _EPS:
            ux, uy = wx / wl, wy / wl
        else:
            dist = max(math.sqrt(dist2), _EPS)
            ux, uy = -px / dist, -py / dist
        nx, ny = ux, uy
        cx, cy = (R * inv_dt - wl) * ux, (R * inv_dt - wl) * uy
    # Allowed: (v_new − (v_own + share·change))·normal ≥ 0  ⇔  (−normal)·v_new ≤ −normal·(v_own + share·change)
    nl = math.sqrt(nx * nx + ny * ny)
    if nl > _EPS:
        nx, ny = nx / nl, ny / nl
    else:
        nx, ny = 1.0, 0.0
    qx, qy = ox + share * cx, oy + share * cy
    return -nx, -ny, -(nx * qx + ny * qy)
