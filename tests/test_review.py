"""The Rerun review: map geometry, colours, and the stored blueprint against the logged entities.

The screenshots themselves (`make screenshots`) need the viewer and a software Vulkan driver and
take minutes; these tests check, without a viewer, what makes a view empty or a map wrong.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import numpy as np
import pytest

from fleet_gcs import map_geometry as mg
from fleet_gcs.cli import main
from fleet_gcs.review import empty_views, view_queries
from model.obstacles import Circle, Polygon
from model.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]

BANK = load_scenario(ROOT / "scenarios" / "paper_sim2.toml").obstacles[1]  # the wavy east bank
L_SHAPE = Polygon("L", ((0, 0), (60, 0), (60, 15), (15, 15), (15, 80), (0, 80)), R_o=10.0, r_o=5.0)


@pytest.mark.parametrize("obstacle", [BANK, L_SHAPE, Circle("c", 5.0, 5.0, 3.0, R_o=8.0, r_o=4.0)], ids=lambda o: o.id)
@pytest.mark.parametrize("share", [0.5, 1.0])
def test_band_lies_outside_at_its_distance_and_covers_the_whole_curve(obstacle, share: float) -> None:
    from model.obstacles import clearance

    d = share * obstacle.R_o
    strips = mg.band(obstacle, d)
    pts = np.vstack(strips)
    clr = clearance(obstacle, pts)
    assert np.all(clr > 0) and np.allclose(clr, d, atol=1e-6)  # outside, exactly at d (issue: 98.8 % were inside)
    # Coverage: every point of a fine grid that lies at clearance d is near a drawn point.
    x0, y0, x1, y1 = obstacle.bbox
    gx, gy = np.meshgrid(np.linspace(x0 - d - 1, x1 + d + 1, 400), np.linspace(y0 - d - 1, y1 + d + 1, 400))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    on_curve = grid[np.abs(clearance(obstacle, grid) - d) < 0.05]
    assert len(on_curve) > 50
    nearest = np.min(np.linalg.norm(on_curve[:, None, :] - pts[None, ::2, :], axis=2), axis=1)
    assert nearest.max() < 1.2


@pytest.mark.parametrize("distance", [0.0, 3.0, 11.5])
def test_a_ships_band_placed_at_its_poses_is_the_band_of_its_hull_there(distance: float) -> None:
    """The review draws a ship's hull and r_o band from one body-frame outline placed at every
    pose (500 ships of a harbour: 240 s of the supervisor's flush, when each pose had its own band
    sampled by the polygon rule). The placed curve is closed and lies at exactly r_o from the hull
    the ship has at that pose, and the placed hull is that hull's corners."""
    from model.contacts import Contact, hull_clearance

    poses = np.array([[10.0, -20.0, 0.3], [-400.0, 7.5, -2.9], [0.0, 0.0, np.pi / 2]])
    hulls = mg.placed(mg.rectangle(60.0, 12.0), poses[:, :2], poses[:, 2])
    bands = mg.placed(mg.rectangle_band(60.0, 12.0, distance), poses[:, :2], poses[:, 2])
    for k, (x, y, psi) in enumerate(poses):
        ship = Contact("s", "traffic", 60.0, 12.0, x, y, psi, 5.0, 0.0)
        assert np.allclose(hulls[k], np.vstack([ship.corners(), ship.corners()[:1]]))
        assert np.allclose(bands[k, 0], bands[k, -1])  # closed
        clr = hull_clearance(np.array([[x, y]]), np.array([psi]), 60.0, 12.0, bands[k][None])[0]
        assert np.allclose(clr, distance, atol=1e-9)
        gaps = np.hypot(*np.diff(bands[k], axis=0).T)
        assert gaps.max() <= 60.0 + 1e-9 and (distance == 0.0 or gaps[gaps < 6.0].max() <= 0.5 + 1e-9)
    with pytest.raises(ValueError, match="band distance"):
        mg.rectangle_band(60.0, 12.0, -1.0)


def test_far_ships_are_drawn_in_batches_and_every_pose_reaches_the_recording(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A ship far from every vessel is drawn once FAR_DRAW_SPAN_S of its track is pending, a near
    one at every flush; after close, each has exactly one hull and one band per 10 Hz sample, as a
    ship sent at every flush had (none lost, none twice)."""
    import dataclasses

    from rerun.chunk import RrdReader

    from fleet_gcs import telemetry as tm
    from fleet_gcs.engine import simulate, with_overrides
    from model.contacts import TrafficTrack

    base = with_overrides(load_scenario(ROOT / "scenarios" / "traffic_crossing.toml"), duration_s=14.0)
    far = TrafficTrack.straight("far", 40.0, 8.0, 5000.0, 3000.0, 2.0, 4.0)
    scn = dataclasses.replace(base, contacts=(*base.contacts, far))
    traj, _ = simulate(scn)
    monkeypatch.setattr(tm, "FAR_DRAW_SPAN_S", 5.0)  # a batch within the run, and the rest at the end
    tele = tm.RerunTelemetry(scn, tmp_path / "t.rrd", engine="test", seed=1)
    tele.set_ships(0.0, scn.contacts)
    K = len(traj["t"])
    for k0 in range(0, K, 100):  # 2 s flushes, as a lockstep supervisor makes them
        tele.send_ticks(traj, k0, min(k0 + 99, K - 1))
        if k0 == 0:
            assert ("far", 0.0) in tele._undrawn and ("ship", 0.0) not in tele._undrawn  # the far one waits, the near one is on the map
    assert ("far", 0.0) in tele._undrawn  # drawn twice, 5 s of poses each time; the last 2 s wait ...
    tele.close()  # ... until the end
    rows: dict[str, int] = {}
    for c in RrdReader(tmp_path / "t.rrd").stream().filter(content=["/map/world/contacts/**"]).to_chunks():
        if not c.is_static:
            rows[str(c.entity_path)] = rows.get(str(c.entity_path), 0) + c.num_rows
    samples = round(float(traj["t"][-1]) / tm.SAMPLE_S) + 1
    for ship in ("ship", "far"):
        assert rows[f"/map/world/contacts/{ship}/hull"] == samples and rows[f"/map/world/contacts/{ship}/r_o"] == samples, rows


def test_a_ship_added_and_removed_between_two_flushes_is_drawn(tmp_path: Path) -> None:
    """A lockstep fleet runs on between the supervisor's flushes: a ship added at 2 s and removed
    at 3.5 s, both within one flush of 0-6 s (`fleet-gcs contact add`, then `remove`), is drawn
    at its 10 Hz poses from 2 s to 3.5 s, and the flush after it knows it no more. Before, it was
    never drawn: the flush came after its removal."""
    import dataclasses

    from rerun.chunk import RrdReader

    from fleet_gcs import telemetry as tm
    from fleet_gcs.engine import simulate, with_overrides
    from model.contacts import TrafficTrack

    scn = with_overrides(load_scenario(ROOT / "scenarios" / "paper_sim1.toml"), duration_s=8.0)
    traj, _ = simulate(scn)
    tug = TrafficTrack.straight("tug", 30.0, 6.0, 300.0, 300.0, 0.0, 2.0)
    tele = tm.RerunTelemetry(dataclasses.replace(scn, contacts=()), tmp_path / "t.rrd", engine="test", seed=1)
    tele.set_ships(2.0, (tug,))
    tele.set_ships(3.5, ())
    tele.send_ticks(traj, 0, 300)  # 0-6 s, after both
    assert not tele._leaving and not tele._undrawn
    tele.send_ticks(traj, 301, len(traj["t"]) - 1)
    tele.close()
    rows: dict[str, int] = {}
    for c in RrdReader(tmp_path / "t.rrd").stream().filter(content=["/map/world/contacts/**"]).to_chunks():
        if not c.is_static:
            rows[str(c.entity_path)] = rows.get(str(c.entity_path), 0) + c.num_rows
    # 15 poses at 10 Hz from 2 s to 3.5 s, and the clear at 3.5 s (on each of its entities).
    poses = round(1.5 / tm.SAMPLE_S)
    assert rows["/map/world/contacts/tug/hull"] == poses + 1 and rows["/map/world/contacts/tug/r_o"] == 15 + 1, rows
    assert rows["/map/world/contacts/tug/track"] == 1, rows


def test_a_long_recording_goes_to_parts_each_compacted_that_open_as_one_recording(tmp_path: Path) -> None:
    """A recording longer than a part: the file sink moves on to telemetry.2.rrd, .3.rrd, ... Every
    part is one recording (the same id), opens alone (its blueprint, statics and the styles that
    came during the run: a ship added, a route), is compacted once closed (a few chunks per entity,
    where a flush made one each), and together they hold every tick once, in order."""
    import dataclasses

    from rerun.chunk import RrdReader

    from fleet_gcs import telemetry as tm
    from fleet_gcs.engine import simulate, with_overrides
    from fleet_gcs.run_folder import open_command, recording_files
    from model.contacts import TrafficTrack

    scn = with_overrides(load_scenario(ROOT / "scenarios" / "paper_sim1.toml"), duration_s=5.9)
    traj, _ = simulate(scn)
    n, K = len(scn.vessel_ids), len(traj["t"])
    first = tmp_path / "telemetry.rrd"
    tele = tm.RerunTelemetry(dataclasses.replace(scn, contacts=()), first, engine="test", seed=1, part_rows=100 * n)
    tug = TrafficTrack.straight("tug", 30.0, 6.0, 300.0, 300.0, 0.0, 2.0)
    for k0 in range(0, K, 20):  # 0.4 s flushes: five to a part
        if k0 == 60:
            tele.set_ships(1.2, (tug,))
            tele.send_route(1.2, None, ((0.0, 0.0), (100.0, 50.0)))
        tele.send_ticks(traj, k0, min(k0 + 19, K - 1))
    tele.close()
    files = recording_files(first)
    assert files == tele.paths and [f.name for f in files] == ["telemetry.rrd", "telemetry.2.rrd", "telemetry.3.rrd"]
    assert not list(tmp_path.glob("*.optimizing"))
    assert open_command(files) == f"rerun {first} {tmp_path / 'telemetry.[0-9]*.rrd'}"
    ticks, t_last = 0, -1.0
    for k, part in enumerate(files):
        reader = RrdReader(part)
        assert [r.recording_id for r in reader.recordings()] == [tele.recording_id] and reader.blueprints(), part
        assert empty_views(part) == [], part  # every view has something to show in this part alone
        chunks = list(reader.stream().to_chunks())
        static = {str(c.entity_path) for c in chunks if c.is_static}
        assert {f"/map/world/obstacles/{o.id}/shore" for o in scn.obstacles} <= static
        assert {f"/vessel/{vid}/psi" for vid in scn.vessel_ids} <= static  # the series styles
        if k >= 1:  # parts opened after the ship and the route came
            assert {"/map/world/contacts/tug/hull", "/map/world/route/swarm", "/swarm/min/contact"} <= static, part
        psi = [c for c in chunks if str(c.entity_path) == f"/vessel/{scn.vessel_ids[0]}/psi" and not c.is_static]
        assert len(psi) <= 2, (part, len(psi))  # compacted (written: one chunk per flush)
        times = np.concatenate([c.to_record_batch().column("sim_time").to_numpy() for c in psi]).astype(float) / 1e9
        assert times.min() > t_last, part  # the parts follow each other
        t_last, ticks = float(times.max()), ticks + len(times)
    assert ticks == K  # every tick once


def test_hatching_lies_inside_the_polygon() -> None:
    from model.obstacles import clearance

    for poly in (BANK, L_SHAPE):
        lines = mg.hatch(poly, 3.0)
        assert len(lines) > 5
        mids = np.array([0.5 * (a + b) for a, b in lines])
        assert np.all(clearance(poly, mids) < 0)


def test_palette_separates_vessels_and_hulls_point_along_the_heading() -> None:
    colors = [np.array(mg.vessel_color(i), dtype=float) for i in range(50)]
    assert len({tuple(c) for c in colors}) == 50
    first = colors[:8]
    assert min(np.linalg.norm(a - b) for a, b in itertools.combinations(first, 2)) > 60  # eight clearly apart
    hulls = mg.hull_markers(np.array([[10.0, 20.0]]), np.array([np.pi / 2]), 3.0)
    assert hulls.shape == (1, 6, 2) and np.allclose(hulls[0, 0], [10.0, 21.5])  # bow 1.5 m ahead, north


def test_a_view_matching_nothing_is_reported(tmp_path: Path) -> None:
    """The check finds the defect the old blueprint had (`vessel/*/theta`: Rerun takes no inner
    `*`), so a passing check means something."""
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream("usv-test", recording_id="bad-blueprint")
    rrd = tmp_path / "bad.rrd"
    bp = rrb.Blueprint(
        rrb.Horizontal(
            rrb.TimeSeriesView(name="good", origin="/", contents=["+ /vessel/1/theta"]),
            rrb.TimeSeriesView(name="bad", origin="vessel", contents=["vessel/*/theta"]),
        )
    )
    rec.save(str(rrd), default_blueprint=bp)
    for k in range(3):
        rec.set_time("sim_time", duration=0.1 * k)
        rec.log("vessel/1/theta", rr.Scalars(0.1 * k))
    rec.flush()
    rec.disconnect()
    problems = empty_views(rrd)
    assert len(problems) == 1 and "'bad'" in problems[0] and "vessel/*/theta" in problems[0]


def _colours(rrd: Path) -> dict[str, tuple[int, ...]]:
    from rerun.chunk import RrdReader

    out = {}
    for chunk in RrdReader(rrd).stream().to_chunks():
        if not chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for column in batch.schema.names:
            if column.endswith(":colors"):
                value = batch.column(column).to_pylist()[-1]
                if value:
                    out[str(chunk.entity_path)] = value[0]
    return out


@pytest.mark.parametrize("scenario", ["paper_sim1", "realistic_sim2"])
def test_review_of_other_kinds_has_no_empty_view_and_one_colour_per_vessel(tmp_path: Path, scenario: str) -> None:
    """A moving-target track (Simulation 1) and a scenario with actuator limits (their lines in
    Figs. 9, 10): every view filled, and each vessel one colour in the map, its trail and every plot."""
    out = tmp_path / scenario
    assert main(["simulate", str(ROOT / "scenarios" / f"{scenario}.toml"), "--out", str(out), "--quiet", "--duration", "3"]) == 0
    rrd = out / "telemetry.rrd"
    names = {v.name for v in view_queries(rrd)}
    assert len(names) == 12 and any("Fig. 6" in n for n in names) and any("Whole path" in n for n in names)
    assert empty_views(rrd) == []
    colours = _colours(rrd)
    scn = load_scenario(ROOT / "scenarios" / f"{scenario}.toml")
    seen = set()
    for i, vid in enumerate(scn.vessel_ids):
        want = mg.vessel_color(i)
        for path in (
            f"/map/world/vessel/{vid}",
            f"/map/world/trail/{vid}",
            f"/vessel/{vid}/theta",
            f"/vessel/{vid}/V",
            f"/vessel/{vid}/tau_u_kN",
            f"/vessel/{vid}/r",
        ):
            got = colours[path]
            assert tuple(int(got) >> s & 0xFF for s in (24, 16, 8)) == want, (path, hex(got), want)
        seen.add(want)
    assert len(seen) == len(scn.vessel_ids)
    if scenario == "realistic_sim2":
        assert "/limits/tau_u/max" in colours and "/limits/tau_r/min" in colours
