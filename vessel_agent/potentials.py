"""Artificial potentials of Section 3.2: the pair ring (Eqs. 7–8) and the obstacle ring (Eqs. 9–13).

Both rings have the form Φ = (min(0, (d² − R²)/(d² − r²)))² on r < d < R, whose gradient with
respect to the vessel position is 4(R² − r²)(d² − R²)/(d² − r²)³ · (P − O) (Eq. 8, Eq. 13), with O
the other vessel or the nearest outline point. The coefficient is negative in the ring, so −∇Φ
pushes away.

Trap 6: Φ is zero for d ≤ r, so a vessel that has stepped inside the minimum distance in discrete
time would feel nothing. We clamp the distance to r + 1 % of (R − r), keep repelling at that
value, and flag the event so the scorecard counts it.
"""

from __future__ import annotations

import numpy as np

CLAMP_FRACTION = 0.01


def ring_value(d: np.ndarray, R: float, r: float) -> np.ndarray:
    """Φ of Eq. 7/9 for distances ``d`` (zero outside r < d < R)."""
    d2 = d * d
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = (d2 - R * R) / (d2 - r * r)
    return np.where((d > r) & (d < R), ratio * ratio, 0.0)


def ring_coefficient(d: np.ndarray, R: float, r: float, *, clamp: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(|∇Φ| signed, clamped): ∇Φ = value · unit(P − O) at the clamped distance d_c.

    The value is 4(R² − r²)(d_c² − R²)/(d_c² − r²)³ · d_c, negative inside the ring and zero for
    d ≥ R; ``clamped`` flags d ≤ r + δ (trap 6).
    """
    active = d < R
    if clamp:
        d_c = np.where(active, np.maximum(d, r + CLAMP_FRACTION * (R - r)), R)
    else:  # as printed: the raw distance in the ring, nothing at all for d ≤ r
        active = active & (d > r)
        d_c = np.where(active, d, R)
    d2 = d_c * d_c
    coef = 4.0 * (R * R - r * r) * (d2 - R * R) / (d2 - r * r) ** 3
    return np.where(active, coef, 0.0) * d_c, (d <= r + CLAMP_FRACTION * (R - r))


def ring_gradient_along(
    d: np.ndarray, unit: np.ndarray, R: float, r: float, *, clamp: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """∇Φ (k, 2) given distances (k,) and the unit vectors (k, 2) from O to P; and the clamp flags."""
    mag, clamped = ring_coefficient(d, R, r, clamp=clamp)
    return mag[:, None] * unit, clamped


def pair_gradient(
    positions: np.ndarray,
    own: np.ndarray,
    R_r: float,
    r_r: float,
    *,
    exact: bool,
    clamp: bool = True,
    velocities: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """∂(Σ_j Φ_rj)/∂P_i for each own vessel i (m, 2), and the number of clamped pairs per vessel.

    ``exact = False`` is the per-pair expression of Eq. 8 (the paper's force on vessel i);
    ``exact = True`` is the true gradient of Eq. 14's double sum, which counts each pair twice
    (Φ_rji = Φ_rij) and so is exactly twice as large (trap 7).

    With ``velocities`` (n, 2, earth frame) each pair's term carries the damping factor the paper
    gives obstacles (Eqs. 10–11), bounded below by 1: 1 + (2/π)·atan(max(0, −ḋ_ij)), where ḋ_ij
    is the rate of change of the pair's distance. Not in the paper (trap 18: a hull closing at
    several m/s needs the warning earlier than the static ring gives it).
    """
    p_own = positions[own]  # (m, 2)
    diff = p_own[:, None, :] - positions[None, :, :]  # (m, n, 2)
    d = np.hypot(diff[..., 0], diff[..., 1])
    self_mask = own[:, None] == np.arange(positions.shape[0])[None, :]
    d = np.where(self_mask, np.inf, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where((d > 0)[..., None] & np.isfinite(d)[..., None], diff / d[..., None], 0.0)
    mag, clamped = ring_coefficient(d, R_r, r_r, clamp=clamp)
    mag = np.where(np.isfinite(d), mag, 0.0)
    if velocities is not None:
        rel_v = velocities[own][:, None, :] - velocities[None, :, :]
        closing = np.maximum(0.0, -np.einsum("mnj,mnj->mn", unit, rel_v))
        mag = mag * (1.0 + (2.0 / np.pi) * np.arctan(closing))
    grad = np.einsum("mn,mnj->mj", mag, unit)
    if exact:
        grad = 2.0 * grad
    return grad, np.count_nonzero(clamped & ~self_mask, axis=1)


def pair_potential(positions: np.ndarray, R_r: float, r_r: float) -> float:
    """Σ_j Φ_rj of Eq. 14 (every unordered pair counted twice), for finite-difference checks."""
    diff = positions[:, None, :] - positions[None, :, :]
    d = np.hypot(diff[..., 0], diff[..., 1])
    np.fill_diagonal(d, np.inf)
    return float(np.sum(ring_value(d, R_r, r_r)))
