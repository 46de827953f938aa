"""Contacts: hulls on the water that the swarm must avoid but that are not members of its roster.

A contact is what an AIS receiver or a radar tracker gives: an id, a class, a hull size and a
state (position, course over ground, speed over ground) as of some time, which ages. Two kinds:

* ``traffic``: a ship that is not part of the swarm, scripted by the scenario (``[[contacts]]``:
  a polyline with times, or a start, a course and a speed) or added to a live fleet.
* ``vessel``: a swarm hull whose autopilot is gone (its agent died): its plant still simulates it,
  drifting, and it must be avoided like any other ship.

The law sees a contact as a moving obstacle (:func:`Contact.outline` at the time of the tick, and
its velocity): its hull as an oriented rectangle, kept clear of by ``r_o`` with the obstacle
field's band up to ``R_o``, both grown by the state's uncertainty for a ship, only ``R_o`` for a
lost swarm hull (:meth:`Contact.outline` says why). The state is dead-reckoned from its
time to the tick's (:meth:`Contact.at`), and its uncertainty grows while it is not refreshed.

Only numpy and the standard library are imported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .obstacles import Polygon
from .vessel import earth_velocity

KINDS = ("traffic", "vessel")
AIS_CLASSES = ("A", "B", "exact")  # model.ais: a transponder's class, or the scripted truth every tick
MAX_HULL_M = 500.0  # the longest hull a contact may have [m] (the largest ships are 400 m)
MAX_SPEED = 30.0  # the fastest contact [m/s] (about 58 kn)
MAX_COORD = 1.0e6  # |x|, |y| of a contact [m]
# A contact's position is uncertain by this much per second since its state was measured [m/s]
# (a hull that was doing a few m/s may have turned or stopped since).
UNCERTAINTY_RATE = 1.0
MAX_UNCERTAINTY_M = 200.0
# A state is dead-reckoned for at most this long [s]; an older one (its source went quiet: a plant
# that died too) is kept where that put it, its uncertainty growing, until the operator clears it.
DEAD_RECKON_MAX_S = 2.0


class ContactError(ValueError):
    """An invalid contact or contact track; the message names the field and the problem."""


def _number(name: str, value: object, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ContactError(f"{name} must be a finite number, got {value!r}")
    if not lo <= value <= hi:
        raise ContactError(f"{name} must be in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


@dataclass(frozen=True, slots=True)
class Contact:
    """One contact's state as of ``t`` [s of the run's clock].

    ``course`` is the direction of motion over ground [rad, from x (north) towards y (east)], and
    also the hull's heading (a drifting hull's heading is not its course: the plant's report gives
    ``heading`` apart)."""

    id: str
    kind: str
    length: float  # [m]
    beam: float  # [m]
    x: float
    y: float
    course: float
    speed: float  # over ground [m/s]
    t: float
    heading: float | None = None  # [rad]; None: the course
    uncertainty: float = 0.0  # radius of the position's uncertainty at ``t`` [m]
    r_o: float = 3.0  # clearance the swarm keeps from the hull's outline [m]
    R_o: float = 6.0  # the obstacle field's reach beyond the outline [m]

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not 1 <= len(self.id) <= 64 or not self.id.isprintable():
            raise ContactError(f"contact id must be 1-64 printable characters, got {self.id!r}")
        if self.kind not in KINDS:
            raise ContactError(f"contact {self.id}: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        _number(f"contact {self.id}: length", self.length, POINT_HULL_M, MAX_HULL_M)
        _number(f"contact {self.id}: beam", self.beam, POINT_HULL_M, MAX_HULL_M)
        if self.beam > self.length:
            raise ContactError(f"contact {self.id}: beam {self.beam:g} m exceeds its length {self.length:g} m")
        for name in ("x", "y"):
            _number(f"contact {self.id}: {name}", getattr(self, name), -MAX_COORD, MAX_COORD)
        _number(f"contact {self.id}: course", self.course, -4 * math.pi, 4 * math.pi)
        if self.heading is not None:
            _number(f"contact {self.id}: heading", self.heading, -4 * math.pi, 4 * math.pi)
        _number(f"contact {self.id}: speed", self.speed, 0.0, MAX_SPEED)
        _number(f"contact {self.id}: t", self.t, -1e12, 1e12)
        _number(f"contact {self.id}: uncertainty", self.uncertainty, 0.0, MAX_UNCERTAINTY_M)
        _number(f"contact {self.id}: r_o", self.r_o, 0.01, 1000.0)
        _number(f"contact {self.id}: R_o", self.R_o, 0.02, 2000.0)
        if self.r_o >= self.R_o:
            raise ContactError(f"contact {self.id}: r_o ({self.r_o:g}) must be below R_o ({self.R_o:g})")

    @property
    def velocity(self) -> np.ndarray:
        return self.speed * np.array([math.cos(self.course), math.sin(self.course)])

    def moved(self, *, x: float, y: float, t: float, uncertainty: float) -> Contact:
        """This contact at another place, time and uncertainty, without validating again: for
        states derived from a valid one by finite arithmetic (dead reckoning), built every tick
        for every contact in view (the checks of a new Contact cost 30 µs). ``uncertainty`` is
        clamped to MAX_UNCERTAINTY_M; x and y must be finite."""
        out = object.__new__(Contact)
        for name in Contact.__slots__:  # type: ignore[attr-defined]
            object.__setattr__(out, name, getattr(self, name))
        object.__setattr__(out, "x", float(x))
        object.__setattr__(out, "y", float(y))
        object.__setattr__(out, "t", float(t))
        object.__setattr__(out, "uncertainty", min(float(uncertainty), MAX_UNCERTAINTY_M))
        return out

    def at(self, t: float) -> Contact:
        """Dead-reckoned to ``t``: straight on at course and speed for at most DEAD_RECKON_MAX_S,
        then held there; the uncertainty grown by UNCERTAINTY_RATE per second of age all along
        (a state from the future is taken as it is)."""
        age = max(0.0, float(t) - self.t)
        if age == 0.0:
            return self
        vx, vy = self.velocity
        run = min(age, DEAD_RECKON_MAX_S)
        return replace(
            self,
            x=self.x + vx * run,
            y=self.y + vy * run,
            t=float(t),
            uncertainty=min(MAX_UNCERTAINTY_M, self.uncertainty + UNCERTAINTY_RATE * age),
        )

    def corners(self) -> np.ndarray:
        """The hull's outline (4, 2): a rectangle of length × beam centred on (x, y) along its heading."""
        h = self.course if self.heading is None else self.heading
        fx, fy = math.cos(h), math.sin(h)
        sx, sy = -fy, fx
        a, b = 0.5 * self.length, 0.5 * self.beam
        x, y = self.x, self.y
        return np.array(
            [
                (x + a * fx + b * sx, y + a * fy + b * sy),
                (x - a * fx + b * sx, y - a * fy + b * sy),
                (x - a * fx - b * sx, y - a * fy - b * sy),
                (x + a * fx - b * sx, y + a * fy - b * sy),
            ]
        )

    def outline(self) -> Polygon:
        """The hull as a polygon obstacle. A ship's clearance ``r_o`` is grown by the uncertainty
        (it is powered: it may hold its course, and is kept out of where it may be). A lost swarm
        hull's uncertainty widens only the obstacle band ``R_o``: the hull is unpowered (its agent
        gone, the plant's failsafe at zero force and moment, or its host down) and only drifts, and
        hard keep-outs grown around several such hulls at once squeeze the survivors into each
        other (kill -9 of a host's six vessels: 0.14 m between two survivors, against r_r = 3 m).
        The measured hulls keep the hard clearances; the uncertain region repels softly."""
        grow = self.uncertainty
        r_o = self.r_o + (0.0 if self.kind == "vessel" else grow)
        # A rectangle of positive finite sides is always a simple polygon.
        return Polygon.trusted(f"contact:{self.id}", self.corners(), R_o=self.R_o + grow, r_o=r_o)


@dataclass(frozen=True, slots=True)
class TrafficTrack:
    """A scripted ship: its hull, and its track as points (t, x, y) it passes through in order
    (straight legs at constant speed; before the first time it waits at the first point; after
    the last it waits there too, or, with ``extends``, holds on along the last leg)."""

    id: str
    length: float
    beam: float
    points: tuple[tuple[float, float, float], ...]
    r_o: float = 3.0
    R_o: float = 6.0
    extends: bool = False
    course: float = 0.0  # [rad] the heading of a ship whose track has no length (it never moves)
    ais_class: str = "A"  # how the swarm learns of it (model.ais): an AIS class A or B transponder, or "exact"

    def __post_init__(self) -> None:
        if self.ais_class not in AIS_CLASSES:
            raise ContactError(f"contact {self.id}: ais_class must be one of {', '.join(AIS_CLASSES)}, got {self.ais_class!r}")
        if len(self.points) < 2:
            raise ContactError(f"contact {self.id}: a track needs at least two points (t, x, y)")
        for k, p in enumerate(self.points):
            if len(p) != 3:
                raise ContactError(f"contact {self.id}: point {k} must be (t, x, y), got {p!r}")
            for name, v in zip(("t", "x", "y"), p):
                _number(f"contact {self.id}: point {k} {name}", v, -MAX_COORD, MAX_COORD)
        for k in range(1, len(self.points)):
            (t0, x0, y0), (t1, x1, y1) = self.points[k - 1], self.points[k]
            if not t1 > t0:
                raise ContactError(f"contact {self.id}: point times must increase, got {t0:g} then {t1:g}")
            speed = math.hypot(x1 - x0, y1 - y0) / (t1 - t0)
            if speed > MAX_SPEED:
                raise ContactError(f"contact {self.id}: leg {k} needs {speed:.3g} m/s (at most {MAX_SPEED:g})")
        Contact(self.id, "traffic", self.length, self.beam, 0.0, 0.0, 0.0, 0.0, 0.0, r_o=self.r_o, R_o=self.R_o)  # the hull and band

    @classmethod
    def straight(
        cls,
        id: str,
        length: float,
        beam: float,
        x: float,
        y: float,
        course: float,
        speed: float,
        t0: float = 0.0,
        *,
        ais_class: str = "A",
        **band: float,
    ) -> TrafficTrack:
        """A ship at (x, y) from ``t0`` on, holding ``course`` [rad] at ``speed`` [m/s]."""
        _number(f"contact {id}: speed", speed, 0.0, MAX_SPEED)
        _number(f"contact {id}: course", course, -4 * math.pi, 4 * math.pi)
        leg = ((t0, x, y), (t0 + 1.0, x + speed * math.cos(course), y + speed * math.sin(course)))
        return cls(id, length, beam, leg, extends=True, course=course, ais_class=ais_class, **band)

    def _course(self, k: int) -> float:
        """The direction of leg k (points k − 1 → k); on a leg where the ship waits (no length),
        the direction of the nearest leg before it that has one, else after it, else
        ``course``: a ship that stops does not swing round."""
        pts = self.points
        order = [*range(k, 0, -1), *range(k + 1, len(pts))]
        for j in order:
            dx, dy = pts[j][1] - pts[j - 1][1], pts[j][2] - pts[j - 1][2]
            if dx != 0.0 or dy != 0.0:
                return math.atan2(dy, dx)
        return self.course

    def _pose(self, t: float) -> tuple[float, float, float, float] | None:
        """(x, y, course, speed) at ``t``, or None once the ship is beyond MAX_COORD."""
        pts = self.points
        k = 1
        while k < len(pts) - 1 and t > pts[k][0]:
            k += 1
        (t0, x0, y0), (t1, x1, y1) = pts[k - 1], pts[k]
        last = self.extends and k == len(pts) - 1
        s = max((t - t0) / (t1 - t0), 0.0) if last else min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        moving = t0 <= t and (t < t1 or last)
        speed = math.hypot(x1 - x0, y1 - y0) / (t1 - t0) if moving else 0.0
        x, y = x0 + s * (x1 - x0), y0 + s * (y1 - y0)
        if not (abs(x) <= MAX_COORD and abs(y) <= MAX_COORD):
            return None
        return x, y, self._course(k), speed

    def state_at(self, t: float) -> Contact | None:
        """The ship's exact state at ``t`` (its contact report as the truth gives it), or None
        once it has sailed beyond MAX_COORD (out of the world)."""
        pose = self._pose(t)
        if pose is None:
            return None
        x, y, course, speed = pose
        return Contact(self.id, "traffic", self.length, self.beam, x, y, course, speed, float(t), r_o=self.r_o, R_o=self.R_o)

    def positions(self, times: np.ndarray) -> np.ndarray:
        """(k, 3): x, y and heading at each of ``times``, NaN where the ship is out of the world
        (for the scorecard and the review; no Contact is built per tick). The arithmetic of
        :meth:`_pose`, on arrays: a run's whole window at once, whatever its length."""
        t = np.asarray(times, dtype=float).reshape(-1)
        pts = np.asarray(self.points, dtype=float)
        n = len(pts)
        k = 1 + np.searchsorted(pts[1 : n - 1, 0], t, side="left")  # _pose's leg: the first k >= 1 with t <= t_k, at most n - 1
        (t0, x0, y0), (t1, x1, y1) = pts[k - 1].T, pts[k].T
        last = self.extends & (k == n - 1)
        frac = np.maximum((t - t0) / (t1 - t0), 0.0)
        s = np.where(last, frac, np.minimum(frac, 1.0))
        x, y = x0 + s * (x1 - x0), y0 + s * (y1 - y0)
        courses = np.array([0.0, *(self._course(j) for j in range(1, n))])
        out = np.column_stack([x, y, courses[k]])
        out[~((np.abs(x) <= MAX_COORD) & (np.abs(y) <= MAX_COORD))] = np.nan
        return out


def track_positions(tracks: Sequence[TrafficTrack], times: np.ndarray) -> np.ndarray:
    """(S, k, 3): :meth:`TrafficTrack.positions` of every track at once (the same arithmetic,
    bit for bit), so that a harbour of hundreds of ships costs a few array operations per call,
    not a Python call per ship."""
    t = np.asarray(times, dtype=float).reshape(-1)
    S = len(tracks)
    if S == 0:
        return np.empty((0, len(t), 3))
    n = np.array([len(tr.points) for tr in tracks])
    width = int(n.max())
    pts = np.zeros((S, width, 3))
    courses = np.zeros((S, width))
    for i, tr in enumerate(tracks):
        pts[i, : n[i]] = tr.points
        courses[i, 1 : n[i]] = [tr._course(j) for j in range(1, n[i])]
    # _pose's leg: 1 + how many of the times of points 1 … n − 2 are before t (searchsorted's "left")
    inner = np.where(np.arange(1, width - 1)[None, :] <= (n - 2)[:, None], pts[:, 1 : width - 1, 0], np.inf)
    k = 1 + np.count_nonzero(inner[:, None, :] < t[None, :, None], axis=2)  # (S, k)
    rows = np.arange(S)[:, None]
    (t0, x0, y0), (t1, x1, y1) = np.moveaxis(pts[rows, k - 1], 2, 0), np.moveaxis(pts[rows, k], 2, 0)
    last = np.array([tr.extends for tr in tracks])[:, None] & (k == (n - 1)[:, None])
    frac = np.maximum((t - t0) / (t1 - t0), 0.0)
    s = np.where(last, frac, np.minimum(frac, 1.0))
    x, y = x0 + s * (x1 - x0), y0 + s * (y1 - y0)
    out = np.stack([x, y, courses[rows, k]], axis=2)
    out[~((np.abs(x) <= MAX_COORD) & (np.abs(y) <= MAX_COORD))] = np.nan
    return out


def contacts_at(tracks: tuple[TrafficTrack, ...], t: float) -> tuple[Contact, ...]:
    """The scripted ships' states at ``t`` (those still in the world)."""
    return tuple(c for c in (tr.state_at(t) for tr in tracks) if c is not None)


def hull_clearance(centre: np.ndarray, heading: np.ndarray, length: float, beam: float, points: np.ndarray) -> np.ndarray:
    """Signed distance [m] from points to a rectangular hull, for many ticks at once: ``centre``
    (k, 2) and ``heading`` (k,) of the hull at each tick, ``points`` (k, n, 2) → (k, n); negative
    inside. NaN where the hull's centre is NaN (not in the world). ``length`` and ``beam`` [m]
    may also be given per tick, (k,): hulls of different ships at once."""
    centre = np.asarray(centre, dtype=float)
    if np.ndim(length):
        length = np.asarray(length, dtype=float)[:, None]
    if np.ndim(beam):
        beam = np.asarray(beam, dtype=float)[:, None]
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    rel = np.asarray(points, dtype=float) - centre[:, None, :]
    along = np.abs(rel[..., 0] * c + rel[..., 1] * s)
    across = np.abs(-rel[..., 0] * s + rel[..., 1] * c)
    dx, dy = along - 0.5 * length, across - 0.5 * beam
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    return np.where((dx > 0.0) | (dy > 0.0), outside, np.maximum(dx, dy))


# A swarm vessel seen as a contact is a point hull (the pair distance r_r is measured between
# positions, and a lost vessel is kept clear of by the same r_r).
POINT_HULL_M = 0.01


def vessel_contact(vessel_id: int, time_usec: int, state: np.ndarray, *, r_o: float, R_o: float) -> Contact:
    """A swarm vessel's hull as a contact, from its plant's report (x, y, ψ, u, v, r at ``time_usec``)."""
    x, y, psi, u, v = (float(c) for c in state[:5])
    vx, vy = earth_velocity(u, v, math.cos(psi), math.sin(psi))
    return Contact(
        f"vessel-{vessel_id}",
        "vessel",
        POINT_HULL_M,
        POINT_HULL_M,
        x,
        y,
        math.atan2(vy, vx),
        min(math.hypot(vx, vy), MAX_SPEED),
        time_usec / 1e6,
        heading=math.remainder(psi, 2 * math.pi),
        r_o=r_o,
        R_o=R_o,
    )
