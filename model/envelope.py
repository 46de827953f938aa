"""What a hull can do within its actuator limits: the feasible envelope of the `realistic` law.

The paper's law assumes unbounded τ_u and τ_r (trap 13). With |τ_u| ≤ τ_u,max and |τ_r| ≤ τ_r,max
the hull of Eq. 1 has a top speed, a guaranteed braking deceleration, a turn rate it can sustain at
each speed and a yaw acceleration it can reach at each yaw rate. The realistic law only asks for
motions inside this envelope, and keeps a share of each limit (the *reserve*) for feedback: the
reference models may spend ``(1 − reserve)·τ_max``; the sliding-mode reaching terms spend the
rest, which must exceed the disturbance bound the controller assumes.

Units: N, N·m, m/s, rad/s, m/s², rad/s². Only numpy and the standard library are imported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.vessel import ActuatorLimits, HullParams

from .params import RealisticParams


class EnvelopeError(ValueError):
    """Limits and reserves that leave the hull nothing to manoeuvre with; the message says which."""


def _positive_root(a: float, b: float, c: float) -> float:
    """The positive root of a·x² + b·x − c = 0 for a, b ≥ 0, c > 0 (a = 0 allowed)."""
    if a <= 0.0:
        return c / b
    return (-b + math.sqrt(b * b + 4.0 * a * c)) / (2.0 * a)


@dataclass(frozen=True, slots=True)
class Envelope:
    """The feasible envelope of one hull model under actuator limits (see the module docstring)."""

    hull: HullParams
    tau_u_max: float  # [N]
    tau_r_max: float  # [N·m]
    params: RealisticParams
    v_max: float  # the scenario's speed cap (gains.v_max) [m/s]
    xi_r_max: float  # yaw disturbance bound the controller assumes [rad/s²] (gains.xi_r_max)

    def __post_init__(self) -> None:
        p = self.params
        if self.reach_gain_u <= p.xi_u_max:
            raise EnvelopeError(
                f"surge reserve {p.thrust_reserve:g} × τ_u,max / m11 = {self.reach_gain_u:.3g} m/s² does not exceed the "
                f"surge disturbance bound xi_u_max = {p.xi_u_max:g} m/s²: raise thrust_reserve or tau_u_max"
            )
        if self.reach_gain_r <= self.xi_r_max:
            raise EnvelopeError(
                f"yaw reserve {p.yaw_reserve:g} × τ_r,max / m33 = {self.reach_gain_r:.3g} rad/s² does not exceed the "
                f"yaw disturbance bound xi_r_max = {self.xi_r_max:g} rad/s²: raise yaw_reserve or tau_r_max"
            )

    @classmethod
    def of(cls, hull: HullParams, limits: ActuatorLimits, params: RealisticParams, *, v_max: float, xi_r_max: float) -> "Envelope":
        if limits.tau_u_max is None or limits.tau_r_max is None:
            raise EnvelopeError("the realistic layers need both actuator limits ([actuators] tau_u_max and tau_r_max)")
        return cls(hull, float(limits.tau_u_max), float(limits.tau_r_max), params, float(v_max), float(xi_r_max))

    # --- budgets: the reference models' share and the feedback's share of each limit ---

    @property
    def force_ref(self) -> float:
        """Surge force the speed reference may use [N]."""
        return (1.0 - self.params.thrust_reserve) * self.tau_u_max

    @property
    def moment_ref(self) -> float:
        """Yaw moment the heading reference may use [N·m]."""
        return (1.0 - self.params.yaw_reserve) * self.tau_r_max

    @property
    def reach_gain_u(self) -> float:
        """Reaching gain of the surge sliding mode [m/s²]: the reserve, as an acceleration."""
        return self.params.thrust_reserve * self.tau_u_max / self.hull.m11

    @property
    def reach_gain_r(self) -> float:
        """Reaching gain of the yaw sliding mode [rad/s²]: the reserve, as an acceleration."""
        return self.params.yaw_reserve * self.tau_r_max / self.hull.m33

    # --- speed ---

    @property
    def top_speed(self) -> float:
        """Steady surge speed the reference force holds against the damping [m/s]:
        d_u·u + d_uu·u² = (1 − reserve)·τ_u,max."""
        h = self.hull
        return _positive_root(h.d_uu, h.d_u, self.force_ref)

    @property
    def cruise_speed(self) -> float:
        """Speed cap of the motion planner: the scenario's v_max, at most the top speed [m/s]."""
        return min(self.v_max, self.top_speed)

    @property
    def brake_decel(self) -> float:
        """Deceleration the hull can always reach going ahead (u ≥ 0) [m/s²]: the reference force
        against the worst-case disturbance (the damping only helps)."""
        return self.force_ref / self.hull.m11 - self.params.xi_u_max

    @property
    def barrier_decel(self) -> float:
        """The deceleration the safety barrier counts on: ``brake_share`` of :attr:`brake_decel`."""
        return self.params.brake_share * self.brake_decel

    @property
    def lead_decel(self) -> float:
        """The hardest deceleration the safety barrier assumes of a neighbour ahead [m/s²]: the
        whole τ_u,max (its speed reference brakes at most at :attr:`brake_decel`, and its
        feedback can add the reserve while it catches up with the reference)."""
        return self.tau_u_max / self.hull.m11

    def stopping_distance(self, speed: float | np.ndarray) -> np.ndarray:
        """Distance to stop from ``speed`` at the barrier deceleration [m]."""
        s = np.asarray(speed, dtype=float)
        return s * s / (2.0 * self.barrier_decel)

    def surge_accel_bounds(self, u_ref: np.ndarray, v: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lowest, highest) u̇ the reference force can give at reference speed ``u_ref`` (Eq. 1,
        surge row, with the measured sway and yaw coupling), no disturbance counted."""
        h = self.hull
        base = (h.m22 / h.m11) * v * r - (h.d_u + h.d_uu * np.abs(u_ref)) * u_ref / h.m11
        a = self.force_ref / h.m11
        return base - a, base + a

    # --- yaw ---

    def yaw_accel_bounds(self, r_ref: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lowest, highest) ṙ the reference moment can give at reference rate ``r_ref`` (Eq. 1,
        yaw row: the Munk moment (m11 − m22)·u·v of the measured motion and the yaw damping)."""
        h = self.hull
        base = ((h.m11 - h.m22) / h.m33) * u * v - (h.d_r + h.d_rr * np.abs(r_ref)) * r_ref / h.m33
        a = self.moment_ref / h.m33
        return base - a, base + a

    def turn_rate(self, u: np.ndarray) -> np.ndarray:
        """The steady turn rate the reference moment sustains at surge speed ``u`` [rad/s].

        In a steady turn the sway settles at v ≈ −(m11/d_v)·u·r (sway row of Eq. 1, linear
        damping), so the Munk moment (m11 − m22)·u·v = c·u²·r with c = (m22 − m11)·m11/d_v helps
        the turn (m22 > m11): d_rr·r² + (d_r − c·u²)·r = (1 − reserve)·τ_r,max. The rate is capped
        at what zero speed gives times ``turn_rate_gain`` (c·u² can approach d_r at speed, where the
        steady sway estimate no longer holds).
        """
        h = self.hull
        u = np.asarray(u, dtype=float)
        c = (h.m22 - h.m11) * h.m11 / h.d_v
        lin = np.maximum(h.d_r - c * u * u, 0.25 * h.d_r)
        r0 = _positive_root(h.d_rr, h.d_r, self.moment_ref)
        rates = (-lin + np.sqrt(lin * lin + 4.0 * h.d_rr * self.moment_ref)) / (2.0 * h.d_rr)
        return np.minimum(rates, self.params.turn_rate_gain * r0)

    def turn_rate_at(self, u: float) -> float:
        """:meth:`turn_rate` at one surge speed, on Python floats: the same operations (+, −, ×,
        ÷, √, min, max are IEEE's), so the same number, without numpy's cost per call."""
        h = self.hull
        c = (h.m22 - h.m11) * h.m11 / h.d_v
        lin = max(h.d_r - c * u * u, 0.25 * h.d_r)
        r0 = _positive_root(h.d_rr, h.d_r, self.moment_ref)
        rate = (-lin + math.sqrt(lin * lin + 4.0 * h.d_rr * self.moment_ref)) / (2.0 * h.d_rr)
        return min(rate, self.params.turn_rate_gain * r0)

    @property
    def turn_time(self) -> float:
        """Time the heading reference needs to reach the zero-speed turn rate from rest [s]."""
        return float(self.turn_rate(np.array([0.0]))[0]) / (self.moment_ref / self.hull.m33)

    @property
    def yaw_decel(self) -> float:
        """Yaw deceleration the heading reference plans with when it stops a turn [rad/s²]: the
        reference moment alone (the damping, which helps, is left as margin)."""
        return self.moment_ref / self.hull.m33
