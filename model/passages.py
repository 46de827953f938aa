"""How wide the water is where a point lies: the narrowest chord of free water through it.

A passage (a channel, a gap between islets, a bridge span) is where the water across the way is
narrow. Across which way is a question of the route; the narrowest chord through a point does not
need one: between two banks it is the chord square to them, and in open water, or beside a single
coast, it is long. :func:`chord_widths` casts rays from each point in ``ANGLES`` directions round
half a turn, both ways, measures each to the first obstacle outline it meets (at most ``reach``),
and keeps the shortest chord. A point inside an obstacle lies in no water: 0.

Used by the scorecard (the passages a run went through, issue 31). Only numpy and the standard
library are imported.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .obstacles import Circle, Obstacle, Polygon, clearance

ANGLES = 18  # chord directions over half a turn (every 10°)
OUTER_SPREAD = 1.2  # a formation's outer hulls lie this far out against its RMS radius √(nσ) (Eq. 2)
CHUNK_POINTS = 2048  # points measured at once (bounded temporaries against a large outline)


def ray_lengths(points: np.ndarray, directions: np.ndarray, obstacles: Sequence[Obstacle], reach: float) -> np.ndarray:
    """(k, a) the distance from each point (k, 2) along each unit direction (a, 2) to the first
    obstacle outline, at most ``reach``."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    d = np.asarray(directions, dtype=float).reshape(-1, 2)
    out = np.full((p.shape[0], d.shape[0]), float(reach))
    for obs in obstacles:
        if isinstance(obs, Circle):
            rel = p[:, None, :] - np.array([obs.x, obs.y])[None, None, :]  # (k, 1, 2)
            b = rel[..., 0] * d[None, :, 0] + rel[..., 1] * d[None, :, 1]  # (k, a)
            c = rel[..., 0] ** 2 + rel[..., 1] ** 2 - obs.radius**2  # (k, 1)
            disc = b * b - c
            with np.errstate(invalid="ignore"):
                t = -b - np.sqrt(disc)
            hit = (disc >= 0.0) & (t >= 0.0)
            out = np.where(hit, np.minimum(out, t), out)
        elif isinstance(obs, Polygon):
            a_, e = obs._verts, obs._next - obs._verts  # (m, 2) each edge a → a + e
            ap = a_[None, :, :] - p[:, None, :]  # (k, m, 2)
            for j in range(d.shape[0]):
                n = d[j]
                den = n[0] * e[:, 1] - n[1] * e[:, 0]  # cross(n, e) (m,)
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (ap[..., 0] * e[None, :, 1] - ap[..., 1] * e[None, :, 0]) / den  # along the ray
                    u = (ap[..., 0] * n[1] - ap[..., 1] * n[0]) / den  # along the edge
                hit = (den != 0.0) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
                out[:, j] = np.minimum(out[:, j], np.min(np.where(hit, t, np.inf), axis=1, initial=np.inf))
        else:  # pragma: no cover - the Obstacle union is closed
            raise TypeError(f"unknown obstacle {obs!r}")
    return out


def chord_widths(points: np.ndarray, obstacles: Sequence[Obstacle], reach: float = 200.0, angles: int = ANGLES) -> np.ndarray:
    """(k,) the narrowest chord of free water through each point (k, 2) [m], each half at most
    ``reach`` (so at most 2·reach); 0 for a point inside an obstacle."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.full(p.shape[0], 2.0 * float(reach))
    if not len(obstacles) or not p.shape[0]:
        return out
    th = math.pi * np.arange(angles) / angles
    dirs = np.stack([np.cos(th), np.sin(th)], axis=1)
    both = np.concatenate([dirs, -dirs])
    for i in range(0, p.shape[0], CHUNK_POINTS):
        q = p[i : i + CHUNK_POINTS]
        r = ray_lengths(q, both, obstacles, reach)
        width = (r[:, :angles] + r[:, angles:]).min(axis=1)
        inside = np.zeros(q.shape[0], dtype=bool)
        for obs in obstacles:
            inside |= clearance(obs, q) < 0.0
        out[i : i + CHUNK_POINTS] = np.where(inside, 0.0, width)
    return out


def banks_r_o(points: np.ndarray, obstacles: Sequence[Obstacle], widths: np.ndarray) -> np.ndarray:
    """(k,) the largest r_o of the obstacles that bound the water at each point: those whose
    outline lies within the point's chord width (:func:`chord_widths`) of it; 0 where none does
    (open water). A far islet's wide band does not narrow a channel elsewhere."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    w = np.asarray(widths, dtype=float).reshape(-1)
    out = np.zeros(p.shape[0])
    for obs in obstacles:
        near = clearance(obs, p) <= w
        out = np.where(near, np.maximum(out, obs.r_o), out)
    return out
