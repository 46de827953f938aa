"""The agent core: Sections 3.1–3.3 of the paper for a batch of "own" vessels.

One function, :func:`control_step`, maps (every roster vessel's state, which of them are "own",
the orders X_h and Ẋ_h, the configuration, the explicit filter state) to the surge force and yaw
moment of each own vessel, plus the internals telemetry needs. An agent process passes one own
vessel; the in-process engine passes all of them. Nothing here reads a clock: the control period
``dt`` is configuration.

Only numpy and the standard library are imported (pure core, thin shells).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from protocols.contacts import Contact
from protocols.envelope import Envelope
from protocols.obstacles import Obstacle, within_reach
from protocols.orders import Orders
from protocols.params import Gains
from protocols.vessel import PSI, R, U, V, earth_velocity, wrap

from .law_state import FilterState, Internals, LawConfig
from .potentials import pair_gradient, ring_gradient_along
from .realistic import ASTERN_SHARE, bounded_layers, prioritised_sum, safe_commands, saturated, steering
from .safety import Body, bodies
from . import evasion
from .colregs import RulesConfig
from .reference import OrderReference, Pace, straight
from .routes import plan_route


def sat(s: np.ndarray, kappa: float) -> np.ndarray:
    """Eq. 33: s/κ inside the boundary layer, sgn(s) outside."""
    return np.clip(s / kappa, -1.0, 1.0)


def law_config(scn: Any) -> LawConfig:
    """The law's configuration from a loaded scenario (``protocols.scenario.Scenario``, read by the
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
    )


def rules_config(cfg: LawConfig, pace: Pace) -> RulesConfig:
    """The rules layer's view of what the swarm can do (:mod:`vessel_agent.colregs`), from the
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


@functools.lru_cache(maxsize=64)
def _filter_transition(zeta: float, omega: float, dt: float) -> np.ndarray:
    """exp(A·dt) for A = [[0, 1], [−ω², −2ζω]], the Eq. 22 filter held over one period."""
    a, b = omega * omega, 2.0 * zeta * omega
    A = np.array([[0.0, 1.0], [-a, -b]])
    s = -b / 2.0
    q2 = s * s - a
    if abs(q2) < 1e-12:  # critically damped: sinh(qt)/q → t
        c, sq = 1.0, dt
    elif q2 > 0:
        q = math.sqrt(q2)
        c, sq = math.cosh(q * dt), math.sinh(q * dt) / q
    else:
        q = math.sqrt(-q2)
        c, sq = math.cos(q * dt), math.sin(q * dt) / q
    out = math.exp(s * dt) * ((c - s * sq) * np.eye(2) + sq * A)
    out.flags.writeable = False  # cached: shared by every call with these parameters
    return out


def _hold_filter(g: Gains, psi_id: np.ndarray, psi_a: np.ndarray, psi_a_dot: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """(ψ^α, ψ̇^α) after ``t`` seconds of the Eq. 22 filter with its input ψ_id held.

    The 2 × 2 product is written out element by element, not as a matrix product: BLAS rounds a
    column of ``T @ X`` differently depending on how many columns X has, so one agent's own
    vessel (m = 1) and the in-process engine's whole swarm (m = n) drifted apart by rounding,
    and a chaotic run amplified it to metres (issue 13). Element-wise, every vessel's filter is
    the same operations whatever m is."""
    T = _filter_transition(g.zeta, g.omega, t)
    e, e_dot = psi_a - psi_id, psi_a_dot
    return T[0, 0] * e + T[0, 1] * e_dot + psi_id, T[1, 0] * e + T[1, 1] * e_dot


def _coast_paper_filter(g: Gains, filt: FilterState, gap: float, dt: float) -> FilterState:
    """The Eq. 22 filter coasted, ψ_id held, over the ticks of a gap longer than one period."""
    if gap > dt and filt.started.any():
        psi_a, psi_a_dot = _hold_filter(g, filt.psi_id, filt.psi_a, filt.psi_a_dot, gap - dt)
        return FilterState(filt.psi_id, psi_a, psi_a_dot, filt.u_d, filt.u_d_dot, filt.started)
    return filt


def swarm_stats(positions: np.ndarray) -> tuple[np.ndarray, float]:
    """Eq. 2: centroid (x̄, ȳ) and σ = (1/n²) Σ ‖P_i − P̄‖² [m²]."""
    n = positions.shape[0]
    centroid = positions.mean(axis=0)
    dev = positions - centroid
    return centroid, float(np.sum(dev * dev)) / (n * n)


def sigma_gradient_coefficient(n: int, mode: str) -> float:
    """∂σ/∂P_i = c·(P_i − P̄). Trap 1: the exact c is 2/n²; Eq. 5 prints 2(n−1)/n³."""
    return 2.0 / n**2 if mode == "exact" else 2.0 * (n - 1) / n**3


def jacobian(positions: np.ndarray, mode: str = "exact") -> np.ndarray:
    """J_s (3 × 2n) of Eq. 5, for tests and diagnostics (the law uses the closed forms)."""
    n = positions.shape[0]
    centroid = positions.mean(axis=0)
    c = sigma_gradient_coefficient(n, mode)
    J = np.zeros((3, 2 * n))
    J[0, 0::2] = 1.0 / n
    J[1, 1::2] = 1.0 / n
    J[2, :] = (c * (positions - centroid)).reshape(-1)
    return J


def pinv_rows(
    positions: np.ndarray,
    own: np.ndarray,
    w: np.ndarray,
    mode: str,
    sigma_floor: float,
    stats: tuple[np.ndarray, float] | None = None,
) -> np.ndarray:
    """(J_s⁺ w)_i for own vessels, in closed form (trap 2).

    The rows of J_s are orthogonal, so J_s J_sᵀ = diag(1/n, 1/n, c²n²σ) and
    (J_s⁺ w)_i = (w₁, w₂) + w₃ (P_i − P̄) / (c n² σ), O(n). σ is floored at ``sigma_floor``
    (damping the singularity at σ → 0). ``stats``: (centroid, σ) if the caller has them.
    """
    n = positions.shape[0]
    centroid, sigma = stats if stats is not None else swarm_stats(positions)
    c = sigma_gradient_coefficient(n, mode)
    dev = positions[own] - centroid
    return w[None, :2] + (w[2] / (c * n * n * max(sigma, sigma_floor))) * dev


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


def obstacle_gradient(
    cfg: LawConfig, p_own: np.ndarray, vel_own: np.ndarray, moving: tuple[Body, ...] = ()
) -> tuple[np.ndarray, np.ndarray]:
    """Σ_j ∂Φ_oj/∂P_i (m, 2) with the damping factor of Eq. 10–11 (trap 8), and clamp counts.
    ``moving``: contacts, whose ring moves with them (the damping takes the relative speed)."""
    grad = np.zeros_like(p_own)
    clamps = np.zeros(p_own.shape[0], dtype=int)
    mode = cfg.options.obstacle_damping
    for obs, vel in bodies(cfg.obstacles, moving):
        near = within_reach(obs, p_own, obs.R_o)  # the ring is zero beyond R_o: skip far obstacles
        if not near.any():
            continue
        idx = np.nonzero(near)[0]
        d, normal = obs.nearest(p_own[idx])
        # ḋ: rate of change of the distance (negative when closing), relative to the body.
        d_dot = np.einsum("ij,ij->i", normal, vel_own[idx] - vel[None, :])
        closing = np.maximum(0.0, -d_dot)
        if mode == "eq10":  # Eq. 10–11 carried into the gradient: 0.5 + atan(−ḋ) when closing
            factor = 0.5 + np.arctan(closing)
        elif mode == "one_plus":  # bounded below by 1, so receding never weakens Eq. 9 (trap 8)
            factor = 1.0 + (2.0 / math.pi) * np.arctan(closing)
        else:  # "eq13": the printed gradient, which drops the factor
            factor = np.ones_like(d)
        g, clamped = ring_gradient_along(d, normal, obs.R_o, obs.r_o, clamp=cfg.options.inside_ring == "clamp")
        grad[idx] += factor[:, None] * g
        clamps[idx] += clamped
    return grad, clamps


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
    :func:`~vessel_agent.potentials.pair_gradient`: ``"auto"`` keeps small swarms on the dense
    sum, bit for bit), so one vessel's cost stays flat as n grows.

    ``elapsed_s``: the time since the state of the step that returned ``filt`` (default: one
    period). A real-time agent that had no state for some ticks (dropped, or overtaken by a newer
    one) passes the real gap: the heading filter first coasts over the ticks it missed with ψ_id
    held (exactly, as the plant coasted on the held command), and the surge feed-forward's
    difference spans the whole gap instead of one period.
    """
    g, opt = cfg.gains, cfg.options
    gap = cfg.dt if elapsed_s is None else float(elapsed_s)
    if not (math.isfinite(gap) and gap >= cfg.dt * (1.0 - 1e-9)):
        raise ValueError(f"elapsed_s must be at least one period ({cfg.dt} s), got {elapsed_s!r}")
    sw = _swarm_terms(cfg, states, own, x_h, pair_search, contacts)
    if opt.envelope:  # the realistic layers (trap 13): vessel_agent/realistic.py
        return _realistic_step(cfg, sw, x_h_dot, filt, pair_search=pair_search, gap=gap, hint=heading_hint, moving=contacts)
    filt = _coast_paper_filter(g, filt, gap, cfg.dt)
    positions, own, me, n = sw.positions, sw.own, sw.me, sw.positions.shape[0]
    centroid, sigma, e_h = sw.centroid, sw.sigma, sw.e_h
    psi, u, v = me[:, PSI], me[:, U], me[:, V]
    k_diag = np.array([g.k11, g.k22, g.k33])

    # --- 3.2.3 desired velocity Ṗ_id ---
    if opt.feedback == "pinv":
        # Trap 4: Ṗ_d = J_s⁺(Ẋ_h − K₁e_h) − k₃φ gives ė_h = −K₁e_h, independent of n.
        pdot_d = pinv_rows(positions, own, x_h_dot - k_diag * e_h, opt.sigma_gradient, g.sigma_floor, (centroid, sigma)) - g.k3 * sw.phi
    else:
        # Eq. 17 as printed: Ṗ_d = −(J_sᵀK₁e_h + k₃φ) + J_s⁺Ẋ_h.
        c = sigma_gradient_coefficient(n, opt.sigma_gradient)
        dev = positions[own] - centroid
        jt_ke = np.array([g.k11 * e_h[0], g.k22 * e_h[1]])[None, :] / n + g.k33 * e_h[2] * c * dev
        pdot_d = -(jt_ke + g.k3 * sw.phi) + pinv_rows(positions, own, x_h_dot, opt.sigma_gradient, g.sigma_floor, (centroid, sigma))
    # Trap 12: the APF gradient is unbounded as d → r, so ‖Ṗ_id‖ is saturated at v_max.
    speed_raw = np.hypot(pdot_d[:, 0], pdot_d[:, 1])
    scale = np.where(speed_raw > g.v_max, g.v_max / np.maximum(speed_raw, 1e-300), 1.0)
    pdot_d = pdot_d * scale[:, None]

    # --- Eq. 20–21: V_id, χ_id, ψ_id ---
    speed_d = np.hypot(pdot_d[:, 0], pdot_d[:, 1])
    chi_d = np.arctan2(pdot_d[:, 1], pdot_d[:, 0])
    speed = np.hypot(u, v)
    moving = speed > g.hold_speed
    if opt.sideslip == "atan2":  # trap 10: ψ_id = χ_id − atan2(v, u), β = 0 at very low speed
        beta = np.where(moving, np.arctan2(v, u), 0.0)
    elif opt.sideslip == "atan":  # as printed: arctan(v/u), wrong branch when going astern
        with np.errstate(divide="ignore", invalid="ignore"):
            beta = np.where(moving & (np.abs(u) > 1e-9), np.arctan(v / np.where(u == 0, 1.0, u)), 0.0)
    else:
        beta = np.zeros_like(u)
    psi_d = _continuous_heading(g, filt, psi, chi_d - beta, speed_d)

    tau_u, tau_r, theta, s1, s2, surge_d, new = _paper_layers(cfg, me, psi_d, speed_d, speed, filt, gap)
    return np.stack([tau_u, tau_r], axis=1), sw.internals(theta, speed, speed_d, surge_d, psi_d, s1, s2, pdot_d), new


@dataclass(slots=True)  # (not frozen: built every tick, and a frozen init costs a setattr call per field)
class _SwarmTerms:
    """What both laws compute alike from the roster's states (Sections 3.1 and 3.2): the own
    rows, every vessel's earth-frame velocity, the flocking error and the potential gradients."""

    states: np.ndarray  # (n, 6) the roster's states
    positions: np.ndarray  # (n, 2)
    own: np.ndarray  # (m,) indices
    me: np.ndarray  # (m, 6) the own vessels' states
    vel_all: np.ndarray  # (n, 2) earth-frame Ṗ of every vessel [m/s]
    centroid: np.ndarray  # (2,)
    sigma: float  # [m²]
    e_h: np.ndarray  # (3,) X_s − X_h
    pair_grad: np.ndarray  # (m, 2)
    pair_clamps: np.ndarray  # (m,)
    obs_grad: np.ndarray  # (m, 2)
    obs_clamps: np.ndarray  # (m,)
    phi: np.ndarray  # (m, 2) φ_i = k₁·obstacle gradient + k₂·pair gradient (Eq. 14)

    def internals(self, theta, speed, speed_d, surge_d, psi_d, s1, s2, pdot_d, relax=None) -> Internals:  # type: ignore[no-untyped-def]
        """The tick's internals: these terms with the layers' own (Internals' fields)."""
        return Internals(
            e_h=self.e_h,
            centroid=self.centroid,
            sigma=self.sigma,
            theta=theta,
            speed=speed,
            speed_d=speed_d,
            surge_d=surge_d,
            psi_d=psi_d,
            s1=s1,
            s2=s2,
            grad=self.phi,
            pdot_d=pdot_d,
            pair_clamps=self.pair_clamps,
            obstacle_clamps=self.obs_clamps,
            relax=relax,
        )


def _swarm_terms(
    cfg: LawConfig, states: np.ndarray, own: np.ndarray, x_h: np.ndarray, pair_search: str, moving: tuple[Body, ...]
) -> _SwarmTerms:
    """Sections 3.1 (X_s, e_h: Eqs. 2–3) and 3.2 (φ_i = ∂Φ/∂P_i: Eqs. 8–14) for the own vessels.
    The realistic law leaves the obstacle field out unless ``options.obstacle_potential`` (its
    safety layer keeps the obstacles): neither used nor reported then."""
    g, opt = cfg.gains, cfg.options
    states = np.asarray(states, dtype=float)
    own = np.asarray(own, dtype=int)
    positions = states[:, :2]
    vel_all = np.stack(earth_velocity(states[:, U], states[:, V], np.cos(states[:, PSI]), np.sin(states[:, PSI])), axis=1)
    centroid, sigma = swarm_stats(positions)
    e_h = np.array([centroid[0] - x_h[0], centroid[1] - x_h[1], sigma - x_h[2]])
    pair_grad, pair_clamps = pair_gradient(
        positions,
        own,
        cfg.safe.R_r,
        cfg.safe.r_r,
        exact=opt.pair_gradient == "exact",
        clamp=opt.inside_ring == "clamp",
        velocities=vel_all if opt.pair_damping else None,
        search=pair_search,
    )
    if not opt.envelope or opt.obstacle_potential:
        obs_grad, obs_clamps = obstacle_gradient(cfg, positions[own], vel_all[own], moving)
    else:
        obs_grad, obs_clamps = np.zeros_like(pair_grad), np.zeros(own.shape[0], dtype=int)
    phi = g.k1 * obs_grad + g.k2 * pair_grad
    return _SwarmTerms(
        states, positions, own, states[own], vel_all, centroid, sigma, e_h, pair_grad, pair_clamps, obs_grad, obs_clamps, phi
    )


def _continuous_heading(g: Gains, filt: FilterState, psi: np.ndarray, psi_d_raw: np.ndarray, speed_d: np.ndarray) -> np.ndarray:
    """ψ_id unwrapped onto a continuous branch (trap 10): near the last ψ_id, or near ψ on the
    first tick; held (the last one, or the current heading) where V_id ≈ 0 leaves it undefined."""
    ref = np.where(filt.started, filt.psi_id, psi)
    psi_d = ref + wrap(psi_d_raw - ref)
    return np.where(speed_d > g.hold_speed, psi_d, ref)


def _paper_layers(
    cfg: LawConfig,
    me: np.ndarray,
    psi_d: np.ndarray,
    speed_d: np.ndarray,
    speed: np.ndarray,
    filt: FilterState,
    gap: float,
    *,
    surge_target: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, FilterState]:
    """Section 3.3 as the paper gives it: the Eq. 22 heading filter and the sliding-mode yaw
    moment (Eqs. 25, 34) and surge force (Eqs. 41–42), for desired heading ``psi_d`` and speed
    ``speed_d``. ``surge_target`` replaces the surge target derived from ``speed_d`` (the
    realistic planner's own, when its bounded layers are off: an ablation).

    Returns (τ_u, τ_r, θ, S₁, S₂, the surge target, the filter state after the period).
    """
    g, opt, hull = cfg.gains, cfg.options, cfg.hull
    psi, u, v, r = me[:, PSI], me[:, U], me[:, V], me[:, R]
    started = filt.started

    # --- Eq. 22: second-order filter, state explicit ---
    psi_a = np.where(started, filt.psi_a, psi_d)
    psi_a_dot = np.where(started, filt.psi_a_dot, 0.0)
    w2, two_zw = g.omega**2, 2.0 * g.zeta * g.omega
    psi_a_ddot = -two_zw * psi_a_dot - w2 * (psi_a - psi_d)

    # --- 3.3 yaw moment (Eqs. 25, 34) ---
    theta = wrap(psi - psi_d)
    s1 = (r - psi_a_dot) + g.lambda1 * theta
    tau_r = hull.m33 * (
        psi_a_ddot
        + g.lambda1 * (psi_a_dot - r)
        - ((hull.m11 - hull.m22) / hull.m33) * u * v
        + (hull.d_r + hull.d_rr * np.abs(r)) * r / hull.m33
        - (g.k4 + g.xi_r_max) * sat(s1, g.kappa)
    )

    # --- 3.3 surge force (Eqs. 41–42) ---
    if surge_target is not None:
        surge_d = surge_target
    else:
        if opt.surge_target == "signed":
            # Trap 17: regulate the signed surge speed u → u_d = √(V_id² − v²), so that going
            # astern is corrected instead of reinforced.
            surge_d = np.sqrt(np.maximum(speed_d**2 - v**2, 0.0))
        else:
            surge_d = speed_d
        if opt.heading_speed_reduction:
            # Trap 18: an underactuated hull must turn before it can obey a lateral demand.
            surge_d = surge_d * np.maximum(np.cos(theta), 0.0)
    s2 = (u - surge_d) if opt.surge_target == "signed" or surge_target is not None else (speed - surge_d)
    if opt.speed_feedforward:
        # Trap 11: feed forward m₁₁·u̇_d, estimated by a first-order filtered difference.
        raw = np.where(started, (surge_d - filt.u_d) / gap, 0.0)
        alpha = gap / (g.speed_ff_tau_s + gap)
        u_d_dot = np.where(started, filt.u_d_dot + alpha * (raw - filt.u_d_dot), 0.0)
    else:
        u_d_dot = np.zeros_like(u)
    tau_u = hull.m11 * (
        -(hull.m22 / hull.m11) * v * r + (hull.d_u + hull.d_uu * np.abs(u)) * u / hull.m11 - g.k5 * sat(s2, g.kappa) + u_d_dot
    )

    # --- propagate the filter over the period with ψ_id held (exact discretisation) ---
    nxt_psi_a, nxt_psi_a_dot = _hold_filter(g, psi_d, psi_a, psi_a_dot, cfg.dt)
    new = FilterState(
        psi_id=psi_d,
        psi_a=nxt_psi_a,
        psi_a_dot=nxt_psi_a_dot,
        u_d=surge_d,
        u_d_dot=u_d_dot,
        started=np.ones_like(started, dtype=bool),
    )
    return tau_u, tau_r, theta, s1, s2, surge_d, new


def _realistic_step(
    cfg: LawConfig,
    sw: _SwarmTerms,
    x_h_dot: np.ndarray,
    filt: FilterState,
    *,
    pair_search: str,
    gap: float,
    hint: float | None,
    moving: tuple[Body, ...] = (),
) -> tuple[np.ndarray, Internals, FilterState]:
    """:func:`control_step` with the realistic layers (``options.envelope``; see
    :mod:`vessel_agent.realistic`). The flocking and potential terms are the paper's (Eqs. 2–14);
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
    still = math.hypot(x_h_dot[0], x_h_dot[1]) <= g.hold_speed
    course, surge_d, relax = safe_commands(cfg, states, own, v_plan, vel_all, pair_search, station_keeping=still, moving=moving)

    # --- Eqs. 20–21: desired speed and heading of the course (trap 10) ---
    started = filt.started
    speed_d = np.hypot(course[:, 0], course[:, 1])
    hint_vec = None if hint is None else np.array([math.cos(hint), math.sin(hint)])
    psi_d_raw, _ = steering(course, psi, u, v, ASTERN_SHARE * env.cruise_speed, hint=hint_vec, turn_speed=p_real.turn_speed)
    psi_d = _continuous_heading(g, filt, psi, psi_d_raw, speed_d)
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
        filt = _coast_paper_filter(g, filt, gap, cfg.dt)
        tau_u, tau_r, theta, s1, s2, _, new = _paper_layers(cfg, me, psi_d, speed_d, speed, filt, gap, surge_target=surge_d)
    internals = sw.internals(theta, speed, speed_d, surge_d, psi_d, s1, s2, course, relax)
    return np.stack([tau_u, tau_r], axis=1), internals, new
