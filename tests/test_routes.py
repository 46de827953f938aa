"""Routes and stalls (issue 15, items 2 and 3): the mission layer sends the swarm round concave
obstacles with either law, a stall is measured by the centroid's displacement towards the goal,
and the reference re-plans on one.

The u_bay runs take a minute or more each and are marked slow; `tools/sweep.py` runs them for
seeds 1-10 and `tools/layouts.py` for generated layouts of the same kinds.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fleet_gcs.engine import simulate, with_overrides
from fleet_gcs.summary import summarize
from model.orders import Orders
from model.params import PRESETS
from model.scenario import load_scenario, parse_scenario
from tools.layouts import KINDS
from tools.layouts import scenario as generated_layout
from tools.sweep import variant
from vessel_agent.law.reference import OrderReference, Pace, advance_towards, straight
from vessel_agent.law.step import law_config, order_reference

ROOT = Path(__file__).resolve().parents[1]
U_BAY = ROOT / "scenarios" / "u_bay.toml"


def _u_bay(unlimited: bool, **kw):  # type: ignore[no-untyped-def]
    with open(U_BAY, "rb") as fh:
        data = variant(tomllib.load(fh), unlimited, [])
    return with_overrides(parse_scenario(data, path=str(U_BAY)), **kw)


def _score(scn, traj):  # type: ignore[no-untyped-def]
    return summarize(scn, traj, engine="test", seed=scn.seed, wall_time_s=1.0)


# ------------------------------------------------------------------------------ the option


def test_the_paper_presets_and_files_keep_the_paper_reference_and_the_others_route() -> None:
    assert PRESETS["default"].routes and PRESETS["realistic"].routes
    assert not PRESETS["literal"].routes and not PRESETS["corrected"].routes
    for name in ("paper_sim1", "paper_sim2"):
        scn = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        assert not scn.options.routes
        ref = order_reference(law_config(scn), scn.orders, 0.0, vessels=len(scn.vessels))
        assert ref.pace is None  # on the clock: the paper's X_h, bit for bit
    unlimited = _u_bay(True)
    assert unlimited.law_preset == "default" and unlimited.limits.tau_r_max is None
    ref = order_reference(law_config(unlimited), unlimited.orders, 0.0, vessels=6)
    assert ref.pace is not None and ref.router is not straight
    assert ref.pace.speed == pytest.approx(0.75 * unlimited.gains.v_max)  # paced by v_max without an envelope


def test_without_obstacles_the_default_law_stays_on_the_clock() -> None:
    scn = load_scenario(ROOT / "scenarios" / "paper_sim2.toml")
    data = tomllib.loads((ROOT / "scenarios" / "paper_sim2.toml").read_text().replace("routes = false", "routes = true"))
    data.pop("obstacles")
    open_water = parse_scenario(data, path="open water")
    assert open_water.options.routes
    assert order_reference(law_config(open_water), scn.orders, 0.0, vessels=6).pace is None


def test_the_route_round_the_bay_keeps_twice_the_swarms_radius_off_it() -> None:
    scn = _u_bay(False)
    ref = order_reference(law_config(scn), scn.orders, 0.0, vessels=6)
    ref(0.0, np.array([20.0, 0.0]))
    route = np.asarray(ref.progress.leg_path)
    assert len(route) > 2 and route[0].tolist() == [20.0, 0.0] and route[-1].tolist() == [170.0, 0.0]
    (bay,) = scn.obstacles
    along = np.vstack([a + f * (b - a) for a, b in zip(route, route[1:]) for f in np.linspace(0.0, 1.0, 50)])
    radius = math.sqrt(6 * 8.0)  # √(n σ_d)
    # r_o + margin + 2·radius, less the polygonal offset's slack at the rounded corners.
    assert float(np.min(bay.nearest(along)[0])) >= bay.r_o + 1.0 + 2.0 * radius - 1e-6


# ------------------------------------------------------------------------------ stalls


def _spin_run(moving: bool):  # type: ignore[no-untyped-def]
    """A 12 s trajectory whose hulls circle fast round fixed points 100 m short of the waypoint
    (the centroid jitters at several m/s and goes nowhere), or that moves to it at 1 m/s."""
    scn = with_overrides(_u_bay(True), duration_s=12.0)
    traj, _ = simulate(with_overrides(scn, duration_s=0.2))
    K = scn.ticks + 1
    t = np.arange(K) * scn.timing.control_period_s
    traj = {k: (np.repeat(v[:1], K, axis=0) if isinstance(v, np.ndarray) and v.shape[:1] == (11,) else v) for k, v in traj.items()}
    traj["t"] = t
    state = traj["state"].copy()
    base = np.array([[v.state[0], v.state[1]] for v in scn.vessels]) + [-30.0, 0.0]
    wobble = 1.0 * np.stack([np.cos(6.0 * t), np.sin(6.0 * t)], axis=1)  # 6 m/s on a 1 m circle, in step
    state[:, :, :2] = base[None] + wobble[:, None, :]
    if moving:
        state[:, :, 0] += t[:, None] * 1.0
    traj["state"] = state
    return scn, traj


def test_a_spinning_swarm_stalls_and_a_moving_one_does_not() -> None:
    scn, spin = _spin_run(moving=False)
    s = _score(scn, spin)
    # Every tick after the first 5 s window: the centroid moved < 2 m towards the goal.
    assert s["stalled_s"] == pytest.approx(12.0 - 5.0, abs=0.05)
    (event,) = s["stall_events"]
    assert event["start_s"] == pytest.approx(5.0, abs=0.05) and event["goal"] == [170.0, 0.0]
    _, moving = _spin_run(moving=True)
    assert _score(scn, moving)["stalled_s"] == 0.0 and _score(scn, moving)["stall_events"] == []


@pytest.mark.parametrize("window", [1, 37, 10_000])
def test_stall_events_split_by_motion_are_the_same_in_any_window(window: int) -> None:
    """Spinning 0–12 s, sailing for the goal 12–18 s, spinning again to 30 s: two stall events
    (from 5 s until the sail has made 2 m, and from 22.33 s, once the last 5 s hold less than 2 m
    of it), the same whatever store window the scorecard reads in (a run that crosses a window
    boundary is one event)."""
    from fleet_gcs.summary import score
    from fleet_gcs.trajectory_store import MemStore

    scn, traj = _spin_run(moving=False)
    scn = with_overrides(scn, duration_s=30.0)
    K = scn.ticks + 1
    t = np.arange(K) * scn.timing.control_period_s
    traj = {k: (np.resize(v, (K, *v.shape[1:])) if isinstance(v, np.ndarray) and v.shape[:1] == (601,) else v) for k, v in traj.items()}
    traj["t"] = t
    base = traj["state"][0, :, :2] - np.array([1.0, 0.0])
    state = np.repeat(traj["state"][:1], K, axis=0)
    sail = np.clip(t - 12.0, 0.0, 6.0) * 3.0  # 18 m towards the goal at 3 m/s
    state[:, :, :2] = base[None] + np.stack([np.cos(6.0 * t) + sail, np.sin(6.0 * t)], axis=1)[:, None, :]
    traj["state"] = state
    got = score(scn, MemStore(K, window, traj), engine="test", seed=scn.seed, wall_time_s=1.0)
    starts = [e["start_s"] for e in got["stall_events"]]
    assert starts == pytest.approx([5.0, 22.33], abs=0.1), got["stall_events"]
    assert got["stall_events"][0]["end_s"] == pytest.approx(12.5, abs=0.6)
    assert got["stall_events"][1]["end_s"] == pytest.approx(30.0 + scn.timing.control_period_s, abs=0.05)
    one = summarize(scn, traj, engine="test", seed=scn.seed, wall_time_s=1.0)
    assert got["stall_events"] == one["stall_events"] and got["stalled_s"] == one["stalled_s"]


def test_advance_is_measured_towards_the_goal() -> None:
    assert advance_towards(np.array([0.0, 0.0]), np.array([3.0, 4.0]), np.array([10.0, 0.0])) == pytest.approx(3.0)
    assert advance_towards(np.array([0.0, 0.0]), np.array([0.0, 5.0]), np.array([10.0, 0.0])) == pytest.approx(0.0)
    assert advance_towards(np.array([0.0, 0.0]), np.array([-2.0, 0.0]), np.array([10.0, 0.0])) == pytest.approx(-2.0)


def test_a_stalled_reference_replans_from_where_the_swarm_is() -> None:
    calls: list[tuple[tuple[float, float], tuple[float, float]]] = []

    def router(start, goal, sigma_d):  # type: ignore[no-untyped-def]
        calls.append((start, goal))
        return (start, (start[0], start[1] + 40.0), goal)

    orders = Orders("waypoints", (0.0,), ((100.0, 0.0),), (0.0,), (8.0,))
    pace = Pace(speed=4.5, accel=0.5, accept_m=2.5, lag_nominal_m=3.0, lag_max_m=8.0)
    ref = OrderReference(orders, 0.0, dt=0.02, pace=pace, router=router)
    stuck = np.array([10.0, 0.0])
    for k in range(int(5.0 / 0.02) + 2):  # the centroid never moves
        ref(k * 0.02, stuck)
    assert ref.replans == 1 and len(calls) == 2
    assert calls[1] == ((10.0, 0.0), (100.0, 0.0))  # from the centroid, to the same waypoint
    assert ref.progress.leg_path[0] == (10.0, 0.0) and ref.progress.leg_s < 0.1
    on_clock = OrderReference(orders, 0.0, dt=0.02, pace=pace)  # the straight router: nothing to re-plan
    for k in range(400):
        on_clock(k * 0.02, stuck)
    assert on_clock.replans == 0


# ------------------------------------------------------------------------------ the bay


@pytest.mark.slow
@pytest.mark.parametrize("unlimited", [True, False], ids=["paper law, no limits", "realistic law, limits"])
def test_u_bay_is_reached_with_no_violation(unlimited: bool) -> None:
    scn = _u_bay(unlimited)
    traj, _ = simulate(scn)
    s = _score(scn, traj)
    assert s["pair_violations"] == 0 and s["obstacle_violations"] == 0, s
    assert s["waypoints_reached"] == 1
    assert s["min_obstacle_clearance_m"] > scn.obstacles[0].r_o + 3.0


def test_the_paper_law_without_routes_is_trapped_by_the_bay() -> None:
    """The ablation that shows what the route is for (40 s of sim: the trap closes by then)."""
    scn = _u_bay(True, duration_s=40.0)
    from dataclasses import replace

    trapped = replace(scn, options=scn.options.with_overrides(routes=False))
    s = _score(trapped, simulate(trapped)[0])
    assert s["waypoints_reached"] == 0
    assert s["stalled_s"] >= 15.0, s["stalled_s"]


@pytest.mark.slow
def test_generated_concave_layouts_are_reached_with_no_violation() -> None:
    """One layout of each kind tools/layouts.py draws, with the paper's law without limits
    (the realistic law's runs are `python tools/layouts.py`, minutes each)."""
    with open(U_BAY, "rb") as fh:
        base = variant(tomllib.load(fh), True, [])
    rng = np.random.default_rng(7)
    for kind in KINDS:
        data = generated_layout(base, kind, rng)
        scn = parse_scenario(data, path=f"<generated {kind}>")
        s = _score(scn, simulate(scn)[0])
        assert (s["pair_violations"], s["obstacle_violations"], s["waypoints_reached"]) == (0, 0, 1), (kind, json.dumps(data["obstacles"]))


# ------------------------------------------------------------------------------ the review


def test_the_route_is_in_the_recording_and_on_both_maps(tmp_path: Path) -> None:
    """`simulate` draws the reference's route round the bay (issue 15: "show the route in Rerun")."""
    from rerun.chunk import RrdReader

    from fleet_gcs.cli import main
    from fleet_gcs.review import _matches, empty_views, view_queries

    out = tmp_path / "u_bay"
    assert main(["simulate", str(U_BAY), "--out", str(out), "--quiet", "--duration", "2"]) == 0
    rrd = out / "telemetry.rrd"
    strips = []
    for chunk in RrdReader(rrd).stream().filter(content=["/map/world/route/**"]).to_chunks():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        column = next(c for c in batch.schema.names if c.endswith(":strips"))
        strips += batch.column(column).to_pylist()
    assert strips, "no route logged"
    route = np.asarray(strips[0][0])
    assert len(route) > 2 and route[-1].tolist() == [170.0, 0.0]  # round the bay, to the waypoint
    maps = [v for v in view_queries(rrd) if v.kind == "2D"]
    assert len(maps) == 2 and all(any(_matches(rrd, e.lstrip("+ "), temporal=True) for e in v.expressions) for v in maps)
    assert _matches(rrd, "/map/world/route/**", temporal=True) == 1
    assert empty_views(rrd) == []


@pytest.mark.parametrize("kind", ["straight", "bend", "s-bend"])
def test_a_generated_channel_is_as_wide_as_asked_all_along_and_its_waypoints_are_in_it(kind: str) -> None:
    """tools/channels.py: valid banks (the scenario reader takes them), the water between them as
    wide as asked along each stretch (wider only round a bend, where the chord cuts the corner),
    and every waypoint but the last in the channel."""
    import tomllib

    from model.passages import chord_widths
    from model.scenario import parse_scenario
    from tools.channels import centre_line
    from tools.channels import scenario as channel

    with open(ROOT / "scenarios" / "realistic_sim2.toml", "rb") as fh:
        base = tomllib.load(fh)
    for width, n in ((20.0, 12), (35.0, 6)):
        scn = parse_scenario(channel(base, kind, width, n, 3.0, 8.0), path="<channel>")
        assert len(scn.vessel_ids) == n
        line = centre_line(kind)
        stretch = np.concatenate([a + np.linspace(0.3, 0.7, 9)[:, None] * (b - a) for a, b in zip(line[:-1], line[1:])])
        assert chord_widths(stretch, scn.obstacles) == pytest.approx(width, abs=1e-6)
        whole = np.concatenate([a + np.linspace(0.0, 1.0, 40)[:, None] * (b - a) for a, b in zip(line[:-1], line[1:])])
        assert (chord_widths(whole, scn.obstacles) >= width - 1e-6).all()
        inside = chord_widths(np.asarray(scn.orders.points[:-1]), scn.obstacles)
        assert ((inside >= width - 1e-6) & (inside <= 1.5 * width)).all()


def test_in_narrow_water_the_reference_asks_for_a_formation_that_fits_and_only_there() -> None:
    """The realistic law's reference caps σ_d where the water across its route is narrower than
    the formation (step.passage_sigma): in a 20 m channel six hulls' outer ones (1.2 × the RMS
    radius) keep r_o plus the margin off both banks; in open water there is no cap. The paper's
    law keeps its orders."""
    import tomllib

    from tools.channels import centre_line
    from tools.channels import scenario as channel
    from vessel_agent.law.step import NARROW_SPREAD, law_config, order_reference, passage_sigma

    with open(ROOT / "scenarios" / "realistic_sim2.toml", "rb") as fh:
        base = tomllib.load(fh)
    scn = parse_scenario(channel(base, "straight", 20.0, 6, 3.0, 8.0), path="<channel>")
    cfg = law_config(scn)
    route = tuple(map(tuple, centre_line("straight").tolist()))
    cap = passage_sigma(cfg, 6)
    keep = 3.0 + cfg.realistic.margin_m
    inside = cap(route, 90.0)
    assert inside == pytest.approx(((10.0 - keep) / NARROW_SPREAD) ** 2 / 6) and inside < scn.orders.sigma_d(0.0)
    assert NARROW_SPREAD * np.sqrt(6 * inside) + keep <= 10.0 + 1e-9  # the outer hulls keep off both banks
    out_route = ((-200.0, 0.0), (-100.0, 0.0))
    assert cap(out_route, 50.0) == math.inf or cap(out_route, 50.0) >= scn.orders.sigma_d(0.0)
    ref = order_reference(cfg, scn.orders, 0.0, vessels=6)
    assert ref.narrows is not None
    # Simulation 2's channel (31–33 m, its banks' r_o 5 m) takes six vessels at σ_d = 8 as they
    # are: the islet's wider r_o (10 m, 60 m away) does not count there.
    real2 = load_scenario(ROOT / "scenarios" / "realistic_sim2.toml")
    through = ((110.0, 100.0), (195.0, 100.0))
    assert min(passage_sigma(law_config(real2), 6)(through, s) for s in np.arange(0.0, 86.0, 5.0)) > 8.0
    paper = load_scenario(ROOT / "scenarios" / "paper_sim2.toml")  # routed round its obstacles, on the paper's law
    assert order_reference(law_config(paper), paper.orders, 0.0, vessels=6).narrows is None
