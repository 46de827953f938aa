"""Contacts (issue 15): hulls that are not the swarm's, avoided as moving obstacles and scored."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from fleet_gcs import engine
from fleet_gcs.engine import simulate, with_overrides
from fleet_gcs.summary import summarize
from model.contacts import Contact, ContactError, TrafficTrack, contacts_at, hull_clearance, vessel_contact
from model.scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parents[1]
CROSSING = ROOT / "scenarios" / "traffic_crossing.toml"
SIM2 = ROOT / "scenarios" / "paper_sim2.toml"


def _ship(**kw: object) -> Contact:
    base: dict = dict(id="ship", kind="traffic", length=60.0, beam=12.0, x=100.0, y=-40.0, course=math.pi / 2, speed=6.0, t=10.0)
    base.update(kw)
    return Contact(**base)


def test_a_contact_is_dead_reckoned_and_grows_uncertain() -> None:
    c = _ship()
    later = c.at(11.5)
    assert (later.x, later.y, later.t) == pytest.approx((100.0, -31.0, 11.5))
    assert later.uncertainty == pytest.approx(1.5)
    assert c.at(9.0) is c  # a state from the future is taken as it is
    # A report whose source went quiet (a plant that died too) is not reckoned on for ever: it
    # stays where 2 s of its course put it, more and more uncertain.
    stale = c.at(70.0)
    assert (stale.x, stale.y, stale.uncertainty) == pytest.approx((100.0, -28.0, 60.0))
    assert c.at(1e6).uncertainty == 200.0
    # The law keeps clear of the outline by r_o plus the uncertainty.
    assert later.outline().r_o == pytest.approx(c.r_o + 1.5)
    assert later.outline().R_o - later.outline().r_o == pytest.approx(c.R_o - c.r_o)
    # A lost swarm hull (unpowered, drifting): the uncertainty widens the band, not the keep-out.
    hull = vessel_contact(4, 10_000_000, np.array([100.0, -30.0, 0.5, 1.0, 0.0, 0.0]), r_o=3.0, R_o=6.0).at(17.0)
    assert hull.uncertainty == pytest.approx(7.0)
    assert (hull.outline().r_o, hull.outline().R_o) == pytest.approx((3.0, 13.0))


def test_the_hull_clearance_is_the_rectangle_outline() -> None:
    rng = np.random.default_rng(3)
    c = _ship(course=0.7, heading=1.1)
    pts = np.array([c.x, c.y]) + rng.uniform(-60, 60, size=(400, 2))
    exact = c.outline().exact_clearance(pts)
    assert np.allclose(hull_clearance(np.array([[c.x, c.y]]), np.array([1.1]), 60.0, 12.0, pts[None])[0], exact, atol=1e-9)
    assert (exact < 0).any() and (exact > 0).any()
    # Many ticks at once, and NaN where the hull is out of the world.
    got = hull_clearance(np.array([[c.x, c.y], [np.nan, np.nan]]), np.array([1.1, 0.0]), 60.0, 12.0, np.stack([pts, pts]))
    assert np.allclose(got[0], exact) and np.isnan(got[1]).all()


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"kind": "buoy"}, "kind must be one of"),
        ({"length": 0.0}, "length must be in"),
        ({"beam": 80.0}, "beam 80 m exceeds its length"),
        ({"speed": float("nan")}, "speed must be a finite number"),
        ({"speed": 31.0}, "speed must be in"),
        ({"x": 2e6}, "x must be in"),
        ({"r_o": 6.0}, "r_o .* must be below R_o"),
        ({"id": ""}, "contact id must be"),
        ({"id": "a\nb"}, "contact id must be"),
    ],
)
def test_bad_contacts_are_refused_by_name(kw: dict, match: str) -> None:
    with pytest.raises(ContactError, match=match):
        _ship(**kw)


def test_a_track_is_followed_leg_by_leg() -> None:
    tr = TrafficTrack("t", 20.0, 5.0, ((10.0, 0.0, 0.0), (20.0, 50.0, 0.0), (30.0, 50.0, 50.0)))
    assert tr.state_at(0.0).speed == 0.0 and (tr.state_at(0.0).x, tr.state_at(0.0).y) == (0.0, 0.0)  # waits for its time
    mid = tr.state_at(15.0)
    assert (mid.x, mid.y, mid.speed, mid.course) == pytest.approx((25.0, 0.0, 5.0, 0.0))
    turn = tr.state_at(25.0)
    assert (turn.x, turn.y, turn.course) == pytest.approx((50.0, 25.0, math.pi / 2))
    end = tr.state_at(99.0)
    assert (end.x, end.y, end.speed) == pytest.approx((50.0, 50.0, 0.0))  # waits at its last point
    on = TrafficTrack.straight("s", 20.0, 5.0, 0.0, 0.0, math.pi / 2, 2.0, t0=5.0)
    assert (on.state_at(105.0).y, on.state_at(105.0).speed) == pytest.approx((200.0, 2.0))  # holds on along its course
    # Out of the world: gone, not an error (an endless run outlives a straight-line ship).
    assert on.state_at(1e6) is None and contacts_at((tr, on), 1e6) == (tr.state_at(1e6),)
    assert np.isnan(on.positions(np.array([1e6]))).all()


def test_all_tracks_at_once_equal_each_track_alone() -> None:
    """The review's harbour path (issue 28): every ship's poses in one call, bit for bit those of
    each track alone, on tracks of 2 to 6 points with waits, stops and ships that hold on; and
    the hulls' clearances with a length and beam per ship equal those of each ship alone."""
    from model.contacts import track_positions

    rng = np.random.default_rng(5)
    tracks = []
    for j in range(60):
        n = int(rng.integers(2, 7))
        t = np.cumsum(rng.uniform(10.0, 40.0, n)) - 20.0
        xy = np.cumsum(rng.uniform(-60.0, 60.0, (n, 2)), axis=0)
        if n > 2 and j % 3 == 0:
            xy[1] = xy[0]  # waits on its second leg
        tracks.append(TrafficTrack(f"s{j}", float(rng.uniform(20, 80)), float(rng.uniform(3, 15)),
                                   tuple((float(a), float(b), float(c)) for a, (b, c) in zip(t, xy)), extends=bool(j % 2)))  # fmt: skip
    times = np.linspace(-40.0, 400.0, 777)
    every = track_positions(tracks, times)
    for i, tr in enumerate(tracks):
        np.testing.assert_array_equal(every[i], tr.positions(times))
    pts = rng.uniform(-300.0, 300.0, (len(times), 4, 2))
    lengths = np.repeat([tr.length for tr in tracks], len(times))
    beams = np.repeat([tr.beam for tr in tracks], len(times))
    flat = every.reshape(-1, 3)
    together = hull_clearance(flat[:, :2], flat[:, 2], lengths, beams, np.tile(pts, (len(tracks), 1, 1)))
    for i, tr in enumerate(tracks):
        alone = hull_clearance(every[i, :, :2], every[i, :, 2], tr.length, tr.beam, pts)
        np.testing.assert_array_equal(together[i * len(times) : (i + 1) * len(times)], alone)


@pytest.mark.parametrize(
    "points, match",
    [
        (((0.0, 0.0, 0.0),), "at least two points"),
        (((0.0, 0.0, 0.0), (0.0, 1.0, 0.0)), "times must increase"),
        (((0.0, 0.0, 0.0), (1.0, 100.0, 0.0)), "needs 100 m/s"),
    ],
)
def test_bad_tracks_are_refused(points: tuple, match: str) -> None:
    with pytest.raises(ContactError, match=match):
        TrafficTrack("t", 20.0, 5.0, points)


def _with_contacts(text: str) -> str:
    return SIM2.read_text() + "\n" + text


@pytest.mark.parametrize(
    "extra, match",
    [
        ('[[contacts]]\nid = "islet"\nlength = 20.0\nbeam = 5.0\nx = 0.0\ny = 0.0\ncourse_deg = 0.0\nspeed = 1.0\n', "duplicate id"),
        ("[[contacts]]\nlength = 20.0\nbeam = 5.0\nx = 0.0\ny = 0.0\ncourse_deg = 0.0\nspeed = 1.0\ncolour = 1\n", "colour"),
        ("[[contacts]]\nlength = 20.0\nbeam = 5.0\npoints = [[0.0, 1.0]]\n", r"contacts\[0\].points"),
        ("[[contacts]]\nlength = 20.0\nbeam = 5.0\npoints = [[0.0, 0.0, 0.0], [1.0, 90.0, 0.0]]\n", "needs 90 m/s"),
        ("[[contacts]]\nbeam = 5.0\nx = 0.0\ny = 0.0\ncourse_deg = 0.0\nspeed = 1.0\n", r"contacts\[0\].length is missing"),
        ("[[contacts]]\nlength = 20.0\nbeam = 5.0\nx = 0.0\ny = 0.0\ncourse_deg = 0.0\nspeed = -1.0\n", "must be >= 0"),
    ],
)
def test_bad_contacts_in_a_scenario_name_the_entry(tmp_path: Path, extra: str, match: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(_with_contacts(extra))
    with pytest.raises(ScenarioError, match=match):
        load_scenario(path)


def test_the_crossing_scenario_reads_its_ship() -> None:
    scn = load_scenario(CROSSING)
    (ship,) = scn.contacts
    assert (ship.length, ship.beam, ship.r_o, ship.R_o) == (60.0, 12.0, scn.safe.r_r, scn.safe.R_r)
    state = ship.state_at(25.0)
    assert (state.x, state.y, state.speed) == pytest.approx((110.0, 0.0, 6.0))
    assert scn.limits.tau_r_max is not None  # realistic actuator limits
    # A scenario without contacts scores none.
    s = _score(*_short(load_scenario(SIM2), 0.2))
    assert s["min_contact_clearance_m"] is None and s["contact_violations"] == 0


def _short(scn, duration_s: float):  # type: ignore[no-untyped-def]
    scn = with_overrides(scn, duration_s=duration_s)
    traj, wall = simulate(scn)
    return scn, traj


def _score(scn, traj) -> dict:  # type: ignore[no-untyped-def]
    return summarize(scn, traj, engine="inprocess", seed=scn.seed, wall_time_s=1.0)


class _Blind:
    """An AIS picture that never shows a ship (a swarm blind to the traffic)."""

    def __init__(self, seed: int) -> None:
        pass

    def at(self, tracks: tuple, t: float, **_: object) -> tuple:
        return ()


def test_the_swarm_gives_way_to_the_crossing_ship() -> None:
    """The ship's hull crosses the swarm's line from t = 18 s to 32 s; 40 s covers the encounter
    (the whole run, every waypoint reached, is the slow test below)."""
    scn, traj = _short(load_scenario(CROSSING), 40.0)
    s = _score(scn, traj)
    assert s["contact_violations"] == 0 and s["min_contact_clearance_m"] > scn.contacts[0].r_o, s["min_contact_clearance_m"]
    assert s["pair_violations"] == 0 and s["obstacle_violations"] == 0
    # It met the ship, from the port side: the swarm stood on, then kept out of its way (the rules
    # of the road, vessel_agent/law/colregs.py), passing it at a ship's length or less.
    (e,) = s["encounters"]
    assert e["class"] == "crossing-stand-on" and e["risk"], e
    assert s["min_contact_clearance_m"] < 2.0 * scn.contacts[0].length


@pytest.mark.slow
def test_traffic_crossing_is_safe_and_every_waypoint_is_reached(monkeypatch: pytest.MonkeyPatch) -> None:
    scn = load_scenario(CROSSING)
    traj, wall = simulate(scn)
    s = _score(scn, traj)
    assert s["contact_violations"] == 0 and s["pair_violations"] == 0 and s["obstacle_violations"] == 0
    assert all(w["reached_at_s"] is not None for w in s["waypoints"]), s["waypoints"]
    # The same run with a swarm blind to the ship (no AIS picture) goes through its hull: the test can fail.
    monkeypatch.setattr(engine, "AisPicture", _Blind)
    blind, _ = simulate(with_overrides(scn, duration_s=40.0))
    b = _score(with_overrides(scn, duration_s=40.0), blind)
    assert b["contact_violations"] > 100 and b["min_contact_clearance_m"] < 0.0


def test_a_contact_moves_the_law_as_an_obstacle_would() -> None:
    """One tick of each law: a ship closing on a vessel from the side changes its command, and
    the ship's velocity matters (the same hull at rest asks less)."""
    from vessel_agent.law.state import FilterState
    from vessel_agent.law.step import contact_bodies, control_step, law_config

    for path in (SIM2, CROSSING):
        scn = load_scenario(path)
        cfg = law_config(scn)
        states = scn.initial_states()
        own = np.arange(len(states))
        x_h = np.array([*states[:, :2].mean(axis=0), 8.0])
        args = (cfg, states, own, x_h, np.zeros(3), FilterState.initial(len(states)))
        v1 = states[0, :2]
        closing = _ship(x=float(v1[0]), y=float(v1[1]) - 4.5 - 0.5 * 12.0, course=math.pi / 2, speed=6.0, heading=0.0, t=0.0)
        still = dataclasses.replace(closing, speed=0.0)
        free = control_step(*args)
        near = control_step(*args, contacts=contact_bodies([closing]))
        rest = control_step(*args, contacts=contact_bodies([still]))

        def same(a, b) -> bool:  # type: ignore[no-untyped-def]
            # The command, and the potential's gradient (the paper's saturated command can hide it).
            return np.allclose(a[0][0], b[0][0], rtol=1e-12) and np.allclose(a[1].grad[0], b[1].grad[0], rtol=1e-12)

        assert not same(free, near), path.name
        assert not same(near, rest), path.name


@pytest.mark.slow
@pytest.mark.fleet
def test_lockstep_traffic_crossing_equals_simulate(tmp_path: Path) -> None:
    """Every agent knows the scripted ship from the scenario: the multi-process run is the
    in-process one (to the float32 recording of positions)."""
    import json
    import subprocess
    import sys

    out = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "fleet_gcs.cli", "up", str(CROSSING), "--out", str(out), "--quiet", "--duration", "30"],
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    scn = with_overrides(load_scenario(CROSSING), duration_s=30.0)
    ref, _ = simulate(scn)
    with np.load(out / "trajectory.npz") as got:
        assert got["present"].all()
        assert np.hypot(*(got["state"][:, :, :2] - ref["state"][:, :, :2]).transpose(2, 0, 1)).max() < 1e-4
    summary = json.loads((out / "summary.json").read_text())
    assert summary["contact_violations"] == 0 and summary["min_contact_clearance_m"] > 3.0


def test_a_ship_that_stops_keeps_its_heading() -> None:
    """A wait on the track (a leg of no length) or a ship that never moves keeps the direction
    it had: its 200 m hull does not swing round when it stops (review finding)."""
    tr = TrafficTrack("t", 200.0, 30.0, ((0.0, 0.0, 0.0), (10.0, 0.0, 50.0), (20.0, 0.0, 50.0), (30.0, 50.0, 50.0)))
    assert tr.state_at(15.0).course == pytest.approx(math.pi / 2)  # waiting: still heading east
    assert tr.state_at(25.0).course == pytest.approx(0.0)
    moored = TrafficTrack.straight("m", 200.0, 30.0, 0.0, 0.0, math.pi / 2, 0.0)
    assert moored.state_at(50.0).course == pytest.approx(math.pi / 2) and moored.state_at(50.0).speed == 0.0


def test_a_report_that_cannot_be_a_contact_is_counted_not_raised() -> None:
    """A hull report beyond what a contact may be (here past 10⁶ m) is skipped and counted: it
    must never crash an agent's control loop or the supervisor's status (review finding)."""
    from types import SimpleNamespace

    from protocols import payloads
    from protocols import zenoh_keys as K
    from protocols.hull_reports import HullReports

    reports = HullReports(1, None, r_o=3.0, R_o=6.0)
    for vid, x in ((2, 2.0e6), (3, 10.0)):
        data = payloads.encode_state(vid, 5, 100_000, np.array([x, 0.0, 0.0, 1.0, 0.0, 0.0]))
        reports.on_sample(SimpleNamespace(key_expr=K.contact("default", vid), payload=data))
    hulls = reports.lost_hulls({1}, 0.2)
    assert [c.id for c in hulls] == ["vessel-3"] and reports.unusable == 1


@pytest.mark.realtime
@pytest.mark.fleet
def test_the_ships_report_themselves_from_their_own_process(tmp_path: Path) -> None:
    """A real-time fleet with a scripted ship runs a traffic process (services/traffic.py) that
    reports it as AIS would: `contact list` gives the ship the age of its last report, and the
    process ends with the run (exit 0, its REPORT line counted the reports)."""
    import json
    import subprocess
    import sys
    import time

    from fleet_gcs.run_folder import run_is_up

    out = tmp_path / "tc"
    gcs = [sys.executable, "-m", "fleet_gcs.cli"]
    # A command line, option beside value: the formatter would put one token per line.
    proc = subprocess.Popen([*gcs, "up", str(CROSSING), "--out", str(out), "--realtime", "--duration", "8", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        end = time.monotonic() + 60
        while not run_is_up(out) and time.monotonic() < end:
            time.sleep(0.2)
        roles = [p["role"] for p in json.loads((out / "run.json").read_text())["processes"]]
        assert roles.count("traffic") == 1 and roles.count("agent") == 6
        heard = None
        while heard is None and time.monotonic() < end:
            run = subprocess.run([*gcs, "contact", "list", "--run", str(out), "--json"], capture_output=True, text=True, timeout=30)
            rows = json.loads(run.stdout)["contacts"] if run.returncode == 0 else []
            heard = next((c for c in rows if c["id"] == "ship" and c["age_s"] is not None), None)
            time.sleep(0.3)
        # An AIS class A report of a ship at 11.7 kn comes every 10 s (model.ais).
        assert heard is not None and heard["kind"] == "traffic" and 0.0 <= heard["age_s"] < 11.0, heard
        assert heard["length_m"] == 60.0 and heard["beam_m"] == 12.0 and abs(heard["speed"] - 6.0) < 1e-6
        proc.wait(timeout=90)  # (the run's own verdict is other tests' business: real time on a busy machine)
    finally:
        if proc.poll() is None:
            proc.kill()
    summary = json.loads((out / "summary.json").read_text())
    (traffic,) = [p for p in summary["processes"] if p["role"] == "traffic"]
    assert traffic["exit_code"] == 0 and traffic["report"]["reports"] > 0


def test_ship_reports_keep_the_newest_and_leave_the_scripted_ones_to_the_schedule() -> None:
    from types import SimpleNamespace

    from protocols import payloads
    from protocols.hull_reports import ShipReports

    key = b"k" * 32
    board = ShipReports(key)
    tug = TrafficTrack.straight("tug", 20.0, 5.0, 0.0, 0.0, 0.0, 2.0)

    def sample(cid: str, t: float, under: str | None = None) -> SimpleNamespace:
        data = payloads.seal(key, payloads.encode_contact_report(tug.state_at(t), round(t * 1e6)))
        return SimpleNamespace(key_expr=f"usv/f/traffic/{under or cid}/contact", payload=data)

    board.on_sample(sample("tug", 4.0))
    board.on_sample(sample("tug", 2.0))  # older, overtaken on the way: ignored
    board.on_sample(sample("tug", 5.0, under="other"))  # under another ship's key: refused
    board.on_sample(SimpleNamespace(key_expr="usv/f/traffic/tug/contact", payload=b"not sealed"))
    assert board.malformed == 2
    ((c, age),) = board.reported(6.0)
    assert c.id == "tug" and age == pytest.approx(2.0) and c.x == pytest.approx(12.0)  # dead-reckoned from x = 8 at t = 4
    assert board.reported(6.0, unless={"tug"}) == []  # scripted: the orders' schedule is used instead
    # The agent's per-tick view names the scripted ships once (when the orders change) and then
    # costs only the others; a ship the orders stop scripting is back in it, with its last report.
    assert [c.id for c, _ in board.unscripted(6.0)] == ["tug"]
    board.script(frozenset({"tug"}))
    assert board.unscripted(6.0) == []
    board.on_sample(sample("tug", 5.0))
    assert board.unscripted(6.0) == [] and board.reported(6.0)[0][1] == pytest.approx(1.0)
    board.script(frozenset())
    ((c, age),) = board.unscripted(6.0)
    assert c.id == "tug" and age == pytest.approx(1.0)
    # An agent's board (issue 28: 500 far scripted ships): their reports are dropped by the key's
    # ship id, unread; the others' are read and checked as before.
    agent = ShipReports(key, keep_scripted=False)
    agent.script(frozenset({"tug"}))
    agent.on_sample(sample("tug", 4.0))
    agent.on_sample(SimpleNamespace(key_expr="usv/f/traffic/tug/contact", payload=b"not sealed"))
    assert (agent.skipped, agent.malformed, agent.latest) == (2, 0, {})
    agent.on_sample(SimpleNamespace(key_expr="usv/f/traffic/ferry/contact", payload=b"not sealed"))
    assert agent.malformed == 1


def test_a_ship_that_starts_on_top_of_a_vessel_is_refused(tmp_path: Path) -> None:
    """Issue 28: it passed the loader (a vessel in an obstacle's r_o is refused)."""
    v = load_scenario(SIM2).vessels[2].state
    path = tmp_path / "bad.toml"
    path.write_text(
        _with_contacts(
            f'[[contacts]]\nid = "ferry"\nlength = 30.0\nbeam = 8.0\nx = {v[0] + 5.0}\ny = {v[1]}\ncourse_deg = 0.0\nspeed = 2.0\n'
        )
    )
    with pytest.raises(ScenarioError, match=r"vessels\[\d\].*hull of contact .ferry.*inside its r_o"):
        load_scenario(path)


def _hulls(rng: np.random.Generator, count: int) -> list:
    """Ships' outlines of random size, place and heading, as the law gets them."""
    ships = [
        _ship(
            id=f"s{j}",
            length=float(rng.uniform(20.0, 120.0)),
            beam=float(rng.uniform(2.0, 20.0)),
            x=float(rng.uniform(-80, 80)),
            y=float(rng.uniform(-80, 80)),
            heading=float(rng.uniform(-4.0, 4.0)),
            t=0.0,
        )  # fmt: skip
        for j in range(count)
    ]
    return [s.outline() for s in ships]


def test_the_hulls_measured_in_one_pass_are_each_polygon_measured_alone_to_the_bit() -> None:
    """model.obstacles.outlines_faces (the realistic law's faces of every ship at once) gives the
    numbers of Polygon.nearest and faces_within one hull at a time, for points outside, inside,
    on a corner and on an edge."""
    from model.obstacles import faces_within, outlines_faces

    rng = np.random.default_rng(30)
    for trial in range(60):
        outlines = _hulls(rng, int(rng.integers(1, 7)))
        pts = rng.uniform(-120.0, 120.0, (int(rng.integers(2, 9)), 2))
        pts[0] = outlines[0].vertices[0]  # on a corner
        pts[1] = 0.5 * (np.array(outlines[-1].vertices[1]) + np.array(outlines[-1].vertices[2]))  # on an edge
        if len(pts) > 2:
            pts[2] = np.mean(outlines[0].vertices, axis=0)  # inside
        reach = rng.uniform(5.0, 60.0, len(outlines))
        verts = np.stack([o._verts for o in outlines])
        d0, n0, d, normal, on = outlines_faces(verts, np.stack([o._next for o in outlines]), pts, reach)
        for i, o in enumerate(outlines):
            e0, m0 = o.nearest(pts)
            e, em, ek = faces_within(o, pts, float(reach[i]), (e0, m0))
            for got, want in ((d0[:, i], e0), (n0[:, i], m0), (d[:, i], e), (normal[:, i], em), (on[:, i], ek)):
                assert np.array_equal(got, want, equal_nan=True), (trial, i)


def test_a_hull_outline_is_the_polygon_the_checked_constructor_makes() -> None:
    from model.obstacles import ObstacleError, Polygon

    for o in _hulls(np.random.default_rng(5), 8):
        p = Polygon(o.id, o.vertices, R_o=o.R_o, r_o=o.r_o, checked=False)
        assert o == p and o.bbox == p.bbox
        assert np.array_equal(o._verts, p._verts) and np.array_equal(o._next, p._next)
        assert np.array_equal(o.outline_points, p.outline_points)  # built on first use from the same edges
    with pytest.raises(ObstacleError, match="r_o must be < R_o"):
        Polygon.trusted("x", np.zeros((4, 2)), R_o=3.0, r_o=3.0)


def test_the_realistic_step_among_many_ships_is_the_one_ship_at_a_time_step_to_the_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """The safety layer takes every ship's faces in one block and the evasion measures every hull
    in one pass: the commands are those of one block and one hull at a time, with the ships near
    (evading) and with a swarm of several own vessels (the engine)."""
    from vessel_agent.law import evasion, realistic
    from vessel_agent.law.state import FilterState
    from vessel_agent.law.step import contact_bodies, control_step, law_config

    scn = load_scenario(CROSSING)
    cfg = law_config(scn)
    states = scn.initial_states()
    states[:, 3] = 3.0
    me = states[0, :2]
    x_h = np.array([*states[:, :2].mean(axis=0) + [30.0, 0.0], 8.0])
    ships = [
        _ship(id=f"s{j}", x=float(me[0]) + 20.0 + 5.0 * j, y=float(me[1]) - 15.0 + 6.0 * j, speed=6.0, t=0.0, heading=0.3 * j)
        for j in range(5)
    ]
    bodies = contact_bodies(ships)
    pos, times = evasion.rollout(cfg.envelope, states[0], np.array([0.0, 1.0, 2.0]), np.array([3.0, 1.5, 0.0]), 30.0)
    together = evasion.clearances(pos, times, list(bodies), 1.0)
    assert np.array_equal(together, np.min([evasion.clearances(pos, times, [b], 1.0) for b in bodies], axis=0))
    assert (together < 0.0).any()  # some candidate runs into a ship: the evasion is at work
    runs = {}
    for batched in (True, False):
        if not batched:
            monkeypatch.setattr(realistic, "_hull_batch", lambda moving: None)
        for own in (np.array([0]), np.arange(len(states))):
            tau, internals, _ = control_step(cfg, states, own, x_h, np.zeros(3), FilterState.initial(len(own)), contacts=bodies)
            runs[batched, len(own)] = (tau, internals.grad)
    for m in (1, len(states)):
        assert np.array_equal(runs[True, m][0], runs[False, m][0]) and np.array_equal(runs[True, m][1], runs[False, m][1])


def test_the_turn_rate_of_one_speed_is_the_array_one_to_the_bit() -> None:
    from vessel_agent.law.step import law_config

    env = law_config(load_scenario(CROSSING)).envelope
    speeds = np.concatenate([np.linspace(0.0, 12.0, 997), [1e-300, 3.3333333333333335, 7.0]])
    assert [env.turn_rate_at(float(u)) for u in speeds] == env.turn_rate(speeds).tolist()
