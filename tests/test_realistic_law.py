"""The realistic law (issue 11) on the realistic scenarios, in-process: safe within the limits,
late rather than unsafe, and what the scorecard says about it.

The seed sweeps (1–10 of both scenarios) and the link-fault runs are rows of `make reproduce`
(docs/reproduction.md); here one full run of Simulation 2 and shorter checks.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fleet_gcs.engine import simulate, with_overrides
from fleet_gcs.summary import summarize
from model.envelope import EnvelopeError
from model.params import LawOptions
from model.scenario import ScenarioError, load_scenario, parse_scenario
from vessel_agent.law.step import law_config

ROOT = Path(__file__).resolve().parents[1]
REAL1 = ROOT / "scenarios" / "realistic_sim1.toml"
REAL2 = ROOT / "scenarios" / "realistic_sim2.toml"
SIM2 = ROOT / "scenarios" / "paper_sim2.toml"


@pytest.fixture(scope="module")
def real2() -> tuple[dict, dict]:
    scn = load_scenario(REAL2)
    traj, wall = simulate(scn)
    return traj, summarize(scn, traj, engine="inprocess", seed=scn.seed, wall_time_s=wall)


@pytest.mark.slow  # the whole 180 s run in process: 95 s on a slow day (make test-slow)
def test_realistic_sim2_is_safe_within_the_limits_and_reaches_every_waypoint(real2) -> None:
    traj, s = real2
    assert s["law_preset"] == "realistic"
    assert s["pair_violations"] == 0 and s["obstacle_violations"] == 0, (s["min_pair_distance_m"], s["min_obstacle_clearance_m"])
    assert s["min_pair_distance_m"] > 3.0
    assert all(w["reached_at_s"] is not None for w in s["waypoints"]), s["waypoints"]
    pl = s["plausibility"]
    assert pl["tau_u_peak_n"] <= 450e3 + 1e-6 and pl["tau_r_peak_nm"] <= 1.5e6 + 1e-6
    # The law stays inside them by design: it is not the plant's clipping that keeps it there.
    assert np.abs(traj["tau"][:-1, :, 0]).max() <= 450e3 * (1 + 1e-9)
    assert np.abs(traj["tau"][:-1, :, 1]).max() <= 1.5e6 * (1 + 1e-9)
    assert pl["r_peak_rads"] < 0.2  # the paper's law spins these hulls at up to 8.8 rad/s


@pytest.mark.slow  # the whole 180 s run in process: 95 s on a slow day (make test-slow)
def test_realistic_sim2_is_late_not_unsafe(real2) -> None:
    _, s = real2
    first, second = s["waypoints"][0], s["waypoints"][1]
    # Due at 20 s and 40 s; a hull that needs 20 s for a 90° turn cannot make it: met late.
    assert first["arrival_delay_s"] > 0 and second["arrival_delay_s"] > 0
    assert first["reached_at_s"] == pytest.approx(first["arrival_delay_s"] + first["time_s"])
    assert s["waypoints_reached"] == 3 and s["max_arrival_delay_s"] == max(w["arrival_delay_s"] for w in s["waypoints"])


@pytest.mark.slow  # the whole 180 s run in process: 95 s on a slow day (make test-slow)
def test_realistic_sim2_goes_round_the_islet_and_through_the_channel(real2) -> None:
    traj, _ = real2
    x, y = traj["state"][:, :, 0], traj["state"][:, :, 1]
    # Every vessel passes the channel's middle (x = 152) between its banks (the banks are at y ≈ 82–85 and 115–119).
    for i in range(x.shape[1]):
        k = int(np.argmax(x[:, i] > 152.0))
        assert k > 0 and 88.0 < y[k, i] < 112.0, (i, y[k, i])


def test_the_paper_law_with_the_same_limits_is_unsafe() -> None:
    """What the realistic law fixes (issue 11: 113 pair-violation ticks, 1319 inside r_o): the
    paper's law as the paper has it (no mission-layer route: ``routes`` off)."""
    scn = load_scenario(REAL2)
    paper = LawOptions.preset("default").with_overrides(routes=False)
    scn = dataclasses.replace(with_overrides(scn, duration_s=60.0), options=paper, law_preset="default")
    traj, wall = simulate(scn)
    s = summarize(scn, traj, engine="inprocess", seed=scn.seed, wall_time_s=wall)
    assert s["pair_violations"] > 0 and s["obstacle_violations"] > 0
    assert s["plausibility"]["tau_r_saturated_share"] > 0.5


def test_realistic_sim1_reaches_the_first_points_of_the_track_safely() -> None:
    scn = with_overrides(load_scenario(REAL1), duration_s=95.0)  # the second point is reached at 84 s
    traj, wall = simulate(scn)
    s = summarize(scn, traj, engine="inprocess", seed=scn.seed, wall_time_s=wall)
    assert s["pair_violations"] == 0
    assert s["waypoints"][0]["reached_at_s"] is not None and s["waypoints"][1]["reached_at_s"] is not None
    assert s["waypoints"][0]["arrival_delay_s"] > 0  # the target's pace is beyond these hulls


def test_the_paper_scenarios_score_without_limits() -> None:
    scn = with_overrides(load_scenario(SIM2), duration_s=10.0)
    traj, wall = simulate(scn)
    s = summarize(scn, traj, engine="inprocess", seed=scn.seed, wall_time_s=wall)
    pl = s["plausibility"]
    assert pl["tau_u_limit_n"] is None and pl["tau_u_saturated_share"] == 0.0
    assert pl["tau_r_peak_nm"] > 1e8  # the paper's law asks for impossible moments (trap 13)
    assert s["link_faults"] is None and s["swarm_faults"] is None


def test_an_actuators_table_makes_realistic_the_default_and_it_needs_both_limits() -> None:
    import tomllib

    data = tomllib.loads(REAL2.read_text())
    del data["law"]["preset"]
    assert parse_scenario(data).law_preset == "realistic"
    del data["actuators"]["tau_r_max"]
    with pytest.raises(ScenarioError, match="tau_u_max and tau_r_max"):
        parse_scenario(data)
    data = tomllib.loads(SIM2.read_text())
    data["law"]["preset"] = "realistic"
    with pytest.raises(ScenarioError, match=r"\[actuators\]"):
        parse_scenario(data)
    data = tomllib.loads(REAL2.read_text())
    data["gains"]["xi_r_max"] = 0.1  # more yaw disturbance than the reserve can reject
    with pytest.raises(ScenarioError, match="yaw reserve"):
        parse_scenario(data)
    data = tomllib.loads(REAL2.read_text())
    data["realistic"] = {"brake_share": 1.5}
    with pytest.raises(ScenarioError, match="brake_share"):
        parse_scenario(data)
    data["realistic"] = {"no_such_knob": 1.0}
    with pytest.raises(ScenarioError, match="unknown key"):
        parse_scenario(data)


def test_the_realistic_options_need_the_envelope() -> None:
    with pytest.raises(ValueError, match="envelope"):
        LawOptions(safety="cbf")
    cfg = law_config(load_scenario(SIM2))
    with pytest.raises(EnvelopeError):
        dataclasses.replace(cfg, options=LawOptions.preset("realistic"))


# The swarm-link faults (12 s) run in the slow tier; the command-link faults in `make test`.
@pytest.mark.parametrize(
    "faults", [{"link_delay_ticks": 2, "link_loss": 0.1}, pytest.param({"swarm_delay_ticks": 5, "swarm_loss": 0.2}, marks=pytest.mark.slow)]
)
def test_seeded_link_faults_change_the_run_and_repeat_exactly(faults: dict) -> None:
    base = with_overrides(load_scenario(REAL2), duration_s=6.0)
    ref, _ = simulate(base)
    scn = with_overrides(base, **faults)
    a, _ = simulate(scn)
    b, _ = simulate(scn)
    assert np.array_equal(a["state"], b["state"])
    assert not np.array_equal(a["state"], ref["state"])
    s = summarize(scn, a, engine="inprocess", seed=scn.seed, wall_time_s=1.0)
    key = "link_faults" if "link_loss" in faults else "swarm_faults"
    assert s[key] == {
        "delay_ticks": next(v for k, v in faults.items() if "delay" in k),
        "loss": next(v for k, v in faults.items() if "loss" in k),
    }


def test_link_delay_holds_the_command_for_the_delayed_ticks() -> None:
    scn = with_overrides(load_scenario(REAL2), duration_s=2.0, link_delay_ticks=3)
    traj, _ = simulate(scn)
    # The plant applies nothing until the first command arrives, then the command of 3 ticks before.
    assert not traj["tau_applied"][:3].any()
    limits = np.array([450e3, 1.5e6])
    np.testing.assert_allclose(traj["tau_applied"][3:-1], np.clip(traj["tau"][:-4], -limits, limits))


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"link_delay_ticks": -1}, "link-delay-ticks"),
        ({"link_loss": 1.0}, "link-loss"),
        ({"swarm_loss": float("nan")}, "swarm-loss"),
        ({"swarm_delay_ticks": 10**6}, "swarm-delay-ticks"),
    ],
)
def test_bad_fault_options_are_refused_by_name(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        with_overrides(load_scenario(REAL2), **kw)


def _area(rng: np.random.Generator) -> tuple:
    """Circles and polygons of several vertex counts, a large one among them."""
    from model.obstacles import Circle, Polygon

    out: list = []
    for j in range(int(rng.integers(2, 7))):
        cx, cy = (float(v) for v in rng.uniform(-60.0, 60.0, 2))
        if rng.random() < 0.35:
            out.append(Circle(f"c{j}", cx, cy, float(rng.choice([0.0, rng.uniform(1.0, 15.0)])), R_o=12.0, r_o=4.0))
            continue
        k = int(rng.choice([3, 5, 9, 80]))  # 80: above OutlineSet.MAX_VERTICES, measured alone
        angles = np.linspace(0.0, 2 * np.pi, k, endpoint=False) + rng.uniform(0.0, 0.3 * 2 * np.pi / k, k)  # star-shaped: simple
        radii = rng.uniform(6.0, 20.0, k)
        pts = tuple((cx + float(r * np.cos(a)), cy + float(r * np.sin(a))) for r, a in zip(radii, angles))
        out.append(Polygon(f"p{j}", pts, R_o=10.0, r_o=3.0))
    return tuple(out)


def test_an_areas_obstacles_measured_together_are_each_measured_alone_to_the_bit() -> None:
    from model.obstacles import OutlineSet, faces_within

    rng = np.random.default_rng(31)
    for trial in range(40):
        area = tuple(o for o in _area(rng) if OutlineSet.takes(o))
        if not area:
            continue
        pts = rng.uniform(-80.0, 80.0, (7, 2))
        first = area[0]
        pts[0] = first.vertices[0] if hasattr(first, "vertices") else (first.x, first.y)  # on a corner, or a circle's centre
        reach = rng.uniform(5.0, 40.0, len(area))
        d0, n0, d, normal, on = OutlineSet(area).faces(pts, reach)
        for i, o in enumerate(area):
            e0, m0 = o.nearest(pts)
            e, em, ek = faces_within(o, pts, float(reach[i]), (e0, m0))
            f = e.shape[1]
            assert np.array_equal(d0[:, i], e0) and np.array_equal(n0[:, i], m0), (trial, i)
            assert np.array_equal(on[:, i, :f], ek) and not on[:, i, f:].any(), (trial, i)
            assert np.array_equal(np.where(ek, d[:, i, :f], 0.0), np.where(ek, e, 0.0)), (trial, i)
            assert np.array_equal(np.where(ek[..., None], normal[:, i, :f], 0.0), np.where(ek[..., None], em, 0.0)), (trial, i)


def test_the_realistic_step_among_fixed_obstacles_taken_together_is_the_one_at_a_time_step_to_the_bit(monkeypatch) -> None:
    """The safety layer takes runs of small obstacles as one block (realistic._fixed_runs): the
    commands are those of one block per obstacle, for one own vessel (an agent) and for all."""
    from vessel_agent.law import realistic
    from vessel_agent.law.state import FilterState
    from vessel_agent.law.step import control_step

    scn = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "realistic_sim2.toml")
    rng = np.random.default_rng(7)
    got: dict = {}
    for together in (True, False):
        if not together:
            monkeypatch.setattr(realistic, "_fixed_runs", lambda obstacles: [(i, i + 1, None) for i in range(len(obstacles))])
        rng = np.random.default_rng(7)
        for trial in range(12):
            area = _area(rng)
            cfg = law_config(dataclasses.replace(scn, obstacles=area))
            states = scn.initial_states()
            states[:, :2] = rng.uniform(-50.0, 50.0, (len(states), 2))
            states[:, 2] = rng.uniform(-np.pi, np.pi, len(states))
            states[:, 3] = rng.uniform(0.0, 5.0, len(states))
            x_h = np.array([*states[:, :2].mean(axis=0) + rng.uniform(-30.0, 30.0, 2), 8.0])
            for own in (np.array([0]), np.arange(len(states))):
                tau, internals, _ = control_step(cfg, states, own, x_h, np.zeros(3), FilterState.initial(len(own)))
                got[together, trial, len(own)] = (tau, internals.grad)
                if together and len(own) > 1:
                    open_water = dataclasses.replace(cfg, obstacles=())
                    free = control_step(open_water, states, own, x_h, np.zeros(3), FilterState.initial(len(own)))[0]
                    got["moved", trial] = not np.array_equal(tau, free)
    assert sum(got.pop(("moved", t)) for t in range(12)) >= 6  # the obstacles were in reach and bound the commands
    for key, (tau, grad) in got.items():
        if key[0]:
            other = got[False, key[1], key[2]]
            assert np.array_equal(tau, other[0]) and np.array_equal(grad, other[1]), key
