"""Late orders (the realistic law's ``late_orders``): the orders met late rather than unsafely.

The orders themselves (:class:`model.orders.Orders`, X_h of Eq. 3 as a function of time) are
the supervisor's contract; this module is how an agent follows them within what the swarm can do:
a reference that moves at a pace the envelope allows, waits at each checkpoint until the centroid
has reached it, and routes around obstacles on the way.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

from model.contacts import Contact
from model.obstacles import Obstacle, Polygon
from model.orders import OrderError, Orders
from model.vessel import wrap

from .colregs import UNDER_WAY_SPEED, RulesConfig, RulesOfTheRoad, lane_course
from .routes import route_length


@dataclass(frozen=True, slots=True)
class Pace:
    """How fast a late-orders reference may move: what the swarm can follow (from the envelope)."""

    speed: float  # cruise speed of the reference [m/s]
    accel: float  # its acceleration from, and deceleration to, each checkpoint [m/s²]
    accept_m: float  # a checkpoint counts as reached with the centroid this close [m]
    lag_nominal_m: float  # full pace while the centroid lags the reference by at most this [m] ...
    lag_max_m: float  # ... no progress once it lags by this [m]
    min_speed: float = 0.2  # the profile's floor, so that a checkpoint is reached in finite time [m/s]
    through_turn: float = 0.0  # a late swarm passes through a waypoint where the route turns by at most this [rad]

    def __post_init__(self) -> None:
        for name in ("speed", "accel", "accept_m", "lag_nominal_m", "lag_max_m", "min_speed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise OrderError(f"pace {name} must be a finite number > 0, got {value!r}")
        if self.lag_max_m <= self.lag_nominal_m:
            raise OrderError("pace lag_max_m must exceed lag_nominal_m")

    def speed_at(self, s: float, length: float) -> float:
        """Speed of a trapezoidal profile at ``s`` metres along a leg of ``length`` metres: up at
        ``accel`` from the leg's start, down at ``accel`` to its end, never above ``speed``."""
        v0 = self.min_speed * self.min_speed
        return min(
            self.speed,
            math.sqrt(v0 + 2.0 * self.accel * max(s, 0.0)),
            math.sqrt(v0 + 2.0 * self.accel * max(length - s, 0.0)),
        )

    def lag_rate(self, lag: float) -> float:
        """Share of the pace allowed with the centroid ``lag`` metres behind the reference."""
        return min(max((self.lag_max_m - lag) / (self.lag_max_m - self.lag_nominal_m), 0.0), 1.0)


@dataclass(frozen=True, slots=True)
class Progress:
    """Where a late-orders reference stands.

    ``ref_t``     the order's own time the reference is at [s]: it never runs ahead of the clock
                  and falls behind it while the swarm is late (the σ_d schedule follows it too)
    ``gate``      index of the next checkpoint that must be reached before ``ref_t`` may pass it
    ``reached``   that checkpoint has been reached (the centroid came within ``accept_m``)
    ``leg``       waypoints: index of the last waypoint on the route (−1: not started)
    ``leg_path``  waypoints: the route ahead, from the last checkpoint passed (at the start: where
                  the swarm was) through every waypoint whose time has come, around the obstacles
    ``leg_s``     waypoints: how far along the route the reference is [m]
    ``gate_s``    waypoints: where the pending checkpoint lies on the route [m] (−1: not on it)
    ``entry_speed`` waypoints: the speed the reference has where its route starts (one that
                  rejoins its route after giving way to a ship is already under way) [m/s]
    """

    ref_t: float
    gate: int
    reached: bool
    leg: int = -1
    leg_path: tuple[tuple[float, float], ...] = ()
    leg_s: float = 0.0
    gate_s: float = -1.0
    entry_speed: float = 0.0

    @classmethod
    def start(cls, orders: Orders, t: float) -> "Progress":
        """Progress of orders that come into force at ``t``: checkpoints due before ``t`` are past."""
        gates = checkpoint_gates(orders)
        first = next((k for k, (tg, _) in enumerate(gates) if tg >= t - 1e-9), len(gates))
        if orders.kind == "track" and first > 0 and (len(orders.times) < 2 or t < orders.times[1]):
            first = 0  # a track that starts now (a command's "from now") still waits at its first point
        return cls(ref_t=float(t), gate=first, reached=False)


def checkpoint_gates(orders: Orders) -> list[tuple[float, tuple[float, float]]]:
    """The (time, point) pairs the reference may not pass before the centroid reached the point.

    Track: every polyline point at its time (the target waits at A until the swarm is there,
    then at B, …). Waypoints: each waypoint but the last, at the next one's start time (the
    swarm moves on to waypoint k + 1 only once it has reached waypoint k).
    """
    if orders.kind == "track":
        return list(zip(orders.times, orders.points))
    return [(orders.times[k + 1], orders.points[k]) for k in range(len(orders.points) - 1)]


# A stall (issue 15, as the scorecard counts it): over STALL_WINDOW_S the centroid advanced less
# than STALL_ADVANCE_M towards the goal while that goal is farther than STALL_NEAR_M.
STALL_WINDOW_S = 5.0
STALL_ADVANCE_M = 2.0
STALL_NEAR_M = 3.0


def advance_towards(before: np.ndarray, now: np.ndarray, goal: np.ndarray) -> float:
    """How far [m] the move ``before`` → ``now`` went towards ``goal`` (along the line from
    ``before`` to it; the whole move when ``before`` is on the goal)."""
    to_goal = np.asarray(goal, dtype=float)[:2] - np.asarray(before, dtype=float)[:2]
    move = np.asarray(now, dtype=float)[:2] - np.asarray(before, dtype=float)[:2]
    dist = float(np.hypot(to_goal[0], to_goal[1]))
    return float(move @ to_goal) / dist if dist > 0.0 else float(np.hypot(move[0], move[1]))


def pending_goal(progress: Progress) -> np.ndarray | None:
    """Where the route leads next: its pending checkpoint, else its end (None: no route yet)."""
    path, gate_s = progress.leg_path, progress.gate_s
    if len(path) < 1:
        return None
    return _point_on(path, gate_s)[0] if gate_s >= 0.0 else np.asarray(path[-1], dtype=float)


def replanned(progress: Progress, centroid: tuple[float, float], router: "Router", sigma_d: float, *, entry_speed: float = 0.0) -> Progress:
    """Waypoint progress with the route to its next goal (the pending checkpoint on the route,
    else the route's end) planned afresh from ``centroid`` (where the swarm is, or its
    reference), entered at ``entry_speed``; the route beyond that goal is kept."""
    path, gate_s = progress.leg_path, progress.gate_s
    if len(path) < 1:
        return progress
    if gate_s >= 0.0:
        goal = _point_on(path, gate_s)[0]
        rest = _split_after(path, gate_s) if gate_s < route_length(path) - 1e-9 else ()
    else:
        goal, rest = np.asarray(path[-1], dtype=float), ()
    head = router(centroid, (float(goal[0]), float(goal[1])), sigma_d)
    new_gate = route_length(head) if gate_s >= 0.0 else -1.0
    return replace(progress, leg_path=tuple(head) + tuple(rest), leg_s=0.0, gate_s=new_gate, entry_speed=float(entry_speed))


def _bends_before(progress: Progress) -> bool:
    """Whether the route bends (goes round something) before its pending checkpoint, else its end."""
    path, gate_s = progress.leg_path, progress.gate_s
    stop = gate_s if gate_s >= 0.0 else route_length(path)
    run = 0.0
    for a, b in zip(path[:-2], path[1:-1]):
        run += math.hypot(b[0] - a[0], b[1] - a[1])
        if run < stop - 1e-9:
            return True
    return False


Router = Callable[[tuple[float, float], tuple[float, float], float], tuple[tuple[float, float], ...]]
# The σ_d a route allows round a point on it: (route, metres along it) -> σ_d cap [m²] (inf: none).
Narrows = Callable[[tuple[tuple[float, float], ...], float], float]
"""(start, goal, σ_d) → the route between them, start first and goal last."""
Planner = Callable[[tuple[float, float], tuple[float, float], float, tuple[Obstacle, ...]], tuple[tuple[float, float], ...]]
"""(start, goal, σ_d, obstacles besides the fixed ones) → the route between them."""

ROUTE_CHECK_S = 0.5  # [s] how often the stopped contacts are looked at for the route
ROUTE_GRID_M = 1.0  # [m] a stopped contact's outline enters the route on this grid (a route is re-planned only when it moves)


def _no_wider(new: tuple[Obstacle, ...], old: tuple[Obstacle, ...]) -> bool:
    """Whether ``new`` holds the same outlines as ``old``, each kept clear of by no more than before."""
    if len(new) != len(old):
        return False
    return all(a.id == b.id and getattr(a, "vertices", None) == getattr(b, "vertices", None) and a.r_o <= b.r_o for a, b in zip(new, old))


def route_obstacles(contacts: Sequence[Contact], centroid: np.ndarray, radius: float) -> tuple[Obstacle, ...]:
    """The contacts a route must go round: ships that are stopped (not under way: slower than
    vessel_agent.law.colregs.UNDER_WAY_SPEED; the rules of the road take the others), and swarm hulls
    adrift outside the swarm's disc (one still among the survivors is their safety layer's). Each
    is its hull's outline kept clear of by its r_o and its uncertainty, on a ROUTE_GRID_M grid."""
    out: list[Obstacle] = []
    cx, cy = float(centroid[0]), float(centroid[1])
    for c in contacts:
        if c.kind == "traffic" and c.speed >= UNDER_WAY_SPEED:
            continue
        if c.kind == "vessel" and math.hypot(c.x - cx, c.y - cy) <= radius + c.r_o + c.uncertainty:
            continue
        grid = ROUTE_GRID_M
        corners = tuple((round(float(p[0]) / grid) * grid, round(float(p[1]) / grid) * grid) for p in c.corners())
        r_o = math.ceil((c.r_o + c.uncertainty) / grid) * grid
        out.append(Polygon(f"route:{c.id}", corners, R_o=r_o + 1.0, r_o=r_o, checked=False))
    return tuple(sorted(out, key=lambda o: o.id))


def straight(start: tuple[float, float], goal: tuple[float, float], sigma_d: float) -> tuple[tuple[float, float], ...]:
    """The router of open water: the straight line."""
    return (start, goal)


def late_target(
    orders: Orders,
    t: float,
    dt: float,
    centroid: np.ndarray,
    progress: Progress,
    pace: Pace,
    router: Router = straight,
) -> tuple[np.ndarray, np.ndarray, Progress]:
    """(X_h, Ẋ_h, the progress after this tick) for late orders at clock time ``t``.

    Both kinds become a reference that moves at a pace the swarm can follow and waits for it:

    * waypoints: the reference travels along a route (``router``: around the obstacles) from
      where the swarm is (the first leg) or from the waypoint before, to the waypoint in force,
      on a speed profile that starts and stops at each end and slows into every bend
      (:func:`route_speed`), instead of jumping there (a step of 113 m asks the swarm for
      28 m/s). It moves on to the next waypoint at that waypoint's time, and not before the
      centroid has reached this one.
    * track: the order's timeline is followed at ``ref_t``, slowed so that the reference never
      goes faster than the pace allows along each polyline leg (decelerating into every point).

    Either way the pace is scaled by :meth:`Pace.lag_rate` of the centroid's lag (a target that
    waits for a swarm that cannot keep up), and the reference never passes a checkpoint the
    centroid has not reached.
    """
    gates = checkpoint_gates(orders)
    c = (float(centroid[0]), float(centroid[1]))
    ref_t, gate, reached = progress.ref_t, progress.gate, progress.reached

    def near(k: int) -> bool:
        return k < len(gates) and math.hypot(c[0] - gates[k][1][0], c[1] - gates[k][1][1]) <= pace.accept_m

    reached = reached or near(gate)
    if orders.kind == "track":
        return _late_track(orders, t, dt, c, ref_t, gate, reached, gates, near, pace)
    return _late_waypoints(orders, t, dt, c, progress, gate, reached, gates, near, pace, router)


def route_speed(
    path: tuple[tuple[float, float], ...], s: float, pace: Pace, *, stop_at: float | None = None, entry_speed: float = 0.0
) -> float:
    """Speed of the reference ``s`` metres along ``path``: it starts at the floor speed (or
    ``entry_speed``, if higher) and ends (or stops at ``stop_at``) at the floor speed,
    accelerates and decelerates at ``pace.accel``, and passes each bend no faster than
    pace.speed·cos(turn) (a turn of 90° or more at the floor speed)."""
    pts = np.asarray(path, dtype=float)
    seg = np.diff(pts, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    at = np.concatenate([[0.0], np.cumsum(lengths)])
    v0 = pace.min_speed
    limits = [(0.0, max(v0, entry_speed)), (float(at[-1]) if stop_at is None else float(stop_at), v0)]
    for k in range(1, len(pts) - 1):
        a, b = seg[k - 1], seg[k]
        la, lb = lengths[k - 1], lengths[k]
        turn_cos = float(a @ b) / (la * lb) if la > 0 and lb > 0 else 1.0
        limits.append((float(at[k]), max(pace.speed * max(turn_cos, 0.0), v0)))
    v = pace.speed
    for where, v_lim in limits:
        v = min(v, math.sqrt(v_lim * v_lim + 2.0 * pace.accel * abs(where - s)))
    return v


def _point_on(path: tuple[tuple[float, float], ...], s: float) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit tangent) ``s`` metres along the polyline ``path``."""
    pts = np.asarray(path, dtype=float)
    for k in range(len(pts) - 1):
        d = pts[k + 1] - pts[k]
        length = float(np.hypot(d[0], d[1]))
        if length <= 0.0:
            continue
        if s <= length or k == len(pts) - 2:
            f = min(max(s / length, 0.0), 1.0)
            return pts[k] + f * d, d / length
        s -= length
    return pts[-1], np.zeros(2)


def _late_track(orders, t, dt, c, ref_t, gate, reached, gates, near, pace):  # type: ignore[no-untyped-def]
    times, pts = orders.times, orders.points
    x_now, v_order = orders.target(ref_t, left=_at_gate(gates, gate, ref_t))
    order_speed = math.hypot(v_order[0], v_order[1])
    tangent = (v_order[0] / order_speed, v_order[1] / order_speed) if order_speed > 0.0 else (0.0, 0.0)
    rate = pace.lag_rate(_lag(c, x_now, tangent))
    if order_speed > 0.0 and times[0] < ref_t < times[-1]:
        j = min(max(int(np.searchsorted(times, ref_t, side="right")), 1), len(times) - 1)
        length = math.hypot(pts[j][0] - pts[j - 1][0], pts[j][1] - pts[j - 1][1])
        s = length * (ref_t - times[j - 1]) / (times[j] - times[j - 1])
        rate *= min(1.0, pace.speed_at(s, length) / order_speed)
    elif order_speed > 0.0:  # on a point whose leg starts now: leave it at the profile's floor
        rate *= min(1.0, pace.min_speed / order_speed)
    nxt = min(ref_t + rate * dt, max(t, ref_t))  # never ahead of the clock
    held = False
    while gate < len(gates) and nxt >= gates[gate][0] - 1e-9:
        if not reached:  # the reference waits at the checkpoint
            nxt, held = gates[gate][0], True
            break
        gate += 1
        reached = near(gate)
    x_h, x_h_dot = orders.target(nxt, left=held)
    x_h_dot = np.zeros(3) if held else x_h_dot * rate
    return x_h, x_h_dot, Progress(ref_t=float(nxt), gate=gate, reached=reached)


def _lag(centroid: tuple[float, float], ref: np.ndarray, tangent: tuple[float, float]) -> float:
    """How far the centroid is behind the reference along the direction it moves (its distance,
    for a reference standing still): a swarm beside the path is not late, only one behind it."""
    dx, dy = ref[0] - centroid[0], ref[1] - centroid[1]
    if tangent == (0.0, 0.0):
        return math.hypot(dx, dy)
    return max(dx * tangent[0] + dy * tangent[1], 0.0)


def _late_waypoints(orders, t, dt, c, progress, gate, reached, gates, near, pace, router):  # type: ignore[no-untyped-def]
    pts, times = orders.points, orders.times
    leg, path, s, gate_s, ref_t = progress.leg, progress.leg_path, progress.leg_s, progress.gate_s, progress.ref_t
    if leg < 0:  # the first tick: the route to the waypoint in force starts where the swarm is
        leg = max(int(np.searchsorted(times, ref_t, side="right")) - 1, 0)
        path, s = router(c, pts[leg], orders.sigma_d(ref_t)), 0.0
        gate_s = route_length(path) if gate == leg else -1.0
    # A waypoint whose time has come extends the route. A late swarm passes through the waypoint
    # before it (if it reaches it) when the route bends there by at most pace.through_turn; else
    # it stops there first (a hull turning a wide corner at speed swings its neighbours wide).
    while leg + 1 < len(pts) and ref_t >= times[leg + 1] - 1e-9:
        extra = router(pts[leg], pts[leg + 1], orders.sigma_d(times[leg + 1]))
        if gate <= leg and _turn(path, extra) > pace.through_turn:
            break
        if gate > leg:  # the route restarts from the waypoint it stopped at
            path, s = (path[-1],), 0.0
        path = path + extra[1:]
        leg += 1
        if gate == leg:
            gate_s = route_length(path)
    # Pass the pending checkpoint once it is reached and the reference has come to it.
    while gate_s >= 0.0 and reached and s >= gate_s - 1e-9 and gate < len(gates):
        cut = _point_on(path, gate_s)[0]
        rest = _split_after(path, gate_s)
        path, s = ((float(cut[0]), float(cut[1])),) + rest, max(s - gate_s, 0.0)
        gate += 1
        reached = near(gate)
        gate_s = route_length(path) if gate == leg else -1.0
    length = route_length(path)
    here, along = _point_on(path, s)
    stop = gate_s if gate_s >= 0.0 and not reached else length  # wait at an unreached checkpoint
    # The entry speed holds while the route still starts where the reference rejoined it.
    entry = progress.entry_speed if progress.leg_path and path and path[0] == progress.leg_path[0] else 0.0
    speed = 0.0
    if s < stop - 1e-9:
        speed = route_speed(path, s, pace, stop_at=stop, entry_speed=entry)
        speed *= pace.lag_rate(_lag(c, here, (float(along[0]), float(along[1]))))
    new_s = min(s + speed * dt, stop)
    # The order's timeline runs with the clock, but not past the time of a checkpoint the swarm
    # has not reached: while it is late, the schedule (σ_d, the next waypoints) waits for it.
    new_t = min(ref_t + dt, max(t, ref_t))
    held = False
    if gate < len(gates) and not reached and new_t >= gates[gate][0] - 1e-9:
        new_t, held = max(gates[gate][0], ref_t) if ref_t <= gates[gate][0] else ref_t, True
    point, tangent = _point_on(path, new_s)
    x_h = np.array([point[0], point[1], orders.sigma_d(new_t, left=held)])
    x_h_dot = np.array([tangent[0] * speed, tangent[1] * speed, 0.0]) if new_s < stop - 1e-9 else np.zeros(3)
    return (
        x_h,
        x_h_dot,
        Progress(ref_t=float(new_t), gate=gate, reached=reached, leg=leg, leg_path=path, leg_s=new_s, gate_s=gate_s, entry_speed=entry),
    )


def _clock_off_route(orders: Orders, progress: Progress, t: float, dt: float, centroid: np.ndarray, pace: Pace) -> Progress:
    """The order's timeline while the reference is off its route (giving way): it runs with the
    clock, as on the route, but not past the time of a checkpoint the swarm has not reached (a
    checkpoint the centroid passes close to on the way counts as reached)."""
    gates = checkpoint_gates(orders)
    gate, reached = progress.gate, progress.reached
    if gate < len(gates) and not reached:
        gx, gy = gates[gate][1]
        reached = math.hypot(float(centroid[0]) - gx, float(centroid[1]) - gy) <= pace.accept_m
    new_t = min(progress.ref_t + dt, max(t, progress.ref_t))
    if gate < len(gates) and not reached and new_t >= gates[gate][0] - 1e-9:
        new_t = max(gates[gate][0], progress.ref_t) if progress.ref_t <= gates[gate][0] else progress.ref_t
    return replace(progress, ref_t=float(new_t), reached=reached)


def _turn(path: tuple[tuple[float, float], ...], extra: tuple[tuple[float, float], ...]) -> float:
    """The angle [rad] by which ``path`` followed by ``extra`` turns where they meet."""
    if len(path) < 2 or len(extra) < 2:
        return 0.0
    a = np.subtract(path[-1], path[-2])
    b = np.subtract(extra[1], extra[0])
    na, nb = float(np.hypot(*a)), float(np.hypot(*b))
    if na <= 0.0 or nb <= 0.0:
        return 0.0
    return math.acos(min(max(float(a @ b) / (na * nb), -1.0), 1.0))


def _split_after(path: tuple[tuple[float, float], ...], at: float) -> tuple[tuple[float, float], ...]:
    """The vertices of ``path`` that lie beyond ``at`` metres along it."""
    out: list[tuple[float, float]] = []
    run = 0.0
    for a, b in zip(path, path[1:]):
        run += math.hypot(b[0] - a[0], b[1] - a[1])
        if run > at + 1e-9:
            out.append(b)
    return tuple(out) if out else (path[-1],)


def _at_gate(gates: list[tuple[float, tuple[float, float]]], gate: int, t: float) -> bool:
    """True when ``t`` sits exactly on the time of the pending checkpoint (the reference is held
    there): the target is then the one just before that time (the checkpoint itself)."""
    return gate < len(gates) and abs(t - gates[gate][0]) <= 1e-9


class OrderReference:
    """X_h and Ẋ_h as the law asks for them, tick by tick: on the clock (:meth:`Orders.target`), or,
    with a ``pace``, as late orders (:func:`late_target`, which keeps a :class:`Progress`).

    Late orders also hold the centroid on a waypoint against a steady drift (a hull has no sway
    actuator, and the paper's disturbances have a non-zero mean): within ``integral_radius_m``
    of a reference that stands still, the centroid error is integrated and the target the law
    sees is shifted against it by ``integral_rate``·∫e (at most ``integral_max_m``): integral
    action on the centroid. :attr:`target` is the reference itself, unshifted.

    Shells (the in-process engine, an agent process) hold one per set of orders in force and
    call it once per control tick with the centroid of the states the law sees; new orders get a
    new reference, starting at the time they come into force.
    """

    def __init__(
        self,
        orders: Orders,
        t_start: float,
        *,
        dt: float,
        pace: Pace | None,
        router: Router = straight,
        integral_rate: float = 0.0,
        integral_radius_m: float = 10.0,
        integral_max_m: float = 5.0,
        rules: RulesConfig | None = None,
        obstacles: tuple[Obstacle, ...] = (),
        planner: "Planner | None" = None,
        narrows: "Narrows | None" = None,
    ) -> None:
        self.orders = orders
        self.narrows = narrows if pace is not None else None
        self.dt = dt
        self.pace = pace
        self.router = router
        self.integral_rate = integral_rate
        self.integral_radius_m = integral_radius_m
        self.integral_max_m = integral_max_m
        self.progress = Progress.start(orders, t_start)
        self.integral = np.zeros(2)  # ∫(centroid − X_h) dt while holding [m·s]
        self.target = orders.target(t_start)[0]
        self._t = t_start
        self.replans = 0  # routes planned afresh on a stall
        self._history: deque[tuple[float, float]] = deque(maxlen=max(int(round(STALL_WINDOW_S / dt)), 1) + 1)
        # The rules of the road (late orders only): the encounters, and while the swarm gives way
        # the reference's own motion off its route (position, velocity, and the course and speed
        # it turns and accelerates to); None while it follows the route.
        self.rules = RulesOfTheRoad(rules) if rules is not None and pace is not None else None
        self.obstacles = obstacles
        # Contacts that are stopped or adrift are obstacles of the route (``planner`` routes round
        # the fixed obstacles and these), looked at every ROUTE_CHECK_S.
        self.planner = planner if pace is not None else None
        self.route_obstacles: tuple[Obstacle, ...] = ()
        self._next_route_check = -math.inf
        self._evade: np.ndarray | None = None  # [x, y, vx, vy]
        self._evade_to = (0.0, 0.0)  # (course [rad], speed [m/s])
        self._evade_lane: np.ndarray | None = None  # (1, 4): an overtaking lane (colregs.lane_course), or None
        self._last_dot = np.zeros(3)

    def _stalled(self, centroid: np.ndarray) -> bool:
        """True when the centroid advanced less than STALL_ADVANCE_M towards the reference's goal
        over the last STALL_WINDOW_S, that goal farther than STALL_NEAR_M away."""
        c = (float(centroid[0]), float(centroid[1]))
        self._history.append(c)
        pr = self.progress
        if len(self._history) < (self._history.maxlen or 0) or len(pr.leg_path) < 2:
            return False
        goal = _point_on(pr.leg_path, pr.gate_s)[0] if pr.gate_s >= 0.0 else np.asarray(pr.leg_path[-1])
        if math.hypot(c[0] - goal[0], c[1] - goal[1]) <= STALL_NEAR_M:
            return False
        return advance_towards(np.asarray(self._history[0]), np.asarray(c), goal) < STALL_ADVANCE_M

    def __call__(
        self, t: float, centroid: np.ndarray, *, states: np.ndarray | None = None, contacts: Sequence[Contact] = ()
    ) -> tuple[np.ndarray, np.ndarray]:
        """X_h and Ẋ_h at ``t`` for a swarm whose centroid is ``centroid``; with the rules of the
        road, ``states`` (n, 6: every roster vessel's, for the swarm's extent and velocity) and
        the ``contacts`` as of ``t``."""
        self._t = t
        if self.pace is None:
            x_h, x_h_dot = self.orders.target(t)
            self.target = x_h
            return x_h, x_h_dot
        if self.planner is not None and (contacts or self.route_obstacles):
            self._check_route(t, np.asarray(centroid, dtype=float), states, contacts)
        if self.rules is not None and states is not None and (contacts or self.rules.encounters or self._evade is not None):
            give_way = self._give_way(t, np.asarray(centroid, dtype=float), states, contacts)
            if give_way is not None:
                self.target, self._last_dot = give_way
                return give_way
        x_h, x_h_dot, self.progress = late_target(self.orders, t, self.dt, centroid, self.progress, self.pace, self._route)
        routed = self.router is not straight or bool(self.route_obstacles)
        if self.orders.kind == "waypoints" and routed and self._stalled(centroid):
            # On a stall, re-plan from where the swarm is, if an obstacle lies between it and its
            # goal (the new route bends): a route planned from where the swarm was (before it
            # was pushed off it) starts afresh. A stall in open water (a swarm slow to turn
            # back onto a waypoint it overshot) keeps its reference: restarting that at the
            # centroid would only slow the approach down. Checked once per stall window.
            self._history.clear()
            c = (float(centroid[0]), float(centroid[1]))
            fresh = replanned(self.progress, c, self._route, self.orders.sigma_d(self.progress.ref_t))
            if fresh is not self.progress and _bends_before(fresh):
                self.progress = fresh
                self.replans += 1
                x_h, x_h_dot, self.progress = late_target(self.orders, t, self.dt, centroid, self.progress, self.pace, self._route)
        if self.narrows is not None and self.orders.kind == "waypoints" and len(self.progress.leg_path) >= 2:
            cap = self.narrows(self.progress.leg_path, self.progress.leg_s)
            if cap < x_h[2]:  # a smaller formation where the water on the route is narrow (issue 31)
                x_h = x_h.copy()
                x_h[2] = cap
        self.target = x_h
        if self.integral_rate > 0.0:
            err = np.asarray(centroid, dtype=float)[:2] - x_h[:2]
            still = abs(x_h_dot[0]) + abs(x_h_dot[1]) == 0.0
            if still and float(np.hypot(err[0], err[1])) <= self.integral_radius_m:
                self.integral = self.integral + err * self.dt
                limit = self.integral_max_m / self.integral_rate
                norm = float(np.hypot(self.integral[0], self.integral[1]))
                if norm > limit:
                    self.integral = self.integral * (limit / norm)
            elif not still:
                self.integral = np.zeros(2)
            x_h = x_h.copy()
            x_h[:2] -= self.integral_rate * self.integral
        self._last_dot = x_h_dot
        return x_h, x_h_dot

    # ------------------------------------------------------------------ the rules of the road

    def _route(self, start: tuple[float, float], goal: tuple[float, float], sigma_d: float) -> tuple[tuple[float, float], ...]:
        """The router, round the stopped contacts too while there are any."""
        if self.route_obstacles and self.planner is not None:
            return self.planner(start, goal, sigma_d, self.route_obstacles)
        return self.router(start, goal, sigma_d)

    def _check_route(self, t: float, centroid: np.ndarray, states: np.ndarray | None, contacts: Sequence[Contact]) -> None:
        """Every ROUTE_CHECK_S: the contacts that are stopped (or adrift outside the swarm) become
        obstacles of the route, and a change of them re-plans the route from where the reference is."""
        if t < self._next_route_check - 1e-9:
            return
        self._next_route_check = t + ROUTE_CHECK_S
        radius = 0.0
        if states is not None and len(states):
            pos = np.asarray(states, dtype=float)[:, :2]
            radius = float(np.hypot(*(pos - np.asarray(centroid, dtype=float)[None, :2]).T).max())
        extra = route_obstacles(contacts, centroid, radius)
        if _no_wider(extra, self.route_obstacles):
            return  # the same outlines, no wider: an AIS target's uncertainty shrinks at each report
        self.route_obstacles = extra
        pr = self.progress
        if self.orders.kind == "waypoints" and pr.leg >= 0 and pr.leg_path and self._evade is None:
            here = (float(self.target[0]), float(self.target[1]))
            speed = min(math.hypot(float(self._last_dot[0]), float(self._last_dot[1])), self.pace.speed if self.pace else 0.0)
            self.progress = replanned(pr, here, self._route, self.orders.sigma_d(pr.ref_t), entry_speed=speed)
            self.replans += 1

    def _route_intent(self, centroid: np.ndarray) -> tuple[float, float] | None:
        """(course [rad], speed [m/s]) the swarm would hold now to follow its orders: the route's
        direction at the reference's cruise speed (0 once there is nowhere left to go), from the
        reference's own point while it is off the route. None: no direction is known."""
        assert self.pace is not None
        pr = self.progress
        here = self._evade[:2] if self._evade is not None else np.asarray(self.target[:2], dtype=float)
        if self.orders.kind == "waypoints":
            goal = pending_goal(pr)
            if goal is None:
                return None
            if self._evade is not None:
                leg = self._route((float(here[0]), float(here[1])), (float(goal[0]), float(goal[1])), self.orders.sigma_d(pr.ref_t))
                aim = np.asarray(leg[1] if len(leg) > 1 else goal, dtype=float)
            else:
                aim = None
        else:
            goal, _ = self.orders.target(pr.ref_t)
            goal = np.asarray(goal[:2], dtype=float)
            aim = goal if self._evade is not None else None
        far = math.hypot(float(goal[0] - centroid[0]), float(goal[1] - centroid[1])) > self.pace.accept_m
        if aim is None:
            course = self.heading
            if course is None:
                d = goal - centroid[:2]
                if float(np.hypot(d[0], d[1])) <= 1e-9:
                    return None
                course = math.atan2(float(d[1]), float(d[0]))
        else:
            d = aim - here
            course = math.atan2(float(d[1]), float(d[0])) if float(np.hypot(d[0], d[1])) > 1e-9 else float(self._evade_to[0])
        return course, (self.pace.speed if far else 0.0)

    def _next_goal(self) -> np.ndarray | None:
        """Where the orders lead next: the route's pending goal (waypoints), the target (a track)."""
        if self.orders.kind == "waypoints":
            return pending_goal(self.progress)
        return np.asarray(self.orders.target(self.progress.ref_t)[0][:2], dtype=float)

    def _give_way(
        self, t: float, centroid: np.ndarray, states: np.ndarray, contacts: Sequence[Contact]
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """X_h and Ẋ_h while the swarm gives way to traffic (None: it follows its route)."""
        rules, pace = self.rules, self.pace
        assert rules is not None and pace is not None
        if rules.due(t):
            intent = self._route_intent(centroid)
            if intent is not None:
                # The rules layer plans the reference's own motion (which moves exactly as its
                # rollout does), and counts the swarm as the disc round the reference that holds
                # every hull: the centroid's lag behind it is in the radius.
                if self._evade is not None:
                    here, v_ref = self._evade[:2], self._evade[2:]
                else:
                    here, v_ref = np.asarray(self.target[:2], dtype=float), np.asarray(self._last_dot[:2], dtype=float)
                arr = np.asarray(states, dtype=float)
                pos = arr[:, :2]
                radius = float(np.hypot(*(pos - here[None, :]).T).max())
                heading = math.atan2(float(np.sin(arr[:, 2]).sum()), float(np.cos(arr[:, 2]).sum()))  # the hulls' mean
                m = rules.decide(
                    t,
                    here,
                    v_ref,
                    radius,
                    intent[0],
                    intent[1],
                    contacts,
                    self.obstacles + self.route_obstacles,
                    goal=self._next_goal(),
                    hull_heading=heading,
                )
                if m.nominal and self._evade is not None:
                    self._rejoin()
                elif not m.nominal:
                    if self._evade is None:  # leave the route from where the reference is, at its speed
                        self._evade = np.concatenate(
                            [np.asarray(self.target[:2], dtype=float), np.asarray(self._last_dot[:2], dtype=float)]
                        )
                        self._history.clear()
                        self.integral = np.zeros(2)
                    self._evade_to = (intent[0] + m.offset, m.speed)
                    self._evade_lane = None if m.lane is None else np.array([m.lane], dtype=float)
        if self._evade is None:
            return None
        return self._evasion_step(centroid)

    def _evasion_step(self, centroid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The reference off its route: it turns onto the manoeuvre's course at the swarm's turn
        rate, reaches its speed at the swarm's acceleration, and waits for a swarm that lags."""
        rules, pace = self.rules, self.pace
        assert rules is not None and pace is not None and self._evade is not None
        cfg, dt = rules.cfg, self.dt
        p, v = self._evade[:2], self._evade[2:]
        course_to, speed_to = self._evade_to
        if self._evade_lane is not None:  # along an overtaking lane: its course from where the reference is
            course_to = float(lane_course(p[None, :], self._evade_lane)[0])
            self._evade_to = (course_to, speed_to)
        speed = math.hypot(float(v[0]), float(v[1]))
        course = math.atan2(float(v[1]), float(v[0])) if speed > 1e-6 else course_to
        turn = float(wrap(course_to - course))
        course += math.copysign(min(abs(turn), cfg.turn_rate * dt), turn)
        dv = speed_to - speed
        speed += math.copysign(min(abs(dv), (cfg.accel if dv > 0.0 else cfg.decel) * dt), dv)
        v = speed * np.array([math.cos(course), math.sin(course)])
        unit = (math.cos(course), math.sin(course)) if speed > 1e-6 else (0.0, 0.0)
        rate = pace.lag_rate(_lag((float(centroid[0]), float(centroid[1])), p, unit))
        p = p + v * rate * dt
        self._evade = np.concatenate([p, v])
        self.progress = _clock_off_route(self.orders, self.progress, self._t, dt, centroid, pace)
        x_h = np.array([p[0], p[1], self.orders.sigma_d(self.progress.ref_t)])
        return x_h, np.array([v[0] * rate, v[1] * rate, 0.0])

    def _rejoin(self) -> None:
        """Back to the orders from where the reference is: a fresh route to the pending goal
        (waypoints), entered at the reference's speed; a track's target, which waited, goes on."""
        assert self._evade is not None
        p, v = self._evade[:2], self._evade[2:]
        if self.orders.kind == "waypoints" and self.progress.leg_path:
            self.progress = replanned(
                self.progress,
                (float(p[0]), float(p[1])),
                self._route,
                self.orders.sigma_d(self.progress.ref_t),
                entry_speed=min(math.hypot(float(v[0]), float(v[1])), self.pace.speed if self.pace else 0.0),
            )
        self._evade = None
        self._history.clear()

    @property
    def giving_way(self) -> bool:
        """True while the reference is off its route, giving way to traffic."""
        return self._evade is not None

    @property
    def route(self) -> tuple[tuple[float, float], ...] | None:
        """The route the reference follows for waypoint orders (from the last checkpoint passed,
        through every waypoint whose time has come; the same object until it changes), or None
        (on the clock, a track, or before the first call)."""
        if self.pace is None or self.orders.kind != "waypoints" or len(self.progress.leg_path) < 2:
            return None
        return self.progress.leg_path

    @property
    def heading(self) -> float | None:
        """The direction the reference is heading [rad], or None (on the clock, or unknown): the
        tangent of its route where it stands, or where a stopped reference will go next (while
        it gives way to traffic: the course it is turning to)."""
        if self.pace is None:
            return None
        if self._evade is not None:
            return float(self._evade_to[0])
        pr = self.progress
        if self.orders.kind == "waypoints" and len(pr.leg_path) >= 2:
            pts = np.asarray(pr.leg_path, dtype=float)
            _, tangent = _point_on(pr.leg_path, pr.leg_s)
            if not tangent.any():  # at the end of the route: where the next waypoint lies, else the last leg's way
                nxt = pr.leg + 1
                goal = np.asarray(self.orders.points[nxt], dtype=float) if nxt < len(self.orders.points) else None
                tangent = goal - pts[-1] if goal is not None else pts[-1] - pts[-2]
            if float(np.hypot(*tangent)) > 1e-9:
                return math.atan2(float(tangent[1]), float(tangent[0]))
            return None
        if self.orders.kind == "track":
            times, pts = self.orders.times, np.asarray(self.orders.points, dtype=float)
            if len(pts) < 2:
                return None
            j = min(max(int(np.searchsorted(times, pr.ref_t + 1e-9, side="right")), 1), len(pts) - 1)
            d = pts[j] - pts[j - 1]
            return math.atan2(float(d[1]), float(d[0])) if float(np.hypot(*d)) > 1e-9 else None
        return None

    @property
    def delay_s(self) -> float:
        """How far the order's timeline is behind the clock of the last call (0 on the clock) [s]."""
        return max(self._t - self.progress.ref_t, 0.0) if self.pace is not None else 0.0
