"""The law's step: Sections 3.1–3.3 of the paper, or the realistic law, for a batch of "own" vessels.

One function, :func:`control_step`, maps (every roster vessel's state, which of them are "own",
the orders X_h and Ẋ_h, the configuration, the explicit filter state) to the surge force and yaw
moment of each own vessel, plus the internals telemetry needs. An agent process passes one own
vessel; the in-process engine passes all of them. Nothing here reads a clock: the control period
``dt`` is configuration. The step is the layers in order, one module each:

- ``flocking.py``: centroid, σ and the J_s⁺ rows (Section 3.1), and the terms both laws share;
- ``potentials.py``: the pair and obstacle rings (Section 3.2);
- ``paper.py``: the paper's planning, heading filter and sliding-mode layers (Sections 3.2.3–3.3);
- ``realistic.py``: the same tasks within the actuator limits, kept safe by ``safety.py`` (and,
  against ships, ``evasion.py``); ``ablations.py`` holds the alternatives the reproduction compares;
- ``reference.py``, ``routes.py``, ``colregs.py``: orders → X_h (late orders, routes round
  obstacles, the rules of the road); ``controller.py``: one vessel's tick around this step.

Only numpy and the standard library are imported (pure core, thin shells).
"""

from __future__ import annotations

import functools
import math
from typing import Any, Sequence

import numpy as np

from model.contacts import Contact
from model.envelope import Envelope
from model.feasibility import sigma_floor
from model.obstacles import Obstacle
from model.orders import Orders
from model.passages import OUTER_SPREAD, banks_r_o, chord_widths

from . import evasion
from .colregs import RulesConfig
from .flocking import swarm_terms
from .paper import paper_step
from .realistic import realistic_step
from .reference import Narrows, OrderReference, Pace, straight
from .routes import plan_route
from .safety import Body
from .state import FilterState, Internals, LawConfig


def law_config(scn: Any) -> LawConfig:
    """The law's configuration from a loaded scenario (``model.scenario.Scenario``, read by the
    duck: hull, gains, safe distances, options, obstacles, control period, limits, realistic
    tuning), the same in the in-process engine and in every agent process."""
    return LawConfig(
        hull=scn.hull,
        gains=scn.gains,
        safe=scn.safe,
        options=scn.options,
        obstacles=scn.obstacles,
        dt=scn.timing.control_period_s,
        limits=scn.limits,
        realistic=scn.realistic,
    )


def order_reference(cfg: LawConfig, orders: Orders, t_start: float, *, vessels: int) -> OrderReference:
    """The reference the law follows for ``orders`` in force from ``t_start``: late orders at a
    pace the swarm can follow, routed around ``cfg.obstacles`` for a swarm of ``vessels``
    (``options.late_orders``, or ``options.routes`` in a scenario with obstacles), or on the clock.

    A route needs a reference that waits for the swarm (a swarm sent round a bay must not be
    asked for the far side before it has cleared the near one), so the paper's law with routes
    follows its orders late too, at a pace set by v_max instead of the envelope's cruise speed."""
    opt = cfg.options
    routed = opt.routes and bool(cfg.obstacles)
    if not (opt.late_orders or routed):
        return OrderReference(orders, t_start, dt=cfg.dt, pace=None)
    p, env = cfg.realistic, cfg.envelope
    cruise = env.cruise_speed if env is not None else cfg.gains.v_max
    pace = Pace(
        speed=p.ref_speed_share * cruise,
        accel=p.ref_accel,
        accept_m=p.accept_m,
        lag_nominal_m=p.lag_nominal_m,
        lag_max_m=p.lag_max_m,
        through_turn=math.radians(p.through_turn_deg),
    )
    obstacles = cfg.obstacles

    @functools.lru_cache(maxsize=256)
    def planned(
        start: tuple[float, float], goal: tuple[float, float], sigma_d: float, extra: tuple[Obstacle, ...]
    ) -> tuple[tuple[float, float], ...]:
        # Clear of every obstacle by the safety margin plus twice the swarm's RMS radius √(nσ_d)
        # (Eq. 2: its outer hulls, which a turn swings wider still), else by that radius, else by
        # half of it, else by the margin alone (a narrow passage taken in a file).
        radius = math.sqrt(vessels * sigma_d)
        margins = (p.margin_m + 2.0 * radius, p.margin_m + radius, p.margin_m + 0.5 * radius, p.margin_m)
        return plan_route(np.array(start), np.array(goal), obstacles + extra, margins, in_file=1)

    def planner(
        start: tuple[float, float], goal: tuple[float, float], sigma_d: float, extra: tuple[Obstacle, ...] = ()
    ) -> tuple[tuple[float, float], ...]:
        # A route is a pure function of its ends, σ_d and the stopped contacts in it (extra,
        # OrderReference.route_obstacles): a reference waiting at a checkpoint asks for the same
        # next leg every tick, and planning it each time took 75 % of a real-time agent's CPU
        # (six agents could not keep 50 Hz on two cores). Memoised, bit for bit.
        return planned((float(start[0]), float(start[1])), (float(goal[0]), float(goal[1])), float(sigma_d), tuple(extra))

    def router(start: tuple[float, float], goal: tuple[float, float], sigma_d: float) -> tuple[tuple[float, float], ...]:
        return planner(start, goal, sigma_d)

    narrows = passage_sigma(cfg, vessels) if routed and env is not None else None

    return OrderReference(
        orders,
        t_start,
        dt=cfg.dt,
        pace=pace,
        router=router if routed else straight,
        integral_rate=p.integral_rate,
        integral_radius_m=p.integral_radius_m,
        integral_max_m=p.integral_max_m,
        rules=rules_config(cfg, pace) if opt.colregs else None,
        obstacles=obstacles,
        planner=planner if opt.colregs and opt.routes else None,
        narrows=narrows,
    )


# Narrow water on the route (issue 31): the reference asks for a smaller formation where the
# water across the route is narrower than the formation; the cap holds over a stretch of the
# route from NARROW_BEHIND_M behind the reference (where the lagging centroid still is) to
# NARROW_AHEAD_M ahead (the swarm contracts before it gets there).
NARROW_STEP_M = 2.0
NARROW_AHEAD_M = 30.0
NARROW_BEHIND_M = 20.0
NARROW_SPREAD = OUTER_SPREAD  # the formation's outer hulls against its RMS radius √(nσ)


def passage_sigma(cfg: LawConfig, vessels: int) -> Narrows:
    """The σ_d cap of a route round a point on it: the largest σ whose formation (outer hulls at
    NARROW_SPREAD × √(nσ) from the centroid) keeps every hull r_o (the banks', model.passages.
    banks_r_o) plus the barrier's margin off both banks, over the stretch of the route round the
    point; never below the σ that n hulls r_r apart can reach (model.feasibility.sigma_floor)."""
    obstacles, p = cfg.obstacles, cfg.realistic
    floor = sigma_floor(vessels, cfg.safe.r_r + p.margin_m)

    @functools.lru_cache(maxsize=64)
    def caps(route: tuple[tuple[float, float], ...]) -> tuple[np.ndarray, np.ndarray]:
        pts = np.asarray(route, dtype=float)
        seg = np.hypot(*np.diff(pts, axis=0).T)
        at = np.concatenate([[0.0], np.cumsum(seg)])
        s = np.arange(0.0, at[-1] + NARROW_STEP_M, NARROW_STEP_M)
        samples = np.stack([np.interp(s, at, pts[:, 0]), np.interp(s, at, pts[:, 1])], axis=1)
        width = chord_widths(samples, obstacles)
        keep = banks_r_o(samples, obstacles, width) + p.margin_m
        radius = np.maximum(0.5 * width - keep, 0.0) / NARROW_SPREAD
        return s, np.maximum(radius * radius / max(vessels, 1), floor)

    def cap(route: tuple[tuple[float, float], ...], s: float) -> float:
        if not obstacles:
            return math.inf
        at, sig = caps(route)
        near = (at >= s - NARROW_BEHIND_M) & (at <= s + NARROW_AHEAD_M)
        return float(sig[near].min()) if near.any() else math.inf

    return cap


def rules_config(cfg: LawConfig, pace: Pace) -> RulesConfig:
    """The rules layer's view of what the swarm can do (:mod:`vessel_agent.law.colregs`), from the
    hull's envelope: its reference turns at half a hull's turn rate at cruise (the outer hulls of
    a turning formation must go round faster), and the horizon is long enough to turn 90° and get clear, two and a half times over (at least 60 s)."""
    env, p = cfg.envelope, cfg.realistic
    assert env is not None
    turn_rate, clear_s, horizon = _rules_times(env, pace.speed)
    return RulesConfig(
        horizon_s=horizon,
        turn_rate=turn_rate,
        hull_turn_rate=float(env.turn_rate(np.array([0.0]))[0]),
        spin_s=env.turn_time,
        accel=pace.accel,
        decel=min(2.0 * pace.accel, env.barrier_decel),
        cruise=pace.speed,
        pass_margin_m=p.pass_margin_m,
        margin_m=p.margin_m,
        lag_m=pace.lag_max_m,
        head_on=math.radians(p.head_on_deg),
        decide_every_s=p.decide_every_s,
        stand_on_s=max(p.stand_on_s, clear_s),  # never later than the swarm needs to get clear on its own
        clear_s=5.0,
    )


# The contact manager's first cull keeps what could come this much nearer than the swarm can run
# within the horizon: the swarm's own extent, the clearances and the passing distance [m].
CULL_MARGIN_M = 200.0
CULL_SLACK_M = 10.0  # the outline cull of contact_bodies is this much looser than the law's own (rounding)


def traffic_window(cfg: LawConfig) -> tuple[float, float]:
    """(reach [m], horizon [s]) within which a contact can matter to the law: the longer of the
    rules layer's and the evasion's horizons, and twice the distance the swarm runs in it (the
    rules layer's own cull counts the swarm's speed on top of the closing speed) plus
    CULL_MARGIN_M. (inf, 0) for the paper's law (no cull: every contact is an obstacle)."""
    env = cfg.envelope
    if env is None or not cfg.options.envelope:
        return math.inf, 0.0
    horizon = evasion.horizon(env)
    if cfg.options.colregs:
        horizon = max(horizon, _rules_times(env, cfg.realistic.ref_speed_share * env.cruise_speed)[2])
    return 2.0 * env.cruise_speed * horizon + CULL_MARGIN_M, horizon


def _rules_times(env: "Envelope", pace_speed: float) -> tuple[float, float, float]:
    """(the swarm reference's turn rate [rad/s], the time it needs to turn 90° and get clear [s],
    the rules layer's horizon [s]) for a reference cruising at ``pace_speed``."""
    turn_rate = 0.5 * float(env.turn_rate(np.array([pace_speed]))[0])
    clear_s = env.turn_time + 0.5 * math.pi / turn_rate
    return turn_rate, clear_s, max(60.0, 2.5 * clear_s)


def contact_bodies(contacts: Sequence[Contact], *, near: np.ndarray | None = None, cfg: LawConfig | None = None) -> tuple[Body, ...]:
    """Contacts (as of the tick) as the law's moving bodies: each hull's outline and velocity.

    With ``near`` (own vessels' positions (m, 2)) and ``cfg``: only the contacts that could come
    within reach of one of them within the evasion's horizon, the own hull running at its cruise
    speed whichever way (a vectorised lower bound of the distance over the horizon): the rest are
    opening or passing wide, and cost no outline."""
    if not contacts:
        return ()
    if near is not None and cfg is not None and cfg.envelope is not None and cfg.options.envelope:
        # The realistic law culls again per vessel, on the outlines (realistic.safe_commands);
        # this one is CULL_SLACK_M looser, so it never drops what that one would keep.
        env, p = cfg.envelope, cfg.realistic
        rows = np.array([(c.x, c.y, c.speed, c.course, 0.5 * math.hypot(c.length, c.beam) + c.r_o + c.uncertainty) for c in contacts])
        pos = rows[:, :2]
        vel = rows[:, 2:3] * np.stack([np.cos(rows[:, 3]), np.sin(rows[:, 3])], axis=1)
        reach = rows[:, 4] + p.margin_m + p.reach_m + CULL_SLACK_M
        keep = np.zeros(len(contacts), dtype=bool)
        for q in np.asarray(near, dtype=float).reshape(-1, 2):
            keep |= evasion.relevant(env, q, pos, vel, reach, evasion.horizon(env))
        contacts = [c for c, k in zip(contacts, keep) if k]
    return tuple((c.outline(), c.velocity) for c in contacts)


def control_step(
    cfg: LawConfig,
    states: np.ndarray,
    own: np.ndarray,
    x_h: np.ndarray,
    x_h_dot: np.ndarray,
    filt: FilterState,
    *,
    pair_search: str = "auto",
    elapsed_s: float | None = None,
    heading_hint: float | None = None,
    contacts: tuple[Body, ...] = (),
) -> tuple[np.ndarray, Internals, FilterState]:
    """One control tick for the own vessels.

    ``contacts``: hulls that are not the roster's, as of this tick (:func:`contact_bodies`):
    avoided as moving obstacles by the obstacle field and the safety layer.

    ``heading_hint``: the direction the swarm's reference is heading [rad]
    (:attr:`OrderReference.heading`); the realistic layers turn waiting hulls to it. The paper's
    law ignores it.

    ``states`` (n, 6): every roster vessel's [x, y, ψ, u, v, r] as of this tick; ``own`` (m,)
    indices into it; ``x_h``, ``x_h_dot`` (3,): X_h and Ẋ_h. Returns τ (m, 2) = (τ_u [N],
    τ_r [N·m]), the internals, and the filter state for the next tick (``filt`` is not modified).

    Cost (issue 6): the global terms (centroid, σ, J_s⁺) are O(n) closed forms; the pair
    potential only visits vessels within R_r (``pair_search``, see
    :func:`~vessel_agent.law.potentials.pair_gradient`: ``"auto"`` keeps small swarms on the dense
    sum, bit for bit), so one vessel's cost stays flat as n grows.

    ``elapsed_s``: the time since the state of the step that returned ``filt`` (default: one
    period). A real-time agent that had no state for some ticks (dropped, or overtaken by a newer
    one) passes the real gap: the heading filter first coasts over the ticks it missed with ψ_id
    held (exactly, as the plant coasted on the held command), and the surge feed-forward's
    difference spans the whole gap instead of one period.
    """
    opt = cfg.options
    gap = cfg.dt if elapsed_s is None else float(elapsed_s)
    if not (math.isfinite(gap) and gap >= cfg.dt * (1.0 - 1e-9)):
        raise ValueError(f"elapsed_s must be at least one period ({cfg.dt} s), got {elapsed_s!r}")
    sw = swarm_terms(cfg, states, own, x_h, pair_search, contacts)
    if opt.envelope:  # the realistic layers (trap 13): vessel_agent/law/realistic.py
        return realistic_step(cfg, sw, x_h_dot, filt, pair_search=pair_search, gap=gap, hint=heading_hint, moving=contacts)
    return paper_step(cfg, sw, x_h_dot, filt, gap)
