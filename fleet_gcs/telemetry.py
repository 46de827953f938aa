"""Run telemetry to Rerun, on a ``sim_time`` timeline: the map and the paper's figures, one for one.

Entities (every run writes them to ``DIR/telemetry.rrd``; ``map`` is Y up, in metres):

    map                                  view coordinates: X right, Y up (the paper's plots)
    map/follow                           a frame on the swarm's centroid per tick (the "now" map)
    map/world/obstacles/<id>/{shore,fill,R_o,r_o}   static: outline, hatching, the bands outside it
    map/world/contacts/<id>/{hull,r_o}   a contact's hull (labelled) and its r_o band at 10 Hz
    map/world/contacts/<id>/track        static: a scripted ship's track over the run
    map/world/contacts/vessel-<id>/{hull,r_o}   a vessel that left the roster, adrift, as its plant reports it
    map/world/orders/{waypoints,track}   static: the ordered points, labelled
    map/world/start                      static: where each vessel starts
    map/world/{target,centroid}          X_h and the centroid per tick
    map/world/sigma_ring                 circle of radius √(nσ) (the RMS radius) at 10 Hz
    map/world/vessel/<id>                hull marker (length r_r) at the current pose, with its id
    map/world/trail/<id>                 path segments at 10 Hz (a thin line in both maps)
    vessel/<id>/{theta,psi,psi_d,V,V_d,r,tau_u_kN,tau_r_MNm,S1,S2}     per tick (Figs. 8–10, 13)
    swarm/{e1,e2,e3}                     per tick (Figs. 7, 12)
    swarm/distance_from_<f>/<id>         distance from vessel f to each other vessel (Fig. 6)
    swarm/min/{pair,obstacle,contact}    closest pair, obstacle and contact clearance, with r_r and r_o
    limits/{tau_u,tau_r}/{max,min}       the actuator limits, when the scenario states them

Every vessel has one colour in every view (``map_geometry.vessel_color``). The blueprint fits a
1600 × 1000 window with the side panels collapsed: the map following the swarm with 20 s trails
and the whole-path map (Figs. 5, 11) above, the plots below, their time axes linked. Recording
properties: scenario, seed, engine, project version. Data is sent in column chunks
(``send_columns``) as ticks complete, so a viewer attached live (``--viewer spawn|serve|connect
URL``, a second stream of the same recording) follows the run.

The file is written in parts of PART_ROWS vessel-ticks (telemetry.rrd, telemetry.2.rrd, ...), each
with its own statics and blueprint, and each compacted by ``rerun rrd optimize`` once it is closed:
the supervisor's memory stays flat however long the run (``bench/endless_memory.py``). A run
shorter than one part has one file, as it always had; the parts of a longer one open together as
one recording (``rerun DIR/telemetry.rrd DIR/telemetry.[0-9]*.rrd``).
"""

from __future__ import annotations

import importlib.metadata
import math
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any, Callable

import numpy as np

from model.contacts import Contact, TrafficTrack, hull_clearance, track_positions
from model.obstacles import Circle, Polygon
from model.scenario import Scenario

from . import map_geometry as mg
from .rerun_sdk import rr, rrb
from .run_folder import part_path

APPLICATION_ID = "usv-swarm-sitl"
TIMELINE = "sim_time"
VIEWER_MODES = ("none", "spawn", "serve", "connect")
TRAIL_S = 20.0
CONTACT_COLOR = (200, 120, 255)  # contacts (ships that are not the swarm's): violet, no vessel has it
ROUTE_COLOR = (120, 235, 235)  # the route round the obstacles that the reference follows: pale cyan
SAMPLE_S = 0.1  # trail segments and σ rings: 10 Hz is smooth at any zoom a map is read at
MAX_LEGEND = 12  # more series than this and the legend would cover the plot


class TelemetryError(ValueError):
    """Bad --viewer arguments."""


def focus_vessel(ids: tuple[int, ...]) -> int:
    """The vessel of Fig. 6 (distances to every other): the paper's USV 6 is the last of six."""
    return ids[-1]


def map_ranges(scn: Scenario) -> tuple[list[float], list[float]]:
    """x and y ranges of the whole-path map: starts, orders and every obstacle's outer band."""
    pts: list[np.ndarray] = [scn.initial_states()[:, :2], np.array(scn.orders.points)]
    for obs in scn.obstacles:
        x0, y0, x1, y1 = obs.bbox
        pts.append(np.array([[x0 - obs.R_o, y0 - obs.R_o], [x1 + obs.R_o, y1 + obs.R_o]]))
    # A ship's track is shown where it crosses the swarm's part of the world, not the whole way
    # it sails on (a straight-line ship would squeeze the swarm into a corner of the map).
    (x0, x1), (y0, y1) = mg.extent(pts)
    for tr, path in zip(scn.contacts, _contact_paths(scn)):
        pad = tr.length + tr.R_o
        near = (path[:, 0] > x0 - pad) & (path[:, 0] < x1 + pad) & (path[:, 1] > y0 - pad) & (path[:, 1] < y1 + pad)
        if near.any():
            pts.append(path[near])
    return mg.extent(pts)


def ship_path(tr: TrafficTrack, t0: float, t1: float) -> np.ndarray:
    """A ship's track from sim time ``t0`` to ``t1``, sampled every second (its points in the
    world where it is defined): the one sampler of the map's ship tracks and its ranges."""
    path = tr.positions(np.arange(t0, max(t1, t0) + 1.0, 1.0))[:, :2]
    return path[np.isfinite(path).all(axis=1)]


def _contact_paths(scn: Scenario) -> list[np.ndarray]:
    """Each scripted ship's track over the run."""
    return [ship_path(tr, 0.0, scn.duration_s) for tr in scn.contacts]


def follow_half_width(scn: Scenario) -> float:
    """Half the side of the "now" map round the centroid [m]: the swarm at its widest σ_d and
    the largest obstacle band beside it."""
    n = len(scn.vessels)
    spread = 3.0 * math.sqrt(n * max(scn.orders.sigma_values))
    band = max((o.R_o for o in scn.obstacles), default=0.0)
    return max(30.0, spread + band)


def blueprint(scn: Scenario) -> rrb.Blueprint:
    ids = scn.vessel_ids
    first, focus = ids[0], focus_vessel(ids)
    trail = rrb.VisibleTimeRange(
        TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-TRAIL_S), end=rrb.TimeRangeBoundary.cursor_relative()
    )
    whole = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())
    rulers = rrb.Rulers(True, name_x="x [m]", name_y="y [m]")
    half = follow_half_width(scn)
    x_range, y_range = map_ranges(scn)
    now_map = rrb.Spatial2DView(
        name=f"Now, on the centroid: {TRAIL_S:g} s trails · magenta target · white centroid and σ ring",
        origin="map/follow",
        contents=["+ /map/world/**"],
        visual_bounds=rrb.VisualBounds2D(x_range=[-half, half], y_range=[-half, half]),
        rulers=rrb.Rulers(True, name_x="x − x̄ [m]", name_y="y − ȳ [m]"),
        overrides={f"map/world/trail/{vid}": trail for vid in ids},
    )
    whole_map = rrb.Spatial2DView(
        name="Whole path (Figs. 5, 11) · red r_o, orange R_o",
        origin="map",
        contents=["+ /map/world/**", "- /map/world/sigma_ring"],
        visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=y_range),
        rulers=rulers,
        overrides={f"map/world/trail/{vid}": whole for vid in ids},
    )
    # Linked: zoom or pan one plot and all follow. Rerun 0.46 opens a linked axis on the 60 s round
    # the time cursor and ignores a view range given with it (measured in the viewer).
    link = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)

    def plot(name: str, contents: list[str], *, show_legend: bool = True, corner: str = "RightTop") -> rrb.TimeSeriesView:
        legend = rrb.PlotLegend(corner=corner, visible=show_legend and len(ids) <= MAX_LEGEND)
        return rrb.TimeSeriesView(name=name, origin="/", contents=contents, axis_x=link, plot_legend=legend)

    has_u, has_r = scn.limits.tau_u_max is not None, scn.limits.tau_r_max is not None
    plots = [
        plot("e₁, e₂ [m], e₃ [m²] (Figs. 7, 12)", ["+ /swarm/e1", "+ /swarm/e2", "+ /swarm/e3"], corner="RightBottom"),
        plot("Yaw error θᵢ [rad] (Figs. 8, 13)", [f"+ /vessel/{v}/theta" for v in ids]),
        plot(
            f"Surge thrust τ_u [kN], USV {first} (Fig. 9)",
            [f"+ /vessel/{first}/tau_u_kN"] + (["+ /limits/tau_u/**"] if has_u else []),
            show_legend=False,
        ),
        plot(
            f"Yaw moment τ_r [MN·m], USV {first} (Fig. 10)",
            [f"+ /vessel/{first}/tau_r_MNm"] + (["+ /limits/tau_r/**"] if has_r else []),
            show_legend=False,
        ),
        plot("Speed V (thick), V_id [m/s]", [f"+ /vessel/{v}/V" for v in ids] + [f"+ /vessel/{v}/V_d" for v in ids], show_legend=False),
        plot(
            "Heading ψ (thick), ψ_id [rad]", [f"+ /vessel/{v}/psi" for v in ids] + [f"+ /vessel/{v}/psi_d" for v in ids], show_legend=False
        ),
        plot("Yaw rate r [rad/s]", [f"+ /vessel/{v}/r" for v in ids], show_legend=False),
        plot("Sliding surfaces S₁ (thick), S₂", [f"+ /vessel/{v}/S1" for v in ids] + [f"+ /vessel/{v}/S2" for v in ids], show_legend=False),
    ]
    distances = rrb.Vertical(
        plot(f"Distance from USV {focus} to each USV [m] (Fig. 6)", [f"+ /swarm/distance_from_{focus}/**"]),
        plot("Closest pair, obstacle, contact [m]" if scn.contacts else "Closest pair, obstacle clearance [m]", ["+ /swarm/min/**"]),
    )
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(now_map, whole_map, distances, column_shares=[3, 3, 2]),
            rrb.Grid(*plots, grid_columns=4),
            row_shares=[4, 5],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
    )


# Recording streams whose file sink could not finish (a full disk): never destroyed (see close).
_STUCK: list[Any] = []


def stuck_sinks() -> bool:
    """Whether a recording's file sink is stuck: then the process must end with ``os._exit``."""
    return bool(_STUCK)


# A ship farther than this from every vessel over a flush is drawn on the map in batches of this
# much of its track (Rerun's cost is per call: 500 far ships cost a lockstep fleet 0.73x its speed
# when each was sent at every flush, bench/bench_contacts.py); a near one at every flush.
FAR_DRAW_M = 1000.0
FAR_DRAW_SPAN_S = 30.0
CONTACT_CELLS = 400_000  # ship-ticks × vessels measured at once by the closest-contact series
CLOSE_FLUSH_S = 30.0  # the longest wait for the recording's last flush at the end of a run
SINK_DIED = "shut down prematurely"  # what rerun-sdk 0.46 raises once its file writer has failed
# The recording goes to files (parts) of this many vessel-ticks each (about 0.9 kB a vessel-tick as
# written, a quarter of that compacted). Each file sink is footerless: a footer's chunk manifest is
# kept in memory until the sink closes (rerun-sdk's FileSink docs), and that was the supervisor's
# growth of 71 MiB per 100 000 vessel-ticks. A part is compacted (``rerun rrd optimize``, which
# writes the footer) once it is closed, in the background, so that neither a run of days nor its
# end needs memory in proportion to the whole recording (the CLI holds a part: ~1.3× its size).
PART_ROWS = 300_000
OPTIMIZE_TIMEOUT_S = 300.0  # the longest a compaction may take (then the file stays as written)


class _Both:
    """The file's recording stream and the live viewer's: each call goes to both, in that order."""

    def __init__(self, *streams: Any) -> None:
        self.streams = streams

    def __getattr__(self, name: str) -> Callable[..., None]:
        calls = [getattr(stream, name) for stream in self.streams]

        def each(*args: Any, **kwargs: Any) -> None:
            for call in calls:
                call(*args, **kwargs)

        return each


def viewer_executable() -> str | None:
    """The Rerun viewer: the one installed beside this Python (rerun-sdk's), else on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else shutil.which("rerun")


def spawn_problem() -> str | None:
    """Why ``--viewer spawn`` cannot open a viewer here (None when it can): no viewer executable,
    or no display for its window (the viewer would start, fail and leave the run unwatched)."""
    if viewer_executable() is None:
        return "no Rerun viewer (`rerun`) beside this Python or on PATH; install rerun-sdk, or open DIR/telemetry.rrd later"
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or os.environ.get("WAYLAND_SOCKET")):
        return (
            "no display (neither DISPLAY nor WAYLAND_DISPLAY is set); use --viewer serve and `rerun --connect` "
            "from a machine with one, or open DIR/telemetry.rrd later"
        )
    return None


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
        part_rows: int = PART_ROWS,
    ) -> None:
        if viewer not in VIEWER_MODES:
            raise TelemetryError(f"--viewer must be one of {', '.join(VIEWER_MODES)}, got {viewer!r}")
        if (viewer == "connect") != (url is not None):
            raise TelemetryError("--viewer connect needs a URL (rerun+http://HOST:PORT/proxy), and only it takes one")
        self.scn = scn
        self.ids = scn.vessel_ids
        self.colors = {vid: mg.vessel_color(i) for i, vid in enumerate(self.ids)}
        self.focus = focus_vessel(self.ids)
        self.rrd_path = Path(rrd_path)
        # The parts of one recording share its id: opened together they are one recording.
        self.recording_id = recording_id if recording_id is not None else str(uuid.uuid4())
        # The file's stream, alone: a new part replaces its sink, and that must not touch a viewer's.
        self.file = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        self.rec: Any = self.file  # every call of the recording goes here (with a viewer: to both streams)
        self.live: Any = None  # the live viewer's stream (--viewer spawn|serve|connect), the same recording id
        self.viewer_uri: str | None = None
        viewer_sink: Any = None
        if viewer != "none":
            self.live = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        if viewer == "spawn":
            try:  # the venv's viewer, also when the venv is not on PATH
                rr.spawn(connect=False, executable_path=viewer_executable(), recording=self.live)
            except RuntimeError as exc:
                raise TelemetryError(f"--viewer spawn: {str(exc).splitlines()[0]}") from None
            viewer_sink = rr.GrpcSink()
        elif viewer == "serve":
            viewer_sink = rr.GrpcServerSink(bind_ip="127.0.0.1")
            self.viewer_uri = viewer_sink.uri
        elif viewer == "connect":
            viewer_sink = rr.GrpcSink(url)
        self.part_rows = part_rows
        self.rows_in_part = 0  # vessel-ticks sent to the current part
        self.paths = [self.rrd_path]  # the recording's files, in order: the first is rrd_path
        self._compacting: tuple[subprocess.Popen[bytes], Path, Path] | None = None  # (process, part, output)
        self._to_compact: list[Path] = []  # closed parts waiting for their compaction
        self.blueprint = blueprint(scn)  # every part's, and the live viewer's
        self.file.set_sinks(rr.FileSink(str(rrd_path), write_footer=False), default_blueprint=self.blueprint)
        if self.live is not None:
            self.live.set_sinks(viewer_sink, default_blueprint=self.blueprint)
            self.rec = _Both(self.file, self.live)
        try:
            self.version = importlib.metadata.version("usv-swarm-sitl")
        except importlib.metadata.PackageNotFoundError:
            self.version = "unknown"
        self.engine, self.seed = engine, int(seed)
        self._heading()
        self.sent_until = -1
        self.failed: str | None = None  # why the file sink died (sync, close), if it did
        # The last trail point of each vessel and the last σ-ring time, across calls.
        self._trail_last: dict[int, tuple[float, np.ndarray]] = {}
        self._ring_last = -math.inf
        self._lost_shown: set[str] = set()
        self._routes_shown: dict[str, str] = {}  # route entity → its label
        self.ships: list[tuple[TrafficTrack, float]] = [(tr, 0.0) for tr in scn.contacts]  # (ship, in force from [s])
        # Ships that left (removed, or on a new track) at a time whose ticks a later flush may still
        # bring: (ship, in force from, until [s]), drawn up to then and dropped once a flush is past it.
        self._leaving: list[tuple[TrafficTrack, float, float]] = []
        # Poses not yet sent, per (ship id, in force from): far ships' batches, a leaving ship's last.
        self._undrawn: dict[tuple[str, float], tuple[TrafficTrack, list[tuple[np.ndarray, np.ndarray]]]] = {}

    def _heading(self) -> None:
        """What every part opens with: the recording's name and properties, and the statics."""
        self.rec.send_recording_name(f"{self.scn.name} ({self.engine}, seed {self.seed})")
        self.rec.send_property(
            "run",
            rr.AnyValues(scenario=self.scn.name, scenario_file=self.scn.path, seed=self.seed, engine=self.engine, version=self.version),
        )
        self._static()

    def _series(self, path: str, name: str, color: tuple[int, ...], width: float = 1.5) -> None:
        self.rec.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True)

    def _static(self) -> None:
        rec, scn = self.rec, self.scn
        rec.log("map", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        rec.log("map/follow", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        for obs in scn.obstacles:
            base = f"map/world/obstacles/{obs.id}"
            land, shore = (150, 130, 95), (215, 190, 140)
            if isinstance(obs, Circle):
                radius = max(obs.radius, 1.0)  # a point obstacle (radius 0) still gets a visible dot
                rec.log(f"{base}/fill", rr.Points2D([[obs.x, obs.y]], radii=[radius], colors=[land + (200,)]), static=True)
            else:
                assert isinstance(obs, Polygon)
                rec.log(f"{base}/fill", rr.LineStrips2D(mg.hatch(obs, 3.0), colors=[land], radii=[-0.5]), static=True)
            rec.log(
                f"{base}/shore",
                rr.LineStrips2D(mg.band(obs, 0.0), colors=[shore], radii=[-1.5], labels=[obs.id], show_labels=True),
                static=True,
            )
            for leaf, dist, color in (("r_o", obs.r_o, (230, 60, 60)), ("R_o", obs.R_o, (245, 170, 60))):
                rec.log(f"{base}/{leaf}", rr.LineStrips2D(mg.band(obs, dist), colors=[color], radii=[-1.0]), static=True)
        o = scn.orders
        pts = np.array(o.points)
        if o.kind == "waypoints":
            labels = [f"WP{k + 1} · {t:g} s" for k, t in enumerate(o.times)]
        else:
            labels = [f"{t:g} s" for t in o.times]
            rec.log("map/world/orders/track", rr.LineStrips2D([pts], colors=[(235, 235, 235)], radii=[-0.75]), static=True)
        rec.log(
            "map/world/orders/waypoints",
            rr.Points2D(pts, radii=[-5.0], colors=[(235, 235, 235)], labels=labels, show_labels=True),
            static=True,
        )
        start = scn.initial_states()[:, :2]
        rec.log("map/world/start", rr.Points2D(start, radii=[-3.0], colors=[self.colors[v] for v in self.ids]), static=True)
        rec.log("map/world/target", rr.Points2D.from_fields(radii=[-6.0], colors=[(255, 60, 200)]), static=True)
        rec.log("map/world/centroid", rr.Points2D.from_fields(radii=[-4.0], colors=[(255, 255, 255)]), static=True)
        rec.log("map/world/sigma_ring", rr.LineStrips2D.from_fields(colors=[(255, 255, 255, 150)], radii=[-0.75]), static=True)
        for vid in self.ids:
            c = self.colors[vid]
            rec.log(
                f"map/world/vessel/{vid}",
                rr.LineStrips2D.from_fields(colors=[c], radii=[-1.5], labels=[str(vid)], show_labels=True),
                static=True,
            )
            rec.log(f"map/world/trail/{vid}", rr.LineStrips2D.from_fields(colors=[c], radii=[-0.75]), static=True)
            base = f"vessel/{vid}"
            for leaf, name, color, width in (
                ("theta", f"USV {vid}", c, 1.5),
                ("r", f"USV {vid}", c, 1.5),
                ("V", f"V {vid}", c, 2.0),
                ("V_d", f"V_id {vid}", mg.lighter(c), 1.0),
                ("psi", f"ψ {vid}", c, 2.0),
                ("psi_d", f"ψ_id {vid}", mg.lighter(c), 1.0),
                ("S1", f"S₁ {vid}", c, 2.0),
                ("S2", f"S₂ {vid}", mg.lighter(c), 1.0),
                ("tau_u_kN", f"τ_u USV {vid}", c, 1.5),
                ("tau_r_MNm", f"τ_r USV {vid}", c, 1.5),
            ):
                self._series(f"{base}/{leaf}", name, color, width)
            if vid != self.focus:
                self._series(f"swarm/distance_from_{self.focus}/{vid}", f"to USV {vid}", c)
        for leaf, name, color in (
            ("e1", "e₁ = x̄ − x̄_d", (230, 80, 80)),
            ("e2", "e₂ = ȳ − ȳ_d", (90, 140, 240)),
            ("e3", "e₃ = σ − σ_d", (80, 200, 120)),
        ):
            self._series(f"swarm/{leaf}", name, color)
        grey, red = (170, 170, 170), (230, 60, 60)
        self._series(f"swarm/distance_from_{self.focus}/r_r", f"r_r = {scn.safe.r_r:g} m", red, 1.0)
        self._series(f"swarm/distance_from_{self.focus}/R_r", f"R_r = {scn.safe.R_r:g} m", grey, 1.0)
        self._series("swarm/min/pair", "closest pair", (255, 255, 255))
        self._series("swarm/min/r_r", f"r_r = {scn.safe.r_r:g} m", red, 1.0)
        if scn.obstacles:
            self._series("swarm/min/obstacle", "closest obstacle", (245, 170, 60))
            self._series("swarm/min/r_o", f"r_o = {min(o.r_o for o in scn.obstacles):g} m", (180, 40, 40), 1.0)
        if scn.contacts:
            self._style_contact_series(min(c.r_o for c in scn.contacts))
        for tr in scn.contacts:
            self._style_ship(tr, ship_path(tr, 0.0, scn.duration_s))
        for name, value, unit in (("tau_u", scn.limits.tau_u_max, 1e3), ("tau_r", scn.limits.tau_r_max, 1e6)):
            if value is not None:
                for leaf in ("max", "min"):
                    self._series(f"limits/{name}/{leaf}", f"{leaf} {value / unit:g}", red, 1.0)

    def send_ticks(self, traj: dict[str, np.ndarray], k0: int, k1: int) -> None:
        """Send rows k0…k1 (inclusive) of a trajectory laid out like the engine's; the caller keeps
        ``sent_until`` (the last tick sent). Calls come in time order."""
        if k1 < k0:
            return
        self._poll_compaction()
        if self.part_rows > 0 and self.rows_in_part >= self.part_rows and self.failed is None:
            self._next_part()
        self.rows_in_part += (k1 - k0 + 1) * len(self.ids)
        rec = self.rec
        sl = slice(k0, k1 + 1)
        t = traj["t"][sl]
        K = len(t)
        idx = [rr.TimeColumn(TIMELINE, duration=t)]
        state = traj["state"][sl]
        present = traj["present"][sl] if "present" in traj else np.ones(state.shape[:2], dtype=bool)
        pos = state[:, :, :2]

        def scalars(path: str, values: np.ndarray, keep: np.ndarray | None = None, times: list[Any] | None = None) -> None:
            """One series over the rows ``keep`` (all: None) whose values are finite; ``times``:
            the time column of ``keep``, used when every value is finite."""
            finite = np.isfinite(values)
            if times is not None and keep is not None and finite.all():
                rec.send_columns(path, indexes=times, columns=rr.Scalars.columns(scalars=values[keep]))
                return
            keep = finite if keep is None else keep & finite
            if keep.any():
                rec.send_columns(
                    path, indexes=[rr.TimeColumn(TIMELINE, duration=t[keep])], columns=rr.Scalars.columns(scalars=values[keep])
                )

        length = self.scn.safe.r_r  # two hull markers overlap only closer than r_r
        for i, vid in enumerate(self.ids):
            keep = present[:, i] & np.isfinite(state[:, i, :3]).all(axis=1)
            base = f"vessel/{vid}"
            ti = None
            if keep.any():
                p, psi = pos[keep, i], state[keep, i, 2]
                ti = idx if keep.all() else [rr.TimeColumn(TIMELINE, duration=t[keep])]
                hulls = mg.hull_markers(p, psi, length)
                rec.send_columns(
                    f"map/world/vessel/{vid}", indexes=ti, columns=rr.LineStrips2D.columns(strips=hulls).partition([1] * len(p))
                )
                self._send_trail(vid, t[keep], p)
            else:
                self._trail_last.pop(vid, None)
            # The kept rows' time column is shared by every series whose kept values are all
            # finite (the usual case: building one per series was a tenth of a flush's cost).
            for leaf, values in (
                ("theta", traj["theta"][sl, i]),
                ("psi", state[:, i, 2]),
                ("psi_d", traj["psi_d"][sl, i]),
                ("V", traj["speed"][sl, i]),
                ("V_d", traj["speed_d"][sl, i]),
                ("r", state[:, i, 5]),
                ("tau_u_kN", traj["tau"][sl, i, 0] / 1e3),
                ("tau_r_MNm", traj["tau"][sl, i, 1] / 1e6),
                ("S1", traj["s1"][sl, i]),
                ("S2", traj["s2"][sl, i]),
            ):
                scalars(f"{base}/{leaf}", values, keep, ti)

        # Swarm quantities from the positions of the vessels present at each tick.
        masked = np.where(present[:, :, None], pos, np.nan)
        n_present = np.maximum(present.sum(axis=1), 1)
        centroid = np.nansum(masked, axis=1) / n_present[:, None]
        dev = masked - centroid[:, None, :]
        sigma = np.nansum(dev * dev, axis=(1, 2)) / n_present**2
        target = traj["target"][sl]
        rec.send_columns("map/follow", indexes=idx, columns=rr.Transform3D.columns(translation=np.column_stack([centroid, np.zeros(K)])))
        rec.send_columns("map/world/centroid", indexes=idx, columns=rr.Points2D.columns(positions=centroid).partition([1] * K))
        rec.send_columns("map/world/target", indexes=idx, columns=rr.Points2D.columns(positions=target[:, :2]).partition([1] * K))
        ring = self._samples(t, self._ring_last)
        if ring.any():
            self._ring_last = float(t[ring][-1])
            rings = [mg.circle(c[0], c[1], math.sqrt(max(n * s, 0.0)), 48) for c, n, s in zip(centroid[ring], n_present[ring], sigma[ring])]
            rec.send_columns(
                "map/world/sigma_ring",
                indexes=[rr.TimeColumn(TIMELINE, duration=t[ring])],
                columns=rr.LineStrips2D.columns(strips=np.array(rings)).partition([1] * len(rings)),
            )
        if self.ships or self._leaving:
            self._send_contacts(t, ring, masked, scalars)
        scalars("swarm/e1", centroid[:, 0] - target[:, 0])
        scalars("swarm/e2", centroid[:, 1] - target[:, 1])
        scalars("swarm/e3", sigma - target[:, 2])
        from .summary import min_pair_distance, obstacle_clearances

        f = self.ids.index(self.focus)
        with np.errstate(invalid="ignore"):
            for j, vid in enumerate(self.ids):
                if vid != self.focus:
                    scalars(f"swarm/distance_from_{self.focus}/{vid}", np.hypot(*(masked[:, j] - masked[:, f]).T))
            scalars("swarm/min/pair", min_pair_distance(masked))
            if self.scn.obstacles:
                clr = obstacle_clearances(self.scn, np.nan_to_num(masked, nan=1e12))
                scalars("swarm/min/obstacle", clr.min(axis=(1, 2)))
        # Reference lines: two points per call are a straight line across it.
        ends = t[[0, -1]] if K > 1 else t
        refs = {
            f"swarm/distance_from_{self.focus}/r_r": self.scn.safe.r_r,
            f"swarm/distance_from_{self.focus}/R_r": self.scn.safe.R_r,
            "swarm/min/r_r": self.scn.safe.r_r,
        }
        if self.scn.obstacles:
            refs["swarm/min/r_o"] = min(o.r_o for o in self.scn.obstacles)
        if self.ships:
            refs["swarm/min/r_c"] = min(c.r_o for c, _ in self.ships)
        for name, value, unit in (("tau_u", self.scn.limits.tau_u_max, 1e3), ("tau_r", self.scn.limits.tau_r_max, 1e6)):
            if value is not None:
                refs[f"limits/{name}/max"], refs[f"limits/{name}/min"] = value / unit, -value / unit
        for path, value in refs.items():
            rec.send_columns(
                path, indexes=[rr.TimeColumn(TIMELINE, duration=ends)], columns=rr.Scalars.columns(scalars=np.full(len(ends), value))
            )

    def _send_contacts(self, t: np.ndarray, ring: np.ndarray, masked: np.ndarray, scalars: Callable[..., None]) -> None:
        """Each scripted ship's hull and r_o band at the ring's 10 Hz, and the closest any vessel
        came to any hull per tick. A ship farther than FAR_DRAW_M from every vessel is drawn once
        FAR_DRAW_SPAN_S of its track is pending (and at the end, :meth:`close`): Rerun's cost is
        per call, and a harbour's hundreds of far ships cost the supervisor a call each per flush."""
        entries = [(tr, t0, math.inf) for tr, t0 in self.ships] + self._leaving
        tracks = [tr for tr, _, _ in entries]
        t_from = np.array([t0 for _, t0, _ in entries])
        t_until = np.array([t1 for _, _, t1 in entries])
        where = track_positions(tracks, t)  # (S, K, 3): every ship at once
        # On the map only while in force: from when it was added, until it left.
        where[(t[None, :] < t_from[:, None] - 1e-9) | (t[None, :] >= t_until[:, None] - 1e-9)] = np.nan
        S, K = where.shape[:2]
        vessels = np.nan_to_num(masked, nan=1e12)
        nearest = np.empty((S, K))
        step = max(1, CONTACT_CELLS // max(K * vessels.shape[1], 1))  # ships at a time: bounded temporaries
        for a in range(0, S, step):
            part = where[a : a + step].reshape(-1, 3)
            size = {name: np.repeat([getattr(tr, name) for tr in tracks[a : a + step]], K) for name in ("length", "beam")}
            points = np.broadcast_to(vessels, (len(part) // K, *vessels.shape)).reshape(len(part), *vessels.shape[1:])
            with np.errstate(invalid="ignore"):
                clr = hull_clearance(part[:, :2], part[:, 2], size["length"], size["beam"], points)
            nearest[a : a + step] = np.where(np.isfinite(clr), clr, np.inf).min(axis=1).reshape(-1, K)
        closest = nearest.min(axis=0) if S else np.full(len(t), np.inf)
        shown = ring[None, :] & np.isfinite(where).all(axis=2)
        for i in np.nonzero(shown.any(axis=1))[0]:
            tr, keep, key = tracks[i], shown[i], (tracks[i].id, float(t_from[i]))
            pending = self._undrawn.setdefault(key, (tr, []))[1]
            pending.append((t[keep], where[i, keep]))
            if nearest[i].min() < FAR_DRAW_M or float(t[keep][-1] - pending[0][0][0]) >= FAR_DRAW_SPAN_S:
                self._draw_ship(key)
        if self._leaving and len(t):  # a flush past a leaving ship's end: the last of its poses
            for tr, t0, t1 in self._leaving:
                if t[-1] >= t1 - 1e-9:
                    self._draw_ship((tr.id, t0))
            self._leaving = [e for e in self._leaving if t[-1] < e[2] - 1e-9]
        scalars("swarm/min/contact", np.where(np.isfinite(closest), closest, np.nan))

    def _draw_ship(self, key: tuple[str, float]) -> None:
        """The hull and r_o band of ship ``key`` (its id, in force from) at each of its pending
        poses, in two calls: one body-frame outline placed at every pose."""
        tr, pending = self._undrawn.pop(key, (None, []))
        if tr is None or not pending:
            return
        times = np.concatenate([tk for tk, _ in pending])
        poses = np.concatenate([p for _, p in pending])
        hulls = mg.placed(mg.rectangle(tr.length, tr.beam), poses[:, :2], poses[:, 2])
        bands = mg.placed(mg.rectangle_band(tr.length, tr.beam, tr.r_o), poses[:, :2], poses[:, 2])
        ti = [rr.TimeColumn(TIMELINE, duration=times)]
        base = f"map/world/contacts/{tr.id}"
        ones = [1] * len(poses)
        self.rec.send_columns(f"{base}/hull", indexes=ti, columns=rr.LineStrips2D.columns(strips=hulls).partition(ones))
        self.rec.send_columns(f"{base}/r_o", indexes=ti, columns=rr.LineStrips2D.columns(strips=bands).partition(ones))

    def _clear_contact(self, cid: str, parts: tuple[str, ...]) -> None:
        """A ship or contact gone from the map at the current time: a flat clear of each of its
        entities (rerun-sdk deprecates recursive clears)."""
        for part in parts:
            self.rec.log(f"map/world/contacts/{cid}/{part}", rr.Clear(recursive=False))

    def set_ships(self, t: float, tracks: tuple[TrafficTrack, ...]) -> None:
        """The scripted ships in force from sim time ``t`` (``fleet-gcs contact add|remove``): a new
        one gets its hull, band and track styled, a removed one is cleared from the map."""
        now = {tr.id: tr for tr in tracks}
        for tr, t0 in self.ships:
            if now.get(tr.id) != tr:
                # It goes or takes a new track: its poses until now, which the ticks of a later
                # flush may still bring (a lockstep fleet runs on between flushes), are drawn then.
                self._leaving.append((tr, t0, t))
            if tr.id not in now:
                self.rec.set_time(TIMELINE, duration=t)
                self._clear_contact(tr.id, ("hull", "r_o", "track"))  # a scripted ship: its track too
        known = {tr.id: (tr, t0) for tr, t0 in self.ships}
        ships = []
        for tr in tracks:
            if tr.id in known and known[tr.id][0] == tr:
                ships.append(known[tr.id])
                continue
            if not self.ships and tr.id not in known:
                self._style_contact_series(tr.r_o)
            self._style_ship(tr, ship_path(tr, t, self.scn.duration_s))
            ships.append((tr, t))
        self.ships = ships

    def _style_contact_series(self, r_o: float) -> None:
        self._series("swarm/min/contact", "closest contact", CONTACT_COLOR)
        self._series("swarm/min/r_c", f"contact r_o = {r_o:g} m", (180, 40, 140), 1.0)

    def _style_hull(self, cid: str) -> None:
        """A contact's hull (labelled) and r_o band: a scripted ship's, or a lost vessel's."""
        base = f"map/world/contacts/{cid}"
        self.rec.log(
            f"{base}/hull", rr.LineStrips2D.from_fields(colors=[CONTACT_COLOR], radii=[-1.5], labels=[cid], show_labels=True), static=True
        )
        self.rec.log(f"{base}/r_o", rr.LineStrips2D.from_fields(colors=[(230, 60, 60)], radii=[-1.0]), static=True)

    def _style_ship(self, tr: TrafficTrack, path: np.ndarray) -> None:
        self.rec.log(
            f"map/world/contacts/{tr.id}/track", rr.LineStrips2D([path], colors=[CONTACT_COLOR + (120,)], radii=[-0.75]), static=True
        )
        self._style_hull(tr.id)

    def _style_route(self, path: str, label: str) -> None:
        self.rec.log(path, rr.LineStrips2D.from_fields(colors=[ROUTE_COLOR], radii=[-1.0], labels=[label], show_labels=False), static=True)

    def send_route(self, t: float, vessel_id: int | None, points: tuple[tuple[float, float], ...]) -> None:
        """The route a reference follows round the obstacles, from sim time ``t`` on: that of
        vessel ``vessel_id``'s agent, or (None) the in-process engine's one reference."""
        path = f"map/world/route/{'swarm' if vessel_id is None else vessel_id}"
        if path not in self._routes_shown:
            self._routes_shown[path] = label = "route" if vessel_id is None else f"route {vessel_id}"
            self._style_route(path, label)
        idx = [rr.TimeColumn(TIMELINE, duration=[t])]
        strip = np.asarray(points, dtype=float).reshape(-1, 2)
        self.rec.send_columns(path, indexes=idx, columns=rr.LineStrips2D.columns(strips=[strip]).partition([1]))

    def send_lost_hulls(self, t: float, hulls: list[Contact]) -> None:
        """Vessels that left the roster, as their plants report them at sim time ``t``: a hull
        marker in the contact colour, labelled, with its r_o ring (they stay on the map, adrift)."""
        idx = [rr.TimeColumn(TIMELINE, duration=[t])]
        for gone in sorted(self._lost_shown - {c.id for c in hulls}):  # back in the roster, or cleared by the operator
            self._lost_shown.discard(gone)
            self.rec.set_time(TIMELINE, duration=t)
            self._clear_contact(gone, ("hull", "r_o"))
        for c in hulls:
            base = f"map/world/contacts/{c.id}"
            if c.id not in self._lost_shown:
                self._lost_shown.add(c.id)
                self._style_hull(c.id)
            psi = c.course if c.heading is None else c.heading
            marker = mg.hull_markers(np.array([[c.x, c.y]]), np.array([psi]), self.scn.safe.r_r)[0]
            self.rec.send_columns(f"{base}/hull", indexes=idx, columns=rr.LineStrips2D.columns(strips=[marker]).partition([1]))
            ring = mg.circle(c.x, c.y, c.r_o, 48)
            self.rec.send_columns(f"{base}/r_o", indexes=idx, columns=rr.LineStrips2D.columns(strips=[ring]).partition([1]))

    @staticmethod
    def _samples(t: np.ndarray, last: float) -> np.ndarray:
        """Rows of ``t`` that start a new SAMPLE_S period after ``last`` (the previous sample)."""
        keep = np.zeros(len(t), dtype=bool)
        for k, tk in enumerate(t):
            if tk >= last + SAMPLE_S - 1e-9:
                keep[k], last = True, float(tk)
        return keep

    def _send_trail(self, vid: int, t: np.ndarray, p: np.ndarray) -> None:
        """Trail segments, one per SAMPLE_S, each from the previous trail point."""
        prev = self._trail_last.get(vid)
        keep = self._samples(t, prev[0] if prev else -math.inf)
        if not keep.any():
            return
        tk, pk = t[keep], p[keep]
        starts = np.vstack([prev[1][None, :] if prev else pk[:1], pk[:-1]])
        self._trail_last[vid] = (float(tk[-1]), pk[-1].copy())
        segments = np.stack([starts, pk], axis=1)
        self.rec.send_columns(
            f"map/world/trail/{vid}",
            indexes=[rr.TimeColumn(TIMELINE, duration=tk)],
            columns=rr.LineStrips2D.columns(strips=segments).partition([1] * len(tk)),
        )

    def _next_part(self) -> None:
        """Close the current file and go on in the next part: everything sent so far is flushed to
        the old file, the new one opens with the recording's name, properties, blueprint and
        statics (each part opens alone too), and the old one is compacted in the background."""
        try:
            self.file.flush(timeout_sec=CLOSE_FLUSH_S)
        except Exception as exc:  # noqa: BLE001 - a dead sink (a full disk): stay on it, as close() would find
            self.failed = f"Rerun could not write {self.paths[-1].name}: {str(exc).splitlines()[0] if str(exc) else exc!r}"
            return
        path = part_path(self.rrd_path, len(self.paths))
        self.file.set_sinks(rr.FileSink(str(path), write_footer=False), default_blueprint=self.blueprint)
        self._to_compact.append(self.paths[-1])
        self.paths.append(path)
        self.rows_in_part = 0
        both, self.rec = self.rec, self.file  # the viewer has had all of this already
        try:
            self._heading()
            self._restyle()
        finally:
            self.rec = both
        self._poll_compaction()

    def _restyle(self) -> None:
        """The styles that came during the run (ships added, routes, lost hulls), in a new part."""
        if self.ships and not self.scn.contacts:
            self._style_contact_series(self.ships[0][0].r_o)
        for tr, t0 in self.ships:
            self._style_ship(tr, ship_path(tr, t0, self.scn.duration_s))
        for path, label in sorted(self._routes_shown.items()):
            self._style_route(path, label)
        for cid in sorted(self._lost_shown):
            self._style_hull(cid)

    def _poll_compaction(self, wait: bool = False) -> None:
        """Compaction of the closed parts, one at a time, niced, in ``rerun rrd optimize``
        processes: a finished one replaces its part (a failed one leaves the part as written,
        footerless but whole); the next starts. ``wait``: until every closed part is done."""
        while True:
            if self._compacting is not None:
                proc, part, out = self._compacting
                if proc.poll() is None:
                    if not wait:
                        return
                    try:
                        proc.wait(timeout=OPTIMIZE_TIMEOUT_S)
                    except subprocess.TimeoutExpired:
                        proc.kill()  # the part stays as written
                        proc.wait()
                self._compacting = None
                if proc.returncode == 0 and out.exists() and out.stat().st_size > 0:
                    os.replace(out, part)
                else:
                    out.unlink(missing_ok=True)
            if not self._to_compact:
                return
            part = self._to_compact.pop(0)
            out = part.with_name(part.name + ".optimizing")
            nice = shutil.which("nice")  # behind the fleet on a busy machine (no preexec_fn: Zenoh's threads)
            cmd, env = _optimize_command([part], out)
            proc = subprocess.Popen(
                [*([nice, "-n", "19"] if nice else []), *cmd], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env
            )
            self._compacting = (proc, part, out)

    def sync(self) -> None:
        """Push what has been sent through Rerun's batcher to the file (bounded wait): what a
        crash of this process would otherwise lose. A file sink that died (its writes failed:
        a full disk) is noted in :attr:`failed`; a slow disk is not an error."""
        try:
            self.file.flush(timeout_sec=1.0)
        except Exception as exc:  # noqa: BLE001 - a slow disk must not take the supervisor down
            if SINK_DIED in str(exc):
                self.failed = f"Rerun could not write {self.paths[-1].name}: {exc}"

    def close(self) -> None:
        """Draw the far ships' pending poses, then flush, close and compact the recording's files;
        on a dead or stuck file sink (a full disk: the SDK's flush can wait for ever), only note it
        (``failed``) after CLOSE_FLUSH_S."""
        for key in list(self._undrawn):
            self._draw_ship(key)
        if self.live is not None:
            try:
                self.live.flush(timeout_sec=CLOSE_FLUSH_S)
                self.live.disconnect()
            except Exception:  # noqa: BLE001 - a viewer that went away takes nothing from the file
                rr.unregister_shutdown()
                _STUCK.append(self.live)
        try:
            self.file.flush(timeout_sec=CLOSE_FLUSH_S)
        except Exception as exc:  # noqa: BLE001 - rerun-sdk raises a bare RuntimeError on a dead sink or a timeout
            self.failed = f"Rerun could not write {self.paths[-1].name}: {str(exc).splitlines()[0] if str(exc) else exc!r}"
            # The SDK's own exit hook flushes every recording again, and the stream's destructor
            # disconnects its sink, both with no timeout: on this sink each waits for ever and the
            # process never exits (seen on a full disk). What could be written has been: the hook
            # goes, the stream is kept from its destructor, and the command ends the process
            # without Python's finalisation (``stuck_sinks``, fleet_gcs.cli.main).
            rr.unregister_shutdown()
            _STUCK.append(self.file)
            return
        self.file.disconnect()
        self._to_compact.append(self.paths[-1])
        self._poll_compaction(wait=True)


def _optimize_command(inputs: list[Path], output: Path) -> tuple[list[str], dict[str, str]]:
    """``rerun rrd optimize`` of ``inputs`` into ``output``: the command line and its environment."""
    return [sys.executable, "-m", "rerun", "rrd", "optimize", *map(str, inputs), "-o", str(output)], {**os.environ, "RERUN_ANALYTICS": "0"}


def optimize(inputs: list[Path], output: Path, timeout_s: float = OPTIMIZE_TIMEOUT_S) -> str | None:
    """Rerun's own chunk compaction (``rerun rrd optimize``) of one or more recordings into
    ``output`` (several files merge into one). Returns None on success, else what went wrong."""
    cmd, env = _optimize_command(inputs, output)
    try:
        done = subprocess.run(cmd, capture_output=True, timeout=timeout_s, env=env)
    except (OSError, subprocess.SubprocessError) as exc:
        return str(exc)
    if done.returncode != 0:
        return done.stderr.decode(errors="replace")[-500:] or f"exit status {done.returncode}"
    if not output.exists() or output.stat().st_size == 0:
        return f"{output} was not written"
    return None
