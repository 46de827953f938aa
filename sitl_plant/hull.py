"""Underactuated 3-DOF surface-vessel hull: Eq. 1 of the paper, with held random disturbances.

Frames and units (Fossen's notation):
    η = (x, y, ψ)   earth-fixed, x north [m], y east [m], ψ heading from x towards y [rad]
    ν = (u, v, r)   body-fixed surge [m/s], sway [m/s], yaw rate [rad/s]
    τ = (τ_u, τ_r)  surge force [N] and yaw moment [N·m]; the hull has no sway actuator.
The state vector everywhere in this project is ``[x, y, ψ, u, v, r]`` (index constants below).

Only numpy and the standard library are imported here: this module is the plant's pure core.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

X, Y, PSI, U, V, R = range(6)
STATE_DIM = 6


class HullError(ValueError):
    """An invalid hull, actuator or disturbance parameter."""


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise HullError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class HullParams:
    """Table 1 of the paper (a Do–Jiang–Pan monohull). Masses include added mass."""

    m11: float = 120e3  # surge inertia [kg]
    m22: float = 177.9e3  # sway inertia [kg]
    m33: float = 636e5  # yaw inertia [kg·m²]
    d_u: float = 215e2  # linear surge damping [kg/s]
    d_v: float = 147e3  # linear sway damping [kg/s]
    d_r: float = 802e4  # linear yaw damping [kg·m²/s]
    d_uu: float = 0.2 * 215e2  # quadratic surge damping d_|u|u [kg/m]
    d_vv: float = 0.2 * 147e3  # quadratic sway damping d_|v|v [kg/m]
    d_rr: float = 0.2 * 802e4  # quadratic yaw damping d_|r|r [kg·m²]

    def __post_init__(self) -> None:
        for name in ("m11", "m22", "m33", "d_u", "d_v", "d_r", "d_uu", "d_vv", "d_rr"):
            _positive(name, getattr(self, name))


@dataclass(frozen=True, slots=True)
class ActuatorLimits:
    """Saturation of the commanded surge force and yaw moment. ``None`` means unlimited.

    The paper applies no limits (trap 13); a realistic profile for this hull is
    |τ_u| ≤ 450 kN and |τ_r| ≤ 1.5 MN·m.
    """

    tau_u_max: float | None = None  # [N]
    tau_r_max: float | None = None  # [N·m]

    def __post_init__(self) -> None:
        for name in ("tau_u_max", "tau_r_max"):
            value = getattr(self, name)
            if value is not None:
                _positive(name, value)

    def apply(self, tau: np.ndarray) -> np.ndarray:
        """Clip ``tau`` (shape (..., 2)) to the limits; returns a new array."""
        out = np.array(tau, dtype=float, copy=True)
        if self.tau_u_max is not None:
            np.clip(out[..., 0], -self.tau_u_max, self.tau_u_max, out=out[..., 0])
        if self.tau_r_max is not None:
            np.clip(out[..., 1], -self.tau_r_max, self.tau_r_max, out=out[..., 1])
        return out


@dataclass(frozen=True, slots=True)
class DisturbanceParams:
    """Bounded disturbances ξ of Eq. 1, expressed as accelerations (trap 5).

    The paper writes ξ_u = 0.2·m₁₁·rand, which is a *force*; divided by m₁₁ it is an acceleration
    of 0.2·rand m/s² (0.2·rand m/s² in sway, 0.1·rand rad/s² in yaw). ``rand`` is uniform on
    [0, 1): the mean is not zero, as the paper intends. ``symmetric = True`` draws on [−1, 1)
    instead.

    Each draw is **held for ``hold_s`` seconds of simulation time** (a zero-order-hold random
    process), so the disturbance does not depend on the integration step. Draws come from a
    generator seeded with (scenario seed, vessel id): every vessel has its own stream.
    """

    enabled: bool = True
    xi_u_max: float = 0.2  # [m/s²]
    xi_v_max: float = 0.2  # [m/s²]
    xi_r_max: float = 0.1  # [rad/s²]
    hold_s: float = 1.0  # [s]
    symmetric: bool = False

    def __post_init__(self) -> None:
        for name in ("xi_u_max", "xi_v_max", "xi_r_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise HullError(f"{name} must be a finite number >= 0, got {value!r}")
        _positive("hold_s", self.hold_s)

    @property
    def bounds(self) -> np.ndarray:
        return np.array([self.xi_u_max, self.xi_v_max, self.xi_r_max])


@dataclass(slots=True)
class HeldDisturbance:
    """Zero-order-hold uniform disturbance for a batch of vessels (ids fix the streams).

    ``value(t)`` returns the (n, 3) accelerations (ξ_u, ξ_v, ξ_r) in force at time ``t``; a draw
    covers the interval [k·hold, (k+1)·hold). Draws are made in order of k, so the sequence for
    one vessel is the same whether it is simulated alone or in a batch.
    """

    params: DisturbanceParams
    seed: int
    vessel_ids: tuple[int, ...]
    _rngs: list[np.random.Generator] = field(init=False, repr=False)
    _index: int = field(init=False, default=-1)
    _current: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rngs = [np.random.default_rng([int(self.seed) & 0xFFFFFFFF, int(i)]) for i in self.vessel_ids]
        self._current = np.zeros((len(self.vessel_ids), 3))

    def value(self, t: float) -> np.ndarray:
        if not self.params.enabled:
            return np.zeros((len(self.vessel_ids), 3))
        # A small tolerance so that t = k·hold computed as a float sum lands in slot k.
        k = math.floor(t / self.params.hold_s + 1e-9)
        if k < self._index:
            raise ValueError(f"disturbance time went backwards: slot {k} after slot {self._index}")
        while self._index < k:
            draws = np.array([rng.random(3) for rng in self._rngs]).reshape(-1, 3)
            if self.params.symmetric:
                draws = 2.0 * draws - 1.0
            self._current = draws * self.params.bounds
            self._index += 1
        return self._current


def hull_derivative(state: np.ndarray, tau: np.ndarray, xi: np.ndarray, hull: HullParams) -> np.ndarray:
    """Eq. 1 for a batch: ``state`` (n, 6), ``tau`` (n, 2) [N, N·m], ``xi`` (n, 3) [m/s², rad/s²]."""
    psi, u, v, r = state[:, PSI], state[:, U], state[:, V], state[:, R]
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty_like(state)
    out[:, X] = u * c - v * s
    out[:, Y] = u * s + v * c
    out[:, PSI] = r
    h = hull
    out[:, U] = (h.m22 / h.m11) * v * r - (h.d_u + h.d_uu * np.abs(u)) * u / h.m11 + tau[:, 0] / h.m11 + xi[:, 0]
    out[:, V] = -(h.m11 / h.m22) * u * r - (h.d_v + h.d_vv * np.abs(v)) * v / h.m22 + xi[:, 1]
    out[:, R] = ((h.m11 - h.m22) / h.m33) * u * v - (h.d_r + h.d_rr * np.abs(r)) * r / h.m33 + tau[:, 1] / h.m33 + xi[:, 2]
    return out


def rk4_step(state: np.ndarray, tau: np.ndarray, xi: np.ndarray, hull: HullParams, h: float) -> np.ndarray:
    """One classical Runge–Kutta step of length ``h`` with τ and ξ held over the step."""
    k1 = hull_derivative(state, tau, xi, hull)
    k2 = hull_derivative(state + 0.5 * h * k1, tau, xi, hull)
    k3 = hull_derivative(state + 0.5 * h * k2, tau, xi, hull)
    k4 = hull_derivative(state + h * k3, tau, xi, hull)
    return state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _derivative_one(x: list[float], tau_u: float, tau_r: float, xi: list[float], h: HullParams) -> list[float]:
    """Eq. 1 for one vessel in plain floats: the same operations in the same order as
    :func:`hull_derivative`, without numpy's per-call overhead (a plant process steps one hull)."""
    psi, u, v, r = x[2], x[3], x[4], x[5]
    c, s = math.cos(psi), math.sin(psi)
    return [
        u * c - v * s,
        u * s + v * c,
        r,
        (h.m22 / h.m11) * v * r - (h.d_u + h.d_uu * abs(u)) * u / h.m11 + tau_u / h.m11 + xi[0],
        -(h.m11 / h.m22) * u * r - (h.d_v + h.d_vv * abs(v)) * v / h.m22 + xi[1],
        ((h.m11 - h.m22) / h.m33) * u * v - (h.d_r + h.d_rr * abs(r)) * r / h.m33 + tau_r / h.m33 + xi[2],
    ]


def rk4_step_one(state: list[float], tau: tuple[float, float], xi: list[float], hull: HullParams, h: float) -> list[float]:
    """:func:`rk4_step` for a single vessel in plain floats (equal to it up to rounding of cos/sin)."""
    tu, tr = tau
    k1 = _derivative_one(state, tu, tr, xi, hull)
    k2 = _derivative_one([a + 0.5 * h * b for a, b in zip(state, k1)], tu, tr, xi, hull)
    k3 = _derivative_one([a + 0.5 * h * b for a, b in zip(state, k2)], tu, tr, xi, hull)
    k4 = _derivative_one([a + h * b for a, b in zip(state, k3)], tu, tr, xi, hull)
    return [a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(state, k1, k2, k3, k4)]


def dead_reckon(state: np.ndarray, dt: float) -> np.ndarray:
    """Advance a state's position and heading by ``dt`` at its current velocities (Eq. 1,
    kinematics only, held ν): how an agent brings a neighbour's older state up to now."""
    x, y, psi, u, v, r = (float(c) for c in state)
    out = np.array(state, dtype=float)
    out[X] = x + (u * math.cos(psi) - v * math.sin(psi)) * dt
    out[Y] = y + (u * math.sin(psi) + v * math.cos(psi)) * dt
    out[PSI] = psi + r * dt
    return out
