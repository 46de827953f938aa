"""Static obstacles: circles and polygons, with the distance to their outline (Eq. 12).

A polygon's distance is either ``exact`` (to its segments, the default: trap 9) or
``discretised`` (to points spaced along the outline, Eq. 12 as the paper does it). A circle's
distance is measured from its outline (its ``radius``; 0 makes it the point obstacle of Eq. 9).
Distances are signed: negative inside the obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

DistanceMode = Literal["exact", "discretised"]


CHUNK_CELLS = 200_000  # points × edges taken at once by a polygon's distances (about 10 MB per temporary)


class ObstacleError(ValueError):
    """An invalid obstacle definition."""


def _finite_positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        raise ObstacleError(f"{name} must be a finite number {'>= 0' if allow_zero else '> 0'}, got {value!r}")


def _check_band(R_o: float, r_o: float) -> None:
    _finite_positive("R_o", R_o)
    _finite_positive("r_o", r_o)
    if r_o >= R_o:
        raise ObstacleError(f"r_o must be < R_o, got r_o={r_o!r} and R_o={R_o!r}")


@dataclass(frozen=True, slots=True)
class Circle:
    """A round obstacle: centre (x, y) [m], outline ``radius`` [m], safe band R_o > r_o [m]."""

    id: str
    x: float
    y: float
    radius: float
    R_o: float
    r_o: float

    def __post_init__(self) -> None:
        for name in ("x", "y"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ObstacleError(f"{name} must be a finite number, got {v!r}")
        _finite_positive("radius", self.radius, allow_zero=True)
        _check_band(self.R_o, self.r_o)

    @property
    def bbox(self) -> tuple[float, float, float, float]:
        return (self.x - self.radius, self.y - self.radius, self.x + self.radius, self.y + self.radius)

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance to the outline (k,) and the outward unit normal (k, 2) at the nearest point."""
        rel = points - np.array([self.x, self.y])
        dist_c = np.hypot(rel[:, 0], rel[:, 1])
        safe = np.where(dist_c > 1e-12, dist_c, 1.0)
        normal = np.where(dist_c[:, None] > 1e-12, rel / safe[:, None], np.array([1.0, 0.0]))
        return dist_c - self.radius, normal


def _segments_nearest(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (k,) from each point to the nearest of the segments a→b (m, 2), and that nearest point."""
    ab = b - a  # (m, 2)
    ab2 = np.einsum("ij,ij->i", ab, ab)
    ap = points[:, None, :] - a[None, :, :]  # (k, m, 2)
    t = np.clip(np.einsum("kmj,mj->km", ap, ab) / np.where(ab2 > 0, ab2, 1.0), 0.0, 1.0)
    foot = a[None, :, :] + t[..., None] * ab[None, :, :]
    diff = points[:, None, :] - foot
    d2 = np.einsum("kmj,kmj->km", diff, diff)
    j = np.argmin(d2, axis=1)
    rows = np.arange(points.shape[0])
    return np.sqrt(d2[rows, j]), foot[rows, j]


def _inside(points: np.ndarray, verts: np.ndarray, nxt: np.ndarray | None = None) -> np.ndarray:
    """Even-odd point-in-polygon test for (k, 2) points (``nxt``: the vertices rolled by one)."""
    if nxt is None:
        nxt = np.roll(verts, -1, axis=0)
    x, y = points[:, 0:1], points[:, 1:2]
    xa, ya = verts[:, 0][None, :], verts[:, 1][None, :]
    xb, yb = nxt[:, 0][None, :], nxt[:, 1][None, :]
    crosses = (ya > y) != (yb > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = xa + (y - ya) * (xb - xa) / (yb - ya)
    return np.count_nonzero(crosses & (x < x_at), axis=1) % 2 == 1


def _segments_intersect(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> bool:
    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


MAX_POLYGON_VERTICES = 2000  # the simplicity check is O(m²)
MAX_OUTLINE_POINTS = 200_000  # a polygon's discretised outline (spacing_m): bounded memory and cost


def polygon_problem(verts: np.ndarray) -> str | None:
    """Why ``verts`` is not a simple polygon, or ``None`` if it is."""
    if verts.ndim != 2 or verts.shape[1] != 2:
        return f"expected a list of [x, y] points, got shape {verts.shape}"
    if verts.shape[0] < 3:
        return f"a polygon needs at least 3 points, got {verts.shape[0]}"
    if not np.all(np.isfinite(verts)):
        return "polygon points must be finite"
    m = verts.shape[0]
    if m > MAX_POLYGON_VERTICES:
        return f"a polygon has at most {MAX_POLYGON_VERTICES} points, got {m}"
    nxt = np.roll(verts, -1, axis=0)
    for i in range(m):
        if np.allclose(verts[i], nxt[i]):
            return f"points {i} and {(i + 1) % m} coincide"
    # Every pair of non-adjacent edges, one row of pairs at a time (vectorised: O(m²) work,
    # O(m) Python steps): the same orientation products as _segments_intersect.
    for i in range(m - 2):
        j = np.arange(i + 2, m if i > 0 else m - 1)
        if j.size == 0:
            continue
        p1, p2, q1, q2 = verts[i], nxt[i], verts[j], nxt[j]
        d1 = (q2[:, 0] - q1[:, 0]) * (p1[1] - q1[:, 1]) - (q2[:, 1] - q1[:, 1]) * (p1[0] - q1[:, 0])
        d2 = (q2[:, 0] - q1[:, 0]) * (p2[1] - q1[:, 1]) - (q2[:, 1] - q1[:, 1]) * (p2[0] - q1[:, 0])
        d3 = (p2[0] - p1[0]) * (q1[:, 1] - p1[1]) - (p2[1] - p1[1]) * (q1[:, 0] - p1[0])
        d4 = (p2[0] - p1[0]) * (q2[:, 1] - p1[1]) - (p2[1] - p1[1]) * (q2[:, 0] - p1[0])
        hit = (d1 * d2 < 0) & (d3 * d4 < 0)
        if hit.any():
            return f"edges {i} and {int(j[np.argmax(hit)])} intersect (the polygon is self-intersecting)"
    area = 0.5 * float(np.sum(verts[:, 0] * np.roll(verts[:, 1], -1) - np.roll(verts[:, 0], -1) * verts[:, 1]))
    if abs(area) < 1e-9:
        return "polygon has zero area"
    return None


@dataclass(frozen=True, slots=True)
class Polygon:
    """An irregular obstacle outline (a simple polygon, either orientation) with its safe band."""

    id: str
    vertices: tuple[tuple[float, float], ...]
    R_o: float
    r_o: float
    distance: DistanceMode = "exact"
    spacing_m: float = 0.5  # outline point spacing for ``discretised`` (trap 9: well below r_o)
    # False only for outlines that are simple by construction (a contact's hull rectangle, built
    # every tick): the simplicity check is O(k²) and most of the cost of a small polygon.
    checked: bool = field(default=True, repr=False, compare=False)
    _verts: np.ndarray = field(init=False, repr=False, compare=False)
    _next: np.ndarray = field(init=False, repr=False, compare=False)
    _samples: np.ndarray | None = field(init=False, repr=False, compare=False, default=None)
    _chunks: EdgeChunks | None = field(init=False, repr=False, compare=False, default=None)
    _bbox: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)
    _lengths: np.ndarray | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        verts = np.array(self.vertices, dtype=float)
        problem = polygon_problem(verts) if self.checked else None
        if problem:
            raise ObstacleError(problem)
        _check_band(self.R_o, self.r_o)
        if self.distance not in ("exact", "discretised"):
            raise ObstacleError(f"distance must be 'exact' or 'discretised', got {self.distance!r}")
        _finite_positive("spacing_m", self.spacing_m)
        nxt = np.roll(verts, -1, axis=0)
        lengths = np.hypot(*(nxt - verts).T)
        with np.errstate(over="ignore"):  # a tiny spacing overflows to inf: rejected just below
            count = float(np.sum(np.maximum(1.0, np.ceil(lengths / self.spacing_m))))
        if not count <= MAX_OUTLINE_POINTS:
            raise ObstacleError(
                f"spacing_m = {self.spacing_m:g} m gives {count:.3g} outline points on a "
                f"{float(lengths.sum()):.6g} m outline (at most {MAX_OUTLINE_POINTS})"
            )
        object.__setattr__(self, "_verts", verts)
        object.__setattr__(self, "_next", nxt)
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        object.__setattr__(self, "_bbox", (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))
        object.__setattr__(self, "_lengths", lengths)

    @classmethod
    def trusted(cls, id: str, corners: np.ndarray, *, R_o: float, r_o: float) -> "Polygon":
        """An exact outline that is simple by construction from finite numbers (a contact's hull
        rectangle, built every tick for every ship in view), made without the dataclass's checks
        but the band's: the same polygon as ``Polygon(id, corners, R_o=R_o, r_o=r_o,
        checked=False)`` at a fraction of its cost. ``corners`` (k, 2) float, not copied."""
        _check_band(R_o, r_o)
        out = object.__new__(cls)
        vertices = tuple(map(tuple, corners.tolist()))
        xs, ys = [p[0] for p in vertices], [p[1] for p in vertices]
        for name, value in (
            ("id", id),
            ("vertices", vertices),
            ("R_o", R_o),
            ("r_o", r_o),
            ("distance", "exact"),
            ("spacing_m", 0.5),
            ("checked", False),
            ("_verts", corners),
            ("_next", np.concatenate([corners[1:], corners[:1]])),  # np.roll(corners, -1, axis=0)
            ("_samples", None),
            ("_chunks", None),
            ("_bbox", (min(xs), min(ys), max(xs), max(ys))),
            ("_lengths", None),
        ):
            object.__setattr__(out, name, value)
        return out

    @property
    def bbox(self) -> tuple[float, float, float, float]:
        return self._bbox

    @property
    def outline_points(self) -> np.ndarray:
        """The Eq. 12 discretisation of the outline (l, 2), built on first use (a contact's hull,
        rebuilt every tick, never needs it)."""
        if self._samples is None:
            samples = []
            lengths = np.hypot(*(self._next - self._verts).T) if self._lengths is None else self._lengths
            for a, b, length in zip(self._verts, self._next, lengths):
                k = max(1, math.ceil(float(length) / self.spacing_m))
                t = np.arange(k)[:, None] / k
                samples.append(a + t * (b - a))
            object.__setattr__(self, "_samples", np.vstack(samples))
        return self._samples  # type: ignore[return-value]

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        outline = self.outline_points if self.distance == "discretised" else self._verts
        block = max(1, CHUNK_CELLS // max(len(self._verts), len(outline), 1))
        if len(points) > block:
            # Points × edges at a time, in blocks: scoring a long run against a large polygon once
            # took 1.2 GB for 10 000 points (issue 28); the answer is the same.
            parts = [self._nearest(points[i : i + block]) for i in range(0, len(points), block)]
            return np.concatenate([d for d, _ in parts]), np.concatenate([n for _, n in parts])
        return self._nearest(points)

    def _nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        verts = self._verts
        if self.distance == "exact":
            dist, foot = _segments_nearest(points, verts, self._next)
        else:  # Eq. 12: nearest of the discretised outline points
            samples = self.outline_points
            diff = points[:, None, :] - samples[None, :, :]
            d2 = np.einsum("kmj,kmj->km", diff, diff)
            j = np.argmin(d2, axis=1)
            dist, foot = np.sqrt(d2[np.arange(len(points)), j]), samples[j]
        inside = _inside(points, verts, self._next)
        rel = points - foot
        safe = np.where(dist > 1e-12, dist, 1.0)
        normal = np.where(dist[:, None] > 1e-12, rel / safe[:, None], 0.0)
        normal = np.where(inside[:, None], -normal, normal)
        return np.where(inside, -dist, dist), normal

    def exact_clearance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the true outline, whatever ``distance`` mode the law uses.

        A large outline is measured through its edge chunks (``EdgeChunks``): the answer is the
        brute-force one, and the cost follows the edges near each point, not the outline's size."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(self._verts) > 2 * EDGE_CHUNK:
            return self.chunks.clearance(points)
        block = max(1, CHUNK_CELLS // max(len(self._verts), 1))
        out = np.empty(len(points))
        for i in range(0, len(points), block):
            p = points[i : i + block]
            dist, _ = _segments_nearest(p, self._verts, self._next)
            out[i : i + block] = np.where(_inside(p, self._verts, self._next), -dist, dist)
        return out

    @property
    def chunks(self) -> EdgeChunks:
        """The outline's edges in runs of ``EDGE_CHUNK`` with their bounding boxes (built once)."""
        if self._chunks is None:
            object.__setattr__(self, "_chunks", EdgeChunks(self._verts, self._next))
        return self._chunks  # type: ignore[return-value]


EDGE_CHUNK = 32  # edges per leaf of a large outline's index (``EdgeChunks``)
EDGE_FANOUT = 8  # nodes per node above the leaves


def box_distance(boxes: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k, c) distance from each point (k, 2) to each box (c, 4: x0, y0, x1, y1); 0 inside a box."""
    q = points[:, None, :]
    dx = np.maximum(np.maximum(boxes[None, :, 0] - q[..., 0], q[..., 0] - boxes[None, :, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[None, :, 1] - q[..., 1], q[..., 1] - boxes[None, :, 3]), 0.0)
    return np.sqrt(dx * dx + dy * dy)


class EdgeChunks:
    """A polygon's edges cut into runs of ``EDGE_CHUNK`` (the leaves), each with its bounding box,
    and the leaves grouped ``EDGE_FANOUT`` at a time into a tree of boxes, up to a root level of
    at most ``EDGE_FANOUT`` nodes: a bounding-volume tree in the outline's own order.

    A point descends only into the nodes whose box is no farther than the nearest outline point
    found so far (the first vertex of every node it meets is one), and is measured exactly against
    the leaf whose box is nearest, then against the leaves still no farther than that answer. Its
    ray for the even-odd test meets only the nodes whose box spans its y to its right. Distances and
    signs are those of the brute-force rule (the same arithmetic per point and edge); the cost
    follows the edges near each point, not the outline's size."""

    def __init__(self, verts: np.ndarray, nxt: np.ndarray) -> None:
        m = len(verts)
        c = -(-m // EDGE_CHUNK)
        pad = c * EDGE_CHUNK - m
        # The last chunk is padded with zero-length edges at the outline's first vertex: a point of
        # the outline for the distance, and never a crossing for the even-odd test.
        a = np.vstack([verts, np.repeat(verts[:1], pad, axis=0)]).reshape(c, EDGE_CHUNK, 2)
        b = np.vstack([nxt, np.repeat(verts[:1], pad, axis=0)]).reshape(c, EDGE_CHUNK, 2)
        self.a, self.b = a, b
        boxes = np.concatenate([np.minimum(a, b).min(axis=1), np.maximum(a, b).max(axis=1)], axis=1)
        firsts = a[:, 0, :]
        # levels[0] are the leaves; levels[-1] the root level. Node j of level L+1 holds nodes
        # j·F … j·F+F-1 of level L.
        self.levels: list[tuple[np.ndarray, np.ndarray]] = [(boxes, firsts)]
        while len(boxes) > EDGE_FANOUT:
            cuts = np.arange(0, len(boxes), EDGE_FANOUT)
            boxes = np.stack([np.minimum.reduceat(boxes[:, 0], cuts), np.minimum.reduceat(boxes[:, 1], cuts),
                              np.maximum.reduceat(boxes[:, 2], cuts), np.maximum.reduceat(boxes[:, 3], cuts)], axis=1)  # fmt: skip
            firsts = firsts[cuts]
            self.levels.append((boxes, firsts))
        root = self.levels[-1][0]
        self.bbox = np.array([[root[:, 0].min(), root[:, 1].min(), root[:, 2].max(), root[:, 3].max()]])

    def _dist(self, points: np.ndarray, chunk: np.ndarray) -> np.ndarray:
        """(k,) distance from point i to the edges of chunk[i] (as ``_segments_nearest``)."""
        a, b = self.a[chunk], self.b[chunk]  # (k, E, 2)
        ab = b - a
        ab2 = np.einsum("kmj,kmj->km", ab, ab)
        ap = points[:, None, :] - a
        t = np.clip(np.einsum("kmj,kmj->km", ap, ab) / np.where(ab2 > 0, ab2, 1.0), 0.0, 1.0)
        diff = points[:, None, :] - (a + t[..., None] * ab)
        return np.sqrt(np.einsum("kmj,kmj->km", diff, diff).min(axis=1))

    def _crossings(self, points: np.ndarray, chunk: np.ndarray) -> np.ndarray:
        """(k,) how many edges of chunk[i] the ray from point i towards +x crosses (as ``_inside``)."""
        a, b = self.a[chunk], self.b[chunk]
        x, y = points[:, 0:1], points[:, 1:2]
        crosses = (a[..., 1] > y) != (b[..., 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = a[..., 0] + (y - a[..., 1]) * (b[..., 0] - a[..., 0]) / (b[..., 1] - a[..., 1])
        return np.count_nonzero(crosses & (x < x_at), axis=1)

    def _children(self, level: int, rows: np.ndarray, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The (point, node) pairs of level ``level - 1`` under the given pairs of ``level``."""
        below = len(self.levels[level - 1][0])
        start = nodes * EDGE_FANOUT
        count = np.minimum(EDGE_FANOUT, below - start)
        rows = np.repeat(rows, count)
        offset = np.arange(len(rows)) - np.repeat(np.cumsum(count) - count, count)
        return rows, np.repeat(start, count) + offset

    def _roots(self, k: int) -> tuple[int, np.ndarray, np.ndarray]:
        """(the root level, and the (point, node) pairs of k points with every root node)."""
        top = len(self.levels) - 1
        n_root = len(self.levels[top][0])
        return top, np.repeat(np.arange(k), n_root), np.tile(np.arange(n_root), k)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (k,) from each point to the outline: negative inside."""
        block = max(1, CHUNK_CELLS // (EDGE_FANOUT * EDGE_CHUNK))
        out = np.empty(len(points))
        for i in range(0, len(points), block):
            out[i : i + block] = self._clearance(points[i : i + block])
        return out

    def _clearance(self, p: np.ndarray) -> np.ndarray:
        dist = self._distance(p)
        inside = np.zeros(len(p), dtype=bool)
        in_box = np.nonzero(box_distance(self.bbox, p)[:, 0] == 0.0)[0]
        if in_box.size:
            inside[in_box] = self._crossing_count(p[in_box]) % 2 == 1
        return np.where(inside, -dist, dist)

    def _distance(self, p: np.ndarray) -> np.ndarray:
        top, rows, nodes = self._roots(len(p))
        ub = np.full(len(p), np.inf)
        for level in range(top, -1, -1):
            boxes, firsts = self.levels[level]
            np.minimum.at(ub, rows, np.hypot(*(p[rows] - firsts[nodes]).T))  # a point of the outline
            # (a box's distance may round above the distance it bounds: a relative margin)
            lb = _pair_box_distance(boxes[nodes], p[rows])
            keep = lb <= ub[rows] * (1.0 + 1e-9) + 1e-9
            rows, nodes, lb = rows[keep], nodes[keep], lb[keep]
            if level:
                rows, nodes = self._children(level, rows, nodes)
        # The leaves: first the nearest box of each point, then the others still in reach.
        order = np.lexsort((lb, rows))
        rows, nodes, lb = rows[order], nodes[order], lb[order]
        head = np.r_[True, rows[1:] != rows[:-1]]
        best = np.full(len(p), np.inf)
        best[rows[head]] = self._dist(p[rows[head]], nodes[head])
        rest = ~head & (lb <= best[rows] * (1.0 + 1e-9) + 1e-9)
        if rest.any():
            np.minimum.at(best, rows[rest], self._dist(p[rows[rest]], nodes[rest]))
        return best

    def _crossing_count(self, q: np.ndarray) -> np.ndarray:
        top, rows, nodes = self._roots(len(q))
        for level in range(top, -1, -1):
            bx = self.levels[level][0][nodes]
            y, x = q[rows, 1], q[rows, 0]
            meets = (bx[:, 1] <= y) & (y <= bx[:, 3]) & (x <= bx[:, 2])
            rows, nodes = rows[meets], nodes[meets]
            if level:
                rows, nodes = self._children(level, rows, nodes)
        count = np.zeros(len(q), dtype=np.int64)
        if rows.size:
            np.add.at(count, rows, self._crossings(q[rows], nodes))
        return count


def _pair_box_distance(boxes: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k,) distance from point i (k, 2) to box i (k, 4); 0 inside its box."""
    dx = np.maximum(np.maximum(boxes[:, 0] - points[:, 0], points[:, 0] - boxes[:, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 1] - points[:, 1], points[:, 1] - boxes[:, 3]), 0.0)
    return np.sqrt(dx * dx + dy * dy)


Obstacle = Circle | Polygon


def clearance(obstacle: Obstacle, points: np.ndarray) -> np.ndarray:
    """Signed distance from each point to the obstacle's true outline [m] (for the scorecard)."""
    if isinstance(obstacle, Polygon):
        return obstacle.exact_clearance(points)
    return obstacle.nearest(points)[0]


def faces_within(
    obstacle: Obstacle, points: np.ndarray, reach: float, nearest: tuple[np.ndarray, np.ndarray] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The faces of the obstacle nearer than ``reach`` to each of k points: distances (k, f),
    outward unit normals (k, f, 2) and which of the f slots are faces within reach (k, f).

    For a polygon, a slot per edge: the nearest point of each edge (so that a barrier sees a
    concave corner's other edge before it becomes the nearest); for a circle, its outline. A
    point inside the obstacle gets the single nearest face, with a negative distance, in slot 0.
    ``nearest``: the obstacle's :meth:`nearest` of the points, if the caller has it. Elementwise:
    a point's faces do not depend on the other points.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    d0, n0 = obstacle.nearest(p) if nearest is None else nearest
    if isinstance(obstacle, Circle):
        return d0[:, None], n0[:, None, :], (d0 < reach)[:, None]
    a, b = obstacle._verts, obstacle._next
    abx, aby = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    ab2 = abx * abx + aby * aby
    px, py = p[:, 0:1], p[:, 1:2]
    t = np.clip(((px - a[:, 0]) * abx + (py - a[:, 1]) * aby) / np.where(ab2 > 0, ab2, 1.0), 0.0, 1.0)
    rx = px - (a[:, 0] + t * abx)
    ry = py - (a[:, 1] + t * aby)
    return _faces_in_reach(rx, ry, reach, d0, n0)


def _faces_in_reach(
    rx: np.ndarray, ry: np.ndarray, reach: np.ndarray | float, d0: np.ndarray, n0: np.ndarray, edges: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The faces of :func:`faces_within` from each edge's offset (rx, ry) (..., e) from the point
    to its nearest point on the edge: distances, outward normals and which are within ``reach``
    (and among ``edges``); a point inside (d0 ≤ 0) gets its nearest face (d0, n0) in slot 0 alone."""
    d = np.hypot(rx, ry)
    keep = (d < reach) & (d > 1e-12)
    if edges is not None:
        keep &= edges
    with np.errstate(divide="ignore", invalid="ignore"):
        normal = np.stack([rx / d, ry / d], axis=-1)
    inside = d0 <= 0.0
    if inside.any():
        d[inside, 0], normal[inside, 0] = d0[inside], n0[inside]
        keep[inside] = False
        keep[inside, 0] = True
    return d, normal, keep


def outlines_faces(
    verts: np.ndarray, nxt: np.ndarray, points: np.ndarray, reach: np.ndarray, edges: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`Polygon.nearest` (exact) and :func:`faces_within` of k points against c polygons of
    e vertices each at once (``verts`` (c, e, 2), ``nxt`` each rolled by one, ``reach`` (c,)):
    (d0 (k, c), n0 (k, c, 2), distances (k, c, e), normals (k, c, e, 2), within (k, c, e)).

    ``edges`` (c, e): which edges are the polygon's; the others pad a polygon of fewer vertices
    with zero-length edges at its first vertex, and are never nearest, never crossed, never within.

    A ship's hulls, or an area's islets, in one pass instead of one polygon at a time (issue 30).
    The arithmetic per point and edge is the one-polygon functions', in their order, so the
    numbers are theirs to the bit (a test holds it)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    vx, vy, abx, aby = verts[..., 0], verts[..., 1], nxt[..., 0] - verts[..., 0], nxt[..., 1] - verts[..., 1]  # (c, e)
    ab2 = abx * abx + aby * aby
    px, py = p[:, 0, None, None], p[:, 1, None, None]
    # Each edge's nearest point: faces_within's arithmetic, which is _segments_nearest's too.
    t = np.clip(((px - vx) * abx + (py - vy) * aby) / np.where(ab2 > 0, ab2, 1.0), 0.0, 1.0)
    rx = px - (vx + t * abx)  # (k, c, e)
    ry = py - (vy + t * aby)
    # Polygon.nearest: the nearest edge's distance, signed by the even-odd rule (_inside).
    d2 = rx * rx + ry * ry
    k, c, e = d2.shape
    j = np.argmin(d2 if edges is None else np.where(edges, d2, np.inf), axis=2).ravel() + e * np.arange(
        k * c
    )  # the nearest edge of each (point, polygon), flat
    dist = np.sqrt(d2.ravel()[j]).reshape(k, c)
    rel = np.stack([rx.ravel()[j], ry.ravel()[j]], axis=-1).reshape(k, c, 2)  # the point less its nearest foot
    xb, yb = nxt[..., 0], nxt[..., 1]
    crosses = (vy > py) != (yb > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = vx + (py - vy) * (xb - vx) / (yb - vy)
    inside = (crosses & (px < x_at)).sum(axis=2) % 2 == 1  # (k, c)
    safe = np.where(dist > 1e-12, dist, 1.0)
    n0 = np.where(dist[..., None] > 1e-12, rel / safe[..., None], 0.0)
    n0 = np.where(inside[..., None], -n0, n0)
    d0 = np.where(inside, -dist, dist)
    d, normal, keep = _faces_in_reach(rx, ry, np.asarray(reach, dtype=float)[None, :, None], d0, n0, edges)  # faces_within
    return d0, n0, d, normal, keep


class OutlineSet:
    """Circles and small exact polygons measured together (:func:`outlines_faces`): the fixed
    obstacles of an area, built once per set. Each polygon is padded to the largest vertex count
    with zero-length edges; a circle is a row of padding with its own nearest point.
    :meth:`faces` gives each obstacle's :meth:`nearest` and :func:`faces_within`, to the bit."""

    MAX_VERTICES = 64  # larger outlines are measured on their own (their padding would cost more than it saves)

    def __init__(self, obstacles: "tuple[Obstacle, ...] | list[Obstacle]") -> None:
        if not obstacles or not all(self.takes(o) for o in obstacles):
            raise ObstacleError(f"an outline set takes circles and exact polygons of at most {OutlineSet.MAX_VERTICES} vertices")
        polys = [o for o in obstacles if isinstance(o, Polygon)]
        e = max((len(o.vertices) for o in polys), default=1)
        c = len(obstacles)
        self.verts, self.nxt = np.zeros((c, e, 2)), np.zeros((c, e, 2))
        self.edges = np.zeros((c, e), dtype=bool)
        self.circle = np.array([isinstance(o, Circle) for o in obstacles], dtype=bool)
        for i, o in enumerate(obstacles):
            if isinstance(o, Polygon):
                k = len(o.vertices)
                self.verts[i, :k], self.nxt[i, :k], self.edges[i, :k] = o._verts, o._next, True
                self.verts[i, k:] = self.nxt[i, k:] = o._verts[0]
            else:
                self.verts[i] = self.nxt[i] = (o.x, o.y)  # type: ignore[union-attr]
        circles = [o for o in obstacles if isinstance(o, Circle)]
        self.centres = np.array([(o.x, o.y) for o in circles], dtype=float).reshape(-1, 2)
        self.radii = np.array([o.radius for o in circles], dtype=float)
        self.r_o = np.array([o.r_o for o in obstacles], dtype=float)

    @classmethod
    def takes(cls, obs: "Obstacle") -> bool:
        return isinstance(obs, Circle) or (isinstance(obs, Polygon) and obs.distance == "exact" and len(obs.vertices) <= cls.MAX_VERTICES)

    def faces(self, points: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`outlines_faces` of every obstacle of the set; a circle's face is slot 0."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        d0, n0, d, normal, keep = outlines_faces(self.verts, self.nxt, p, reach, self.edges)
        if self.radii.size:  # Circle.nearest and faces_within of each circle
            rel = p[:, None, :] - self.centres[None, :, :]
            dist_c = np.hypot(rel[..., 0], rel[..., 1])
            safe = np.where(dist_c > 1e-12, dist_c, 1.0)
            nc = np.where(dist_c[..., None] > 1e-12, rel / safe[..., None], np.array([1.0, 0.0]))
            dc = dist_c - self.radii
            col = self.circle
            d0[:, col], n0[:, col] = dc, nc
            d[:, col, 0], normal[:, col, 0] = dc, nc
            keep[:, col] = False
            keep[:, col, 0] = dc < np.asarray(reach, dtype=float)[col]
        return d0, n0, d, normal, keep


def within_reach(obstacle: Obstacle, points: np.ndarray, reach: float) -> np.ndarray:
    """Mask of the points that may lie closer than ``reach`` to the obstacle (a bounding-box test:
    a point outside the box grown by ``reach`` is certainly farther). Lets the law skip far obstacles."""
    return boxes_within_reach(np.array([obstacle.bbox]), points, reach)[:, 0]


def boxes_within_reach(boxes: np.ndarray, points: np.ndarray, reach: float) -> np.ndarray:
    """(k, c) :func:`within_reach` of each point (k, 2) for each bounding box (c, 4: x0, y0, x1, y1)."""
    px, py = points[:, 0:1], points[:, 1:2]
    dx = np.maximum(np.maximum(boxes[:, 0] - px, px - boxes[:, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 1] - py, py - boxes[:, 3]), 0.0)
    return dx * dx + dy * dy < reach * reach
