"""Run telemetry to Rerun, on a ``sim_time`` timeline: the map and the paper's figures.

Entities (every run writes them to ``DIR/telemetry.rrd``):

    map/obstacles/<id>/{outline,R,r}     static: each obstacle's outline and its R_o / r_o bands
    map/waypoints                        static: the ordered points (track or waypoints)
    map/target                           X_h (x̄_d, ȳ_d) per tick
    map/vessel/<id>                      position per tick (trail: the map view shows the last 20 s)
    map/vessel/<id>/heading              heading arrow per tick
    map/centroid, map/sigma_ring         the centroid and the circle of radius √(nσ) (the RMS radius)
    vessel/<id>/{theta,psi,psi_d,V,V_d,tau_u,tau_r,S1,S2}   per tick (Figs. 8–10, 13)
    swarm/{e1,e2,e3,min_pair_distance,min_obstacle_clearance}  per tick (Figs. 6, 7, 12)

The blueprint opens on the map with the error curves, yaw errors, speeds, surge thrust and yaw
moment beside it, as in the paper's Figs. 5–13. Recording properties: scenario, seed, engine,
project version. Data is sent in column chunks (``send_columns``) as ticks complete, so a viewer
attached live (``--viewer spawn|serve|connect URL``) follows the run.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

os.environ.setdefault("RERUN_ANALYTICS", "0")

import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

from vessel_agent.obstacles import Circle, Obstacle, Polygon  # noqa: E402

from .scenario import Scenario  # noqa: E402

APPLICATION_ID = "usv-swarm-sitl"
TIMELINE = "sim_time"
VIEWER_MODES = ("none", "spawn", "serve", "connect")
TRAIL_S = 20.0


class TelemetryError(ValueError):
    """Bad --viewer arguments."""


def _circle(cx: float, cy: float, radius: float, n: int = 72) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.column_stack([cx + radius * np.cos(a), cy + radius * np.sin(a)])


def offset_outline(vertices: np.ndarray, distance: float, arc_points: int = 8) -> np.ndarray:
    """The polygon's outline pushed outwards by ``distance`` (edges shifted along their outward
    normals, joined by arcs at the corners): the curve where the clearance equals ``distance``
    for convex corners, a close display approximation elsewhere."""
    v = np.asarray(vertices, dtype=float)
    area = 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
    sign = 1.0 if area < 0 else -1.0  # outward normal side for this orientation
    nxt = np.roll(v, -1, axis=0)
    edge = nxt - v
    normal = sign * np.column_stack([edge[:, 1], -edge[:, 0]]) / np.hypot(edge[:, 0], edge[:, 1])[:, None]
    pts = []
    m = len(v)
    for i in range(m):
        prev_n, cur_n = normal[i - 1], normal[i]
        a0, a1 = math.atan2(prev_n[1], prev_n[0]), math.atan2(cur_n[1], cur_n[0])
        da = (a1 - a0 + math.pi) % (2 * math.pi) - math.pi
        for s in np.linspace(0.0, 1.0, arc_points):
            ang = a0 + s * da
            pts.append(v[i] + distance * np.array([math.cos(ang), math.sin(ang)]))
        pts.append(nxt[i] + distance * cur_n)
    pts.append(pts[0])
    return np.array(pts)


def blueprint(vessel_ids: tuple[int, ...]) -> rrb.Blueprint:
    first = vessel_ids[0]
    trail = rrb.VisibleTimeRange(
        TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-TRAIL_S),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(name="Map (Figs. 5, 11)", origin="map", time_ranges=[trail]),
            rrb.Vertical(
                rrb.TimeSeriesView(name="e1, e2, e3 (Figs. 7, 12)", origin="swarm", contents=["swarm/e1", "swarm/e2", "swarm/e3"]),
                rrb.TimeSeriesView(name="Yaw errors θ_i (Figs. 8, 13)", origin="vessel", contents=["vessel/*/theta"]),
                rrb.TimeSeriesView(
                    name="Min pair distance, obstacle clearance (Fig. 6)",
                    origin="swarm",
                    contents=["swarm/min_pair_distance", "swarm/min_obstacle_clearance"],
                ),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name=f"Surge thrust τ_u, vessel {first} (Fig. 9)", origin=f"vessel/{first}", contents=[f"vessel/{first}/tau_u"]),
                rrb.TimeSeriesView(name=f"Yaw moment τ_r, vessel {first} (Fig. 10)", origin=f"vessel/{first}", contents=[f"vessel/{first}/tau_r"]),
                rrb.TimeSeriesView(name="V and V_id", origin="vessel", contents=["vessel/*/V", "vessel/*/V_d"]),
                rrb.TimeSeriesView(name="ψ and ψ_id", origin="vessel", contents=["vessel/*/psi", "vessel/*/psi_d"]),
                rrb.TimeSeriesView(name="S1, S2", origin="vessel", contents=["vessel/*/S1", "vessel/*/S2"]),
            ),
            column_shares=[3, 2, 2],
        ),
        collapse_panels=False,
    )


class RerunTelemetry:
    """One run's recording: a file sink always, plus an optional live viewer."""

    def __init__(
        self,
        scn: Scenario,
        rrd_path: Path,
        *,
        engine: str,
        seed: int,
        viewer: str = "none",
        url: str | None = None,
        recording_id: str | None = None,
    ) -> None:
        if viewer not in VIEWER_MODES:
            raise TelemetryError(f"--viewer must be one of {', '.join(VIEWER_MODES)}, got {viewer!r}")
        if (viewer == "connect") != (url is not None):
            raise TelemetryError("--viewer connect needs a URL (rerun+http://HOST:PORT/proxy), and only it takes one")
        self.scn = scn
        self.ids = scn.vessel_ids
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        sinks: list[Any] = [rr.FileSink(str(rrd_path))]
        self.viewer_uri: str | None = None
        if viewer == "spawn":
            self.rec.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        elif viewer == "serve":
            server = rr.GrpcServerSink(bind_ip="127.0.0.1")
            self.viewer_uri = server.uri
            sinks.append(server)
        elif viewer == "connect":
            sinks.append(rr.GrpcSink(url))
        self.rec.set_sinks(*sinks, default_blueprint=blueprint(self.ids))
        try:
            version = importlib.metadata.version("usv-swarm-sitl")
        except importlib.metadata.PackageNotFoundError:
            version = "unknown"
        self.rec.send_recording_name(f"{scn.name} ({engine}, seed {seed})")
        self.rec.send_property(
            "run", rr.AnyValues(scenario=scn.name, scenario_file=scn.path, seed=int(seed), engine=engine, version=version)
        )
        self._static()
        self.sent_until = -1

    def _static(self) -> None:
        rec = self.rec
        for obs in self.scn.obstacles:
            base = f"map/obstacles/{obs.id}"
            for leaf, dist, color in (("outline", 0.0, (90, 90, 90)), ("r", obs.r_o, (220, 60, 60)), ("R", obs.R_o, (240, 170, 60))):
                rec.log(f"{base}/{leaf}", rr.LineStrips2D([_band(obs, dist)], colors=[color]), static=True)
        o = self.scn.orders
        rec.log("map/waypoints", rr.Points2D(np.array(o.points), radii=1.0, colors=[(40, 40, 40)]), static=True)
        if o.kind == "track":
            rec.log("map/track", rr.LineStrips2D([np.array(o.points)], colors=[(40, 40, 40)]), static=True)

    def send_ticks(self, traj: dict[str, np.ndarray], k0: int, k1: int) -> None:
        """Send rows k0…k1 (inclusive) of a trajectory laid out like the engine's; the caller keeps
        ``sent_until`` (the last tick sent)."""
        if k1 < k0:
            return
        rec = self.rec
        sl = slice(k0, k1 + 1)
        t = traj["t"][sl]
        K = len(t)
        idx = [rr.TimeColumn(TIMELINE, duration=t)]
        state = traj["state"][sl]
        present = traj["present"][sl] if "present" in traj else np.ones(state.shape[:2], dtype=bool)
        pos = state[:, :, :2]

        def scalars(path: str, values: np.ndarray, keep: np.ndarray | None = None) -> None:
            keep = np.isfinite(values) if keep is None else keep & np.isfinite(values)
            if keep.any():
                rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, duration=t[keep])],
                                 columns=rr.Scalars.columns(scalars=values[keep]))  # fmt: skip

        for i, vid in enumerate(self.ids):
            keep = present[:, i] & np.isfinite(state[:, i, 0])
            if not keep.any():
                continue
            ti = [rr.TimeColumn(TIMELINE, duration=t[keep])]
            p = pos[keep, i]
            psi = state[keep, i, 2]
            rec.send_columns(f"map/vessel/{vid}", indexes=ti,
                             columns=rr.Points2D.columns(positions=p, radii=np.full(len(p), 0.8)).partition([1] * len(p)))  # fmt: skip
            arrows = 4.0 * np.column_stack([np.cos(psi), np.sin(psi)])
            rec.send_columns(f"map/vessel/{vid}/heading", indexes=ti,
                             columns=rr.Arrows2D.columns(origins=p, vectors=arrows).partition([1] * len(p)))  # fmt: skip
            base = f"vessel/{vid}"
            scalars(f"{base}/theta", traj["theta"][sl, i], keep)
            scalars(f"{base}/psi", state[:, i, 2], keep)
            scalars(f"{base}/psi_d", traj["psi_d"][sl, i], keep)
            scalars(f"{base}/V", traj["speed"][sl, i], keep)
            scalars(f"{base}/V_d", traj["speed_d"][sl, i], keep)
            scalars(f"{base}/tau_u", traj["tau"][sl, i, 0], keep)
            scalars(f"{base}/tau_r", traj["tau"][sl, i, 1], keep)
            scalars(f"{base}/S1", traj["s1"][sl, i], keep)
            scalars(f"{base}/S2", traj["s2"][sl, i], keep)

        # Swarm quantities from the positions of the vessels present at each tick.
        masked = np.where(present[:, :, None], pos, np.nan)
        n_present = np.maximum(present.sum(axis=1), 1)
        centroid = np.nansum(masked, axis=1) / n_present[:, None]
        dev = masked - centroid[:, None, :]
        sigma = np.nansum(dev * dev, axis=(1, 2)) / n_present**2
        target = traj["target"][sl]
        rec.send_columns("map/centroid", indexes=idx,
                         columns=rr.Points2D.columns(positions=centroid, radii=np.full(K, 1.2)).partition([1] * K))  # fmt: skip
        rec.send_columns("map/target", indexes=idx,
                         columns=rr.Points2D.columns(positions=target[:, :2], radii=np.full(K, 1.5)).partition([1] * K))  # fmt: skip
        rings = [_circle(c[0], c[1], math.sqrt(max(n * s, 0.0)), 48) for c, n, s in zip(centroid, n_present, sigma)]
        rec.send_columns("map/sigma_ring", indexes=idx, columns=rr.LineStrips2D.columns(strips=rings).partition([1] * K))
        scalars("swarm/e1", centroid[:, 0] - target[:, 0])
        scalars("swarm/e2", centroid[:, 1] - target[:, 1])
        scalars("swarm/e3", sigma - target[:, 2])
        from .summary import min_pair_distance, obstacle_clearances

        with np.errstate(invalid="ignore"):
            scalars("swarm/min_pair_distance", min_pair_distance(masked))
            if self.scn.obstacles:
                clr = obstacle_clearances(self.scn, np.nan_to_num(masked, nan=1e12))
                scalars("swarm/min_obstacle_clearance", clr.min(axis=(1, 2)))

    def sync(self) -> None:
        """Push what has been sent through Rerun's batcher to the file (bounded wait): what a
        crash of this process would otherwise lose."""
        try:
            self.rec.flush(timeout_sec=1.0)
        except Exception:  # noqa: BLE001 - a slow disk must not take the supervisor down
            pass

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def _band(obs: Obstacle, distance: float) -> np.ndarray:
    if isinstance(obs, Circle):
        return _circle(obs.x, obs.y, obs.radius + distance)
    assert isinstance(obs, Polygon)
    verts = np.array(obs.vertices)
    if distance == 0.0:
        return np.vstack([verts, verts[:1]])
    return offset_outline(verts, distance)
