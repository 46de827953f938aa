"""Gains, safe distances and law options of the agent core (frozen, validated on construction).

Every place where the paper cannot be followed literally (``shared/notes/paper-traps.md``) is a
field of :class:`LawOptions`; the presets name three consistent sets:

``literal``    the equations as printed (Eq. 5 gradient, Eq. 13 without damping factor, Eq. 17
               through J_sᵀ, Eq. 42 on the resultant speed without feed-forward, arctan sideslip,
               no repulsion at all inside r).
``corrected``  the printed law with its mathematical slips fixed (exact ∇σ, damping factor in the
               obstacle gradient, signed surge target, atan2 sideslip) but still Eq. 17's J_sᵀ.
``default``    ``corrected`` plus J_s⁺ feedback (trap 4), V̇ feed-forward (trap 11), surge
               reduction on large heading error and closing-speed damping of the pair repulsion
               (trap 18): the law that reproduces the paper's reported behaviour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Literal

SigmaGradient = Literal["exact", "paper"]
Feedback = Literal["pinv", "transpose"]
ObstacleDamping = Literal["one_plus", "eq10", "eq13"]
PairGradient = Literal["per_pair", "exact"]
Sideslip = Literal["atan2", "atan", "none"]
SurgeTarget = Literal["signed", "resultant"]
InsideRing = Literal["clamp", "zero"]

_CHOICES: dict[str, tuple[str, ...]] = {
    "sigma_gradient": ("exact", "paper"),
    "feedback": ("pinv", "transpose"),
    "obstacle_damping": ("one_plus", "eq10", "eq13"),
    "pair_gradient": ("per_pair", "exact"),
    "sideslip": ("atan2", "atan", "none"),
    "surge_target": ("signed", "resultant"),
    "inside_ring": ("clamp", "zero"),
}


class ParamError(ValueError):
    """An invalid gain, distance or option; the message names the field."""


def _check_positive(obj: object, names: tuple[str, ...], *, allow_zero: bool = False) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ParamError(f"{name} must be a finite number, got {value!r}")
        if value < 0 or (value == 0 and not allow_zero):
            raise ParamError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")


@dataclass(frozen=True, slots=True)
class Gains:
    """Control parameters of Section 4 (defaults: Simulation 1)."""

    k1: float = 10.0  # obstacle potential weight (Eq. 14)
    k2: float = 5.0  # pair potential weight (Eq. 14)
    k3: float = 1.0  # potential weight in V₁ (Eq. 15)
    k4: float = 20.0  # yaw sliding gain (Eq. 31)
    k5: float = 20.0  # surge sliding gain (Eq. 42)
    kappa: float = 0.5  # boundary-layer thickness κ (Eq. 33)
    zeta: float = 1.0  # heading filter damping ζ (Eq. 22)
    omega: float = 5.0  # heading filter natural frequency ω [rad/s] (Eq. 22)
    lambda1: float = 20.0  # sliding-surface slope λ₁ [1/s] (Eq. 25)
    k11: float = 0.5  # K₁ = diag(k11, k22, k33) (Eq. 15)
    k22: float = 0.5
    k33: float = 0.5
    xi_r_max: float = 0.1  # yaw disturbance bound the controller assumes [rad/s²] (Eq. 31)
    v_max: float = 12.0  # saturation of ‖Ṗ_id‖ [m/s] (trap 12; not in the paper)
    sigma_floor: float = 0.5  # σ floor for J_s⁺ [m²] (trap 2; not in the paper)
    speed_ff_tau_s: float = 0.2  # time constant of the V̇_id derivative filter [s] (trap 11)
    hold_speed: float = 0.05  # below this ‖Ṗ_id‖ the desired heading is held [m/s] (trap 10)

    def __post_init__(self) -> None:
        _check_positive(
            self,
            ("k4", "k5", "kappa", "zeta", "omega", "lambda1", "v_max", "sigma_floor", "speed_ff_tau_s", "hold_speed"),
        )
        _check_positive(self, ("k1", "k2", "k3", "k11", "k22", "k33", "xi_r_max"), allow_zero=True)


@dataclass(frozen=True, slots=True)
class SafeDistances:
    """Maximum and minimum safe distance between vessels, R_r > r_r > 0 [m] (Eq. 7)."""

    R_r: float = 6.0
    r_r: float = 3.0

    def __post_init__(self) -> None:
        _check_positive(self, ("R_r", "r_r"))
        if self.r_r >= self.R_r:
            raise ParamError(f"r_r must be < R_r, got r_r={self.r_r!r} and R_r={self.R_r!r}")


@dataclass(frozen=True, slots=True)
class LawOptions:
    """Resolutions of the paper's traps (see the module docstring and ``docs/reproduction.md``)."""

    sigma_gradient: SigmaGradient = "exact"  # trap 1
    feedback: Feedback = "pinv"  # trap 4
    obstacle_damping: ObstacleDamping = "one_plus"  # trap 8
    pair_gradient: PairGradient = "per_pair"  # trap 7
    sideslip: Sideslip = "atan2"  # trap 10
    surge_target: SurgeTarget = "signed"  # trap 17
    speed_feedforward: bool = True  # trap 11
    heading_speed_reduction: bool = True  # trap 18
    inside_ring: InsideRing = "clamp"  # trap 6: repel at r + δ inside r, or Φ = 0 as printed
    pair_damping: bool = True  # trap 18: the Eq. 10–11 closing-speed factor on pair repulsion too

    def __post_init__(self) -> None:
        for name, allowed in _CHOICES.items():
            value = getattr(self, name)
            if value not in allowed:
                raise ParamError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")
        for name in ("speed_feedforward", "heading_speed_reduction", "pair_damping"):
            if not isinstance(getattr(self, name), bool):
                raise ParamError(f"{name} must be true or false, got {getattr(self, name)!r}")

    @classmethod
    def preset(cls, name: str) -> "LawOptions":
        try:
            return PRESETS[name]
        except KeyError:
            raise ParamError(f"law preset must be one of {', '.join(PRESETS)}; got {name!r}") from None

    def with_overrides(self, **overrides: object) -> "LawOptions":
        known = {f.name for f in fields(self)}
        for key in overrides:
            if key not in known:
                raise ParamError(f"unknown law option {key!r}")
        return replace(self, **overrides)  # type: ignore[arg-type]


PRESETS: dict[str, LawOptions] = {
    "default": LawOptions(),
    "corrected": LawOptions(
        feedback="transpose",
        obstacle_damping="eq10",
        speed_feedforward=False,
        heading_speed_reduction=False,
        pair_damping=False,
    ),
    "literal": LawOptions(
        sigma_gradient="paper",
        feedback="transpose",
        obstacle_damping="eq13",
        pair_gradient="per_pair",
        sideslip="atan",
        surge_target="resultant",
        speed_feedforward=False,
        heading_speed_reduction=False,
        inside_ring="zero",
        pair_damping=False,
    ),
}
