"""The scorecard (fleet_gcs/summary.py) on the obstacles that were in force, and on a run where nothing ran."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fleet_gcs.engine import simulate, with_overrides
from fleet_gcs.summary import summarize
from model.obstacles import Circle
from model.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def short_run():  # type: ignore[no-untyped-def]
    scn = with_overrides(load_scenario(ROOT / "scenarios" / "paper_sim2.toml"), duration_s=2.0)
    traj, _ = simulate(scn)
    return scn, traj


def _summary(scn, traj, **kw):  # type: ignore[no-untyped-def]
    return summarize(scn, traj, engine="test", seed=scn.seed, wall_time_s=1.0, **kw)


def test_by_default_the_scenarios_obstacles_over_the_whole_run(short_run) -> None:  # type: ignore[no-untyped-def]
    scn, traj = short_run
    default = _summary(scn, traj)
    spans = [(o, 0, len(traj["t"])) for o in scn.obstacles]
    assert _summary(scn, traj, obstacles_in_force=spans) == default
    assert default["obstacle_violations"] == 0 and default["min_obstacle_clearance_m"] > 0


def test_an_obstacle_added_at_run_time_is_scored_from_when_it_was_in_force(short_run) -> None:  # type: ignore[no-untyped-def]
    scn, traj = short_run
    K = len(traj["t"])
    x, y = traj["state"][60, 0, :2]
    late = Circle("added-late", float(x), float(y), 0.0, 2000.0, 1000.0)  # r_o = 1 km: every vessel is inside it
    spans = [*[(o, 0, K) for o in scn.obstacles], (late, 40, K)]
    got = _summary(scn, traj, obstacles_in_force=spans)
    assert got["obstacle_violations"] == K - 40  # the rows it was in force, not before
    assert got["obstacle_violations_by_obstacle"]["added-late"] == K - 40
    assert got["min_obstacle_clearance_by_obstacle_m"]["added-late"] < 1.0
    removed = _summary(scn, traj, obstacles_in_force=[*spans[:-1], (late, 10, 20)])  # in force for ten rows only
    assert removed["obstacle_violations"] == 10


def test_a_run_where_nothing_ran_claims_no_clearance(short_run) -> None:  # type: ignore[no-untyped-def]
    scn, traj = short_run
    empty = dict(traj, present=np.zeros(traj["state"].shape[:2], dtype=bool))
    got = _summary(scn, empty)
    # It used to report the clearance of vessels parked at 10¹² m: 1.4·10¹² m.
    assert got["min_obstacle_clearance_m"] is None and got["obstacle_violations"] == 0
    assert got["min_pair_distance_m"] is None


def test_obstacle_spans_merge_while_unchanged_however_many_orders_came() -> None:
    """Issue 28: every order made a new span per obstacle, so scoring grew with orders × run length."""
    from fleet_gcs.collector import _merged_spans
    from model.obstacles import Circle

    reef, buoy = Circle("reef", 0.0, 0.0, 5.0, 6.0, 3.0), Circle("buoy", 50.0, 0.0, 1.0, 4.0, 2.0)
    moved = Circle("buoy", 60.0, 0.0, 1.0, 4.0, 2.0)
    hist = [(10 * k, (reef, buoy)) for k in range(200)]  # 200 orders that left both in force
    hist += [(2000, (reef,)), (2100, (reef, buoy)), (2200, (reef, moved))]
    spans = _merged_spans(hist, 2500)
    assert spans == [(reef, 0, 2501), (buoy, 0, 2000), (buoy, 2100, 2200), (moved, 2200, 2501)]


def test_the_run_verdict_and_its_exit_code_are_pure() -> None:
    """fleet_gcs.verdict (issue 29: the finish as a pure exit code): every outcome against the
    exit-code table, and who left the fleet from the agents' reports and the telemetry."""
    from fleet_gcs.exit_codes import EXIT_INTERRUPTED, EXIT_LOST, EXIT_OK, EXIT_UNSAFE
    from fleet_gcs.verdict import exit_code, left_the_fleet

    def code(outcome: str, **kw: object) -> int:
        facts = {"lost": [], "scored_lost": [], "unsafe": False, "disk_error": False, "interrupted": False, **kw}
        return exit_code(outcome, **facts)  # type: ignore[arg-type]

    assert code("complete") == EXIT_OK and code("complete", unsafe=True) == EXIT_UNSAFE
    assert code("complete", lost=[3]) == EXIT_LOST and code("complete", scored_lost=[{"id": 3}]) == EXIT_LOST
    assert code("down") == EXIT_OK and code("down", unsafe=True) == EXIT_UNSAFE  # an ordinary end
    assert code("down", lost=[3]) == EXIT_OK  # stopped when told to: not lost
    assert code("down", scored_lost=[{"id": 3}]) == EXIT_LOST
    assert code("interrupted") == EXIT_INTERRUPTED and code("complete", interrupted=True) == EXIT_INTERRUPTED
    assert code("stalled") == EXIT_LOST and code("no vessel left in the fleet") == EXIT_LOST
    assert code("complete", disk_error=True) == EXIT_LOST and code("down", disk_error=True) == EXIT_LOST
    # Vessel 2 stopped at tick 50 (its agent and its telemetry); vessel 3 has no report and its telemetry ends at 98
    # (within the grace of 2); vessel 4 has neither.
    assert left_the_fleet([1, 2, 3, 4], {1: 100, 2: 50, 3: None}, [100, 50, 98, -1], 100, 2) == [2, 4]
    assert left_the_fleet([1, 2], {}, [100, 99], 100, 0) == [2]


def _why(path_xy: np.ndarray, target: tuple[float, float], *, window: int, stalls: list | None = None) -> tuple[dict, list | None]:
    """The arrival diagnosis of a centroid path (one row per 0.02 s) against a target from t = 0."""
    from fleet_gcs.summary import REACHED_RADIUS, _approach, _missed_because
    from fleet_gcs.trajectory_store import MemStore

    t = 0.02 * np.arange(len(path_xy))
    store = MemStore(len(t), window=window, arrays={"t": t, "centroid": np.asarray(path_xy, dtype=float)})
    d = np.hypot(*(path_xy - np.array(target)).T)
    hit = np.flatnonzero(d < REACHED_RADIUS)
    reached = float(t[hit[0]]) if hit.size else None
    w = {"reached_at_s": reached, "target": [*target, 8.0], "leg_start_s": 0.0} | _approach(store, np.array(target), 0.0, reached)
    return w, _missed_because(w, stalls or [])


@pytest.mark.parametrize("window", [7, 100, 100_000])  # the store's read windows: a stay near the target crosses them
def test_the_scorecard_says_why_a_waypoint_was_missed(window: int) -> None:
    s = np.linspace(0.0, 1.0, 3000)[:, None]
    # Straight in to 1 m off it: reached, no reason.
    w, why = _why(np.hstack([100.0 * s, 0.0 * s]) + [0.0, 1.0], (100.0, 0.0), window=window)
    assert why is None and w["closest_m"] < 3.0  # until it was reached
    # Past it 5 m to the side, and 20 m on: an overshoot, not circling.
    w, why = _why(np.hstack([120.0 * s, 0.0 * s + 5.0]), (100.0, 0.0), window=window)
    assert why == ["overshoot"] and w["closest_m"] == pytest.approx(5.0, abs=0.05)
    # Round it twice at 4 m, having come in from 50 m off to one side: circling (and past it on the way round).
    ang = np.linspace(0.0, 4.0 * np.pi, 6000)
    ring = np.stack([100.0 + 4.0 * np.cos(ang), 4.0 * np.sin(ang)], axis=1)
    come = np.hstack([100.0 + 4.0 * s, -50.0 + 50.0 * s])
    w, why = _why(np.vstack([come, ring]), (100.0, 0.0), window=window)
    assert why == ["overshoot", "circling"] and w["closest_m"] == pytest.approx(4.0, abs=0.05)
    # Half-way round, at 4 m: not circling.
    half = ring[:1500]
    assert "circling" not in _why(np.vstack([come, half]), (100.0, 0.0), window=window)[1]
    # Still getting nearer when the run ended; stopped 10 m short: held off.
    assert _why(np.hstack([80.0 * s, 0.0 * s]), (100.0, 0.0), window=window)[1] == ["still_closing"]
    stop = np.vstack([np.hstack([90.0 * s, 0.0 * s]), np.full((1000, 2), [90.0, 0.0])])
    assert _why(stop, (100.0, 0.0), window=window)[1] == ["held_off"]
    stall = [{"goal": [100.0, 0.0], "end_s": 70.0, "start_s": 60.0}]
    assert _why(stop, (100.0, 0.0), window=window, stalls=stall)[1] == ["stalled"]


def _banks(width: float) -> tuple:
    """Two banks 100 m long along x from x = 0, ``width`` apart round y = 0."""
    from model.obstacles import Polygon

    h = 0.5 * width
    return (
        Polygon("north", ((0.0, h), (100.0, h), (100.0, h + 30.0), (0.0, h + 30.0)), R_o=10.0, r_o=5.0),
        Polygon("south", ((0.0, -h - 30.0), (100.0, -h - 30.0), (100.0, -h), (0.0, -h)), R_o=10.0, r_o=5.0),
    )


def test_the_water_is_as_wide_as_the_narrowest_chord_through_a_point() -> None:
    from model.obstacles import Circle
    from model.passages import chord_widths

    banks = _banks(20.0)
    got = chord_widths(np.array([[50.0, 0.0], [50.0, 7.0], [10.0, -9.0], [50.0, 20.0], [-60.0, 0.0]]), banks, reach=200.0)
    assert got[:3] == pytest.approx([20.0, 20.0, 20.0], abs=1e-9)  # across the channel, wherever in it
    assert got[3] == 0.0  # on land
    assert got[4] > 100.0  # out in the open, beside the banks' ends
    islets = (Circle("a", 0.0, 10.0, 3.0, R_o=10.0, r_o=4.0), Circle("b", 0.0, -10.0, 3.0, R_o=10.0, r_o=4.0))
    assert chord_widths(np.array([[0.0, 0.0], [0.0, 5.0]]), islets) == pytest.approx([14.0, 14.0], abs=0.05)


def test_the_scorecard_lists_the_passages_a_run_went_through() -> None:
    """A centroid run along a channel: a passage from its mouth to its end where the formation is
    wider than the water, none where the water is wider than the formation."""
    from fleet_gcs.summary import PASSAGE_STEP_S, _passages
    from fleet_gcs.trajectory_store import MemStore
    from model.passages import OUTER_SPREAD

    scn = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper_sim2.toml")
    n, dt = len(scn.vessel_ids), scn.timing.control_period_s
    t = dt * np.arange(10_001)  # 200 s at 1 m/s, from x = -50
    cen = np.stack([-50.0 + t, np.zeros_like(t)], axis=1)
    dmin = np.full(len(t), 4.0)
    dmin[7000] = 2.0  # a pair under r_r once, at x = 90: in the channel
    # The formation asked for: 2·1.2·√(6·σ_d) + 2·5 m, σ_d of the orders (8 m², then 7: 26.6 m, then 25.6 m).
    arrays = {"t": t, "centroid": cen, "dmin": dmin}
    for window in (333, None):
        store = MemStore(len(t), window=window, arrays=arrays)
        narrow = _passages(scn, store, [(o, 0, len(t)) for o in _banks(20.0)], dt, len(t))
        assert len(narrow) == 1, narrow
        p = narrow[0]
        assert p["entered_s"] == pytest.approx(50.0, abs=PASSAGE_STEP_S + dt) and p["left_s"] == pytest.approx(
            150.0, abs=PASSAGE_STEP_S + dt
        )
        at = p["where"][0] + 50.0  # [s]: the centroid runs at 1 m/s from x = -50
        need = 2.0 * OUTER_SPREAD * np.sqrt(n * scn.orders.sigma_d(at)) + 10.0
        assert p["narrowest_m"] == pytest.approx(20.0) and p["needed_m"] == pytest.approx(need)
        assert p["pair_violations"] == 1 and p["min_pair_distance_m"] == 2.0
        assert _passages(scn, store, [(o, 0, len(t)) for o in _banks(30.0)], dt, len(t)) == []  # 30 m > 26.6 m
