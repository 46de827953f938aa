"""Unit checks of the realistic law's pure cores (issue 11): the exact safety solvers against
SciPy, the barrier and ORCA constraints, seeded link faults, centroid routes, the feasible
envelope, the planning helpers of ``vessel_agent.law.realistic`` and late orders.

Every check states its tolerance; random instances come from numpy's default_rng with fixed
seeds, so the module is deterministic. SciPy is a test dependency (``pyproject.toml``).

How the solvers are checked against SciPy:

* feasible instances: the optimal objective |v − p|² against ``scipy.optimize.minimize``
  (SLSQP, from two starting points; instances where SciPy reports failure both times are left
  out, and at least 90 % must be compared);
* infeasible instances (2-D): the smallest uniform relaxation δ is the optimum of the min-max
  programme min t s.t. a·v − b ≤ t, |v| ≤ R. The disc is not linear, so it is replaced by two
  64-gons solved with ``scipy.optimize.linprog``: the circumscribed one (tangents u_j·v ≤ R,
  a superset of the disc, so its optimum is a lower bound on δ) and the inscribed one
  (u_j·v ≤ R·cos(π/64), a subset, an upper bound). δ must lie in that bracket; where the bracket
  is tight (the disc is inactive at the optimum) δ must equal the LP optimum to 1e-7;
* infeasible instances (1-D): the min-max programme is an LP, solved exactly by linprog.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog, minimize

from model.envelope import Envelope, EnvelopeError
from model.links import (
    LOOKBACK_TICKS,
    MAX_DELAY_TICKS,
    CommandLink,
    LinkError,
    LinkFaults,
    SwarmLink,
    draw,
)
from model.obstacles import Circle, Polygon, faces_within
from model.orders import OrderError, Orders
from model.params import RealisticParams
from model.vessel import ActuatorLimits, HullParams
from vessel_agent.law.realistic import HEAD_ON_SPEED, pair_gap, prioritised_sum, steering
from vessel_agent.law.reference import OrderReference, Pace, Progress, checkpoint_gates, late_target, route_speed
from vessel_agent.law.routes import ARC_STEP, convex_hull, grown, plan_route, shortest_route
from vessel_agent.law.safety import (
    allowed_closing_speed,
    barrier_terms,
    closest_in_interval,
    closest_in_interval_many,
    closest_in_polygon_disc,
    closest_in_polygon_disc_many,
    orca_constraints,
)

# ----------------------------------------------------------------------------------------------
# Helpers


def _unit_rows(angles: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(angles), np.sin(angles)], axis=1)


def _slsqp_qp(p: np.ndarray, a: np.ndarray, b: np.ndarray, radius: float):  # type: ignore[no-untyped-def]
    """min |v − p|² s.t. a·v ≤ b, |v|² ≤ R² by SLSQP: the result, or None if SciPy reports
    failure in every attempt (from the origin and from p, at ftol 1e-12 and then 1e-10: a tight
    ftol often ends in "Positive directional derivative for linesearch" at the optimum)."""
    cons = [
        {"type": "ineq", "fun": lambda x: b - a @ x, "jac": lambda x: -a},
        {"type": "ineq", "fun": lambda x: np.array([radius * radius - x @ x]), "jac": lambda x: -2.0 * x[None, :]},
    ]
    for ftol, x0 in ((1e-12, np.zeros(2)), (1e-12, np.array(p, dtype=float)), (1e-10, np.zeros(2)), (1e-10, np.array(p, dtype=float))):
        res = minimize(
            lambda x: float((x - p) @ (x - p)),
            x0,
            jac=lambda x: 2.0 * (x - p),
            method="SLSQP",
            constraints=cons,
            options={"ftol": ftol, "maxiter": 500},
        )
        if res.success:
            return res
    return None


_GON = 64
_GON_DIRS = _unit_rows(2.0 * math.pi * np.arange(_GON) / _GON)


def _minmax_lp(a: np.ndarray, b: np.ndarray, gon_radius: float) -> float:
    """min t s.t. a·v − b ≤ t and v inside the regular 64-gon {u_j·v ≤ gon_radius} (linprog)."""
    k = a.shape[0]
    a_ub = np.vstack([np.hstack([a, -np.ones((k, 1))]), np.hstack([_GON_DIRS, np.zeros((_GON, 1))])])
    b_ub = np.concatenate([b, np.full(_GON, gon_radius)])
    res = linprog([0.0, 0.0, 1.0], A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * 3, method="highs")
    assert res.status == 0, res.message
    return float(res.fun)


def _random_2d_instance(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    k = int(rng.integers(1, 7))
    a = _unit_rows(rng.uniform(0.0, 2.0 * math.pi, k))
    b = rng.uniform(-3.0, 2.0, k)
    radius = float(rng.uniform(0.5, 5.0))
    p = rng.uniform(-6.0, 6.0, 2)
    return p, a, b, radius


# ----------------------------------------------------------------------------------------------
# vessel_agent.law.safety: the exact solvers


def test_closest_in_polygon_disc_matches_slsqp_on_feasible_instances() -> None:
    rng = np.random.default_rng(20240611)
    feasible = compared = 0
    for _ in range(500):
        p, a, b, radius = _random_2d_instance(rng)
        v, delta = closest_in_polygon_disc(p, a, b, radius)
        if delta != 0.0:
            continue
        feasible += 1
        # Ours is feasible to 1e-9.
        assert np.all(a @ v - b <= 1e-9), (p, a, b, radius, v)
        assert math.hypot(*v) <= radius + 1e-9
        res = _slsqp_qp(p, a, b, radius)
        if res is None:
            continue
        compared += 1
        ours = float((v - p) @ (v - p))
        # Never worse than SciPy's optimum by more than 1e-6, and equal to 1e-5 relative.
        assert ours <= res.fun + 1e-6, (p, a, b, radius, v, res.x)
        assert ours == pytest.approx(res.fun, rel=1e-5, abs=1e-7), (p, a, b, radius, v, res.x)
    assert feasible >= 150, feasible  # the generator gives both kinds in fair numbers
    assert compared >= 0.9 * feasible, (compared, feasible)


def test_closest_in_polygon_disc_relaxation_matches_the_minmax_lp_bracket() -> None:
    rng = np.random.default_rng(77)
    infeasible = tight = 0
    for _ in range(500):
        p, a, b, radius = _random_2d_instance(rng)
        v, delta = closest_in_polygon_disc(p, a, b, radius)
        if delta == 0.0:
            continue
        infeasible += 1
        lower = _minmax_lp(a, b, radius)  # circumscribed 64-gon ⊇ disc
        upper = _minmax_lp(a, b, radius * math.cos(math.pi / _GON))  # inscribed 64-gon ⊆ disc
        assert lower > 0.0  # SciPy agrees that the instance is infeasible
        assert lower - 1e-7 <= delta <= upper + 1e-7, (p, a, b, radius, lower, delta, upper)
        if upper - lower < 1e-9:  # the disc does not bind: the LP is exact
            tight += 1
            assert delta == pytest.approx(lower, abs=1e-7)
        # v is feasible for the relaxed constraints, inside the disc.
        assert np.all(a @ v - (b + delta) <= 1e-9)
        assert math.hypot(*v) <= radius + 1e-9
    assert infeasible >= 150, infeasible
    assert tight >= 50, tight


def test_closest_in_polygon_disc_known_answers() -> None:
    # No constraints: the projection of p onto the disc.
    empty_a, empty_b = np.zeros((0, 2)), np.zeros(0)
    v, delta = closest_in_polygon_disc(np.array([3.0, 4.0]), empty_a, empty_b, 2.5)
    assert delta == 0.0 and v == pytest.approx([1.5, 2.0], abs=1e-12)
    v, delta = closest_in_polygon_disc(np.array([0.3, -0.4]), empty_a, empty_b, 2.5)
    assert delta == 0.0 and v == pytest.approx([0.3, -0.4], abs=1e-15)
    # One half-plane, disc inactive: the projection onto it, p − (a·p − b)·a.
    n = np.array([math.cos(0.7), math.sin(0.7)])
    p = np.array([3.0, 2.0])
    v, delta = closest_in_polygon_disc(p, n[None, :], np.array([0.5]), 100.0)
    assert delta == 0.0
    assert v == pytest.approx(p - (n @ p - 0.5) * n, abs=1e-12)
    assert n @ v == pytest.approx(0.5, abs=1e-12)
    # ... and an inactive one: p itself.
    v, delta = closest_in_polygon_disc(p, n[None, :], np.array([10.0]), 100.0)
    assert delta == 0.0 and v == pytest.approx(p, abs=1e-15)
    # Parallel contradictory half-planes n·v ≤ −1 and −n·v ≤ −3 (n·v ≥ 3): the gap is 4, the
    # smallest uniform relaxation is half of it, and v the projection of p onto n·v = 1.
    a = np.stack([n, -n])
    v, delta = closest_in_polygon_disc(p, a, np.array([-1.0, -3.0]), 50.0)
    assert delta == pytest.approx(2.0, abs=1e-8)
    assert n @ v == pytest.approx(1.0, abs=1e-7)
    assert v == pytest.approx(p - (n @ p - 1.0) * n, abs=1e-7)
    with pytest.raises(ValueError, match="radius"):
        closest_in_polygon_disc(p, a, np.array([1.0, 1.0]), -1.0)


def test_closest_in_interval_matches_scipy() -> None:
    rng = np.random.default_rng(5)
    feasible = compared = infeasible = 0
    for _ in range(500):
        k = int(rng.integers(1, 6))
        a = rng.normal(size=k)
        a[rng.random(k) < 0.1] = 0.0  # some constraints no u can help with
        c = rng.uniform(-3.0, 3.0, k)
        lo = float(rng.uniform(-4.0, 1.0))
        hi = lo + float(rng.uniform(0.0, 5.0))
        target = float(rng.uniform(-6.0, 6.0))
        u, delta = closest_in_interval(target, a, c, lo, hi)
        assert lo - 1e-12 <= u <= hi + 1e-12
        if delta == 0.0:
            feasible += 1
            assert np.all(a * u - c <= 1e-9), (target, a, c, lo, hi, u)
            res = minimize(
                lambda x, target=target: float((x[0] - target) ** 2),
                np.array([0.5 * (lo + hi)]),
                jac=lambda x, target=target: np.array([2.0 * (x[0] - target)]),
                method="SLSQP",
                bounds=[(lo, hi)],
                constraints=[{"type": "ineq", "fun": lambda x, a=a, c=c: c - a * x[0], "jac": lambda x, a=a: -a[:, None]}],
                options={"ftol": 1e-12, "maxiter": 500},
            )
            if not res.success:
                continue
            compared += 1
            ours = (u - target) ** 2
            assert ours <= res.fun + 1e-6
            assert ours == pytest.approx(res.fun, rel=1e-5, abs=1e-7), (target, a, c, lo, hi, u, res.x)
        else:
            infeasible += 1
            a_ub = np.stack([a, -np.ones(k)], axis=1)
            res = linprog([0.0, 1.0], A_ub=a_ub, b_ub=c, bounds=[(lo, hi), (None, None)], method="highs")
            assert res.status == 0
            assert res.fun > 0.0
            assert delta == pytest.approx(res.fun, abs=1e-7), (target, a, c, lo, hi)
            assert np.all(a * u - (c + delta) <= 1e-9)
    assert feasible >= 100 and infeasible >= 100, (feasible, infeasible)
    assert compared >= 0.9 * feasible


def test_closest_in_interval_known_answers() -> None:
    none = np.zeros(0)
    assert closest_in_interval(5.0, none, none, -1.0, 2.0) == (2.0, 0.0)
    assert closest_in_interval(-5.0, none, none, -1.0, 2.0) == (-1.0, 0.0)
    assert closest_in_interval(0.5, none, none, -1.0, 2.0) == (0.5, 0.0)
    # 2u ≤ 1 → u ≤ 0.5.
    assert closest_in_interval(3.0, np.array([2.0]), np.array([1.0]), -4.0, 4.0) == (0.5, 0.0)
    # u ≤ −1 and −u ≤ −1 (u ≥ 1): δ = 1, u = 0.
    u, delta = closest_in_interval(0.7, np.array([1.0, -1.0]), np.array([-1.0, -1.0]), -4.0, 4.0)
    assert delta == pytest.approx(1.0, abs=1e-8) and u == pytest.approx(0.0, abs=1e-8)
    # A constraint with a = 0 and c = −0.5: only the relaxation can meet it.
    u, delta = closest_in_interval(0.7, np.array([0.0]), np.array([-0.5]), -4.0, 4.0)
    assert delta == pytest.approx(0.5, abs=1e-8) and u == 0.7
    # u ≤ −3 with u ∈ [−1, 1]: δ = 2 (at u = −1).
    u, delta = closest_in_interval(0.0, np.array([1.0]), np.array([-3.0]), -1.0, 1.0)
    assert delta == pytest.approx(2.0, abs=1e-8) and u == pytest.approx(-1.0, abs=1e-8)
    with pytest.raises(ValueError):
        closest_in_interval(0.0, none, none, 1.0, 0.0)


def _padded(rng: np.random.Generator, problems: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Problems' rows (a (k, …), b (k,)) in padded (m, K) blocks, the unused slots filled with noise
    (the solvers must not read them) and the used ones scattered among them."""
    width = max(b.size for _, b in problems) + 3
    tail = problems[0][0].shape[1:]
    a_all = rng.uniform(-50.0, 50.0, (len(problems), width, *tail))
    b_all = rng.uniform(-50.0, 50.0, (len(problems), width))
    on = np.zeros((len(problems), width), dtype=bool)
    for k, (a, b) in enumerate(problems):
        slots = np.sort(rng.choice(width, b.size, replace=False))
        a_all[k, slots], b_all[k, slots], on[k, slots] = a, b, True
    return a_all, b_all, on


def test_the_batched_solvers_give_each_problem_its_own_answer_to_the_bit() -> None:
    # Many problems at once (an in-process swarm) must equal each alone (an agent): the batch
    # screens the feasible start for all, and hands the rest to the one-problem solvers.
    rng = np.random.default_rng(30)
    for _ in range(40):
        m = int(rng.integers(1, 12))
        cases = [_random_2d_instance(rng) for _ in range(m)]
        radius = cases[0][3]
        p = np.array([c[0] for c in cases])
        a_all, b_all, on = _padded(rng, [(c[1], c[2]) for c in cases])
        v, delta = closest_in_polygon_disc_many(p, a_all, b_all, on, radius)
        for k, (pk, a, b, _) in enumerate(cases):
            vk, dk = closest_in_polygon_disc(pk, a, b, radius)
            assert v[k].tolist() == vk.tolist() and delta[k] == dk
        targets = rng.uniform(-6.0, 6.0, m)
        rows = []
        for _ in range(m):
            k = int(rng.integers(0, 6))
            a = rng.uniform(-2.0, 2.0, k)
            a[rng.uniform(size=k) < 0.15] = 0.0  # flat constraints too
            rows.append((a, rng.uniform(-3.0, 3.0, k)))
        rows[0] = (np.zeros(0), np.zeros(0))  # and one with none
        a_all, c_all, on = _padded(rng, [(a[:, None], c) for a, c in rows])
        u, du = closest_in_interval_many(targets, a_all[..., 0], c_all, on, -1.5, 2.0)
        for k, (a, c) in enumerate(rows):
            assert (u[k], du[k]) == closest_in_interval(float(targets[k]), a, c, -1.5, 2.0)


def test_orca_rows_and_faces_are_elementwise() -> None:
    # One call for many own vessels (one row each) equals a call per vessel, to the bit.
    rng = np.random.default_rng(31)
    k = 40
    p_own, v_own = rng.uniform(-20.0, 20.0, (k, 2)), rng.uniform(-4.0, 4.0, (k, 2))
    others, vel = rng.uniform(-20.0, 20.0, (k, 2)), rng.uniform(-4.0, 4.0, (k, 2))
    radius, share = rng.uniform(0.5, 30.0, k), rng.choice([0.5, 1.0], k)  # inside the radius too
    a, b = orca_constraints(p_own, v_own, others, vel, radius, share, 12.0, 0.02)
    for j in range(k):
        a1, b1 = orca_constraints(p_own[j], v_own[j], others[j : j + 1], vel[j : j + 1], radius[j : j + 1], share[j : j + 1], 12.0, 0.02)
        assert a1[0].tolist() == a[j].tolist() and b1[0] == b[j]
    poly = Polygon(id="p", vertices=((0.0, 0.0), (10.0, 0.0), (10.0, 4.0), (4.0, 4.0), (4.0, 10.0), (0.0, 10.0)), R_o=5.0, r_o=2.0)
    circle = Circle(id="c", x=3.0, y=-8.0, radius=2.0, R_o=5.0, r_o=2.0)
    points = rng.uniform(-5.0, 15.0, (60, 2))  # inside and outside the L, and around the circle
    for obs in (poly, circle):
        d, n, on = faces_within(obs, points, 8.0)
        assert on.any() and (~on).any()
        for j, q in enumerate(points):
            d1, n1, on1 = faces_within(obs, q, 8.0)
            assert on1[0].tolist() == on[j].tolist()
            assert d1[0][on1[0]].tolist() == d[j][on[j]].tolist() and n1[0][on1[0]].tolist() == n[j][on[j]].tolist()
            # The faces: within reach, and the nearest among them is the obstacle's distance.
            dist, _ = obs.nearest(q[None, :])
            if on[j].any():
                assert np.all(d[j][on[j]] < 8.0) and d[j][on[j]].min() == pytest.approx(dist[0], abs=1e-12)


# ----------------------------------------------------------------------------------------------
# vessel_agent.law.safety: the constraints


def test_allowed_closing_speed_hand_computed() -> None:
    out = allowed_closing_speed(np.array([2.0, 0.0, -1.0, 8.0]), 1.5, 0.5)
    assert out == pytest.approx([math.sqrt(6.0), 0.0, -0.5, math.sqrt(24.0)], abs=1e-15)


def test_barrier_terms_hand_computed() -> None:
    a, base, h = barrier_terms(
        np.array([1.0, 1.0]),
        np.array([[4.0, 5.0], [1.0, -1.0], [1.0, 1.0]]),
        np.array([[1.0, 0.0], [0.0, 3.0], [2.0, 0.0]]),
        np.array([2.0, 0.5, 1.0]),
    )
    assert a == pytest.approx(np.array([[0.6, 0.8], [0.0, -1.0], [1.0, 0.0]]), abs=1e-15)
    # The body's own speed towards us: its velocity on a (−(−3)·… = the second closes at 3 m/s).
    assert base == pytest.approx([0.6, -3.0, 2.0], abs=1e-15)
    assert h == pytest.approx([3.0, 1.5, -1.0], abs=1e-15)
    _, base0, _ = barrier_terms(np.zeros(2), np.array([[0.0, 2.0]]), None, np.array([1.0]))
    assert base0.tolist() == [0.0]
    # A body exactly at our position: a defined direction (1, 0) and h = −safe distance.
    a, base, h = barrier_terms(np.array([2.0, 3.0]), np.array([[2.0, 3.0]]), np.array([[0.0, 1.0]]), np.array([4.0]))
    assert a.tolist() == [[1.0, 0.0]] and base.tolist() == [0.0] and h.tolist() == [-4.0]


def _left_normal(d: np.ndarray) -> np.ndarray:
    return np.array([-d[1], d[0]])


def test_orca_static_obstacle_straight_ahead_leg() -> None:
    # Obstacle 10 m ahead, combined radius 2, horizon 4 s: the cone's half-angle is asin(0.2).
    p_own, obstacle, R, tau = np.zeros(2), np.array([[10.0, 0.0]]), 2.0, 4.0
    v_own = np.array([3.0, 0.1])  # heading into it, just left of the axis: the left leg is nearest
    a, b = orca_constraints(p_own, v_own, obstacle, np.zeros((1, 2)), np.array([R]), np.ones(1), tau, 0.1)
    assert a.shape == (1, 2) and b.shape == (1,)
    assert math.hypot(*a[0]) == pytest.approx(1.0, abs=1e-12)
    alpha = math.asin(R / 10.0)
    leg = np.array([math.cos(alpha), math.sin(alpha)])
    assert abs(float(a[0] @ leg)) < 1e-12  # the line is parallel to the left leg
    w = float(v_own @ leg) * leg - v_own  # the smallest change that leaves the cone: onto the leg
    for share in (1.0, 0.5):
        a_s, b_s = orca_constraints(p_own, v_own, obstacle, np.zeros((1, 2)), np.array([R]), np.array([share]), tau, 0.1)
        assert float(a_s[0] @ (v_own + share * w)) == pytest.approx(b_s[0], abs=1e-12)  # boundary on the line
        assert float(a_s[0] @ v_own) > b_s[0] + 1e-3  # the current velocity violates it
        assert float(a_s[0] @ np.array([-3.0, 0.0])) < b_s[0] - 1e-3  # moving away satisfies it
    # With the whole change (share 1) the line is the leg itself, through the origin.
    assert b[0] == pytest.approx(0.0, abs=1e-12)
    # Exactly on the axis the code picks the right leg; the same geometry mirrored.
    a_r, b_r = orca_constraints(p_own, np.array([3.0, 0.0]), obstacle, np.zeros((1, 2)), np.array([R]), np.ones(1), tau, 0.1)
    assert float(a_r[0] @ np.array([3.0, 0.0])) > b_r[0] + 1e-3
    assert float(a_r[0] @ np.array([-3.0, 0.0])) < b_r[0] - 1e-3


def test_orca_cutoff_disc_and_collision_known_numbers() -> None:
    obstacle = np.array([[10.0, 0.0]])
    # v = (2.2, 0) lies in the cutoff disc (centre p/τ = (2.5, 0), radius R/τ = 0.5): leave it
    # backwards to (2.0, 0): the half-plane v_x ≤ 2.
    a, b = orca_constraints(np.zeros(2), np.array([2.2, 0.0]), obstacle, np.zeros((1, 2)), np.array([2.0]), np.ones(1), 4.0, 0.1)
    assert a[0] == pytest.approx([1.0, 0.0], abs=1e-12) and b[0] == pytest.approx(2.0, abs=1e-12)
    # Half the change for a neighbour: v_x ≤ 2.1.
    a, b = orca_constraints(np.zeros(2), np.array([2.2, 0.0]), obstacle, np.zeros((1, 2)), np.array([2.0]), np.array([0.5]), 4.0, 0.1)
    assert a[0] == pytest.approx([1.0, 0.0], abs=1e-12) and b[0] == pytest.approx(2.1, abs=1e-12)
    # A velocity outside the velocity obstacle satisfies its own half-plane.
    v_side = np.array([0.0, 3.0])
    a, b = orca_constraints(np.zeros(2), v_side, obstacle, np.zeros((1, 2)), np.array([2.0]), np.ones(1), 4.0, 0.1)
    assert float(a[0] @ v_side) < b[0]
    # Closer than R: horizon dt = 0.1 s. p = (1, 0), R = 2, v = 0: w = −p/dt = (−10, 0),
    # change = (R/dt − 10)·(−1, 0) = (−10, 0): the half-plane v_x ≤ −10 (separate at once).
    a, b = orca_constraints(np.zeros(2), np.zeros(2), np.array([[1.0, 0.0]]), np.zeros((1, 2)), np.array([2.0]), np.ones(1), 4.0, 0.1)
    assert a[0] == pytest.approx([1.0, 0.0], abs=1e-12) and b[0] == pytest.approx(-10.0, abs=1e-9)


def test_orca_moving_neighbour_uses_relative_velocity() -> None:
    # Both at 3 m/s head-on, 10 m apart: relative velocity (6, 0.2), i.e. the same cone test as a
    # static obstacle approached at (6, 0.2). The own half-plane must forbid the current velocity.
    v_own = np.array([3.0, 0.1])
    a, b = orca_constraints(
        np.zeros(2), v_own, np.array([[10.0, 0.0]]), np.array([[-3.0, -0.1]]), np.array([2.0]), np.array([0.5]), 4.0, 0.1
    )
    assert float(a[0] @ v_own) > b[0]
    assert float(a[0] @ np.array([0.0, 3.0])) < b[0]  # turning away (relative (3, 3.1), outside the cone)


# ----------------------------------------------------------------------------------------------
# model.links


def test_draw_is_deterministic_in_range_and_roughly_uniform() -> None:
    values = np.array([draw(42, 7, k) for k in range(20000)])
    assert np.all((values >= 0.0) & (values < 1.0))
    assert abs(float(values.mean()) - 0.5) < 0.01
    hist, _ = np.histogram(values, bins=10, range=(0.0, 1.0))
    assert np.all(np.abs(hist - 2000) < 200)  # each tenth holds 10 % ± 1 %
    again = np.array([draw(42, 7, k) for k in range(20000)])
    assert np.array_equal(values, again)
    assert draw(1, 2, 3) != draw(2, 2, 3) and draw(1, 2, 3) != draw(1, 3, 2)


def _run_command_link(faults: LinkFaults, seed: int, cmds: np.ndarray) -> tuple[np.ndarray, CommandLink]:
    link = CommandLink(faults, seed, (3, 8))
    out = np.array([link.apply(k, cmds[k]) for k in range(cmds.shape[0])])
    return out, link


def test_command_link_delay_applies_each_command_k_ticks_later() -> None:
    rng = np.random.default_rng(3)
    cmds = rng.normal(size=(50, 2, 2))
    out, link = _run_command_link(LinkFaults(delay_ticks=4), 9, cmds)
    assert np.array_equal(out[:4], np.zeros((4, 2, 2)))  # zero before the first arrives
    assert np.array_equal(out[4:], cmds[:-4])
    assert link.lost == 0 and link.delivered == 2 * (50 - 4)
    plain, _ = _run_command_link(LinkFaults(), 9, cmds)
    assert np.array_equal(plain, cmds)


@pytest.mark.parametrize("delay", [0, 3])
def test_command_link_loss_holds_the_last_command(delay: int) -> None:
    rng = np.random.default_rng(11)
    n, loss = 5000, 0.3
    cmds = rng.normal(size=(n, 2, 2))  # all distinct: each output row names its source tick
    out, link = _run_command_link(LinkFaults(delay_ticks=delay, loss=loss), 1234, cmds)
    assert np.array_equal(out[:delay], np.zeros((delay, 2, 2)))
    fresh = 0
    for k in range(delay, n):
        for i in range(2):
            row = out[k, i]
            if np.array_equal(row, cmds[k - delay, i]):
                fresh += 1
            else:  # lost: the held command, whatever came before (zero before the first)
                prev = out[k - 1, i] if k > 0 else np.zeros(2)
                assert np.array_equal(row, prev), (k, i)
    assert abs(link.lost / (2 * n) - loss) < 0.02
    assert abs(1.0 - fresh / (2 * (n - delay)) - loss) < 0.02
    assert link.delivered == fresh
    again, _ = _run_command_link(LinkFaults(delay_ticks=delay, loss=loss), 1234, cmds)
    assert np.array_equal(out, again)  # seeded: the same run twice
    other, _ = _run_command_link(LinkFaults(delay_ticks=delay, loss=loss), 1235, cmds)
    assert not np.array_equal(out, other)


@pytest.mark.parametrize(
    ("kwargs", "option"),
    [
        ({"delay_ticks": -1}, "--swarm-delay-ticks"),
        ({"delay_ticks": True}, "--swarm-delay-ticks"),
        ({"delay_ticks": 2.0}, "--swarm-delay-ticks"),
        ({"delay_ticks": MAX_DELAY_TICKS + 1}, "--swarm-delay-ticks"),
        ({"loss": 1.0}, "--swarm-loss"),
        ({"loss": 1.5}, "--swarm-loss"),
        ({"loss": -0.1}, "--swarm-loss"),
        ({"loss": float("nan")}, "--swarm-loss"),
        ({"loss": float("inf")}, "--swarm-loss"),
        ({"loss": True}, "--swarm-loss"),
        ({"loss": "0.1"}, "--swarm-loss"),
    ],
)
def test_link_faults_reject_bad_values_by_name(kwargs: dict, option: str) -> None:
    with pytest.raises(LinkError, match=option):
        LinkFaults(name="swarm", **kwargs)
    assert issubclass(LinkError, ValueError)


def test_link_faults_accept_the_edges() -> None:
    f = LinkFaults(delay_ticks=MAX_DELAY_TICKS, loss=0.999)
    assert f.active and f.as_dict() == {"delay_ticks": MAX_DELAY_TICKS, "loss": 0.999}
    assert not LinkFaults().active and LinkFaults(loss=0).as_dict() == {"delay_ticks": 0, "loss": 0.0}


def test_swarm_link_source_tick_contract() -> None:
    K, loss, n = 3, 0.3, 5000
    link = SwarmLink(LinkFaults(delay_ticks=K, loss=loss, name="swarm"), 99)
    forward = [link.source_tick(2, 5, t) for t in range(n)]
    backward = [link.source_tick(2, 5, t) for t in reversed(range(n))][::-1]
    fresh_link = SwarmLink(LinkFaults(delay_ticks=K, loss=loss, name="swarm"), 99)
    shuffled_ticks = np.random.default_rng(0).permutation(n)
    shuffled = dict(zip(shuffled_ticks.tolist(), (fresh_link.source_tick(2, 5, int(t)) for t in shuffled_ticks)))
    assert forward == backward == [shuffled[t] for t in range(n)]  # a pure function of its inputs
    on_time = 0
    for t, m in enumerate(forward):
        assert 0 <= m <= max(t - K, 0)
        if t - K <= 0:
            assert m == 0  # the initial state is known
        elif t - K - m <= LOOKBACK_TICKS:
            if m == t - K:
                on_time += 1
            if t > 0:  # the newest arrived message only moves forward, to the newest tick
                assert m in (forward[t - 1], t - K)
    assert abs(1.0 - on_time / (n - K - 1) - loss) < 0.02
    # Heavy loss: the staleness stays bounded by the look-back.
    lossy = SwarmLink(LinkFaults(delay_ticks=K, loss=0.95), 7)
    for t in range(2000):
        m = lossy.source_tick(1, 0, t)
        assert max(t - K - LOOKBACK_TICKS, 0) <= m <= max(t - K, 0)
    # Without loss: exactly tick − K.
    clean = SwarmLink(LinkFaults(delay_ticks=K), 99)
    assert [clean.source_tick(0, 1, t) for t in range(50)] == [max(t - K, 0) for t in range(50)]
    assert clean.history_ticks == K + LOOKBACK_TICKS + 1


# ----------------------------------------------------------------------------------------------
# vessel_agent.law.routes


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _depth(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Smallest signed distance of each point inside the CCW convex polygon's edges (> 0 inside)."""
    a = poly
    e = np.roll(poly, -1, axis=0) - poly
    inward = np.stack([-e[:, 1], e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]
    return np.einsum("kmj,mj->km", points[:, None, :] - a[None, :, :], inward).min(axis=1)


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = min(max(float((p - a) @ ab) / float(ab @ ab), 0.0), 1.0)
    return float(np.hypot(*(p - (a + t * ab))))


def _segment_segment(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> float:
    def orient(o, x, y):  # type: ignore[no-untyped-def]
        return (x[0] - o[0]) * (y[1] - o[1]) - (x[1] - o[1]) * (y[0] - o[0])

    if orient(q1, q2, p1) * orient(q1, q2, p2) < 0 and orient(p1, p2, q1) * orient(p1, p2, q2) < 0:
        return 0.0
    return min(_point_segment(p1, q1, q2), _point_segment(p2, q1, q2), _point_segment(q1, p1, p2), _point_segment(q2, p1, p2))


def test_convex_hull_known_points() -> None:
    pts = np.array([(0, 0), (1, 0), (1, 1), (0, 1), (0.5, 0.5), (1, 0), (0.5, 0.0), (0.2, 0.9)], dtype=float)
    assert convex_hull(pts).tolist() == [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
    tri = convex_hull(np.array([(2.0, 0.0), (0.0, 0.0), (1.0, 3.0), (1.0, 1.0)]))
    assert tri.tolist() == [[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]]
    assert _signed_area(tri) == pytest.approx(3.0)
    assert convex_hull(np.array([(1.0, 1.0), (1.0, 1.0)])).tolist() == [[1.0, 1.0]]


def _check_grown(obstacle: Circle | Polygon, delta: float, near: np.ndarray, distance_to_obstacle) -> None:  # type: ignore[no-untyped-def]
    poly = grown(obstacle, delta)
    assert _signed_area(poly) > 0.0  # counter-clockwise
    e = np.roll(poly, -1, axis=0) - poly
    turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    assert np.all(turn > 0.0)  # strictly convex
    assert np.all(_depth(near, poly) >= -1e-9)  # every point within delta is inside
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        assert distance_to_obstacle(a, b) >= delta - 1e-9  # edges stay at least delta away


def test_grown_circle_contains_its_offset_and_keeps_its_edges_out() -> None:
    c = Circle("islet", 10.0, -5.0, 3.0, 8.0, 4.0)
    rng = np.random.default_rng(8)
    for delta in (0.5, 2.0, 7.0):
        ang = rng.uniform(0.0, 2.0 * math.pi, 3000)
        rad = np.concatenate([np.full(1000, c.radius + 0.999 * delta), rng.uniform(0.0, c.radius + 0.999 * delta, 2000)])
        near = np.array([c.x, c.y]) + rad[:, None] * _unit_rows(ang)
        centre = np.array([c.x, c.y])
        _check_grown(c, delta, near, lambda a, b, centre=centre, c=c: _point_segment(centre, a, b) - c.radius)
    assert len(grown(c, 1.0)) == round(2.0 * math.pi / ARC_STEP)


def test_grown_polygon_contains_its_offset_and_keeps_its_edges_out() -> None:
    # A concave L: the grown polygon works on its convex hull.
    verts = ((0.0, 0.0), (20.0, 0.0), (20.0, 5.0), (5.0, 5.0), (5.0, 15.0), (0.0, 15.0))
    poly_obs = Polygon("L", verts, 8.0, 4.0)
    v = np.array(verts)
    nxt = np.roll(v, -1, axis=0)
    hull = convex_hull(v)
    hull_next = np.roll(hull, -1, axis=0)
    rng = np.random.default_rng(9)
    for delta in (0.5, 3.0):
        edge = rng.integers(0, len(v), 4000)
        t = rng.uniform(0.0, 1.0, 4000)[:, None]
        outline = v[edge] + t * (nxt[edge] - v[edge])
        r = np.concatenate([np.full(2000, 0.999 * delta), rng.uniform(0.0, 0.999 * delta, 2000)])
        near = np.vstack(
            [outline + r[:, None] * _unit_rows(rng.uniform(0.0, 2.0 * math.pi, 4000)), v + 0.999 * delta * _unit_rows(np.full(len(v), 0.3))]
        )

        def dist(a: np.ndarray, b: np.ndarray) -> float:
            return min(_segment_segment(a, b, q1, q2) for q1, q2 in zip(hull, hull_next))

        _check_grown(poly_obs, delta, near, dist)
    assert grown(poly_obs, 0.0).tolist() == hull.tolist()
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            grown(poly_obs, bad)


def _tangent_arc_tangent(distance: float, rho: float) -> float:
    """Shortest path between two points at ``distance`` from a disc's centre on opposite sides
    (collinear with it) around the disc of radius ``rho``."""
    return 2.0 * math.sqrt(distance * distance - rho * rho) + rho * (math.pi - 2.0 * math.acos(rho / distance))


def test_shortest_route_round_one_circle() -> None:
    c = Circle("islet", 50.0, 0.0, 10.0, 8.0, 4.0)
    delta = 5.0
    poly = grown(c, delta)
    start, goal = np.array([0.0, 0.0]), np.array([100.0, 0.0])
    route = shortest_route(start, goal, [poly])
    assert route is not None and len(route) > 2
    assert route[0].tolist() == start.tolist() and route[-1].tolist() == goal.tolist()
    length = sum(math.dist(a, b) for a, b in zip(route, route[1:]))
    rho = c.radius + delta
    steps = round(2.0 * math.pi / ARC_STEP)
    # The polygon lies between the disc of radius rho and the one through its vertices.
    lower, upper = _tangent_arc_tangent(50.0, rho), _tangent_arc_tangent(50.0, rho / math.cos(math.pi / steps))
    assert 100.0 < lower <= length + 1e-9 and length <= upper + 1e-9
    assert length == pytest.approx(lower, rel=0.01)
    # Never inside the grown polygon (segment points at most 1e-6 deep, the module's tolerance).
    s = np.linspace(0.0, 1.0, 201)[:, None]
    samples = np.vstack([a + s * (b - a) for a, b in zip(route, route[1:])])
    assert np.all(_depth(samples, poly) <= 1e-6 + 1e-9)
    # And never closer to the circle than delta (the grown polygon's edges keep out).
    assert np.all(np.hypot(samples[:, 0] - c.x, samples[:, 1] - c.y) >= rho - 1e-6)
    # Open water: the straight line; an end inside: None.
    assert [p.tolist() for p in shortest_route(start, np.array([100.0, 40.0]), [poly])] == [[0.0, 0.0], [100.0, 40.0]]
    assert shortest_route(start, np.array([55.0, 3.0]), [poly]) is None
    assert shortest_route(np.array([50.0, 14.0]), goal, [poly]) is None


def test_plan_route_falls_back_to_smaller_margins_then_the_straight_line() -> None:
    c = Circle("islet", 50.0, 0.0, 10.0, 8.0, 4.0)  # r_o = 4
    start, goal = np.array([0.0, 0.0]), np.array([75.0, 0.0])  # 25 m from the centre
    # margin 20: reach 10 + 24 = 34 > 25, the goal is inside; margin 2: reach 16, a route exists.
    route = plan_route(start, goal, (c,), (20.0, 2.0))
    expected = shortest_route(start, goal, [grown(c, c.r_o + 2.0)])
    assert expected is not None and len(expected) > 2
    assert route == tuple((float(p[0]), float(p[1])) for p in expected)
    assert all(math.hypot(x - 50.0, y) >= 16.0 - 1e-6 for x, y in route)
    # No margin leaves the goal outside: the straight line.
    assert plan_route(start, goal, (c,), (20.0, 15.0)) == ((0.0, 0.0), (75.0, 0.0))
    assert plan_route(start, goal, (c,), ()) == ((0.0, 0.0), (75.0, 0.0))


# ----------------------------------------------------------------------------------------------
# model.envelope


LIMITS = ActuatorLimits(450e3, 1.5e6)


def _envelope(**kw: object) -> Envelope:
    params = kw.pop("params", RealisticParams())
    return Envelope.of(HullParams(), kw.pop("limits", LIMITS), params, v_max=kw.pop("v_max", 12.0), xi_r_max=kw.pop("xi_r_max", 0.005))  # type: ignore[arg-type]


def test_envelope_numbers() -> None:
    h = HullParams()
    env = _envelope()
    force = 0.75 * 450e3
    assert env.force_ref == pytest.approx(337500.0, rel=1e-15)
    u = env.top_speed
    assert u > 0.0
    assert h.d_u * u + h.d_uu * u * u == pytest.approx(force, rel=1e-12)
    assert u == pytest.approx(6.70534, abs=1e-5)
    assert env.cruise_speed == u and _envelope(v_max=5.0).cruise_speed == 5.0
    assert env.brake_decel == pytest.approx(337500.0 / 120e3 - 0.2, rel=1e-14)
    assert env.brake_decel == pytest.approx(2.6125, rel=1e-14)
    assert env.barrier_decel == pytest.approx(0.75 * 2.6125, rel=1e-14)
    assert env.lead_decel == pytest.approx(3.75, rel=1e-15)
    assert env.reach_gain_u == pytest.approx(0.25 * 450e3 / 120e3, rel=1e-15)
    assert env.reach_gain_r == pytest.approx(0.3 * 1.5e6 / 636e5, rel=1e-15)
    assert float(env.stopping_distance(3.0)) == pytest.approx(9.0 / (2.0 * 0.75 * 2.6125), rel=1e-14)
    moment = 0.7 * 1.5e6
    r0 = float(env.turn_rate(np.array([0.0]))[0])
    assert r0 > 0.0
    assert h.d_rr * r0 * r0 + h.d_r * r0 == pytest.approx(moment, rel=1e-12)
    assert env.turn_time == pytest.approx(r0 / (moment / h.m33), rel=1e-14)
    # With turn_rate_gain 1 the rate is capped at the zero-speed one; with 1.5, at speed, it
    # solves d_rr·r² + (d_r − c·u²)·r = moment with c = (m22 − m11)·m11/d_v.
    assert env.turn_rate(np.array([3.0, 6.0])) == pytest.approx([r0, r0], rel=1e-14)
    fast = _envelope(params=RealisticParams(turn_rate_gain=1.5))
    c = (h.m22 - h.m11) * h.m11 / h.d_v
    r5 = float(fast.turn_rate(np.array([5.0]))[0])
    assert r0 < r5 < 1.5 * r0
    assert h.d_rr * r5 * r5 + (h.d_r - c * 25.0) * r5 == pytest.approx(moment, rel=1e-12)


def test_envelope_errors() -> None:
    with pytest.raises(EnvelopeError, match="xi_r_max"):
        _envelope(xi_r_max=0.1)  # 0.3 × 1.5 MN·m / 63.6e6 kg·m² ≈ 0.0071 rad/s² < 0.1
    with pytest.raises(EnvelopeError, match="xi_u_max"):
        _envelope(params=RealisticParams(xi_u_max=1.0))  # 0.25 × 450 kN / 120 t ≈ 0.94 m/s² < 1
    with pytest.raises(EnvelopeError, match="tau_r_max"):
        _envelope(limits=ActuatorLimits(450e3, None))
    with pytest.raises(EnvelopeError, match="tau_u_max"):
        _envelope(limits=ActuatorLimits(None, 1.5e6))
    with pytest.raises(EnvelopeError):
        _envelope(limits=ActuatorLimits())


# ----------------------------------------------------------------------------------------------
# vessel_agent.law.realistic


def test_prioritised_sum_priorities_and_budget() -> None:
    # A first term alone beyond the cap: scaled to the cap, the others get nothing.
    out = prioritised_sum([np.array([[6.0, 8.0]]), np.array([[0.0, 3.0]]), np.array([[-1.0, 0.0]])], 5.0)
    assert out == pytest.approx(np.array([[3.0, 4.0]]), abs=1e-15)
    # Budgets: 3 + 4 of 10 used, the third (norm 5) gets the 3 left: 0.6 of it.
    out = prioritised_sum([np.array([[3.0, 0.0]]), np.array([[0.0, 4.0]]), np.array([[5.0, 0.0]])], 10.0)
    assert out == pytest.approx(np.array([[6.0, 4.0]]), abs=1e-15)
    # Within the cap: the plain sum.
    terms = [np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]])]
    assert prioritised_sum(terms, 10.0) == pytest.approx(np.array([[1.0, 1.0]]), abs=1e-15)
    rng = np.random.default_rng(4)
    terms = [rng.normal(scale=s, size=(500, 2)) for s in (3.0, 2.0, 4.0)]
    cap = 2.5
    out = prioritised_sum(terms, cap)
    assert np.all(np.hypot(out[:, 0], out[:, 1]) <= cap * (1 + 1e-12))
    # Reconstruct the shares: each in [0, 1], the spent budget never above the cap, and a term is
    # scaled only if the terms before it left less than its norm.
    budget = np.full(500, cap)
    rebuilt = np.zeros((500, 2))
    for term in terms:
        norm = np.hypot(term[:, 0], term[:, 1])
        share = np.minimum(1.0, budget / norm)
        rebuilt += share[:, None] * term
        budget = budget - share * norm
        assert np.all(budget >= -1e-12)
    assert out == pytest.approx(rebuilt, abs=1e-12)
    # The first term alone: scaled by min(1, cap/|t₁|), whatever follows it.
    first = terms[0]
    n1 = np.hypot(first[:, 0], first[:, 1])
    only_first = prioritised_sum([first], cap)
    assert only_first == pytest.approx(first * np.minimum(1.0, cap / n1)[:, None], abs=1e-12)


def test_pair_gap_hand_computed_and_continuous() -> None:
    lead = np.full(1, 3.75)
    h = np.array([10.0])
    assert pair_gap(h, np.array([2.0]), lead) == pytest.approx([10.0 + 4.0 / 7.5], abs=1e-12)  # receding
    assert pair_gap(h, np.array([0.0]), lead) == pytest.approx([10.0], abs=1e-15)
    assert pair_gap(h, np.array([-1.0]), lead) == pytest.approx([5.0], abs=1e-15)  # closing: half
    assert pair_gap(h, np.array([-HEAD_ON_SPEED]), lead) == pytest.approx([5.0], abs=1e-15)
    assert pair_gap(h, np.array([-0.5 * HEAD_ON_SPEED]), lead) == pytest.approx([7.5], abs=1e-15)  # blended
    assert pair_gap(np.array([-2.0]), np.array([-1.0]), lead) == pytest.approx([-2.0], abs=1e-15)  # inside: unhalved
    # Continuous at receding = 0 from both sides: within 1e-12 at ±1e-14 m/s (the closing side's
    # slope is h/(2·HEAD_ON_SPEED) = 10 m per m/s here), and Lipschitz beyond.
    eps = np.array([-1e-14, 0.0, 1e-14])
    g = pair_gap(np.full(3, 10.0), eps, np.full(3, 3.75))
    assert np.max(np.abs(g - g[1])) <= 1e-12
    for e in (1e-9, 1e-6, 1e-3):
        g = pair_gap(np.full(3, 10.0), np.array([-e, 0.0, e]), np.full(3, 3.75))
        assert abs(g[0] - g[1]) <= 10.0 / (2.0 * HEAD_ON_SPEED) * e * (1 + 1e-9)
        assert abs(g[2] - g[1]) <= e * e / 7.5 * (1 + 1e-9) + 1e-15
    # Monotone in the receding speed.
    rec = np.linspace(-2.0, 2.0, 401)
    g = pair_gap(np.full(401, 10.0), rec, np.full(401, 3.75))
    assert np.all(np.diff(g) >= -1e-12)


def test_steering_ahead() -> None:
    V = 4.0
    # Bow on the demand, no sway: heading = demand direction, surge = V.
    psi_d, surge = steering(np.array([[V, 0.0]]), np.array([0.0]), np.array([4.0]), np.array([0.0]), 2.0)
    assert psi_d[0] == pytest.approx(0.0, abs=1e-15) and surge[0] == pytest.approx(V, abs=1e-12)
    # With sway v, a hull already crabbing at χ − β: surge √(V² − v²), heading χ − β.
    chi, u, v = 0.4, 4.0, 0.5
    beta = math.atan2(v, max(u, 1.0))
    vel = V * np.array([[math.cos(chi), math.sin(chi)]])
    psi_d, surge = steering(vel, np.array([chi - beta]), np.array([u]), np.array([v]), 2.0)
    assert psi_d[0] == pytest.approx(chi - beta, abs=1e-12)
    assert surge[0] == pytest.approx(math.sqrt(V * V - v * v), abs=1e-12)
    # The bow exactly on the demand: heading error β reduces the surge (trap 18).
    psi_d, surge = steering(vel, np.array([chi]), np.array([u]), np.array([v]), 2.0)
    assert psi_d[0] == pytest.approx(chi - beta, abs=1e-12)
    along = (math.cos(beta) - 0.5) / 0.5
    assert surge[0] == pytest.approx(math.sqrt(V * V - v * v) * along, abs=1e-12)
    # The turning-circle bound: 30° off, turn_per_gain 0.2 → at most V·0.2/(2·sin 30°) = 0.2·V.
    psi_d, surge = steering(np.array([[V, 0.0]]), np.array([math.radians(30.0)]), np.array([0.0]), np.array([0.0]), 2.0, 0.2)
    assert surge[0] == pytest.approx(0.2 * V, abs=1e-12)


def test_steering_astern_and_abeam() -> None:
    # A slow demand straight behind: astern, heading away from it (raw ψ_d is 2π here).
    psi_d, surge = steering(np.array([[-0.5, 0.0]]), np.array([0.0]), np.array([0.0]), np.array([0.0]), 2.0)
    assert surge[0] == pytest.approx(-0.5, abs=1e-12)
    assert math.cos(psi_d[0]) == pytest.approx(1.0, abs=1e-12) and abs(math.sin(psi_d[0])) < 1e-12
    # Astern at most astern_cap (still "far enough behind": 180° > 120°).
    _, surge = steering(np.array([[-5.0, 0.0]]), np.array([0.0]), np.array([0.0]), np.array([0.0]), 2.0)
    assert surge[0] == pytest.approx(-2.0, abs=1e-12)
    # 90° off the bow: turn in place, no surge (fast or slow).
    for speed in (0.3, 3.0):
        psi_d, surge = steering(np.array([[0.0, speed]]), np.array([0.0]), np.array([0.0]), np.array([0.0]), 2.0)
        assert surge[0] == pytest.approx(0.0, abs=1e-12)
        assert psi_d[0] == pytest.approx(math.pi / 2, abs=1e-12)
    # A demand 100° off: astern for a slow demand (switch at 90° + 30°·0.25 = 97.5°), ahead
    # (turning) for a fast one (switch at 120°).
    slow = 0.5 * np.array([[math.cos(math.radians(100.0)), math.sin(math.radians(100.0))]])
    # Either way the heading error is 80° > TURN_IN_PLACE (60°): no surge yet.
    psi_d, surge = steering(slow, np.array([0.0]), np.array([0.0]), np.array([0.0]), 2.0)
    assert psi_d[0] == pytest.approx(math.radians(280.0), abs=1e-12) and surge[0] == 0.0
    psi_d, surge = steering(slow * 8.0, np.array([0.0]), np.array([0.0]), np.array([0.0]), 2.0)
    assert psi_d[0] == pytest.approx(math.radians(100.0), abs=1e-12) and surge[0] == 0.0
    # Astern with the stern on a slow demand 170° off the bow: −speed·along(10°).
    slow = 0.5 * np.array([[math.cos(math.radians(170.0)), math.sin(math.radians(170.0))]])
    psi_d, surge = steering(slow, np.array([0.0]), np.array([0.0]), np.array([0.0]), 2.0)
    assert psi_d[0] == pytest.approx(math.radians(350.0), abs=1e-12)
    assert surge[0] == pytest.approx(-0.5 * (math.cos(math.radians(10.0)) - 0.5) / 0.5, abs=1e-12)
    # Hysteresis: going ahead (u > 0.3 m/s) the slow demand 100° off stays ahead (switch 117.5°);
    # going astern (u < −0.3 m/s) one 80° off is already met astern (switch 77.5°).
    slow100 = 0.5 * np.array([[math.cos(math.radians(100.0)), math.sin(math.radians(100.0))]])
    psi_d, _ = steering(slow100, np.array([0.0]), np.array([1.0]), np.array([0.0]), 2.0)
    assert psi_d[0] == pytest.approx(math.radians(100.0), abs=1e-12)
    slow80 = 0.5 * np.array([[math.cos(math.radians(80.0)), math.sin(math.radians(80.0))]])
    psi_d, surge = steering(slow80, np.array([0.0]), np.array([-1.0]), np.array([0.0]), 2.0)
    assert psi_d[0] == pytest.approx(math.radians(260.0), abs=1e-12)
    psi_d, _ = steering(slow80, np.array([0.0]), np.array([0.0]), np.array([0.0]), 2.0)
    assert psi_d[0] == pytest.approx(math.radians(80.0), abs=1e-12)
    # At a standstill the hint sets the heading.
    psi_d, _ = steering(np.zeros((1, 2)), np.array([0.0]), np.array([0.0]), np.array([0.0]), 2.0, hint=np.array([0.0, 1.0]))
    assert psi_d[0] == pytest.approx(math.pi / 2, abs=1e-12)


# ----------------------------------------------------------------------------------------------
# vessel_agent.law.reference: late orders

PACE = Pace(speed=4.5, accel=0.5, accept_m=2.5, lag_nominal_m=3.0, lag_max_m=8.0)
DT = 0.02


def _waypoints(t1: float = 20.0, sigma: tuple[tuple[float, ...], tuple[float, ...]] = ((0.0,), (8.0,))) -> Orders:
    return Orders("waypoints", (0.0, t1), ((100.0, 0.0), (100.0, 100.0)), sigma[0], sigma[1])


def _drive(orders: Orders, centroid, duration: float):  # type: ignore[no-untyped-def]
    """Run an OrderReference for ``duration`` seconds; ``centroid(k, previous X_h)`` gives the
    centroid of tick k. Returns (times, X_h (n, 3), Ẋ_h (n, 3), the reference)."""
    ref = OrderReference(orders, 0.0, dt=DT, pace=PACE)
    n = int(round(duration / DT)) + 1
    xs, vs = np.zeros((n, 3)), np.zeros((n, 3))
    prev = np.array([0.0, 0.0])
    for k in range(n):
        x, xd = ref(k * DT, centroid(k, prev))
        xs[k], vs[k] = x, xd
        prev = x[:2].copy()
    return np.arange(n) * DT, xs, vs, ref


def _check_pace(xs: np.ndarray, vs: np.ndarray) -> None:
    speed = np.hypot(vs[:, 0], vs[:, 1])
    assert speed.max() <= PACE.speed + 1e-12
    step = np.hypot(*np.diff(xs[:, :2], axis=0).T) / DT
    assert step.max() <= PACE.speed + 1e-9
    dv = np.hypot(*np.diff(vs[:, :2], axis=0).T)
    moving = (speed[:-1] > 0.0) & (speed[1:] > 0.0)
    # Accelerations within pace.accel plus one tick's worth; a start or a stop jumps by at most
    # the profile's floor speed (and that tick's acceleration).
    assert dv[moving].max() <= 2.0 * PACE.accel * DT
    # Tighter: the tick-wise overshoot of the √ profile is a few per cent at the floor speed.
    assert dv[moving].max() <= 1.05 * PACE.accel * DT
    assert dv.max() <= PACE.min_speed + 2.0 * PACE.accel * DT


def test_pace_numbers_and_validation() -> None:
    assert PACE.speed_at(50.0, 100.0) == 4.5
    assert PACE.speed_at(1.0, 100.0) == pytest.approx(math.sqrt(0.04 + 1.0), rel=1e-15)
    assert PACE.speed_at(99.0, 100.0) == pytest.approx(math.sqrt(0.04 + 1.0), rel=1e-15)
    assert PACE.speed_at(0.0, 100.0) == pytest.approx(0.2, rel=1e-15)
    assert PACE.lag_rate(2.0) == 1.0 and PACE.lag_rate(9.0) == 0.0
    assert PACE.lag_rate(5.5) == pytest.approx(0.5, rel=1e-15)
    with pytest.raises(OrderError):
        Pace(speed=1.0, accel=1.0, accept_m=1.0, lag_nominal_m=3.0, lag_max_m=3.0)
    with pytest.raises(OrderError):
        Pace(speed=0.0, accel=1.0, accept_m=1.0, lag_nominal_m=3.0, lag_max_m=4.0)
    with pytest.raises(OrderError):
        Pace(speed=1.0, accel=float("nan"), accept_m=1.0, lag_nominal_m=3.0, lag_max_m=4.0)


def test_route_speed_known_numbers() -> None:
    line = ((0.0, 0.0), (100.0, 0.0))
    assert route_speed(line, 50.0, PACE) == 4.5
    assert route_speed(line, 1.0, PACE) == pytest.approx(math.sqrt(0.04 + 1.0), rel=1e-15)
    assert route_speed(line, 100.0, PACE) == pytest.approx(0.2, rel=1e-15)
    assert route_speed(line, 40.0, PACE, stop_at=50.0) == pytest.approx(math.sqrt(0.04 + 10.0), rel=1e-15)
    assert route_speed(line, 50.0, PACE, stop_at=50.0) == pytest.approx(0.2, rel=1e-15)
    square = ((0.0, 0.0), (100.0, 0.0), (100.0, 100.0))  # a 90° bend: the floor speed there
    assert route_speed(square, 100.0, PACE) == pytest.approx(0.2, rel=1e-15)
    assert route_speed(square, 90.0, PACE) == pytest.approx(math.sqrt(0.04 + 10.0), rel=1e-15)
    bend45 = ((0.0, 0.0), (100.0, 0.0), (200.0, 100.0))  # 45°: 4.5·cos 45°
    assert route_speed(bend45, 100.0, PACE) == pytest.approx(4.5 * math.cos(math.pi / 4), rel=1e-12)
    assert route_speed(bend45, 90.0, PACE) == pytest.approx(math.sqrt((4.5 * math.cos(math.pi / 4)) ** 2 + 10.0), rel=1e-12)
    assert route_speed(bend45, 50.0, PACE) == 4.5


def test_checkpoint_gates_and_progress_start() -> None:
    track = Orders("track", (0.0, 50.0, 100.0), ((0.0, 0.0), (200.0, 0.0), (200.0, 100.0)), (0.0,), (8.0,))
    assert checkpoint_gates(track) == [(0.0, (0.0, 0.0)), (50.0, (200.0, 0.0)), (100.0, (200.0, 100.0))]
    wps = Orders("waypoints", (0.0, 20.0, 40.0), ((1.0, 1.0), (2.0, 2.0), (3.0, 3.0)), (0.0,), (8.0,))
    assert checkpoint_gates(wps) == [(20.0, (1.0, 1.0)), (40.0, (2.0, 2.0))]
    assert Progress.start(wps, 0.0) == Progress(ref_t=0.0, gate=0, reached=False)
    assert Progress.start(wps, 25.0).gate == 1  # the gate at 20 s is past
    assert Progress.start(wps, 45.0).gate == 2
    assert Progress.start(track, 0.0).gate == 0
    assert Progress.start(track, 10.0).gate == 0  # a track that starts now waits at its first point
    assert Progress.start(track, 60.0).gate == 2


def test_order_reference_without_pace_is_the_clock() -> None:
    orders = [
        _waypoints(sigma=((0.0, 10.0), (8.0, 30.0))),
        Orders("track", (0.0, 50.0, 100.0), ((0.0, 0.0), (200.0, 0.0), (200.0, 100.0)), (0.0, 60.0), (8.0, 20.0)),
    ]
    for o in orders:
        ref = OrderReference(o, 0.0, dt=DT, pace=None)
        for k in range(0, 6001, 7):  # 0 … 120 s, through every jump
            t = k * DT
            x, xd = ref(t, np.array([1e3, 1e3]))
            x0, xd0 = o.target(t)
            assert np.array_equal(x, x0) and np.array_equal(xd, xd0), (o.kind, t)
        for t in (0.0, 10.0, 20.0, 50.0, 60.0, 100.0):
            x, xd = ref(t, np.zeros(2))
            assert np.array_equal(x, o.target(t)[0]) and np.array_equal(xd, o.target(t)[1])
        assert ref.delay_s == 0.0 and ref.heading is None


def test_late_waypoints_wait_for_a_centroid_that_stays_behind() -> None:
    # The centroid stays where the swarm started: the reference runs ahead by at most lag_max_m
    # (along the route) and stops there, far from waypoint 1.
    ts, xs, vs, ref = _drive(_waypoints(), lambda k, prev: np.array([0.0, 0.0]), 80.0)
    _check_pace(xs, vs)
    assert np.all(xs[:, 1] == 0.0) and np.all(xs[:, 0] <= PACE.lag_max_m + 1e-9)
    assert xs[-1, 0] == pytest.approx(PACE.lag_max_m, abs=1e-6)
    assert np.hypot(*vs[-1, :2]) < 1e-9  # stopped
    assert ref.progress.gate == 0 and not ref.progress.reached


def test_late_waypoints_stop_at_an_unreached_waypoint() -> None:
    # The swarm starts at the origin, then its centroid sits still 50 m abeam of waypoint 1 (never
    # behind the reference along the route, never within accept_m): the reference goes to
    # waypoint 1, stops there and never moves on, long after waypoint 2's time (20 s).
    ts, xs, vs, ref = _drive(_waypoints(), lambda k, prev: np.array([0.0, 0.0]) if k == 0 else np.array([100.0, -50.0]), 80.0)
    _check_pace(xs, vs)
    assert np.all(xs[:, 0] <= 100.0 + 1e-9) and np.all(xs[:, 1] == 0.0)  # never past waypoint 1
    arrive = int(np.argmax(xs[:, 0] >= 100.0 - 1e-9))
    assert 0 < arrive and ts[arrive] < 40.0
    assert np.all(xs[arrive:, :2] == np.array([100.0, 0.0]))
    assert np.all(vs[arrive + 1 :, :2] == 0.0)
    assert ref.progress.gate == 0 and not ref.progress.reached


def test_late_waypoints_schedule_waits_while_the_swarm_is_late() -> None:
    # Documented (Progress.ref_t): the order's own time "never runs ahead of the clock and falls
    # behind it while the swarm is late (the σ_d schedule follows it too)". A swarm that has not
    # reached waypoint 1, due by 20 s, at 60 s is late: ref_t may not pass the gate at 20 s and
    # σ_d must still be waypoint 1's (8 m², not leg 2's 30 m² from 20 s on).
    orders = _waypoints(sigma=((0.0, 20.0), (8.0, 30.0)))
    ts, xs, vs, ref = _drive(orders, lambda k, prev: np.array([0.0, 0.0]) if k == 0 else np.array([100.0, -50.0]), 60.0)
    assert np.all(xs[:, 0] <= 100.0 + 1e-9)
    assert ref.progress.ref_t <= 20.0 + DT, ref.progress
    assert ref.delay_s >= 40.0 - DT
    assert np.all(xs[:, 2] == 8.0), sorted(set(xs[:, 2].tolist()))


def test_late_waypoints_followed_exactly_reach_each_waypoint_in_turn() -> None:
    # The centroid is where the reference was a tick before: it reaches waypoint 1 (late: 100 m at
    # 4.5 m/s with 0.5 m/s² ramps takes about 30 s, the next waypoint is due at 20 s) and the
    # reference then turns at once towards waypoint 2.
    ts, xs, vs, ref = _drive(_waypoints(), lambda k, prev: prev, 80.0)
    _check_pace(xs, vs)
    arrive = int(np.argmax(xs[:, 0] >= 100.0 - 1e-9))
    leave = int(np.argmax(xs[:, 1] > 0.0))
    assert 20.0 < ts[arrive] < 35.0
    assert np.all(xs[:arrive, 1] == 0.0) and np.all(xs[arrive:, 0] == 100.0)
    assert arrive < leave and ts[leave] - ts[arrive] <= 5 * DT  # moved on without waiting
    assert np.all(np.diff(xs[leave:, 1]) >= 0.0)
    assert xs[-1, :2].tolist() == [100.0, 100.0] and np.all(vs[-1] == 0.0)
    assert np.hypot(*vs[:, :2].T).max() == pytest.approx(PACE.speed, rel=1e-12)  # it cruises at the pace


def test_late_waypoints_early_swarm_waits_for_the_next_waypoints_time() -> None:
    # The same with waypoint 2 due at 45 s: the swarm is at waypoint 1 at about 30 s and the
    # reference holds it until 45 s.
    ts, xs, vs, ref = _drive(_waypoints(45.0), lambda k, prev: prev, 90.0)
    _check_pace(xs, vs)
    arrive = int(np.argmax(xs[:, 0] >= 100.0 - 1e-9))
    leave = int(np.argmax(xs[:, 1] > 0.0))
    assert ts[arrive] < 35.0
    assert 45.0 - DT <= ts[leave] <= 45.0 + 5 * DT
    assert np.all(xs[arrive:leave, :2] == np.array([100.0, 0.0]))
    assert np.all(vs[arrive + 1 : leave - 1, :2] == 0.0)
    assert xs[-1, :2].tolist() == [100.0, 100.0]


def test_late_track_waits_at_its_first_point_for_the_swarm() -> None:
    track = Orders("track", (0.0, 50.0, 100.0), ((0.0, 0.0), (200.0, 0.0), (200.0, 100.0)), (0.0,), (8.0,))
    ts, xs, vs, ref = _drive(track, lambda k, prev: np.array([-100.0, -100.0]), 60.0)
    assert np.all(xs[:, :2] == 0.0) and np.all(vs == 0.0)
    assert ref.progress.ref_t == 0.0 and ref.progress.gate == 0
    assert ref.delay_s == pytest.approx(60.0, abs=1e-9)
    # Followed exactly, it runs the track at the order's own speed (4 m/s ≤ the pace), late by
    # the profile's ramps only, and ends at the last point.
    ts, xs, vs, ref = _drive(track, lambda k, prev: prev, 160.0)
    assert np.hypot(*vs[:, :2].T).max() <= 200.0 / 50.0 + 1e-12
    assert xs[-1, :2].tolist() == [200.0, 100.0]
    assert ref.progress.gate == 3


def test_late_target_first_tick_starts_the_route_at_the_centroid() -> None:
    orders = _waypoints()
    x, xd, pr = late_target(orders, 0.0, DT, np.array([10.0, 5.0]), Progress.start(orders, 0.0), PACE)
    assert pr.leg == 0 and pr.leg_path == ((10.0, 5.0), (100.0, 0.0))
    assert pr.gate_s == pytest.approx(math.hypot(90.0, 5.0), rel=1e-15)
    # The first step leaves at the floor speed along the route.
    direction = np.array([90.0, -5.0]) / math.hypot(90.0, 5.0)
    assert xd[:2] == pytest.approx(PACE.min_speed * direction, abs=1e-15)
    assert x[:2] == pytest.approx(np.array([10.0, 5.0]) + PACE.min_speed * DT * direction, abs=1e-12)
    assert x[2] == 8.0 and pr.leg_s == pytest.approx(PACE.min_speed * DT, rel=1e-12)
    # The reference's heading is its route's tangent.
    ref = OrderReference(orders, 0.0, dt=DT, pace=PACE)
    ref(0.0, np.array([10.0, 5.0]))
    assert ref.heading == pytest.approx(math.atan2(-5.0, 90.0), abs=1e-12)


def test_the_safety_layer_steps_each_vessel_as_alone_and_leaves_a_diverged_one_unguarded() -> None:
    """safe_commands for several own vessels equals it for each alone, to the bit (the in-process
    engine and an agent); a vessel whose state is not finite gets its plan's own surge and an
    infinite relaxation, and changes nothing for the others out of its reach (a diverged
    neighbour makes theirs diverge too)."""
    from pathlib import Path

    from model.scenario import load_scenario
    from model.vessel import PSI, U, V, earth_velocity
    from vessel_agent.law.realistic import ASTERN_SHARE, safe_commands
    from vessel_agent.law.step import law_config

    cfg = law_config(load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "realistic_sim2.toml"))
    rng = np.random.default_rng(7)
    states = np.zeros((5, 6))
    states[:, :2] = rng.uniform(0.0, 12.0, (5, 2))  # close enough to bind each other
    states[:, PSI] = rng.uniform(-math.pi, math.pi, 5)
    states[:, U] = rng.uniform(0.0, 3.0, 5)
    states[:, V] = rng.uniform(-0.3, 0.3, 5)
    states[3, :2] = (500.0, 500.0)  # out of everyone's reach ...
    states[3, U] = math.nan  # ... and diverged
    vel = np.stack(earth_velocity(states[:, U], states[:, V], np.cos(states[:, PSI]), np.sin(states[:, PSI])), axis=1)
    v_nom = rng.uniform(-4.0, 4.0, (5, 2))
    own = np.array([0, 1, 3, 4])
    course, surge, relax, heading = safe_commands(cfg, states, own, v_nom[own], vel, "auto")
    for k, i in enumerate(own):
        c1, s1, r1, h1 = safe_commands(cfg, states, np.array([i]), v_nom[i : i + 1], vel, "auto")
        assert np.array_equal(course[k], c1[0], equal_nan=True) and np.array_equal(surge[k], s1[0], equal_nan=True), i
        assert np.array_equal(relax[k], r1[0]) and np.array_equal(heading[k], h1[0], equal_nan=True), i
    # The heading is the course's, as steering gives it.
    alone = steering(course, states[own, PSI], states[own, U], states[own, V], ASTERN_SHARE * cfg.envelope.cruise_speed)[0]
    assert np.array_equal(heading, alone, equal_nan=True)
    k3 = 2  # own index of vessel 3
    assert relax[k3] == math.inf and np.isfinite(relax[[0, 1, 3]]).all()
    cap = ASTERN_SHARE * cfg.envelope.cruise_speed
    turn = np.full(1, math.inf)
    expected = steering(v_nom[3:4], states[3:4, PSI], states[3:4, U], states[3:4, V], cap, turn)[1][0]
    assert np.array_equal(surge[k3], expected, equal_nan=True)
