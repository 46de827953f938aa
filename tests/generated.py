"""Generated scenarios: the paper's hull, gains and timing with a random swarm, orders and
obstacles, written as scenario files (the same loader and the same engines as any user file).

``scenario_text(seed)`` draws 2–12 vessels on a jittered grid, a few waypoints ahead of them,
and 0–3 obstacles (circles, convex and concave polygons) near their way; every draw is valid
(the loader refuses nothing). Deterministic per seed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TEMPLATE = ROOT / "scenarios" / "paper_sim2.toml"


def _polygon(rng: np.random.Generator, cx: float, cy: float, size: float) -> list[list[float]]:
    """A simple polygon round (cx, cy): a star-shaped outline, concave when its radii vary."""
    k = int(rng.integers(4, 9))
    angles = 2 * math.pi * (np.arange(k) + rng.uniform(-0.3, 0.3, k)) / k  # gaps < π: a simple outline
    concave = rng.random() < 0.5
    radii = size * (rng.uniform(0.45, 1.0, k) if concave else np.full(k, 0.8))
    return [[round(cx + r * math.cos(a), 3), round(cy + r * math.sin(a), 3)] for r, a in zip(radii, angles)]


def scenario_text(seed: int, *, duration_s: float = 4.0, vessels: tuple[int, int] = (2, 12)) -> str:
    rng = np.random.default_rng(seed)
    template = TEMPLATE.read_text()
    head = template[: template.index("[[vessels]]")]
    head = head.replace('name = "paper_sim2"', f'name = "generated_{seed}"')
    head = head.replace("routes = false", "routes = true")  # the paper's file turns routes off; a generated one routes
    head = "\n".join(f"duration_s = {duration_s}" if line.startswith("duration_s") else line for line in head.splitlines())
    n = int(rng.integers(vessels[0], vessels[1] + 1))
    cols = math.ceil(math.sqrt(n))
    out = [head, ""]
    kept: list[tuple[float, float]] = []
    heading = float(rng.uniform(-math.pi, math.pi))
    for i in range(n):
        x = 10.0 * (i % cols) + rng.uniform(-2, 2)
        y = 10.0 * (i // cols) + rng.uniform(-2, 2)
        out += ["[[vessels]]", f"id = {i + 1}", f"x = {x:.3f}", f"y = {y:.3f}", f"psi = {heading + rng.uniform(-0.5, 0.5):.4f}"]
        kept.append((float(f"{x:.3f}"), float(f"{y:.3f}")))
    centre = np.array([5.0 * cols, 5.0 * cols])
    direction = np.array([math.cos(heading), math.sin(heading)])
    out += ["", "[orders]", 'kind = "waypoints"']
    for j in range(int(rng.integers(1, 4))):
        p = centre + direction * (60.0 + 40.0 * j) + rng.uniform(-20, 20, 2)
        kept.append((float(f"{p[0]:.3f}"), float(f"{p[1]:.3f}")))
        out += ["[[orders.points]]", f"t = {j * duration_s / 3:.3f}", f"x = {p[0]:.3f}", f"y = {p[1]:.3f}"]
    out += ["[[orders.sigma]]", "t = 0.0", f"sigma_d = {rng.uniform(4.0, 12.0):.3f}"]
    starts = np.array(kept)  # every vessel start and waypoint, as written
    spread = 5.0 * cols + 5.0
    for k in range(int(rng.integers(0, 4))):
        size, r_o = float(rng.uniform(8, 20)), float(rng.uniform(3.0, 6.0))
        c = centre + direction * rng.uniform(spread + 10.0, spread + 50.0) + rng.uniform(-15, 15, 2)
        if np.min(np.hypot(*(starts - c).T)) < size + 2.0 * r_o + 5.0:
            continue  # no vessel starts, and no waypoint lies, inside an obstacle's band
        if rng.random() < 0.4:
            out += [
                "",
                "[[obstacles]]",
                f'id = "circle-{k}"',
                'kind = "circle"',
                f"x = {c[0]:.3f}",
                f"y = {c[1]:.3f}",
                f"radius = {rng.uniform(0.0, 6.0):.3f}",
                f"R_o = {2 * r_o:.3f}",
                f"r_o = {r_o:.3f}",
            ]
        else:
            pts = ", ".join(f"[{x}, {y}]" for x, y in _polygon(rng, float(c[0]), float(c[1]), size))
            out += [
                "",
                "[[obstacles]]",
                f'id = "polygon-{k}"',
                'kind = "polygon"',
                'distance = "exact"',
                f"R_o = {2 * r_o:.3f}",
                f"r_o = {r_o:.3f}",
                f"points = [{pts}]",
            ]
    return "\n".join(out) + "\n"


def write(seed: int, folder: Path, **kwargs: object) -> Path:
    path = folder / f"generated_{seed}.toml"
    path.write_text(scenario_text(seed, **kwargs))  # type: ignore[arg-type]
    return path
