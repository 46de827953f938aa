"""Property-based tests: every decoder, driven by generated inputs (500 each under `make test`,
10 000 under `make reliability`: the Hypothesis profiles of conftest.py), either returns a
valid value or raises its own documented error; nothing else escapes, and a rejected input
changes no state (issue 5: bad input gets a clear error and changes nothing)."""

from __future__ import annotations

import json
import math
import struct

import ledger
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import mavlink as pm
from protocols import payloads as P

FUZZ = settings()  # the loaded profile's: max_examples, no deadline, no database (conftest.py)


def _mutations(valid: bytes) -> st.SearchStrategy[bytes]:
    """Random bytes, truncations, bit flips and splices of a valid payload."""
    flips = st.lists(st.tuples(st.integers(0, max(len(valid) - 1, 0)), st.integers(1, 255)), max_size=6).map(
        lambda fl: bytes(b ^ dict(fl).get(i, 0) for i, b in enumerate(valid))
    )
    return st.one_of(
        st.binary(max_size=400),
        st.integers(0, len(valid)).map(lambda k: valid[:k]),
        flips,
        st.binary(max_size=40).map(lambda tail: valid + tail),
    )


def _decoded_or_tallied(decode, data: bytes, input_class: str, test: str):  # type: ignore[no-untyped-def]
    """``decode(data)``, or None when it raises PayloadError; either way counted in the ledger."""
    try:
        msg = decode(data)
    except P.PayloadError:
        ledger.tally(input_class, test, rejected=True)
        return None
    ledger.tally(input_class, test, rejected=False)
    return msg


VALID_STATE = P.encode_state(3, 10, 200_000, np.array([1.0, 2.0, 0.5, 4.0, 0.1, 0.01]))


@FUZZ
@given(_mutations(VALID_STATE))
def test_decode_state_never_crashes(data: bytes) -> None:
    msg = _decoded_or_tallied(P.decode_state, data, "Zenoh STATE payload", "test_decode_state_never_crashes")
    if msg is None:
        return
    assert 1 <= msg.vessel_id <= 250 and np.all(np.isfinite(msg.state))


_TICK = P.TelemetryMsg(3, 9, 1, np.arange(6.0), np.zeros(2), 0, 0, 0, 0, 0, 0, 0, np.zeros(3), np.zeros(2), np.zeros(2), 0, 0, 6, 0)
VALID_TELEMETRY = P.encode_telemetry(_TICK, P.TelemetryMsg(**{**{f: getattr(_TICK, f) for f in _TICK.__slots__}, "tick": 10}))


@FUZZ
@given(_mutations(VALID_TELEMETRY))
def test_decode_telemetry_never_crashes(data: bytes) -> None:
    msgs = _decoded_or_tallied(P.decode_telemetry, data, "Zenoh TELEMETRY payload", "test_decode_telemetry_never_crashes")
    if msgs is None:
        return
    assert 1 <= len(msgs) <= P.MAX_TELEMETRY_TICKS and all(a.tick < b.tick for a, b in zip(msgs, msgs[1:]))
    assert all(np.all(np.isfinite(m.state)) and np.all(np.isfinite(m.tau)) for m in msgs)


VALID_BATCH = P.encode_state_batch(
    10, [P.StateMsg(v, 10 - (v == 2), 200_000, np.array([1.0 * v, 2.0, 0.5, 4.0, 0.1, 0.01])) for v in (1, 2, 5)]
)


@FUZZ
@given(_mutations(VALID_BATCH))
def test_decode_state_batch_never_crashes(data: bytes) -> None:
    got = _decoded_or_tallied(P.decode_state_batch, data, "Zenoh STATES batch (state hub)", "test_decode_state_batch_never_crashes")
    if got is None:
        return
    tick, msgs = got
    ids = [m.vessel_id for m in msgs]
    assert len(set(ids)) == len(ids) and all(1 <= v <= 250 for v in ids)
    assert all(m.tick <= tick and np.all(np.isfinite(m.state)) for m in msgs)


@FUZZ
@given(
    st.one_of(
        st.none(),
        st.integers(),
        st.text(max_size=4),
        st.lists(st.integers(), max_size=3),
        st.fixed_dictionaries(
            {
                "vessel_id": st.integers(-1, 300),
                "recent_states": st.lists(
                    st.lists(
                        st.one_of(st.integers(-2, 10), st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=7)),
                        min_size=2,
                        max_size=2,
                    ),
                    max_size=3,
                ),
            }
        ),
    )
)
def test_decode_recent_states_never_crashes(doc: object) -> None:
    msgs = _decoded_or_tallied(
        P.decode_recent_states, doc, "agent status: recent states (hub fallback)", "test_decode_recent_states_never_crashes"
    )
    if msgs is None:
        return
    assert len(msgs) <= 2 and all(1 <= m.vessel_id <= 250 and m.tick >= 0 and np.all(np.isfinite(m.state)) for m in msgs)


def _orders_doc() -> dict:
    return {
        "version": 1,
        "type": "orders",
        "seq": 3,
        "vessels": [1, 2],
        "start_at": None,
        "orders": {
            "kind": "waypoints",
            "times": [0.0, 20.0],
            "points": [[100.0, 100.0], [200.0, 100.0]],
            "sigma_times": [0.0],
            "sigma_values": [8.0],
        },
        "obstacles": [
            {"kind": "circle", "id": "a", "x": 5.0, "y": 5.0, "radius": 0.0, "R_o": 20.0, "r_o": 10.0},
            {
                "kind": "polygon",
                "id": "b",
                "points": [[0, 0], [10, 0], [10, 10]],
                "R_o": 10.0,
                "r_o": 5.0,
                "distance": "exact",
                "spacing_m": 0.5,
            },
        ],
        "contacts": [
            {
                "id": "ship",
                "length": 60.0,
                "beam": 12.0,
                "points": [[0.0, -100.0, 50.0], [40.0, 100.0, 50.0]],
                "r_o": 3.0,
                "R_o": 6.0,
                "extends": False,
                "course": 0.0,
            }
        ],
        "cleared": [[3, 1000000]],
    }


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**12), 10**12) | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


def _replace_somewhere(doc: object, path: list[int], value: object) -> object:
    """Replace one node of the document, chosen by ``path``, with ``value``."""
    if not path or not isinstance(doc, (dict, list)) or not doc:
        return value
    keys = list(doc.keys()) if isinstance(doc, dict) else list(range(len(doc)))
    k = keys[path[0] % len(keys)]
    out = dict(doc) if isinstance(doc, dict) else list(doc)
    out[k] = _replace_somewhere(out[k], path[1:], value)  # type: ignore[index]
    return out


@FUZZ
@given(st.lists(st.integers(0, 50), max_size=5), JSON_VALUES, st.booleans())
def test_decode_orders_never_crashes(path: list[int], value: object, raw: bool) -> None:
    doc = _replace_somewhere(_orders_doc(), path, value)
    try:
        data = json.dumps(doc).encode() if not raw else json.dumps(doc)[: max(1, len(path) * 7)].encode()
    except (ValueError, TypeError):
        return
    msg = _decoded_or_tallied(P.decode_orders, data, "Zenoh ORDERS payload", "test_decode_orders_never_crashes")
    if msg is None:
        return
    assert msg.seq >= 0 and len(msg.vessels) >= 1
    assert all(math.isfinite(t) for t in msg.orders.times) and all(s > 0 for s in msg.orders.sigma_values)


_plant = pm.new_link(4, pm.PLANT_COMPONENT)
_agent = pm.new_link(4, pm.AGENT_COMPONENT)
VALID_ODOMETRY = pm.odometry(_plant, 20_000, np.array([50.0, 60.0, 1.0, 5.0, 0.2, 0.01]))
VALID_COMMAND = pm.actuator_controls(_agent, 20_000, np.array([1e5, 1e7]), lockstep=True)[0]


@FUZZ
@given(_mutations(VALID_ODOMETRY + VALID_COMMAND))
def test_mavlink_datagrams_never_crash_the_decoders(data: bytes) -> None:
    rx = pm.new_link(4, pm.AGENT_COMPONENT)
    msgs, leftover = pm.parse_datagram(rx, data)
    assert leftover >= 0
    usable = 0
    for msg in msgs:
        kind = msg.get_type()
        try:
            if kind == "ODOMETRY":
                rep = pm.decode_odometry(msg)
                assert np.all(np.isfinite(rep.state)) and -math.pi <= rep.state[2] <= math.pi
                usable += 1
            elif kind == "HIL_ACTUATOR_CONTROLS":
                cmd = pm.decode_actuator_controls(msg)
                assert np.all(np.abs(cmd.tau) <= [pm.TAU_U_SCALE, pm.TAU_R_SCALE])
                usable += 1
        except pm.MavlinkPayloadError:
            pass
    # The parser is left clean for the next datagram: a valid one still decodes.
    clean = [m.get_type() for m in pm.parse_datagram(rx, VALID_ODOMETRY)[0]] == ["ODOMETRY"]
    ledger.tally(
        "MAVLink datagram", "test_mavlink_datagrams_never_crash_the_decoders", rejected=usable < 2 or leftover > 0, state_changed=not clean
    )
    assert clean


@FUZZ
@given(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=16, max_size=16),
)
def test_hostile_field_values_are_rejected(x: float, y: float, controls: list[float]) -> None:
    tx = pm.new_link(4, pm.PLANT_COMPONENT)
    try:
        data = tx.odometry_encode(1, 1, 12, x, y, 0.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21).pack(tx)
    except (struct.error, OverflowError):
        data = b""
    refused = not data  # pymavlink itself would not encode the value
    for msg in pm.parse_datagram(pm.new_link(4, pm.AGENT_COMPONENT), data)[0]:
        try:
            rep = pm.decode_odometry(msg)
            assert np.all(np.isfinite(rep.state))
        except pm.MavlinkPayloadError:
            refused = True
    try:
        data = _agent.hil_actuator_controls_encode(1, controls, 0, 0).pack(_agent)
    except (struct.error, OverflowError):
        data = b""
        refused = True
    for msg in pm.parse_datagram(pm.new_link(4, pm.PLANT_COMPONENT), data)[0]:
        try:
            cmd = pm.decode_actuator_controls(msg)
            assert np.all(np.isfinite(cmd.tau))
        except pm.MavlinkPayloadError:
            refused = True
    # One example = one hostile odometry and one hostile command; rejected if either was refused.
    ledger.tally("MAVLink field values (NaN, inf, out of range)", "test_hostile_field_values_are_rejected", rejected=refused)


@FUZZ
@given(st.lists(st.integers(0, 50), max_size=4), JSON_VALUES)
def test_ground_station_commands_never_crash(path: list[int], value: object) -> None:
    from protocols.commands import COMMAND_TYPES, CommandError, decode_command

    base = {"version": 1, "cmd": "goto", "x": 1.0, "y": 2.0, "sigma": 7.0, "nonce": "0123456789ab", "issued_at": 1.8e9}
    doc = _replace_somewhere(base, path, value)
    try:
        data = json.dumps(doc).encode()
    except (ValueError, TypeError):
        return
    try:
        issued = decode_command(data)
    except CommandError:
        ledger.tally("Ground-station command payload", "test_ground_station_commands_never_crash", rejected=True)
        return
    ledger.tally("Ground-station command payload", "test_ground_station_commands_never_crash", rejected=False)
    assert isinstance(issued.command, COMMAND_TYPES) and 8 <= len(issued.nonce) <= 64


def _latch_with_orders():  # type: ignore[no-untyped-def]
    import dataclasses
    from pathlib import Path

    from model.scenario import load_scenario
    from vessel_agent.law.step import law_config
    from vessel_agent.orders_latch import OrdersLatch

    scn = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "paper_sim2.toml")
    latch = OrdersLatch(dataclasses.replace(law_config(scn), obstacles=()), vessel_id=1, fleet="f")
    good = P.encode_orders(P.OrdersMsg(5, scn.vessel_ids, scn.orders, scn.obstacles))
    assert latch.apply(good, origin="test")[0]
    return latch


_LATCH = None


@FUZZ
@given(st.lists(st.integers(0, 50), max_size=5), JSON_VALUES)
def test_rejected_orders_change_nothing_in_the_agent(path: list[int], value: object) -> None:
    global _LATCH
    if _LATCH is None:
        _LATCH = _latch_with_orders()
    latch = _LATCH
    before_orders, before_cfg = latch.orders, latch.cfg
    doc = _replace_somewhere(_orders_doc(), path, value)
    doc = dict(doc) if isinstance(doc, dict) else doc
    if isinstance(doc, dict):
        doc["seq"] = 4 if not isinstance(doc.get("seq"), int) or isinstance(doc.get("seq"), bool) else doc["seq"]
    try:
        data = json.dumps(doc).encode()
    except (ValueError, TypeError):
        return
    ok, seq, reason = latch.apply(data, origin="fuzz")
    changed = latch.orders is not before_orders or latch.cfg is not before_cfg
    ledger.tally(
        "ORDERS to a running agent", "test_rejected_orders_change_nothing_in_the_agent", rejected=not ok, state_changed=changed and not ok
    )
    if latch.orders is not before_orders:
        # Only a valid, newer order may replace the one in force; put the old one back.
        assert ok and seq == latch.orders.seq > before_orders.seq
        latch.orders, latch.cfg = before_orders, before_cfg
    else:
        assert latch.cfg is before_cfg


@FUZZ
@given(st.lists(st.integers(0, 60), max_size=4), JSON_VALUES)
def test_scenario_loader_never_crashes(path: list[int], value: object) -> None:
    import tomllib
    from pathlib import Path

    from model.scenario import ScenarioError, parse_scenario

    global _SCN_DOC
    if "_SCN_DOC" not in globals():
        _SCN_DOC = tomllib.loads((Path(__file__).resolve().parents[1] / "scenarios" / "paper_sim1.toml").read_text())
    doc = _replace_somewhere(_SCN_DOC, path, value)
    try:
        scn = parse_scenario(doc, path="fuzz.toml")
    except ScenarioError as exc:
        ledger.tally("Scenario file", "test_scenario_loader_never_crashes", rejected=True)
        assert str(exc).startswith("fuzz.toml")
        return
    ledger.tally("Scenario file", "test_scenario_loader_never_crashes", rejected=False)
    assert scn.duration_s > 0 and len(scn.vessels) >= 1


TOKENS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**9), 10**9).map(str),
    st.sampled_from(["--sigma", "--radius", "--id", "--timeout", "--json", "--fleet", "nan", "-inf", "1e309", "", "-", "--"]),
    st.text(max_size=10),
)
CLIENT_COMMANDS = [["goto"], ["sigma"], ["obstacle", "add", "circle"], ["obstacle", "remove"], ["hold"], ["down"], ["status"]]


@FUZZ
@given(st.sampled_from(CLIENT_COMMANDS), st.lists(TOKENS, max_size=6))
def test_ground_station_cli_arguments_never_crash(command: list[str], tokens: list[str]) -> None:
    """argv of the client commands: exits 2 with a message, or sends a command the supervisor
    accepts. The network send is replaced by a recorder (it is what is being observed)."""
    import contextlib
    import io
    import tempfile

    import fleet_gcs.commands as C
    from fleet_gcs.cli import build_parser

    global _KEY_FILE, _PARSER
    if "_KEY_FILE" not in globals():
        _KEY_FILE = tempfile.mkdtemp() + "/fleet.key"
        pm.create_key_file(_KEY_FILE)
        _PARSER = build_parser()  # what `fleet-gcs` main() builds, once
    sent: list[bytes] = []

    def recorder(fleet, connect, zconf, payload, timeout, key):  # type: ignore[no-untyped-def]
        sent.append(P.unseal(key, P.seal(key, payload)))
        return None  # nobody answers

    argv = [*command, *tokens, "--connect", "tcp/127.0.0.1:9", "--fleet-key-file", _KEY_FILE]
    err = io.StringIO()
    real_send, C.send = C.send, recorder
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                args = _PARSER.parse_args(argv)
                rc = args.func(args)
            except SystemExit as exc:  # argparse
                rc = exc.code
    finally:
        C.send = real_send
    from protocols.commands import decode_command

    if sent:
        decode_command(sent[0])  # what the CLI sends, the supervisor accepts
    else:
        assert rc == 2 and "error" in err.getvalue(), (argv, rc, err.getvalue())
    ledger.tally("Ground-station CLI arguments", "test_ground_station_cli_arguments_never_crash", rejected=not sent)


VALID_STATUS = json.dumps(
    {
        "version": 1,
        "vessel_id": 3,
        "zid": "ab12",
        "started": 1.8e9,
        "mode": "lockstep",
        "tick": 40,
        "state": [1.0, 2.0, 0.5, 3.0, 0.1, -0.01],
        "state_age_s": 0.01,
        "orders_seq": 2,
        "recent_states": [[39, [1.0, 2.0, 0.5, 3.0, 0.1, -0.01]], [40, [1.1, 2.0, 0.5, 3.0, 0.1, -0.01]]],
        "roster": [1, 2, 3],
        "counters": {"ticks": 40},
    }
).encode()
VALID_ACK = json.dumps({"version": 1, "vessel_id": 3, "ok": True, "seq": 2, "reason": "applied"}).encode()


@FUZZ
@given(st.lists(st.integers(0, 50), max_size=4), JSON_VALUES)
def test_status_and_ack_replies_never_crash(path: list[int], value: object) -> None:
    """What the supervisor (status, order acks) and a falling-back agent (status) decode."""
    for valid, decode, name in (
        (VALID_STATUS, P.decode_status, "agent status reply"),
        (VALID_ACK, P.decode_order_ack, "order acknowledgement"),
    ):
        doc = _replace_somewhere(json.loads(valid), path, value)
        try:
            data = json.dumps(doc).encode()
        except (ValueError, TypeError):
            continue
        got = _decoded_or_tallied(decode, data, name, "test_status_and_ack_replies_never_crash")
        if got is not None:
            assert 1 <= got.vessel_id <= 250
            if isinstance(got, P.VesselStatus) and got.state is not None:
                assert all(math.isfinite(c) for c in got.state)


VALID_RUN_END = P.encode_run_end("down", 1.7e9)


@FUZZ
@given(st.lists(st.integers(0, 50), max_size=4), JSON_VALUES, st.booleans())
def test_decode_run_end_never_crashes(path: list[int], value: object, raw: bool) -> None:
    """What every agent decodes from the supervisor's run-end key (a fleet over several hosts)."""
    doc = _replace_somewhere(json.loads(VALID_RUN_END), path, value)
    try:
        data = json.dumps(doc).encode() if not raw else VALID_RUN_END[: max(1, len(path) * 9)]
    except (ValueError, TypeError):
        return
    got = _decoded_or_tallied(P.decode_run_end, data, "Zenoh RUN_END payload", "test_decode_run_end_never_crashes")
    if got is not None:
        outcome, at = got
        assert isinstance(outcome, str) and 0 < len(outcome) <= P.MAX_OUTCOME_CHARS and math.isfinite(at)


VALID_ROUTE = P.encode_route(P.RouteMsg(2, 40, 1, ((20.0, 0.0), (62.0, -45.0), (170.0, 0.0)), 0))


@FUZZ
@given(st.lists(st.integers(0, 50), max_size=4), JSON_VALUES, st.booleans())
def test_decode_route_never_crashes(path: list[int], value: object, raw: bool) -> None:
    """What the supervisor decodes from each agent's route key (issue 15: the route in the review)."""
    doc = _replace_somewhere(json.loads(VALID_ROUTE), path, value)
    try:
        data = json.dumps(doc).encode() if not raw else VALID_ROUTE[: max(1, len(path) * 9)]
    except (ValueError, TypeError):
        return
    msg = _decoded_or_tallied(P.decode_route, data, "Zenoh ROUTE payload", "test_decode_route_never_crashes")
    if msg is None:
        return
    assert 1 <= msg.vessel_id <= 250 and len(msg.points) >= 2
    assert all(math.isfinite(c) and abs(c) <= P.MAX_COORD for p in msg.points for c in p)


VALID_CONTACT = P.encode_contact_report(
    __import__("model.contacts", fromlist=["TrafficTrack"]).TrafficTrack.straight("tug", 20.0, 5.0, 0.0, 0.0, 0.5, 2.0).state_at(3.0),
    3_000_000,
)


@FUZZ
@given(st.lists(st.integers(0, 50), max_size=4), JSON_VALUES)
def test_decode_contact_report_never_crashes(path: list[int], value: object) -> None:
    """What every agent and the supervisor decode from the traffic keys."""
    doc = _replace_somewhere(json.loads(VALID_CONTACT), path, value)
    try:
        data = json.dumps(doc).encode()
    except (ValueError, TypeError):
        return
    got = _decoded_or_tallied(P.decode_contact_report, data, "Zenoh CONTACT report", "test_decode_contact_report_never_crashes")
    if got is not None:
        contact, t_us = got
        assert t_us >= 0 and math.isfinite(contact.x) and contact.length > 0


_gcs = pm.new_link(255, 190)
VALID_GCS = b"".join(
    [
        _gcs.command_long_encode(2, 1, 512, 0, 33, 0, 0, 0, 0, 0, 0).pack(_gcs),
        _gcs.command_int_encode(2, 1, 6, 192, 0, 0, -1, 0, 0, 0, 634410000, 103910000, 0).pack(_gcs),
        _gcs.mission_item_int_encode(2, 1, 1, 6, 16, 0, 1, 0, 0, 0, 0, 634410000, 103910000, 0, 0).pack(_gcs),
        _gcs.param_set_encode(2, 1, b"SWM_SIGMA_D", 9.0, 9).pack(_gcs),
        _gcs.set_position_target_global_int_encode(0, 2, 1, 6, 0, 634410000, 103910000, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(_gcs),
        _gcs.set_position_target_local_ned_encode(0, 2, 1, 8, 0b110111111000, 40.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(_gcs),
        _gcs.manual_control_encode(2, 500, 0, 0, 0, 0).pack(_gcs),
        _gcs.timesync_encode(0, 123456789).pack(_gcs),
    ]
)


@FUZZ
@given(_mutations(VALID_GCS), st.floats(allow_nan=True, allow_infinity=True), st.integers(-(2**31), 2**31 - 1))
def test_ground_station_mavlink_never_crashes_the_gateways_decoder(data: bytes, value: float, coord: int) -> None:
    """What a ground station sends (mutated datagrams, and hostile values in the fields the
    gateway reads) decodes to a checked Request, to None (not read), or raises MavlinkPayloadError."""
    from protocols import mavlink_gcs as G

    rx = pm.new_link(2, 1)
    msgs, _ = pm.parse_datagram(rx, data)
    try:
        hostile = [
            _gcs.command_int_encode(2, 1, 6, 192, 0, 0, value, 0, 0, 0, coord, coord, value).pack(_gcs),
            _gcs.mission_item_int_encode(2, 1, 1, 6, 16, 0, 1, value, 0, 0, 0, coord, coord, value, 0).pack(_gcs),
            _gcs.param_set_encode(2, 1, b"SWM_SIGMA_D", value, 9).pack(_gcs),
            _gcs.command_long_encode(2, 1, 176, 0, value, value, 0, 0, value, value, 0).pack(_gcs),
            _gcs.set_position_target_local_ned_encode(0, 2, 1, coord & 0xFF, 0, value, value, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(_gcs),
        ]
    except (struct.error, OverflowError):
        hostile = []
    for frame in hostile:
        msgs += pm.parse_datagram(rx, frame)[0]
    refused = 0
    for msg in msgs:
        if msg.get_type() == "BAD_DATA":
            refused += 1
            continue
        try:
            req = G.decode_request(msg)
        except pm.MavlinkPayloadError as exc:
            assert str(exc)  # says what was wrong
            refused += 1
            continue
        if req is None:
            continue
        for key in ("lat", "lon"):
            if key in req.fields and req.kind != "MISSION_ITEM_INT":
                assert math.isfinite(req.fields[key])
        if req.kind == "SET_POSITION_TARGET_GLOBAL_INT" or (req.kind == "COMMAND_INT" and (req.fields["lat"], req.fields["lon"]) != (0, 0)):
            assert -90 <= req.fields["lat"] <= 90 and -180 <= req.fields["lon"] <= 180
        if req.kind == "PARAM_SET":
            assert math.isfinite(req.fields["value"])
        if req.kind == "SET_POSITION_TARGET_LOCAL_NED":
            assert req.fields["frame"] in G.LOCAL_FRAMES and max(abs(req.fields["x"]), abs(req.fields["y"])) <= G.LOCAL_LIMIT_M
        if "params" in req.fields:
            assert not any(math.isinf(p) for p in req.fields["params"])
    ledger.tally(
        "Ground-station MAVLink (GCS link)", "test_ground_station_mavlink_never_crashes_the_gateways_decoder", rejected=refused > 0
    )
