"""Zenoh keys and payloads: round trips, and rejection of everything malformed."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from model.scenario import load_scenario
from protocols import payloads as P
from protocols import zenoh_keys as K

SIM2 = Path(__file__).resolve().parents[1] / "scenarios" / "paper_sim2.toml"


def test_keys_carry_the_fleet_and_reject_bad_names() -> None:
    assert K.state("alpha", 3) == "usv/alpha/vessel/3/state"
    assert K.state("alpha") == "usv/alpha/vessel/*/state"
    assert K.orders("bravo") == "usv/bravo/orders"
    assert K.vessel_id_of("usv/alpha/vessel/17/telemetry") == 17
    for bad in ("", "a/b", "*", "a$", "fleet#1", "x" * 64, "-lead"):
        with pytest.raises(K.KeyError_):
            K.check_fleet(bad)
    for bad in ("usv/a/vessel/x/state", "usv/a/vessel/0/state", "usv/a/vessel/251/state", "usv/a/orders"):
        with pytest.raises(K.KeyError_):
            K.vessel_id_of(bad)


def test_state_round_trip_and_rejections() -> None:
    s = np.array([1.5, -2.25, 3.0, 4.0, -0.5, 0.125])
    data = P.encode_state(7, 123, 2_460_000, s)
    msg = P.decode_state(data)
    assert (msg.vessel_id, msg.tick, msg.time_usec) == (7, 123, 2_460_000)
    assert np.array_equal(msg.state, s)
    with pytest.raises(P.PayloadError, match="bytes"):
        P.decode_state(data[:-1])
    with pytest.raises(P.PayloadError, match="magic"):
        P.decode_state(b"XYZ" + data[3:])
    with pytest.raises(P.PayloadError, match="version"):
        P.decode_state(data[:3] + bytes([9]) + data[4:])
    with pytest.raises(P.PayloadError, match="type"):
        P.decode_state(data[:4] + b"T" + data[5:])
    with pytest.raises(P.PayloadError, match="not finite"):
        P.decode_state(P.encode_state(7, 1, 1, np.array([math.nan, 0, 0, 0, 0, 0])))
    with pytest.raises(P.PayloadError, match="absurd"):
        P.decode_state(P.encode_state(7, 1, 1, np.array([1e9, 0, 0, 0, 0, 0])))
    with pytest.raises(P.PayloadError, match="vessel_id"):
        P.decode_state(P.encode_state(0, 1, 1, s))
    with pytest.raises(P.PayloadError, match="too short"):
        P.decode_state(b"")


def test_telemetry_round_trip() -> None:
    m = P.TelemetryMsg(
        3,
        9,
        180_000,
        np.arange(6.0),
        np.array([1e6, -2e8]),
        0.1,
        2.0,
        3.0,
        2.9,
        1.2,
        0.01,
        -0.02,
        np.array([1.0, 2.0, 0.5]),
        np.array([0.3, -0.4]),
        np.array([5.0, 6.0]),
        1,
        0,
        6,
        2,
    )
    [d] = P.decode_telemetry(P.encode_telemetry(m))
    for f in (
        "vessel_id",
        "tick",
        "time_usec",
        "theta",
        "speed",
        "speed_d",
        "surge_d",
        "psi_d",
        "s1",
        "s2",
        "pair_clamps",
        "obstacle_clamps",
        "roster",
        "stale",
    ):
        assert getattr(d, f) == getattr(m, f), f
    for f in ("state", "tau", "e_h", "grad", "pdot_d"):
        assert np.array_equal(getattr(d, f), getattr(m, f)), f
    bad = dataclasses.replace(m, speed=math.inf)
    with pytest.raises(P.PayloadError, match="non-finite"):
        P.decode_telemetry(P.encode_telemetry(bad))
    # Several ticks in one sample (an agent sends 0.1 s of ticks at a time): each comes back.
    ticks = [dataclasses.replace(m, tick=9 + k, time_usec=180_000 + 20_000 * k, speed=2.0 + k) for k in range(5)]
    back = P.decode_telemetry(P.encode_telemetry(*ticks))
    assert [(b.tick, b.time_usec, b.speed) for b in back] == [(t.tick, t.time_usec, t.speed) for t in ticks]
    with pytest.raises(P.PayloadError, match="ticks must increase"):
        P.decode_telemetry(P.encode_telemetry(ticks[1], ticks[0]))
    with pytest.raises(P.PayloadError, match="must be 792 bytes"):
        P.decode_telemetry(P.encode_telemetry(*ticks[:4])[:-1])
    with pytest.raises(P.PayloadError, match="1…50 ticks"):
        P.decode_telemetry(P.encode_telemetry(m)[:7] + b"\x00" + P.encode_telemetry(m)[8:])
    with pytest.raises(ValueError, match="1…50 ticks"):
        P.telemetry_sample(3, [P.encode_telemetry_record(m)] * 51)


def _orders_doc() -> dict:
    scn = load_scenario(SIM2)
    data = P.encode_orders(P.OrdersMsg(4, scn.vessel_ids, scn.orders, scn.obstacles, start_at=1.7e9))
    return json.loads(data)


def test_orders_round_trip() -> None:
    scn = load_scenario(SIM2)
    msg = P.decode_orders(json.dumps(_orders_doc()).encode())
    assert msg.seq == 4 and msg.vessels == scn.vessel_ids and msg.start_at == 1.7e9
    assert msg.orders == scn.orders
    assert [o.id for o in msg.obstacles] == [o.id for o in scn.obstacles]
    assert msg.obstacles[0] == scn.obstacles[0]
    assert msg.obstacles[1].vertices == scn.obstacles[1].vertices


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d.update(version=2), "version"),
        (lambda d: d.pop("seq"), "missing"),
        (lambda d: d.update(extra=1), "unknown"),
        (lambda d: d.update(seq=-1), "seq"),
        (lambda d: d.update(vessels=[1, 1]), "duplicate"),
        (lambda d: d.update(vessels=[]), "vessels"),
        (lambda d: d["orders"].update(kind="teleport"), "kind"),
        (lambda d: d["orders"].update(sigma_values=[0.0, 7.0]), "sigma_d"),
        (lambda d: d["orders"].update(times=[0.0, 40.0, 20.0]), "increasing"),
        (lambda d: d["orders"]["points"].__setitem__(0, [1e12, 0.0]), "absurd"),
        (lambda d: d["orders"]["points"].__setitem__(0, ["a", 0.0]), "finite number"),
        (lambda d: d["obstacles"][1].update(points=[[0, 0], [10, 10], [10, 0], [0, 10]]), "self-intersecting"),
        (lambda d: d["obstacles"][0].update(r_o=30.0), "r_o"),
        (lambda d: d["obstacles"][0].update(kind="blob"), "kind"),
        # Found by the fuzz test: a tiny spacing asked numpy for ~1e172 outline points.
        (lambda d: d["obstacles"][1].update(spacing_m=3.638744207662635e-171), "outline points"),
        (lambda d: d["obstacles"][1].update(points=[[float(i), 0.0] for i in range(2001)]), "at most 2000 points"),
        (lambda d: d.update(start_at=-5), "start_at"),
    ],
)
def test_orders_rejections(mutate, needle: str) -> None:
    doc = _orders_doc()
    mutate(doc)
    with pytest.raises(P.PayloadError, match=needle):
        P.decode_orders(json.dumps(doc).encode())


@pytest.mark.parametrize("data", [b"", b"\xff\xfe", b"[]", b"null", b"{", json.dumps({"version": 1}).encode()])
def test_orders_garbage(data: bytes) -> None:
    with pytest.raises(P.PayloadError):
        P.decode_orders(data)


def test_sealed_state_is_checked_against_its_key() -> None:
    key = b"k" * 32
    data = P.seal(key, P.encode_state(3, 10, 200_000, np.arange(6.0)))
    assert P.decode_sealed_state(key, "usv/default/vessel/3/state", data).vessel_id == 3
    with pytest.raises(P.PayloadError, match="does not match its key"):
        P.decode_sealed_state(key, "usv/default/vessel/4/state", data)
    with pytest.raises(P.PayloadError, match="not a vessel key"):
        P.decode_sealed_state(key, "usv/default/orders", data)
    with pytest.raises(P.PayloadError, match="fleet signature"):
        P.decode_sealed_state(b"x" * 32, "usv/default/vessel/3/state", data)


def test_the_fleet_seal_is_hmac_sha256_whatever_keys_came_before() -> None:
    """The seal keeps a few keys' HMACs set up; with many keys in turn (more than it keeps), each
    payload's tag is still HMAC-SHA256 of its key, truncated, and another key's tag is refused."""
    import hmac

    body = P.encode_state(3, 10, 200_000, np.arange(6.0))
    keys = [bytes([k]) * 32 for k in range(3 * P._MAX_MACS)]
    for _ in range(2):
        for key in keys:
            sealed = P.seal(key, body)
            assert sealed == body + hmac.digest(key, body, "sha256")[: P.TAG_BYTES]
            assert P.unseal(key, sealed) == body
            with pytest.raises(P.PayloadError, match="fleet signature"):
                P.unseal(bytes([255]) * 32, sealed)
    assert len(P._MACS) <= P._MAX_MACS


def test_binary_payload_sizes_are_those_protocols_readme_gives() -> None:
    """protocols/README.md states each binary payload's size; they are what the encoders make."""
    readme = (Path(__file__).resolve().parents[1] / "protocols" / "README.md").read_text()
    state = P.encode_state(1, 5, 100, np.zeros(6))
    tele = P.TelemetryMsg(
        1, 2, 3, np.zeros(6), np.zeros(2), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.zeros(3), np.zeros(2), np.zeros(2), 0, 0, 6, 0
    )
    batches = [P.encode_state_batch(5, [P.StateMsg(i + 1, 5, 100, np.zeros(6)) for i in range(n)]) for n in (1, 4)]
    per_vessel = (len(batches[1]) - len(batches[0])) // 3
    fixed = len(batches[0]) - per_vessel
    assert f"STATE (binary, {len(state)} bytes)" in readme
    one, two = len(P.encode_telemetry(tele)), len(P.encode_telemetry(tele, dataclasses.replace(tele, tick=3)))
    assert f"TELEMETRY (binary, {2 * one - two} + {two - one}·k bytes)" in readme
    assert f"STATES (binary, {fixed} + {per_vessel}·n bytes)" in readme


# ------------------------------------------------------------------ JSON replies


def test_order_acks_and_status_replies_survive_the_wire():
    ack = P.OrderAck(vessel_id=3, ok=False, seq=None, reason="stale seq")
    assert P.decode_order_ack(P.encode_order_ack(ack)) == ack
    st = P.VesselStatus(
        vessel_id=4,
        zid="z",
        started=1.7e9,
        mode="lockstep",
        tick=12,
        state=(1.0, 2.0, 0.5, 3.0, 0.1, -0.01),
        state_age_s=0.02,
        orders_seq=2,
        recent_states=(P.StateMsg(4, 11, 0, np.arange(6.0)),),
        roster=(1, 4),
        counters={"ticks": 12},
    )
    back = P.decode_status(P.encode_status(st))
    assert back.state == st.state and back.roster == (1, 4) and back.counters == {"ticks": 12} and back.tick == 12
    assert [m.tick for m in back.recent_states] == [11] and np.array_equal(back.recent_states[0].state, np.arange(6.0))


@pytest.mark.parametrize(
    "data, problem",
    [
        (b"\xff", "not UTF-8 JSON"),
        (b"[]", "not a JSON object"),
        (b'{"vessel_id": 0, "ok": true, "seq": 1}', "vessel_id must be an integer in 1"),
        (b'{"vessel_id": 2, "ok": "yes", "seq": 1}', "ok must be true or false"),
        (b'{"vessel_id": 2, "ok": true, "seq": 1.5, "reason": ""}', "seq must be an integer or null"),
    ],
)
def test_a_malformed_ack_is_refused(data, problem):
    with pytest.raises(P.PayloadError, match=problem):
        P.decode_order_ack(data)


@pytest.mark.parametrize(
    "change, problem",
    [
        ({"state": [1, 2, 3]}, "state must be 6 numbers"),
        ({"state": [float("nan")] * 6}, "finite"),
        ({"state_age_s": "old"}, "state_age_s must be a finite number"),
        ({"mode": 3}, "mode and zid must be strings"),
        ({"roster": [1, "2"]}, "roster must be a list of vessel ids"),
        ({"recent_states": [[1, [0, 0, 0]]]}, "recent state"),
    ],
)
def test_a_malformed_status_is_refused(change, problem):
    doc = {
        "version": 1,
        "vessel_id": 2,
        "zid": "z",
        "started": 1.0,
        "mode": "lockstep",
        "tick": 3,
        "state": None,
        "state_age_s": None,
        "orders_seq": 1,
        "recent_states": [],
        "roster": [2],
        "counters": {},
    }
    with pytest.raises(P.PayloadError, match=problem):
        P.decode_status(json.dumps({**doc, **change}).encode())


def test_route_round_trip_and_rejections() -> None:
    msg = P.RouteMsg(3, 120, 2, ((20.0, 0.0), (62.5, -45.25), (170.0, 0.0)), 1, (("ship", "head-on"), ("ais-257000123", "overtaken")))
    assert P.decode_route(P.encode_route(msg)) == msg
    doc = json.loads(P.encode_route(msg))
    for field, value, match in (
        ("points", [[1.0, 2.0]], "2…1000"),
        ("points", [[1.0, float("nan")], [0.0, 0.0]], "finite"),
        ("vessel_id", 0, "vessel_id"),
        ("seq", -1, "seq"),
        ("type", "orders", "expected type 'route'"),
        ("encounters", [["ship"]], "pair"),
        ("encounters", [["ship", 3]], "pair"),
        ("encounters", [["", "head-on"]], "pair"),
        ("encounters", {"ship": "head-on"}, "list"),
        ("encounters", [["s", "h"]] * 65, "at most 64"),
    ):
        bad = dict(doc, **{field: value})
        with pytest.raises(P.PayloadError, match=match):
            P.decode_route(json.dumps(bad).encode())
    with pytest.raises(P.PayloadError, match="unknown fields"):
        P.decode_route(json.dumps(dict(doc, extra=1)).encode())


def test_orders_carry_contacts_and_cleared_hulls() -> None:
    from model.contacts import TrafficTrack

    scn = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "traffic_crossing.toml")
    ship = TrafficTrack.straight("tug", 20.0, 5.0, 10.0, -40.0, 1.2, 3.0, t0=12.5, r_o=3.0, R_o=6.0)
    msg = P.OrdersMsg(4, scn.vessel_ids, scn.orders, scn.obstacles, None, (*scn.contacts, ship), ((3, 20_000_000),))
    back = P.decode_orders(P.encode_orders(msg))
    assert back == msg and back.contacts[-1].state_at(20.0) == ship.state_at(20.0)
    doc = json.loads(P.encode_orders(msg))
    for mutate, match in (
        (lambda d: d["contacts"].append(dict(d["contacts"][0])), "duplicate ids"),
        (lambda d: d["contacts"][0].update(points=[[0.0, 0.0, 0.0]]), "2…"),
        (lambda d: d["contacts"][0].update(length=-1.0), "length"),
        (lambda d: d["cleared"].append([0, 5]), "cleared"),
        (lambda d: d.pop("cleared"), "missing"),
    ):
        bad = json.loads(json.dumps(doc))
        mutate(bad)
        with pytest.raises(P.PayloadError, match=match):
            P.decode_orders(json.dumps(bad).encode())


def test_one_tick_record_schema_serves_the_law_the_payload_and_both_records():
    """protocols/tick_record.py names every per-tick field once: the payload's fields, what the
    agent reads off the law's Internals, and the columns of both engines' trajectories."""
    import dataclasses

    from fleet_gcs.collector import vessel_layout
    from fleet_gcs.engine import simulate
    from model.scenario import load_scenario
    from protocols import tick_record as TR
    from vessel_agent.law.state import Internals

    names = [f.name for f in TR.TICK_FIELDS]
    assert [f.name for f in dataclasses.fields(P.TelemetryMsg)] == ["vessel_id", "tick", "time_usec", *names]
    law_fields = {f.name for f in dataclasses.fields(Internals)}
    assert {f.name for f in TR.INTERNALS_FIELDS} <= law_fields
    assert set(vessel_layout(3)) == {"present", "adrift", *names}
    scn = dataclasses.replace(load_scenario("scenarios/paper_sim2.toml"), duration_s=0.1)
    rec, _ = simulate(scn)
    for f in TR.LAW_FIELDS:
        assert rec[f.name].shape == (scn.ticks + 1, len(scn.vessel_ids), *f.shape), f.name
        assert rec[f.name].dtype == (np.float64 if f.kind == "f" else np.int32), f.name
    # The law's internals of a tick go into the payload unchanged.
    k = 3
    msg = P.TelemetryMsg(1, k, 0, rec["state"][k, 0], rec["tau"][k, 0], roster=3, stale=0,
                         **{f.name: rec[f.name][k, 0] if f.shape else rec[f.name][k, 0].item() for f in TR.INTERNALS_FIELDS})  # fmt: skip
    [back] = P.decode_telemetry(P.encode_telemetry(msg))
    for f in TR.LAW_FIELDS:
        np.testing.assert_array_equal(getattr(back, f.name), rec[f.name][k, 0], err_msg=f.name)
    assert (
        P._TELEMETRY_HEAD.size + P._TELEMETRY_RECORD.size == 8 + 12 + 8 * TR.WIRE_FLOATS + 2 * len(TR.COUNT_FIELDS) == 204
    )  # header, a tick
