"""The realistic layers: the paper's upper layers inside the actuator limits (trap 13).

The paper's law asks for whatever the equations give: with its gains and a 120 t hull that is a
yaw moment of up to 5.6 × 10⁹ N·m, where about 1.5 × 10⁶ N·m is real. Clipping that output
afterwards leaves a hull that cannot do what its planner assumed, and the swarm collides. This
module plans only what the hull can do (:mod:`model.envelope`), in four steps per tick and
own vessel i:

1. **Velocity tasks with priorities** (Sections 3.1–3.2). The three terms of Ṗ_id = J_s⁺(Ẋ_h −
   K₁e_h) − k₃φ are summed in priority order, avoidance (−k₃φ) first, then formation (the σ row
   of J_s⁺), then tracking (the centroid rows), each scaled by the largest factor in [0, 1] that
   keeps the sum within the cruise speed: when the hull cannot do everything, tracking gives way
   first and avoidance never.
2. **Safety** (``options.safety``): the velocity is corrected so that the hull can always stop in
   time. ``cbf``: a braking-distance barrier (:func:`~vessel_agent.law.safety.barrier_constraints`):
   the closing speed on every neighbour and obstacle within reach stays below √(2·a·h), h the
   distance left to the safe distance. The velocity nearest to the planned one within those
   half-planes (an exact 2-D QP) sets the desired course; the guarantee itself is enforced on
   the one fast input of an underactuated hull, its surge speed: the surge target is the speed
   nearest to the planned one that keeps every closing speed, with the current heading and sway,
   within the barrier (an exact 1-D problem). ``orca``: the same two solves on ORCA's half-planes.
   ``dwa``: a dynamic window over the surge speeds and turn rates reachable in one second, each
   candidate rolled out over a horizon and admitted only if it can stop in time.
3. **Desired speed and heading** (Eqs. 20–21) from the safe velocity, with the surge demand
   reduced by cos θ while the heading is wrong (trap 18).
4. **Bounded sliding-mode layers** (Eqs. 25, 34, 41–42 on feasible references). The heading and
   speed references are second-order models whose accelerations stay inside the envelope (the
   paper's Eq. 22 filter asks for any ψ̈ at all); the sliding surfaces use a slope and reaching
   gains that the reserve share of each limit can pay for. Anti-windup: when the command still
   exceeds a limit, the excess is taken out of the reference's acceleration (back-calculation),
   so the reference follows what the saturated hull really does instead of running away.

Nothing here reads a clock. Only numpy and the standard library are imported.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from model.obstacles import Obstacle, OutlineSet, boxes_within_reach, faces_within, within_reach
from model.vessel import PSI, R, U, V, wrap

from . import evasion
from .flocking import SwarmTerms, sigma_gradient_coefficient
from .paper import coast_paper_filter, continuous_heading, paper_layers
from .potentials import neighbour_candidates
from .safety import (
    _STILL,
    Body,
    allowed_closing_speed,
    barrier_terms,
    closest_in_interval_many,
    closest_in_polygon_disc_many,
    orca_constraints,
)
from .state import FilterState, Internals

if TYPE_CHECKING:
    from model.envelope import Envelope

    from .state import LawConfig

# Below this surge speed the sideslip angle is computed against it instead (a drifting hull at
# rest has an undefined, jumping β).
SIDESLIP_MIN_SPEED = 1.0  # [m/s]
# How far astern the safety layer may ask a hull to go, as a share of the cruise speed.
ASTERN_SHARE = 0.5
# Steering astern: the surge speed beyond which a hull counts as going ahead (or astern), and the
# hysteresis that keeps it going that way [rad].
ASTERN_HYSTERESIS_SPEED = 0.3  # [m/s]
_HYSTERESIS = math.radians(20.0)
# Heading error beyond which a hull turns in place instead of making way [rad].
TURN_IN_PLACE = math.radians(60.0)
_COS_TURN_IN_PLACE = math.cos(TURN_IN_PLACE)


def _sat(x: np.ndarray) -> np.ndarray:
    return np.clip(x, -1.0, 1.0)


def prioritised_sum(terms: list[np.ndarray], cap: float) -> np.ndarray:
    """Σ sₖ·termₖ (m, 2): each term gets the speed budget the terms before it left.

    The budget starts at ``cap``; term k is scaled by sₖ = min(1, budget/|termₖ|) and uses up
    sₖ·|termₖ| of it. So a higher-priority term is never scaled down for a lower one, and a
    lower one can at most cancel what is left of the budget: once avoidance alone asks for the
    cruise speed, formation and tracking get nothing (task priority under saturation). The sum is
    within ``cap`` by the triangle inequality.
    """
    total = np.zeros_like(terms[0])
    budget = np.full(terms[0].shape[0], float(cap))
    for term in terms:
        norm = np.hypot(term[:, 0], term[:, 1])
        share = np.where(norm > budget, budget / np.maximum(norm, 1e-300), 1.0)
        total = total + share[:, None] * term
        budget = np.maximum(budget - share * norm, 0.0)
    return total


def saturated(vec: np.ndarray, cap: float) -> np.ndarray:
    norm = np.hypot(vec[:, 0], vec[:, 1])
    return vec * np.where(norm > cap, cap / np.maximum(norm, 1e-300), 1.0)[:, None]


# A neighbour closing on us faster than this counts fully as closing: we then plan with half the gap.
HEAD_ON_SPEED = 0.5  # [m/s]


def pair_gap(h: np.ndarray, receding: np.ndarray, lead_decel: np.ndarray) -> np.ndarray:
    """The gap [m] a vessel may use to stop its own approach on a neighbour (the barrier's h).

    ``h``: the distance left before the safe distance; ``receding``: the neighbour's speed away
    from us (negative when it closes); ``lead_decel``: the hardest deceleration it can make.
    A receding neighbour stops, at worst, after receding²/(2·lead_decel) more: we may use that
    too, and follow it at any spacing at its own speed (a platoon). One that closes on us uses
    the gap as well: we plan with half of it (it does the same), blending in over HEAD_ON_SPEED
    so that the bound does not jump when the neighbour's speed changes sign.
    """
    share = 1.0 - 0.5 * np.clip(-receding / HEAD_ON_SPEED, 0.0, 1.0)
    ahead = np.maximum(receding, 0.0)
    return h * np.where(h > 0.0, share, 1.0) + ahead * ahead / (2.0 * lead_decel)


class _Rows:
    """Every own vessel's half-planes a·v ≤ b, in padded (m, K) blocks: row j of vessel k is a
    constraint where ``on[k, j]``. The course solves all of a vessel's rows (``b_course``); the
    surge guarantee those with ``surge[k, j]`` (``b_surge``). A vessel's rows keep their order:
    neighbours, then each body in turn (its velocity obstacle, then its faces)."""

    def __init__(self, m: int) -> None:
        self.m = m
        self.blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray | None]] = []

    def add(
        self,
        who: np.ndarray,
        a: np.ndarray,
        b_course: np.ndarray,
        b_surge: np.ndarray | None,
        on: np.ndarray,
        *,
        surge: np.ndarray | None = None,
    ) -> None:
        """Rows for vessels ``who`` (s,): a (s, f, 2), b (s, f), on (s, f); no ``b_surge``: the
        course's only; ``surge`` (s, f): which of them the surge guarantee takes (default: ``on``)."""
        self.blocks.append((who, a, b_course, b_surge, on, surge))

    def stack(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(a (m, K, 2), b_course (m, K), b_surge (m, K), on (m, K), surge (m, K)), the blocks side
        by side; a block's rows for vessels it does not have are off."""
        m = self.m
        if not self.blocks:
            return np.zeros((m, 0, 2)), np.zeros((m, 0)), np.zeros((m, 0)), np.zeros((m, 0), dtype=bool), np.zeros((m, 0), dtype=bool)
        parts: list[list[np.ndarray]] = [[], [], [], [], []]
        for who, a, b_course, b_surge, mask, surge_of in self.blocks:
            if b_surge is None:
                b_surge, surge = np.zeros(b_course.shape), np.zeros(mask.shape, dtype=bool)
            else:
                surge = mask if surge_of is None else surge_of
            block = (a, b_course, b_surge, mask, surge)
            if who.size != m:  # spread over all m vessels
                f = a.shape[1]
                full = (np.zeros((m, f, 2)), np.zeros((m, f)), np.zeros((m, f)), np.zeros((m, f), dtype=bool), np.zeros((m, f), dtype=bool))
                for whole, part in zip(full, block):
                    whole[who] = part
                block = full
            for acc, part in zip(parts, block):
                acc.append(part)
        a_all, bc, bs, on, surge_on = (np.concatenate(acc, axis=1) for acc in parts)
        return a_all, bc, bs, on, surge_on


def _barrier_rows(
    cfg: "LawConfig",
    own: np.ndarray,
    positions: np.ndarray,
    vel_all: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    heading: np.ndarray,
    moving: tuple[Body, ...],
    relevant: np.ndarray | None,
    *,
    rollout: bool = False,
) -> _Rows:
    """Every own vessel's half-planes a·v ≤ b, built for all own vessels at once.

    ``cbf``: the braking barrier against every neighbour (:func:`pair_gap`; the pairs ``rows``
    into ``own``, ``cols`` into ``positions``) and the nearest point of every face of every
    obstacle within reach; the course plans with ``steer_share`` of the deceleration, the surge
    guarantee with all of it, projected: braking the surge at a slows the approach on a body at
    bearing β off the bow only at a·|cos β| (``heading`` (m, 2): each own bow's unit vector). The
    course also keeps out of each obstacle's velocity obstacle over the look-ahead horizon (a cone
    of half-angle asin(R/d): courses that would graze it turn early, each vessel to the side it is
    on, so a swarm splits around an islet instead of piling up in front of it).

    ``moving``: contacts (hulls that are not the swarm's) as (outline, velocity), where
    ``relevant`` (m, contacts) says they may come within reach of each vessel: obstacles that
    move and do not cooperate, so the whole relative closing speed is ours to stop, and their
    velocity obstacle is taken at their velocity. With ``rollout`` (``contact_safety``), a
    contact's own approach is the evasion's (:mod:`vessel_agent.law.evasion`): its barrier only
    keeps the hull from closing on it by its own motion (a receding contact's speed is still
    ours to use), and it has no velocity obstacle.

    Every operation is elementwise over the rows, so a vessel's constraints are the same
    whichever own vessels share the batch: an agent's one vessel gets the numbers the in-process
    engine gets for it.
    """
    env = cfg.envelope
    assert env is not None
    p = cfg.realistic
    m = own.shape[0]
    p_own, v_own = positions[own], vel_all[own]
    decel = env.barrier_decel
    hx, hy = heading[:, 0], heading[:, 1]
    out = _Rows(m)
    if rows.size:
        # Each vessel's neighbours in a row of their own, in the order the search gave them.
        if m == 1:  # an agent: the one row is the search's
            idx, on = cols[None, :], np.ones((1, cols.size), dtype=bool)
        else:
            order = np.argsort(rows, kind="stable")
            r_s, c_s = rows[order], cols[order]
            counts = np.bincount(r_s, minlength=m)
            slot = np.arange(r_s.size) - (np.cumsum(counts) - counts)[r_s]
            idx = np.repeat(own[:, None], int(counts.max()), axis=1)
            on = np.zeros(idx.shape, dtype=bool)
            idx[r_s, slot], on[r_s, slot] = c_s, True
        safe = np.full(idx.shape, cfg.safe.r_r + p.margin_m)
        a, receding, h = barrier_terms(p_own[:, None, :], positions[idx], vel_all[idx], safe)
        h_eff = pair_gap(h, receding, env.lead_decel)
        along = np.abs(a[..., 0] * hx[:, None] + a[..., 1] * hy[:, None])
        b_course = allowed_closing_speed(h_eff, decel * p.steer_share, p.recovery_rate)
        out.add(np.arange(m), a, b_course, allowed_closing_speed(h_eff, decel * along, p.recovery_rate), on)
    look = p.reach_m + env.cruise_speed * p.lookahead_s
    fixed = len(cfg.obstacles)
    # The fixed obstacles' bounding-box test for every vessel at once.
    if fixed:
        fixed_near = boxes_within_reach(np.array([obs.bbox for obs in cfg.obstacles]), p_own, look)
    for start, stop, batch in _fixed_runs(cfg.obstacles):
        if batch is not None:
            _outline_rows(cfg, out, batch, fixed_near[:, start:stop], p_own, v_own, hx, hy)
        else:
            _body_rows(cfg, out, cfg.obstacles[start], _STILL, fixed_near[:, start], p_own, v_own, hx, hy, contact=False, rollout=rollout)
    hulls = _hull_batch(moving) if rollout else None
    if hulls is None:
        for n, (obs, vel) in enumerate(moving):
            speed = math.hypot(vel[0], vel[1])
            near = within_reach(obs, p_own, look + speed * p.lookahead_s)
            if relevant is not None:
                near &= relevant[:, n]
            _body_rows(cfg, out, obs, vel, near, p_own, v_own, hx, hy, contact=True, rollout=rollout)
    if hulls is not None:
        _hull_rows(cfg, out, p_own, hx, hy, hulls, relevant)
    return out


def _body_rows(
    cfg: "LawConfig",
    out: _Rows,
    obs: Obstacle,
    vel: np.ndarray,
    near: np.ndarray,
    p_own: np.ndarray,
    v_own: np.ndarray,
    hx: np.ndarray,
    hy: np.ndarray,
    *,
    contact: bool,
    rollout: bool,
) -> None:
    """:func:`_barrier_rows`' rows of one body (fixed, or a contact) for the vessels ``near`` it:
    its velocity obstacle (but a contact's under ``rollout``), then its faces."""
    env, p = cfg.envelope, cfg.realistic
    assert env is not None
    who = np.flatnonzero(near)
    if who.size == 0:
        return
    speed = math.hypot(vel[0], vel[1])
    here = p_own[who]
    d0, n0 = obs.nearest(here)
    if not (contact and rollout):
        # Look ahead: leave the obstacle's velocity obstacle over the horizon (whole share).
        clear = d0 - obs.r_o - p.margin_m > 0.0
        if clear.any():
            vo = who[clear]
            point = here[clear] - d0[clear, None] * n0[clear]
            radius = np.full(vo.size, obs.r_o + p.margin_m)
            a, b = orca_constraints(
                here[clear], v_own[vo], point, np.broadcast_to(vel, point.shape), radius, np.ones(vo.size), p.lookahead_s, cfg.dt
            )
            out.add(vo, a[:, None, :], b[:, None], None, np.ones((vo.size, 1), dtype=bool))
    dist, normal, on = faces_within(obs, here, p.reach_m + obs.r_o + speed * p.lookahead_s, (d0, n0))
    toward = -normal  # against each face's outward normal; the whole closing speed is ours
    h = dist - obs.r_o - p.margin_m
    carried = toward[..., 0] * vel[0] + toward[..., 1] * vel[1]  # a moving body's own speed towards us is closing speed we must make up
    if contact and rollout:
        carried = np.maximum(carried, 0.0)  # ... unless the evasion answers for it
    b_course, b_surge = _closing_bounds(cfg, toward, h, carried, hx[who, None], hy[who, None])
    out.add(who, toward, b_course, b_surge, on)


_RUNS: dict[int, tuple[tuple[Obstacle, ...], list[tuple[int, int, OutlineSet | None]]]] = {}


def _fixed_runs(obstacles: tuple[Obstacle, ...]) -> list[tuple[int, int, OutlineSet | None]]:
    """The fixed obstacles in order as (start, stop, set): each run of those an
    :class:`~model.obstacles.OutlineSet` takes, as one set, and each other one alone (None).
    Built once per tuple of obstacles (a law configuration's)."""
    hit = _RUNS.get(id(obstacles))
    if hit is not None and hit[0] is obstacles:
        return hit[1]
    runs: list[tuple[int, int, OutlineSet | None]] = []
    start = 0
    for i, obs in enumerate(obstacles):
        if not OutlineSet.takes(obs):
            if i > start:
                runs.append((start, i, OutlineSet(obstacles[start:i])))
            runs.append((i, i + 1, None))
            start = i + 1
    if len(obstacles) > start:
        runs.append((start, len(obstacles), OutlineSet(obstacles[start:])))
    if len(_RUNS) >= 16:
        _RUNS.clear()
    _RUNS[id(obstacles)] = (obstacles, runs)
    return runs


def _outline_rows(
    cfg: "LawConfig",
    out: _Rows,
    batch: OutlineSet,
    near: np.ndarray,
    p_own: np.ndarray,
    v_own: np.ndarray,
    hx: np.ndarray,
    hy: np.ndarray,
) -> None:
    """:func:`_body_rows` of a run of fixed obstacles at once: one block whose slots are, for each
    obstacle in turn, its velocity obstacle and its faces, each on only where the one-body rows
    would have it (``near`` (m, c): the vessels within reach of each). The rows that are on, in
    their order, are those of the one-body blocks, to the bit."""
    env, p = cfg.envelope, cfg.realistic
    assert env is not None
    who = np.flatnonzero(near.any(axis=1))
    if who.size == 0:
        return
    s, (c, e) = who.size, batch.edges.shape
    here = p_own[who]
    r_o = batch.r_o
    d0, n0, dist, normal, on = batch.faces(here, p.reach_m + r_o)  # at rest: no reach of its own
    mine = near[who]  # (s, c)
    on &= mine[:, :, None]
    # The velocity obstacles, of the vessels clear of each obstacle.
    vo_a, vo_b, vo_on = np.zeros((s, c, 2)), np.zeros((s, c)), (d0 - r_o - p.margin_m > 0.0) & mine
    rows, cols = np.nonzero(vo_on)
    if rows.size:
        point = here[rows] - d0[rows, cols, None] * n0[rows, cols]
        radius = r_o[cols] + p.margin_m
        a, b = orca_constraints(
            here[rows], v_own[who[rows]], point, np.zeros(point.shape), radius, np.ones(rows.size), p.lookahead_s, cfg.dt
        )
        vo_a[rows, cols], vo_b[rows, cols] = a, b
    # The faces, as _body_rows has them for a body at rest.
    toward = -normal
    h = dist - r_o[None, :, None] - p.margin_m
    carried = toward[..., 0] * _STILL[0] + toward[..., 1] * _STILL[1]
    b_course, b_surge = _closing_bounds(cfg, toward, h, carried, hx[who, None, None], hy[who, None, None])
    a_all = np.concatenate([vo_a[:, :, None, :], toward], axis=2).reshape(s, c * (e + 1), 2)
    bc_all = np.concatenate([vo_b[:, :, None], b_course], axis=2).reshape(s, c * (e + 1))
    bs_all = np.concatenate([np.zeros((s, c, 1)), b_surge], axis=2).reshape(s, c * (e + 1))
    on_all = np.concatenate([vo_on[:, :, None], on], axis=2).reshape(s, c * (e + 1))
    surge_all = np.concatenate([np.zeros((s, c, 1), dtype=bool), on], axis=2).reshape(s, c * (e + 1))
    out.add(who, a_all, bc_all, bs_all, on_all, surge=surge_all)


def _hull_batch(moving: tuple[Body, ...]) -> tuple[OutlineSet, np.ndarray] | None:
    """(the outlines as one set, velocities (c, 2)) of contacts whose outlines an
    :class:`~model.obstacles.OutlineSet` takes (the ships' hull rectangles), or None."""
    if not moving or not all(OutlineSet.takes(obs) for obs, _ in moving):
        return None
    return OutlineSet([obs for obs, _ in moving]), np.array([vel for _, vel in moving], dtype=float).reshape(-1, 2)


def _hull_rows(
    cfg: "LawConfig",
    out: _Rows,
    p_own: np.ndarray,
    hx: np.ndarray,
    hy: np.ndarray,
    hulls: tuple[OutlineSet, np.ndarray],
    relevant: np.ndarray | None,
) -> None:
    """:func:`_barrier_rows`' faces of every contact (``contact_safety = "rollout"``) in one
    pass over all contacts (:meth:`model.obstacles.OutlineSet.faces`): one block whose slots are
    each contact's faces in turn, on only where that contact is within reach of the vessel. The
    rows that are on, in their order, are those of one block per contact, to the bit."""
    env, p = cfg.envelope, cfg.realistic
    assert env is not None
    batch, vel = hulls
    (c, e), r_o = batch.edges.shape, batch.r_o
    speed = np.hypot(vel[:, 0], vel[:, 1])
    look = p.reach_m + env.cruise_speed * p.lookahead_s
    lo, hi = batch.verts.min(axis=1), batch.verts.max(axis=1)  # the padding repeats a vertex: each outline's box
    near = boxes_within_reach(np.concatenate([lo, hi], axis=1), p_own, look + speed * p.lookahead_s)  # (m, c)
    if relevant is not None:
        near &= relevant
    who = np.flatnonzero(near.any(axis=1))
    if who.size == 0:
        return
    _, _, dist, normal, on = batch.faces(p_own[who], p.reach_m + r_o + speed * p.lookahead_s)
    on &= near[who][:, :, None]
    toward = -normal
    h = dist - r_o[None, :, None] - p.margin_m
    carried = np.maximum(toward[..., 0] * vel[None, :, None, 0] + toward[..., 1] * vel[None, :, None, 1], 0.0)
    b_course, b_surge = _closing_bounds(cfg, toward, h, carried, hx[who, None, None], hy[who, None, None])
    s = who.size
    out.add(who, toward.reshape(s, c * e, 2), b_course.reshape(s, c * e), b_surge.reshape(s, c * e), on.reshape(s, c * e))


def _closing_bounds(
    cfg: "LawConfig", toward: np.ndarray, h: np.ndarray, carried: np.ndarray, hx: np.ndarray, hy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(b_course, b_surge) of faces ``toward`` (..., 2) at distance-to-go ``h``: the barrier's
    closing-speed bounds plus the body's ``carried`` speed towards us; the course with
    ``steer_share`` of the deceleration, the surge with all of it projected on the bow (hx, hy)."""
    env, p = cfg.envelope, cfg.realistic
    assert env is not None
    decel = env.barrier_decel
    along = np.abs(toward[..., 0] * hx + toward[..., 1] * hy)
    with np.errstate(invalid="ignore"):  # the unused slots (a point's own edge, at d = 0)
        b_course = allowed_closing_speed(h, decel * p.steer_share, p.recovery_rate) + carried
        b_surge = allowed_closing_speed(h, decel * along, p.recovery_rate) + carried
    return b_course, b_surge


def turn_per_gain(cfg: "LawConfig", u: np.ndarray) -> np.ndarray:
    """r_max(u)/K of each vessel, K the centroid feedback gain (for :func:`steering`)."""
    env = cfg.envelope
    assert env is not None
    gain = max(cfg.gains.k11, cfg.gains.k22, 1e-9)
    return env.turn_rate(np.abs(u)) / gain


def safe_commands(
    cfg: "LawConfig",
    states: np.ndarray,
    own: np.ndarray,
    v_nom: np.ndarray,
    vel_all: np.ndarray,
    pair_search: str,
    *,
    station_keeping: bool = False,
    moving: tuple[Body, ...] = (),
    hint: np.ndarray | None = None,
    turn_speed: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The safety layer: (the course velocity (m, 2), the surge speed target (m,), the barrier's
    relaxation δ per own vessel (m,): > 0 when the constraints could not all be met, and the
    course's desired heading (m,), raw, with the swarm's heading ``hint`` and ``turn_speed`` as
    :func:`steering` takes them: one steering call gives a vessel's heading and its surge).

    ``station_keeping``: the reference stands still, so the demands are position errors and the
    surge is bounded by the turning circle (:func:`steering`); on a moving reference the demand
    is mostly its own velocity, which the hull must turn onto whatever its circle."""
    env = cfg.envelope
    assert env is not None
    opt, p = cfg.options, cfg.realistic
    cap = env.cruise_speed
    positions = states[:, :2]
    m = own.shape[0]
    psi, u, v = states[own, PSI], states[own, U], states[own, V]
    course = np.array(v_nom, dtype=float)
    astern_cap = ASTERN_SHARE * cap
    turn = turn_per_gain(cfg, u) if station_keeping else np.full(m, math.inf)
    relax = np.zeros(m)
    if opt.safety == "none":
        psi_d, surge = steering(v_nom, psi, u, v, astern_cap, turn, hint=hint, turn_speed=turn_speed)
        return course, surge, relax, psi_d
    if opt.safety == "dwa":  # an ablation, apart from the hot path
        from .ablations import dynamic_window

        course, surge, relax = dynamic_window(cfg, states, own, v_nom, vel_all, moving, astern_share=ASTERN_SHARE)
        return course, surge, relax, steering(course, psi, u, v, astern_cap, hint=hint, turn_speed=turn_speed)[0]
    if positions.shape[0] > 1:
        rows, cols = neighbour_candidates(positions, own, p.reach_m)
    else:
        rows, cols = np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    rollout = bool(moving) and opt.contact_safety == "rollout"
    heading = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    surge, psi_d = np.zeros(m), np.zeros(m)  # every vessel's are set below
    relevant = None
    if moving:  # per vessel, only the contacts that could come within reach of it (the same in every engine)
        horizon_s = evasion.horizon(env)
        centres, radii, vels, r_os = evasion.bounds(moving)
        reach = radii + r_os + p.margin_m + p.reach_m
        relevant = np.ones((m, len(moving)), dtype=bool)
        for k in range(m):
            i = int(own[k])
            if np.isfinite(positions[i]).all():
                relevant[k] = evasion.relevant(env, positions[i], centres, vels, reach, horizon_s)
            if not rollout:
                continue
            mine = tuple(b for b, keep in zip(moving, relevant[k]) if keep)
            if mine and np.isfinite(states[i]).all() and np.isfinite(v_nom[k]).all():
                near = evasion.in_reach(env, positions[i], mine, horizon_s, p.margin_m)
                nb = cols[rows == k]
                mates = (positions[nb], vel_all[nb], cfg.safe.r_r + p.margin_m)
                alt = evasion.evade(env, states[i], v_nom[k], near, horizon_s, p.margin_m, astern_cap, neighbours=mates)
                if alt is not None:
                    course[k] = alt  # the plan, out of the ships' way; pairs and obstacles still bind it
    if opt.safety == "orca":  # an ablation, apart from the hot path: its rows, one vessel at a time
        from .ablations import orca_half_planes

        rows_of = _Rows(m)
        for k in range(m):
            mine = moving if relevant is None else tuple(b for b, keep in zip(moving, relevant[k]) if keep)
            (a_o, b_o), _ = orca_half_planes(cfg, int(own[k]), positions, vel_all, cols[rows == k], mine)
            rows_of.add(np.array([k]), a_o[None], b_o[None], b_o[None], np.ones((1, b_o.size), dtype=bool))
    else:
        rows_of = _barrier_rows(cfg, own, positions, vel_all, rows, cols, heading, moving, relevant, rollout=rollout)
    a_all, b_course, b_surge, on, surge_on = rows_of.stack()
    # A vessel whose state, plan or constraints are not finite has diverged: nothing to solve (the
    # scorecard reports the divergence); its plan's own surge, unguarded. (A finite sum of all
    # the numbers says at once that none is infinite or NaN; the unused slots are finite but
    # for a hull exactly on an obstacle's edge, and then the exact test below decides.)
    own_states = states[own]
    with np.errstate(over="ignore", invalid="ignore"):
        total = float(np.sum(a_all)) + float(np.sum(b_course)) + float(np.sum(b_surge)) + float(np.sum(v_nom)) + float(np.sum(own_states))
    if math.isfinite(total):
        ok: np.ndarray | slice = slice(None)
    else:
        finite = np.isfinite(a_all).all(axis=2) & np.isfinite(b_course) & np.isfinite(b_surge)
        diverged = ~((finite | ~on).all(axis=1) & np.isfinite(v_nom).all(axis=1) & np.isfinite(own_states).all(axis=1))
        relax[diverged] = math.inf
        d = np.flatnonzero(diverged)
        surge[d] = steering(v_nom[d], psi[d], u[d], v[d], astern_cap, turn[d])[1]
        psi_d[d] = steering(course[d], psi[d], u[d], v[d], astern_cap, hint=hint, turn_speed=turn_speed)[0]
        ok = np.flatnonzero(~diverged)
        if ok.size == 0:
            return course, surge, relax, psi_d
    course[ok], _ = closest_in_polygon_disc_many(course[ok], a_all[ok], b_course[ok], on[ok], cap)
    # The heading and surge each course asks for, then the guarantee on the surge, with the heading
    # and sway as they are (elementwise: the same numbers as one vessel at a time, which is what
    # an agent computes).
    psi_d[ok], nominal = steering(course[ok], psi[ok], u[ok], v[ok], astern_cap, turn[ok], hint=hint, turn_speed=turn_speed)
    hx, hy = heading[ok, 0:1], heading[ok, 1:2]
    a_s = a_all[ok]
    along = a_s[..., 0] * hx + a_s[..., 1] * hy
    across = a_s[..., 0] * -hy + a_s[..., 1] * hx
    guarded, relax[ok] = closest_in_interval_many(nominal, along, b_surge[ok] - v[ok, None] * across, surge_on[ok], -astern_cap, cap)
    surge[ok] = np.where(surge_on[ok].any(axis=1), guarded, nominal)  # nothing in reach: the course's own surge
    return course, surge, relax, psi_d


def steering(
    vel: np.ndarray,
    psi: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    astern_cap: float,
    turn_per_gain: np.ndarray | float = math.inf,
    *,
    hint: np.ndarray | None = None,
    turn_speed: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Desired heading (raw, not unwrapped) and surge target for desired velocities ``vel`` (m, 2).

    ``hint`` (2,): the unit direction the swarm is heading (its route's). For a demand slower than
    ``turn_speed`` the heading target leans towards it, fully at a standstill: vessels waiting on
    a waypoint face the same way, so the disturbance, which acts in each hull's own frame, makes
    them drift together instead of into each other (a hull has no sway actuator, and 90° of turn
    takes it 15 s); small demands are then met with the surge, ahead or astern.

    Ahead: ψ_d = χ_d − β (trap 10, β = atan2(v, max(|u|, SIDESLIP_MIN_SPEED))) and the surge target
    √(V² − v²) (trap 17), reduced while the heading is wrong (trap 18, for a hull that turns
    slowly): from full at θ = 0 to nothing at θ = TURN_IN_PLACE, and at most
    V·(turn_per_gain)/(2·sin|θ|). The second bound keeps the hull's turning circle inside the
    distance its demand stands for (a demand V from a feedback of gain K means a point V/K away;
    a hull at speed u turning at r circles with radius u/r, so it can reach the point only if
    u/r < V/(2K·sin θ)): without it a hull orbits its waypoint instead of reaching it.
    ``turn_per_gain`` is r_max/K [m/s per m/s], per vessel or one for all.

    A demand far enough behind the vessel is met astern instead: ψ_d points away from it and the
    surge target is negative, at most ``astern_cap``. A hull that must back off a neighbour for a
    few metres does so in seconds; turning round would take it 20 s. "Far enough" is more than
    90° off the bow for a slow demand, growing to 120° at ``astern_cap`` (a long way to go is
    better made ahead), with 20° of hysteresis on the way the hull is already going, so that a
    demand near the threshold does not flip the heading target by 180° from tick to tick.
    """
    speed = np.hypot(vel[:, 0], vel[:, 1])
    chi = np.arctan2(vel[:, 1], vel[:, 0])
    off_bow = np.abs(wrap(psi - chi))
    switch = math.radians(90.0) + math.radians(30.0) * np.minimum(speed / max(astern_cap, 1e-9), 1.0)
    switch = switch + np.where(u > ASTERN_HYSTERESIS_SPEED, _HYSTERESIS, 0.0) - np.where(u < -ASTERN_HYSTERESIS_SPEED, _HYSTERESIS, 0.0)
    astern = off_bow > switch
    beta = np.arctan2(v, np.maximum(np.abs(u), SIDESLIP_MIN_SPEED))
    psi_d = np.where(astern, chi + math.pi, chi - beta)
    theta = wrap(psi - psi_d)
    ahead_surge = np.sqrt(np.maximum(speed * speed - v * v, 0.0))
    along = np.clip((np.cos(theta) - _COS_TURN_IN_PLACE) / (1.0 - _COS_TURN_IN_PLACE), 0.0, 1.0)
    with np.errstate(divide="ignore"):
        circle = np.asarray(turn_per_gain, dtype=float) / (2.0 * np.abs(np.sin(theta)))
    surge = np.where(astern, -np.minimum(speed, astern_cap), ahead_surge) * np.minimum(along, circle)
    if hint is not None:
        w = np.minimum(speed / turn_speed, 1.0)
        aim_x = w * np.cos(psi_d) + (1.0 - w) * hint[0]
        aim_y = w * np.sin(psi_d) + (1.0 - w) * hint[1]
        psi_d = np.where(np.hypot(aim_x, aim_y) > 1e-9, np.arctan2(aim_y, aim_x), psi_d)
    return psi_d, surge


def bounded_layers(
    cfg: "LawConfig",
    me: np.ndarray,
    psi_d: np.ndarray,
    surge_d: np.ndarray,
    speed_d: np.ndarray,
    filt: "FilterState",
    gap: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Bounded sliding-mode layers on feasible reference models, with anti-windup.

    The heading reference turns at most at the turn rate the envelope gives at this speed, and
    for a slow demand (``speed_d`` below ``turn_speed``) proportionally slower: a heavy hull does
    not swing round for every small correction (a 90° turn takes it 12 s or more); it meets
    small demands with its surge, ahead or astern, and turns only as the demand grows.

    Returns (τ_u, τ_r, S₁, S₂, ψ_ref, ψ̇_ref, u_ref) where the last three are the references
    after this period (the filter state for the next tick).
    """
    env: Envelope | None = cfg.envelope
    assert env is not None
    hull, p, opt, dt = cfg.hull, cfg.realistic, cfg.options, cfg.dt
    psi, u, v, r = me[:, PSI], me[:, U], me[:, V], me[:, R]
    started = filt.started
    psi_ref = np.where(started, filt.psi_a, psi)
    rate_ref = np.where(started, filt.psi_a_dot, r)
    u_ref = np.where(started, filt.u_d, u)
    if gap > dt:  # real time, ticks without a state: the references coast over them
        psi_ref = psi_ref + rate_ref * (gap - dt)

    # --- heading reference: rate- and acceleration-limited second-order model ---
    err = wrap(psi_d - psi_ref)
    r_cap = env.turn_rate(np.abs(u))
    urgency = np.clip(speed_d / p.turn_speed, 0.0, 1.0)
    r_lim = np.minimum(r_cap * urgency, np.sqrt(2.0 * env.yaw_decel * np.abs(err)))
    r_des = np.sign(err) * np.minimum(r_lim, p.heading_gain * np.abs(err))
    lo, hi = env.yaw_accel_bounds(rate_ref, u, v)
    acc_ref = np.clip(p.rate_gain * (r_des - rate_ref), lo, hi)

    # --- yaw: sliding surface S₁ = (r − ψ̇_ref) + λ(ψ − ψ_ref) (Eq. 25 on the reference) ---
    lam = p.heading_slope
    k_r = env.reach_gain_r
    s1 = (r - rate_ref) + lam * wrap(psi - psi_ref)
    tau_r = (
        hull.m33 * (acc_ref - lam * (r - rate_ref) - k_r * _sat(s1 / (k_r / p.yaw_bandwidth)))
        - (hull.m11 - hull.m22) * u * v
        + (hull.d_r + hull.d_rr * np.abs(r)) * r
    )
    if opt.anti_windup:
        excess = tau_r - np.clip(tau_r, -env.tau_r_max, env.tau_r_max)
        full_lo, full_hi = lo - (env.tau_r_max - env.moment_ref) / hull.m33, hi + (env.tau_r_max - env.moment_ref) / hull.m33
        acc_ref = np.clip(acc_ref - excess / hull.m33, full_lo, full_hi)
        tau_r = tau_r - excess

    # --- speed reference and surge: S₂ = u − u_ref (Eq. 41 on the reference) ---
    lo_u, hi_u = env.surge_accel_bounds(u_ref, v, r)
    # The speed reference never brakes harder than brake_decel (going ahead, or astern): what the
    # safety barrier of a vessel behind assumes this one can do.
    lo_u = np.where(u_ref > 0.0, np.maximum(lo_u, -env.brake_decel), lo_u)
    hi_u = np.where(u_ref < 0.0, np.minimum(hi_u, env.brake_decel), hi_u)
    udot_ref = np.clip(p.speed_gain * (surge_d - u_ref), lo_u, hi_u)
    k_u = env.reach_gain_u
    s2 = u - u_ref
    tau_u = hull.m11 * (udot_ref - k_u * _sat(s2 / (k_u / p.surge_bandwidth))) + (hull.d_u + hull.d_uu * np.abs(u)) * u - hull.m22 * v * r
    if opt.anti_windup:
        excess = tau_u - np.clip(tau_u, -env.tau_u_max, env.tau_u_max)
        reserve = (env.tau_u_max - env.force_ref) / hull.m11
        udot_ref = np.clip(udot_ref - excess / hull.m11, lo_u - reserve, hi_u + reserve)
        tau_u = tau_u - excess

    nxt_psi = psi_ref + rate_ref * dt + 0.5 * acc_ref * dt * dt
    nxt_rate = rate_ref + acc_ref * dt
    nxt_u = u_ref + udot_ref * dt
    return tau_u, tau_r, s1, s2, nxt_psi, nxt_rate, nxt_u


def realistic_step(
    cfg: LawConfig,
    sw: SwarmTerms,
    x_h_dot: np.ndarray,
    filt: FilterState,
    *,
    pair_search: str,
    gap: float,
    hint: float | None,
    moving: tuple[Body, ...] = (),
) -> tuple[np.ndarray, Internals, FilterState]:
    """:func:`control_step` with the realistic layers (``options.envelope``; see
    :mod:`vessel_agent.law.realistic`). The flocking and potential terms are the paper's (Eqs. 2–14);
    what changes is how they are combined, kept safe and tracked within the actuator limits."""
    g, opt, p_real = cfg.gains, cfg.options, cfg.realistic
    env = cfg.envelope
    assert env is not None
    states, positions, own, me, vel_all, n = sw.states, sw.positions, sw.own, sw.me, sw.vel_all, sw.positions.shape[0]
    centroid, sigma, e_h, pair_grad, obs_grad = sw.centroid, sw.sigma, sw.e_h, sw.pair_grad, sw.obs_grad
    psi, u, v = me[:, PSI], me[:, U], me[:, V]
    k_diag = np.array([g.k11, g.k22, g.k33])

    # --- the three tasks of Ṗ_id = J_s⁺(Ẋ_h − K₁e_h) − k₃φ, split (trap 4: J_s⁺ feedback) ---
    w = x_h_dot - k_diag * e_h
    ref_speed = math.hypot(x_h_dot[0], x_h_dot[1])
    if ref_speed > g.hold_speed:
        # Across a moving reference's path the centroid error is corrected no faster than the hulls
        # can turn: at most 1/(2·T_turn), T_turn the time a hull takes to reach its turn rate (a
        # cross-track gain of 0.25 1/s makes these hulls weave: a heading change of 10° takes them
        # 6 s). Along the path (the surge's job) K₁ stays.
        along = x_h_dot[:2] / ref_speed
        err = e_h[:2]
        e_along = float(err @ along) * along
        k_cross = min(g.k11, 1.0 / (2.0 * env.turn_time))
        w = w.copy()
        w[:2] = x_h_dot[:2] - g.k11 * e_along - k_cross * (err - e_along)
    c = sigma_gradient_coefficient(n, opt.sigma_gradient)
    dev = positions[own] - centroid
    # Avoidance comes first as the safety layer's hard constraints (below). Of the potentials, the
    # plan keeps the pair ring as a spacing push bounded at ``spacing_max`` (Eq. 8 grows without
    # bound as d → r_r; a hull told to move sideways at 10 m/s stops and turns round, for 20 s,
    # while the barrier already keeps the pair apart). The Eq. 9–13 obstacle field, unbounded
    # and radial, would make a hull back away from an islet instead of passing it: obstacles are
    # the safety layer's (``obstacle_potential`` adds the field: an ablation).
    v_spacing = saturated(-g.k3 * g.k2 * pair_grad, p_real.spacing_max)
    v_obstacle = -g.k3 * g.k1 * obs_grad if opt.obstacle_potential else np.zeros_like(v_spacing)
    v_form = (w[2] / (c * n * n * max(sigma, g.sigma_floor))) * dev
    v_track = np.broadcast_to(w[:2], dev.shape).copy()
    cap = env.cruise_speed
    if opt.priorities:
        v_plan = prioritised_sum([v_obstacle + v_spacing, v_form, v_track], cap)
    else:  # ablation: the paper's sum (Eq. 17), unbounded potentials included, saturated as a whole
        v_plan = saturated(-g.k3 * sw.phi + v_form + v_track, cap)

    # --- safety: the course velocity and the surge target that keep every closing speed stoppable ---
    # --- and Eqs. 20–21: the desired speed and heading of that course (trap 10) ---
    still = math.hypot(x_h_dot[0], x_h_dot[1]) <= g.hold_speed
    hint_vec = None if hint is None else np.array([math.cos(hint), math.sin(hint)])
    course, surge_d, relax, psi_d_raw = safe_commands(
        cfg, states, own, v_plan, vel_all, pair_search, station_keeping=still, moving=moving, hint=hint_vec, turn_speed=p_real.turn_speed
    )
    started = filt.started
    speed_d = np.hypot(course[:, 0], course[:, 1])
    psi_d = continuous_heading(g, filt, psi, psi_d_raw, speed_d)
    speed = np.hypot(u, v)

    if opt.bounded_layers:
        tau_u, tau_r, s1, s2, nxt_psi, nxt_rate, nxt_u = bounded_layers(cfg, me, psi_d, surge_d, speed_d, filt, gap)
        new = FilterState(
            psi_id=psi_d,
            psi_a=nxt_psi,
            psi_a_dot=nxt_rate,
            u_d=nxt_u,
            u_d_dot=np.zeros_like(u),
            started=np.ones_like(started, dtype=bool),
        )
        theta = wrap(psi - psi_d)
    else:  # ablation: the paper's sliding-mode layers on the realistic plan (the plant clips them)
        filt = coast_paper_filter(g, filt, gap, cfg.dt)
        tau_u, tau_r, theta, s1, s2, _, new = paper_layers(cfg, me, psi_d, speed_d, speed, filt, gap, surge_target=surge_d)
    internals = sw.internals(theta, speed, speed_d, surge_d, psi_d, s1, s2, course, relax)
    return np.stack([tau_u, tau_r], axis=1), internals, new
