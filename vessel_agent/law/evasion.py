"""Contact evasion for one hull: the vessel-level last line against a ship (``contact_safety = "rollout"``).

The braking barrier keeps a hull from running into what it approaches. Against a ship that
comes at the hull, from ahead or faster from astern, braking is the wrong answer: the ship closes
whatever the hull does along the line, and the barrier's demand (make up the ship's whole closing
speed) is infeasible. What saves a hull that turns at 7°/s is to get out of the ship's track early
and to the side, and that only shows over a horizon of tens of seconds.

So, per own vessel and tick, against the contacts within reach of the horizon:

1. the plan's velocity is rolled out over ``horizon_s`` with the hull's own response (its heading
   turns onto the plan's course at the turn rate its speed allows, after the time its yaw needs
   to spin up; its surge follows at the envelope's acceleration or braking, and is cut while the
   heading is far off, as the steering layer cuts it), against each contact dead-reckoned at its
   velocity; if it keeps ``r_o`` plus the margin from every one, nothing changes;
2. else a set of candidates is rolled out the same way (course offsets from the current heading
   up to 180°, at the cruise speed and at half of it; stop; astern), and the one nearest to the
   plan among those that keep clear is taken instead of the plan; with none that keeps clear,
   the one whose closest approach is the least deep (the latest, among equals).

This is scenario-based selection (Johansen, Perez & Cristofaro 2016) on one hull, memoryless
(the plan's own rollout decides each tick whether to evade), so the engine and every agent compute
the same thing from the same states. The pair and fixed-obstacle constraints still apply to the
velocity it returns (:func:`vessel_agent.law.realistic.safe_commands`).

Only numpy and the standard library are imported.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import numpy as np

from model.obstacles import Obstacle, boxes_within_reach
from model.vessel import earth_velocity

if TYPE_CHECKING:
    from model.envelope import Envelope

Body = tuple[Obstacle, np.ndarray]

OFFSETS_DEG = (0.0, 15.0, -15.0, 30.0, -30.0, 45.0, -45.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 150.0, -150.0, 180.0)
SPEED_SHARES = (1.0, 0.5)  # of the cruise speed
STEP_S = 1.0  # [s] rollout sampling
NEIGHBOUR_LOOK_S = 8.0  # [s] how far ahead a candidate is checked against the neighbours' straight runs
_OFFSETS = np.radians(np.repeat(np.array(OFFSETS_DEG), len(SPEED_SHARES)))  # each course offset at each speed share
_SHARES = np.tile(np.array(SPEED_SHARES), len(OFFSETS_DEG))
_COS_TURN_IN_PLACE = math.cos(math.radians(60.0))  # as vessel_agent.law.realistic.steering


@functools.lru_cache(maxsize=16)
def horizon(env: "Envelope") -> float:
    """The evasion horizon [s]: one and a half times what a hull at rest needs to spin its yaw up
    and turn 90° (20 s for the paper's hull at 1.5 MN·m: 30 s)."""
    r_max = float(env.turn_rate(np.array([0.0]))[0])
    return 1.5 * (env.turn_time + 0.5 * math.pi / r_max)


@functools.lru_cache(maxsize=8)
def _sample_times(steps: int) -> np.ndarray:
    """(steps, 1) the rollout's sample times, read-only (built once per horizon)."""
    t = STEP_S * np.arange(1, steps + 1)[:, None]
    t.setflags(write=False)
    return t


def rollout(env: "Envelope", state: np.ndarray, courses: np.ndarray, speeds: np.ndarray, horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions (S, C, 2) at times (S,) of one hull (``state`` x, y, ψ, u, v, r) told to hold
    each (course [rad], surge speed [m/s]) candidate: the heading turns at the envelope's rate
    after the yaw's spin-up time, the surge follows at its acceleration or braking and is cut
    while the heading is more than 60° off (turn in place), as the realistic layers do."""
    x, y, psi, u = (float(state[i]) for i in range(4))
    t = _sample_times(max(int(math.ceil(horizon_s / STEP_S)), 1))  # (S, 1)
    r_max = env.turn_rate_at(abs(u))
    spin = r_max / env.yaw_decel  # time to reach the turn rate [s]
    turn = np.mod(np.asarray(courses, dtype=float) - psi + math.pi, 2.0 * math.pi) - math.pi  # (C,)
    heading = psi + np.sign(turn) * np.minimum(np.abs(turn), r_max * np.maximum(t - 0.5 * spin, 0.0))  # (S, C)
    left = np.cos(np.asarray(courses, dtype=float) - heading)
    along = np.clip((left - _COS_TURN_IN_PLACE) / (1.0 - _COS_TURN_IN_PLACE), 0.0, 1.0)
    speeds = np.asarray(speeds, dtype=float)
    want = np.where(speeds >= 0.0, speeds * along, speeds)  # astern: straight back
    accel = env.force_ref / env.hull.m11 * 0.5  # half the reference force: the damping takes the rest at speed
    surge = np.clip(want, u - env.brake_decel * t, u + accel * t)
    back = speeds < 0.0
    heading = np.where(back[None, :], psi, heading)
    pos = np.empty(heading.shape + (2,))  # (S, C, 2): the velocities summed over the steps, per axis
    pos[..., 0] = x + np.cumsum(surge * np.cos(heading), axis=0) * STEP_S
    pos[..., 1] = y + np.cumsum(surge * np.sin(heading), axis=0) * STEP_S
    return pos, t[:, 0]


def _rectangle(obs: Obstacle) -> tuple[np.ndarray, np.ndarray, float, float] | None:
    """(centre, unit axis, half length, half beam) of a 4-vertex outline that is a rectangle (a
    contact's hull, :meth:`model.contacts.Contact.corners`), else None."""
    verts = getattr(obs, "vertices", None)
    if verts is None or len(verts) != 4:
        return None
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = verts
    ax, ay, cx, cy = x0 - x1, y0 - y1, x0 - x3, y0 - y3
    la, lb = math.hypot(ax, ay), math.hypot(cx, cy)
    if la <= 0.0 or lb <= 0.0 or abs(ax * cx + ay * cy) > 1e-6 * la * lb:
        return None
    # The diagonals bisect each other (numpy's allclose, written out: |a − b| ≤ 1e-8 + 1e-5·|b|).
    for a, b in ((x0 + x2, x1 + x3), (y0 + y2, y1 + y3)):
        if not abs(a - b) <= 1e-8 + 1e-5 * abs(b):
            return None
    v = np.asarray(verts, dtype=float)
    return 0.25 * v.sum(axis=0), np.array([ax / la, ay / la]), 0.5 * la, 0.5 * lb


Rects = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def rectangles(bodies: list[Body]) -> Rects:
    """Which bodies' outlines are rectangles (:func:`_rectangle`, a contact's hull) (k,), and
    their (centres (r, 2), unit axes (r, 2), half lengths (r,), half beams (r,))."""
    each = [_rectangle(obs) for obs, _ in bodies]
    rects = [r for r in each if r is not None]
    is_rect = np.array([r is not None for r in each], dtype=bool)
    if not rects:
        return is_rect, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    return (
        is_rect,
        np.array([r[0] for r in rects]),
        np.array([r[1] for r in rects]),
        np.array([r[2] for r in rects]),
        np.array([r[3] for r in rects]),
    )


def clearances(pos: np.ndarray, times: np.ndarray, bodies: list[Body], margin: float, rects: Rects | None = None) -> np.ndarray:
    """(S, C) the least clearance of each rolled-out point from the bodies dead-reckoned at their
    velocities, beyond each one's ``r_o`` plus ``margin`` (negative: inside). ``rects``: the
    bodies' :func:`rectangles`, if the caller has them. The hulls are measured all in one pass,
    with the arithmetic of one at a time (the same numbers)."""
    S, C, _ = pos.shape
    is_rect, centre, axis, a, b = rectangles(bodies) if rects is None else rects
    out = np.full((S, C), np.inf)
    if centre.shape[0]:  # hulls: each rectangle's exact signed distance, in its own frame
        hulls = [body for body, r in zip(bodies, is_rect) if r]
        vel = np.array([v for _, v in hulls], dtype=float)  # (r, 2)
        r_o = np.array([obs.r_o for obs, _ in hulls])
        tt = times[None, :, None]
        qx = pos[None, ..., 0] - vel[:, None, None, 0] * tt - centre[:, None, None, 0]  # (r, S, C)
        qy = pos[None, ..., 1] - vel[:, None, None, 1] * tt - centre[:, None, None, 1]
        ax, ay = axis[:, None, None, 0], axis[:, None, None, 1]
        dx = np.abs(qx * ax + qy * ay) - a[:, None, None]
        dy = np.abs(qy * ax - qx * ay) - b[:, None, None]
        d = np.where((dx > 0.0) | (dy > 0.0), np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0)), np.maximum(dx, dy))
        out = (d - r_o[:, None, None] - margin).min(axis=0)
    for (obs, vel), r in zip(bodies, is_rect):
        if r:
            continue
        rel = pos - vel[None, None, :] * times[:, None, None]  # in the body's own frame it stands still
        d = obs.nearest(rel.reshape(-1, 2))[0].reshape(S, C)
        out = np.minimum(out, d - obs.r_o - margin)
    return out


CULL_STEPS = 16  # samples of the horizon for the relevance bound


def relevant(env: "Envelope", p_own: np.ndarray, centres: np.ndarray, vels: np.ndarray, reach: np.ndarray, horizon_s: float) -> np.ndarray:
    """(k,) which bodies (circles of radius ``reach`` round ``centres``, moving at ``vels``) could
    come within reach of a hull at ``p_own`` within the horizon, the hull running at its cruise
    speed whichever way: a lower bound of the distance, sampled over the horizon. The rest are
    opening or passing wide (the contact manager's per-vessel cull)."""
    ts = np.linspace(0.0, horizon_s, CULL_STEPS)
    where = np.asarray(centres, dtype=float)[None, :, :] + np.asarray(vels, dtype=float)[None, :, :] * ts[:, None, None]
    gap = np.hypot(where[..., 0] - float(p_own[0]), where[..., 1] - float(p_own[1])) - env.cruise_speed * ts[:, None]
    return (gap <= np.asarray(reach, dtype=float)[None, :]).any(axis=0)


def bounds(moving: tuple[Body, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(centres (k, 2), radii (k,), velocities (k, 2), clearances r_o (k,)) of the bodies' outlines."""
    b = [_bound(obs) for obs, _ in moving]
    centres = np.array([(x, y) for x, y, _ in b]).reshape(-1, 2)
    radii = np.array([r for _, _, r in b])
    vels = np.array([vel for _, vel in moving]).reshape(-1, 2)
    return centres, radii, vels, np.array([obs.r_o for obs, _ in moving])


def in_reach(env: "Envelope", p_own: np.ndarray, moving: tuple[Body, ...], horizon_s: float, margin: float) -> list[Body]:
    """The bodies that could come within their clearance of a hull at ``p_own`` within the horizon."""
    if not moving:
        return []
    here = np.asarray(p_own, dtype=float).reshape(1, 2)
    cruise = env.cruise_speed
    reach = np.array([(math.hypot(float(vel[0]), float(vel[1])) + cruise) * horizon_s + obs.r_o + margin for obs, vel in moving])
    keep = boxes_within_reach(np.array([obs.bbox for obs, _ in moving]), here, reach)[0]  # within_reach of each, at once
    return [body for body, k in zip(moving, keep.tolist()) if k]


def _bound(obs: Obstacle) -> tuple[float, float, float]:
    """(x, y, radius) of a circle round the outline."""
    verts = getattr(obs, "vertices", None)
    if verts is None:  # a Circle
        return float(obs.x), float(obs.y), float(obs.radius)  # type: ignore[union-attr]
    xs = [p[0] for p in verts]
    ys = [p[1] for p in verts]
    cx, cy = sum(xs) / len(xs), sum(ys) / len(ys)
    return cx, cy, max(math.hypot(x - cx, y - cy) for x, y in verts)


def _on_collision_course(
    env: "Envelope",
    state: np.ndarray,
    plan: np.ndarray,
    plan_course: float,
    plan_speed: float,
    moving: list[Body],
    horizon_s: float,
    margin: float,
) -> list[Body]:
    """The bodies the plan could bring the hull within their clearance of: a straight-line CPA
    of the hull at the plan's velocity against a circle round each outline, with a slack for how
    far the hull's real path can stray from that line while it settles onto the plan (its
    velocity error times the time its heading and speed take to settle). The rest need no rollout."""
    x, y, psi, u, v = (float(state[i]) for i in range(5))
    vx, vy = earth_velocity(u, v, math.cos(psi), math.sin(psi))
    r_max = env.turn_rate_at(abs(u))
    turn = abs(math.remainder(plan_course - psi, 2.0 * math.pi))
    settle = 0.5 * r_max / env.yaw_decel + turn / r_max + abs(plan_speed - u) / env.brake_decel
    slack = math.hypot(vx - float(plan[0]), vy - float(plan[1])) * min(settle, horizon_s)
    keep = []
    for obs, vel in moving:
        cx, cy, radius = _bound(obs)
        px, py = cx - x, cy - y
        wx, wy = float(vel[0]) - float(plan[0]), float(vel[1]) - float(plan[1])
        ww = wx * wx + wy * wy
        t = min(max(-(px * wx + py * wy) / ww, 0.0), horizon_s) if ww > 1e-12 else 0.0
        if math.hypot(px + wx * t, py + wy * t) < radius + obs.r_o + margin + slack:
            keep.append((obs, vel))
    return keep


def evade(
    env: "Envelope",
    state: np.ndarray,
    plan: np.ndarray,
    moving: list[Body],
    horizon_s: float,
    margin: float,
    astern_cap: float,
    *,
    neighbours: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> np.ndarray | None:
    """The velocity (2,) that replaces the ``plan`` (2,) of a hull in ``state`` against the
    ``moving`` bodies (already culled to those in reach), or None when the plan keeps clear.

    ``neighbours``: (positions (k, 2), velocities (k, 2), the distance to keep from them): a
    candidate that would run into one of them, holding its velocity, within NEIGHBOUR_LOOK_S is
    not taken while another keeps clear of both (hulls on either side of a ship's track must not
    turn into each other to get out of it)."""
    if not moving:
        return None
    plan_speed = math.hypot(float(plan[0]), float(plan[1]))
    plan_course = math.atan2(float(plan[1]), float(plan[0])) if plan_speed > 1e-9 else float(state[2])
    moving = _on_collision_course(env, state, plan, plan_course, plan_speed, moving, horizon_s, margin)
    if not moving:
        return None
    rects = rectangles(moving)
    pos, times = rollout(env, state, np.array([plan_course]), np.array([plan_speed]), horizon_s)
    if float(clearances(pos, times, moving, margin, rects).min()) >= 0.0:
        return None
    cap = env.cruise_speed
    psi = float(state[2])
    courses = np.concatenate([psi + _OFFSETS, [psi, psi]])
    speeds = np.concatenate([_SHARES * cap, [0.0, -astern_cap]])
    pos, times = rollout(env, state, courses, speeds, horizon_s)
    clr = clearances(pos, times, moving, margin, rects)  # (S, C)
    worst = clr.min(axis=0)
    vel = np.stack([speeds * np.cos(courses), speeds * np.sin(courses)], axis=1)
    miss = np.hypot(*(vel - np.asarray(plan, dtype=float)[None, :]).T)
    safe = worst >= 0.0
    if neighbours is not None and len(neighbours[0]) and safe.any():
        near = pos[times <= NEIGHBOUR_LOOK_S]  # (S', C, 2)
        ts = times[times <= NEIGHBOUR_LOOK_S]
        others = neighbours[0][None, :, :] + neighbours[1][None, :, :] * ts[:, None, None]  # (S', k, 2)
        gap = (
            np.hypot(near[:, :, None, 0] - others[:, None, :, 0], near[:, :, None, 1] - others[:, None, :, 1]).min(axis=2).min(axis=0)
        )  # (C,)
        apart = gap >= neighbours[2]
        if (safe & apart).any():
            safe = safe & apart
    if safe.any():
        k = int(np.argmin(np.where(safe, miss, np.inf)))
    else:
        first = np.argmax(clr < 0.0, axis=0)  # the first step inside, per candidate
        k = int(np.argmax(worst + 1e-3 * times[first]))
    return vel[k]
