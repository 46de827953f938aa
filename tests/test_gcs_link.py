"""The MAVLink GCS link (issue 16): every vessel seen and steered by standard ground-station tools.

One real-time fleet of Simulation 1 (6 vessels) with the gateway on four endpoints: a signed
``udpout`` for a pymavlink ground station, a signed ``udpout`` for MAVProxy, a signed ``tcpin``,
and one unsigned ``udpout`` port per vessel (14540 + i style) for MAVSDK. Then, in this order: a
pymavlink listener, the parameter and mission protocols with refused input, MAVSDK
(tools/mavsdk_probe.py), MAVProxy (the real one, scripted by tools/mavproxy_drive.py), and
mavtogpx on the recorded GCS tlog after the run.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from test_gcs_commands import gcs, interrupt, status, wait_until  # the live-fleet helpers of the CLI's tests

from fleet_gcs.run_folder import run_is_up
from model.geodetic import DEFAULT_ORIGIN, from_wgs84, to_wgs84
from protocols import commands as PC
from protocols import mavlink as pm
from protocols import mavlink_gcs as G

ROOT = Path(__file__).resolve().parents[1]
SIM1 = ROOT / "scenarios" / "paper_sim1.toml"
GCS = [sys.executable, "-m", "fleet_gcs.cli"]
BIN = Path(sys.executable).parent
PASSPHRASE = "a ground station's passphrase"
mav = mavutil.mavlink


# ---------------------------------------------------------------------------------- unit level


def test_endpoints_and_passphrases_are_checked() -> None:
    assert G.parse_endpoint("udpout:127.0.0.1:14550") == G.Endpoint("udpout", "127.0.0.1", 14550)
    assert str(G.parse_endpoint("tcpin:0.0.0.0:5760")) == "tcpin:0.0.0.0:5760"
    for bad, why in (("udp:1.2.3.4:5", "KIND"), ("udpout::5", "no host"), ("udpin:h:0", "1…65535"), ("udpin:h:x", "1…65535")):
        with pytest.raises(ValueError, match=why):
            G.parse_endpoint(bad)
    # MAVProxy's `signing key PASSPHRASE`: SHA-256 of the passphrase is the 32-byte key.
    import hashlib

    assert G.passphrase_key("abc") == hashlib.sha256(b"abc").digest()
    with pytest.raises(ValueError, match="empty"):
        G.passphrase_key("  ")


def test_the_waypoints_command_round_trips_and_refuses_bad_input() -> None:
    cmd = PC.Waypoints(((1.0, 2.0), (3.0, 4.0)), (0.0, 5.0), 2.5, 9.0)
    back = PC.decode_command(PC.encode_command(cmd)).command
    assert back == cmd
    for args, why in (
        (((),), "1…500"),
        ((((1.0, math.nan),),), "finite"),
        ((((1.0, 2.0),), (1.0, 2.0)), "one time per point"),
        ((((1.0, 2.0),), (-1.0,)), ">= 0"),
        ((((1.0, 2.0),), (), 0.0), "speed must be > 0"),
    ):
        with pytest.raises(PC.CommandError, match=why):
            PC.Waypoints(*args)


def test_ground_station_messages_are_decoded_or_refused_by_name() -> None:
    tx = pm.new_link(255, 190)
    rx = pm.new_link(1, 1)

    def one(data: bytes) -> object:
        (msg,), _ = pm.parse_datagram(rx, data)
        return msg

    req = G.decode_request(one(tx.command_int_encode(2, 1, 6, 192, 0, 0, -1, 0, 0, 0, 634410000, 103910000, 0).pack(tx)))
    assert req is not None and req.kind == "COMMAND_INT" and req.target == 2
    assert abs(req.fields["lat"] - 63.441) < 1e-9 and abs(req.fields["lon"] - 10.391) < 1e-9
    with pytest.raises(pm.MavlinkPayloadError, match="latitude"):
        G.decode_request(one(tx.command_int_encode(2, 1, 6, 192, 0, 0, -1, 0, 0, 0, 950000000, 0, 0).pack(tx)))
    with pytest.raises(pm.MavlinkPayloadError, match="param2 is infinite"):
        G.decode_request(one(tx.command_long_encode(2, 1, 176, 0, 1, math.inf, 0, 0, 0, 0, 0).pack(tx)))
    with pytest.raises(pm.MavlinkPayloadError, match="not finite"):
        G.decode_request(one(tx.param_set_encode(2, 1, b"SWM_SIGMA_D", math.nan, 9).pack(tx)))
    with pytest.raises(pm.MavlinkPayloadError, match="global frame"):
        G.decode_request(
            one(tx.set_position_target_global_int_encode(0, 2, 1, 1, 0, 634410000, 103910000, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx))
        )
    assert G.decode_request(one(tx.system_time_encode(1, 2).pack(tx))) is None  # not read: ignored
    # SET_POSITION_TARGET_LOCAL_NED: the local frame and the two offset frames; others refused by name.
    req = G.decode_request(
        one(tx.set_position_target_local_ned_encode(0, 2, 1, 1, 0b110111111000, 40.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx))
    )
    assert req is not None and (req.fields["frame"], req.fields["x"], req.fields["y"]) == (mav.MAV_FRAME_LOCAL_NED, 40.0, -5.0)
    with pytest.raises(pm.MavlinkPayloadError, match="coordinate_frame 4 is not supported"):
        G.decode_request(one(tx.set_position_target_local_ned_encode(0, 2, 1, 4, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx)))
    with pytest.raises(pm.MavlinkPayloadError, match="x is not finite"):
        G.decode_request(one(tx.set_position_target_local_ned_encode(0, 2, 1, 1, 0, math.nan, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx)))
    with pytest.raises(pm.MavlinkPayloadError, match="beyond"):
        G.decode_request(one(tx.set_position_target_local_ned_encode(0, 2, 1, 7, 0, 3e7, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx)))
    with pytest.raises(pm.MavlinkPayloadError, match="ignores the position"):
        G.decode_request(one(tx.set_position_target_local_ned_encode(0, 2, 1, 1, 0b111, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx)))
    # Stick input has no ACK: it is read only to be refused in words.
    req = G.decode_request(one(tx.manual_control_encode(2, 500, 0, 0, 0, 0).pack(tx)))
    assert req is not None and req.kind == "MANUAL_CONTROL" and "stick" in req.fields["why"]


def test_the_local_frame_maps_to_wgs84_on_the_wire() -> None:
    """GLOBAL_POSITION_INT of a vessel at (x, y) north/east of the origin carries lat/lon that map back to (x, y) within 1 cm."""
    tx, rx = pm.new_link(3, G.COMPONENT), pm.new_link(255, 190)
    lat, lon, alt = to_wgs84(DEFAULT_ORIGIN, 120.0, -45.0)
    v = G.VesselView(
        3, 1000, lat, lon, alt, 120.0, -45.0, 1.0, 0.0, math.radians(100.0), 0.0, 1.0, "AUTO", (lat, lon, alt), (63.44, 10.39, 0.0), 1, 3
    )
    (hb,), _ = pm.parse_datagram(rx, G.stream(tx, "HEARTBEAT", v)[0])
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mav.MAV_TYPE_SURFACE_BOAT, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, G.MODES["AUTO"])
    assert hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED and hb.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1
    (gp,), _ = pm.parse_datagram(rx, G.stream(tx, "GLOBAL_POSITION_INT", v)[0])
    x, y, _ = from_wgs84(DEFAULT_ORIGIN, gp.lat * 1e-7, gp.lon * 1e-7)
    assert abs(x - 120.0) < 0.01 and abs(y + 45.0) < 0.01 and gp.hdg == 10000
    (lp,), _ = pm.parse_datagram(rx, G.stream(tx, "LOCAL_POSITION_NED", v)[0])  # the scenario's own frame, as PX4 and ArduPilot send it
    assert (lp.x, lp.y, lp.z, lp.vx, lp.vy) == (120.0, -45.0, 0.0, 1.0, 0.0)
    # SYS_STATUS as ArduPilot's: the GEOFENCE health bit set (no fence breached), not present.
    (ss,), _ = pm.parse_datagram(rx, G.stream(tx, "SYS_STATUS", v)[0])
    fence = mav.MAV_SYS_STATUS_GEOFENCE
    assert ss.onboard_control_sensors_health & fence and not ss.onboard_control_sensors_present & fence


# ------------------------------------------------------------------------------ a live fleet


def free_port(kind: int = socket.SOCK_DGRAM, count: int = 1) -> int:
    """A base port whose ``count`` successors are free for UDP (and TCP) now."""
    for _ in range(200):
        s = socket.socket(socket.AF_INET, kind)
        s.bind(("127.0.0.1", 0))
        base = s.getsockname()[1]
        s.close()
        if base + count >= 65535:
            continue
        try:
            for p in range(base, base + count):
                for k in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                    t = socket.socket(socket.AF_INET, k)
                    t.bind(("127.0.0.1", p))
                    t.close()
            return base
        except OSError:
            continue
    raise RuntimeError("no free ports")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("gcs_link")
    out = tmp / "run"
    secret = tmp / "passphrase"
    secret.write_text(PASSPHRASE + "\n")
    secret.chmod(0o600)
    ports = {"pymavlink": free_port(), "mavproxy": free_port(), "tcp": free_port(socket.SOCK_STREAM), "per_vessel": free_port(count=6)}
    # A command line, option beside value: the formatter would put one token per line.
    proc = subprocess.Popen([*GCS, "up", str(SIM1), "--out", str(out), "--realtime", "--duration", "0", "--quiet",
                             "--mavlink-out", f"udpout:127.0.0.1:{ports['pymavlink']}", "--mavlink-out", f"udpout:127.0.0.1:{ports['mavproxy']}",
                             "--mavlink-out", f"tcpin:127.0.0.1:{ports['tcp']}", "--mavlink-per-vessel", f"udpout:127.0.0.1:{ports['per_vessel']}",
                             "--mavlink-passphrase-file", str(secret), "--mavlink-per-vessel-commands"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        wait_until(lambda: (run_is_up(out), None), 60, "run.json: every process up")
        yield {"out": out, "proc": proc, "ports": ports}
    finally:
        interrupt(proc)


class Station:
    """A pymavlink ground station: listens where the gateway sends, signs what it sends."""

    def __init__(self, url: str, *, sign: bool = True, sysid: int = 255) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=sysid, source_component=190)
        if sign:
            self.m.setup_signing(G.passphrase_key(PASSPHRASE), sign_outgoing=True)
        self.texts: list[str] = []
        self.in_progress = 0  # COMMAND_ACKs with MAV_RESULT_IN_PROGRESS seen

    @property
    def mav(self):  # type: ignore[no-untyped-def]
        """The sender, after the socket's backlog is read: a station that paused (a wait on the run
        folder) has a receive buffer full of streams, and the kernel would drop the very answer to
        what is sent now."""
        self.drain()
        return self.m.mav

    def drain(self) -> None:
        while (msg := self.m.recv_match(blocking=False)) is not None:
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)

    def recv(self, types: list[str], timeout: float, cond=lambda m: True):  # type: ignore[no-untyped-def]
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.m.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            if msg.get_type() == "COMMAND_ACK" and msg.result == mav.MAV_RESULT_IN_PROGRESS:
                self.in_progress += 1
                continue  # the verdict follows (a command the supervisor decides, answered late)
            if msg.get_type() in types and cond(msg):
                return msg
        return None

    def close(self) -> None:
        self.m.close()


@pytest.mark.realtime
def test_a_pymavlink_station_sees_every_vessel_and_is_answered(fleet) -> None:
    st = Station(f"udpin:127.0.0.1:{fleet['ports']['pymavlink']}")
    try:
        t0, beats, first, last = time.monotonic(), {}, {}, {}
        while time.monotonic() - t0 < 10.0 and not (len(beats) == 6 and all(len(first.get(v, ())) for v in beats)):
            msg = st.recv(["HEARTBEAT", "GLOBAL_POSITION_INT"], 0.5)
            if msg is None:
                continue
            sid = msg.get_srcSystem()
            if msg.get_type() == "HEARTBEAT":
                assert msg.get_srcComponent() == mav.MAV_COMP_ID_AUTOPILOT1
                assert (msg.type, msg.autopilot) == (mav.MAV_TYPE_SURFACE_BOAT, mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
                beats[sid] = msg
            else:
                first.setdefault(sid, (msg.lat, msg.lon, time.monotonic()))
        assert sorted(beats) == [1, 2, 3, 4, 5, 6], f"heartbeats within 10 s from {sorted(beats)}"
        # GLOBAL_POSITION_INT moves as the vessel does, and where the vessel is (coarsely here: the
        # status call takes a second; the GCS tlog test below checks every point on the trajectory).
        st.close()
        time.sleep(3.0)
        st = Station(f"udpin:127.0.0.1:{fleet['ports']['pymavlink']}")  # a fresh socket: no backlog
        while (msg := st.recv(["GLOBAL_POSITION_INT"], 2.0)) is not None and len(last) < 6:
            last.setdefault(msg.get_srcSystem(), (msg.lat, msg.lon))
        rows = {v["id"]: v for v in status(fleet["out"])["vessels"]}
        for sid in range(1, 7):
            (la0, lo0, _), (la1, lo1) = first[sid], last[sid]
            x0, y0, _ = from_wgs84(DEFAULT_ORIGIN, la0 * 1e-7, lo0 * 1e-7)
            x1, y1, _ = from_wgs84(DEFAULT_ORIGIN, la1 * 1e-7, lo1 * 1e-7)
            assert math.hypot(x1 - x0, y1 - y0) > 0.2, f"vessel {sid} did not move on the wire"
            assert math.hypot(x1 - rows[sid]["x"], y1 - rows[sid]["y"]) < 15.0, (sid, (x1, y1), rows[sid])
        # A REQUEST_MESSAGE is acknowledged and answered.
        st.mav.command_long_send(4, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        ack = st.recv(["COMMAND_ACK"], 5.0, lambda m: m.command == mav.MAV_CMD_REQUEST_MESSAGE and m.get_srcSystem() == 4)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
        assert st.recv(["AUTOPILOT_VERSION"], 3.0, lambda m: m.get_srcSystem() == 4) is not None
        # SET_MESSAGE_INTERVAL: ATTITUDE of vessel 4 off on this endpoint, then back to its default.
        st.mav.command_long_send(4, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mav.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0)
        ack = st.recv(["COMMAND_ACK"], 5.0, lambda m: m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
        st.recv(["NONE"], 0.5)  # what was on its way
        assert st.recv(["ATTITUDE"], 2.0, lambda m: m.get_srcSystem() == 4) is None
        assert st.recv(["ATTITUDE"], 2.0, lambda m: m.get_srcSystem() == 3) is not None
        st.mav.command_long_send(4, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mav.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0)
        assert st.recv(["ATTITUDE"], 3.0, lambda m: m.get_srcSystem() == 4) is not None
        # An unknown command: UNSUPPORTED and a STATUSTEXT, never silence.
        st.mav.command_long_send(4, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = st.recv(["COMMAND_ACK"], 5.0, lambda m: m.command == 31999)
        assert ack is not None and ack.result == mav.MAV_RESULT_UNSUPPORTED
    finally:
        st.close()


@pytest.mark.realtime
def test_unsigned_commands_are_refused_on_a_signed_link(fleet) -> None:
    """The TCP endpoint is signed: an unsigned COMMAND_LONG gets no answer and is counted; a signed one is acknowledged."""
    bad = Station(f"tcp:127.0.0.1:{fleet['ports']['tcp']}", sign=False)
    try:
        assert bad.recv(["HEARTBEAT"], 10.0) is not None  # heartbeats are seen (signed frames parse unchecked here)
        bad.mav.command_long_send(2, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        assert bad.recv(["COMMAND_ACK"], 3.0) is None
    finally:
        bad.close()
    good = Station(f"tcp:127.0.0.1:{fleet['ports']['tcp']}")
    try:
        good.mav.command_long_send(2, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, mav.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
        ack = good.recv(["COMMAND_ACK"], 5.0, lambda m: m.command == mav.MAV_CMD_REQUEST_MESSAGE)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED
        home = good.recv(["HOME_POSITION"], 3.0, lambda m: m.get_srcSystem() == 2)
        assert home is not None
    finally:
        good.close()


def _orders_seq(out: Path) -> int:
    return int(status(out)["orders_seq"])


@pytest.mark.realtime
def test_parameters_and_missions_refuse_bad_input_and_change_nothing(fleet) -> None:
    out = fleet["out"]
    st = Station(f"udpin:127.0.0.1:{fleet['ports']['pymavlink']}")
    try:
        assert st.recv(["HEARTBEAT"], 10.0) is not None
        st.mav.param_request_list_send(1, 1)
        names = set()
        while (p := st.recv(["PARAM_VALUE"], 2.0, lambda m: m.get_srcSystem() == 1)) is not None:
            names.add(p.param_id)
            if len(names) == p.param_count:
                break
        assert {"SWM_SIGMA_D", "SWM_N", "SYSID_THISMAV"} <= names, names
        seq = _orders_seq(out)
        # σ_d below what six vessels r_r apart can reach: refused by the supervisor, the old value stays.
        st.mav.param_set_send(1, 1, b"SWM_SIGMA_D", 0.1, mav.MAV_PARAM_TYPE_REAL32)
        p = st.recv(["PARAM_VALUE"], 20.0, lambda m: m.param_id == "SWM_SIGMA_D")
        assert p is not None and p.param_value > 0.1 + 1e-6
        assert st.recv(["STATUSTEXT"], 3.0) is not None or st.texts, "no STATUSTEXT for a refused σ_d"
        assert any("below" in t or "sigma" in t for t in st.texts), st.texts
        st.mav.param_set_send(1, 1, b"SWM_N", 9.0, mav.MAV_PARAM_TYPE_REAL32)
        assert st.recv(["PARAM_VALUE"], 5.0, lambda m: m.param_id == "SWM_N" and m.param_value == 6.0) is not None
        assert any("read-only" in t for t in st.texts) or st.recv(["STATUSTEXT"], 3.0, lambda m: "read-only" in m.text) is not None
        # A mission with an item the swarm cannot fly (a loiter): refused whole.
        lat, lon, _ = to_wgs84(DEFAULT_ORIGIN, 60.0, 60.0)
        st.mav.mission_count_send(1, 1, 2, 0)
        items = [(mav.MAV_CMD_NAV_WAYPOINT, 0), (mav.MAV_CMD_NAV_LOITER_UNLIM, 1)]
        while (
            req := st.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5.0)
        ) is not None and req.get_type() != "MISSION_ACK":
            cmd, _ = items[req.seq]
            st.mav.mission_item_int_send(1, 1, req.seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, 0, 0, 0, 0,
                                           int(lat * 1e7), int(lon * 1e7), 0, 0)  # fmt: skip
        assert req is not None and req.get_type() == "MISSION_ACK" and req.type == mav.MAV_MISSION_UNSUPPORTED
        assert _orders_seq(out) == seq
        # σ_d = 9 through PARAM_SET: carried out by every vessel.
        st.mav.param_set_send(1, 1, b"SWM_SIGMA_D", 9.0, mav.MAV_PARAM_TYPE_REAL32)
        p = st.recv(["PARAM_VALUE"], 20.0, lambda m: m.param_id == "SWM_SIGMA_D" and abs(m.param_value - 9.0) < 1e-6)
        assert p is not None, st.texts
        assert _orders_seq(out) == seq + 1
        # NaN and inf: refused like every other value, with the value in force (it used to get no
        # PARAM_VALUE at all, so a station retried and timed out).
        for bad in (float("nan"), float("inf")):
            st.mav.param_set_send(1, 1, b"SWM_SIGMA_D", bad, mav.MAV_PARAM_TYPE_REAL32)
            p = st.recv(["PARAM_VALUE"], 10.0, lambda m: m.param_id == "SWM_SIGMA_D")
            assert p is not None and abs(p.param_value - 9.0) < 1e-6, p
        assert _orders_seq(out) == seq + 1
        # DO_REPOSITION (COMMAND_INT, lat/lon ·1e7): the swarm's goto, and the vessels show GUIDED.
        lat, lon, _ = to_wgs84(DEFAULT_ORIGIN, 150.0, 160.0)
        st.mav.command_int_send(3, 1, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                                  int(round(lat * 1e7)), int(round(lon * 1e7)), 0)  # fmt: skip
        ack = st.recv(["COMMAND_ACK"], 20.0, lambda m: m.command == mav.MAV_CMD_DO_REPOSITION)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, st.texts
        hb = st.recv(["HEARTBEAT"], 3.0, lambda m: m.get_srcSystem() == 3 and m.custom_mode == G.MODES["GUIDED"])
        assert hb is not None
        last = json.loads(json.loads((out / "orders.jsonl").read_text().splitlines()[-1])["orders"])["orders"]
        assert last["kind"] == "waypoints" and np.allclose(last["points"], [[150.0, 160.0]], atol=0.02), last
        # SET_POSITION_TARGET_GLOBAL_INT (no ACK in the protocol): the same goto.
        lat, lon, _ = to_wgs84(DEFAULT_ORIGIN, 140.0, 170.0)
        st.mav.set_position_target_global_int_send(0, 3, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
                                                     int(round(lat * 1e7)), int(round(lon * 1e7)), 0, 0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip

        def last_goto():  # type: ignore[no-untyped-def]
            o = json.loads(json.loads((out / "orders.jsonl").read_text().splitlines()[-1])["orders"])["orders"]
            return o["kind"] == "waypoints" and np.allclose(o["points"], [[140.0, 170.0]], atol=0.02), o

        wait_until(last_goto, 20, "a goto from SET_POSITION_TARGET_GLOBAL_INT")
        # SET_POSITION_TARGET_LOCAL_NED: the scenario's own frame (x north, y east) ...
        st.mav.set_position_target_local_ned_send(0, 3, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, 130.0, 150.0, 0, 0, 0, 0, 0, 0, 0, 0, 0)

        def last_point():  # type: ignore[no-untyped-def]
            o = json.loads(json.loads((out / "orders.jsonl").read_text().splitlines()[-1])["orders"])["orders"]
            return o["points"][-1] if o["kind"] == "waypoints" and len(o["points"]) == 1 else None

        wait_until(lambda: (last_point() is not None and np.allclose(last_point(), [130.0, 150.0], atol=1e-6), last_point()), 20,
                   "a goto from SET_POSITION_TARGET_LOCAL_NED")  # fmt: skip
        # ... and an offset from the addressed vessel (north 20 m, east -10 m of vessel 3).
        here = {v["id"]: v for v in status(out)["vessels"]}[3]
        st.mav.set_position_target_local_ned_send(
            0, 3, 1, mav.MAV_FRAME_LOCAL_OFFSET_NED, 0b110111111000, 20.0, -10.0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
        wait_until(lambda: (not np.allclose(last_point(), [130.0, 150.0]), last_point()), 20, "a goto from LOCAL_OFFSET_NED")
        off = np.array(last_point()) - [here["x"], here["y"]]
        print(f"LOCAL_OFFSET_NED (20, -10) m from vessel 3: the goto is {off.round(2).tolist()} m from where status put it")
        assert np.hypot(*(off - [20.0, -10.0])) < 5.0, off  # the vessel moved on between the status call and the target
        # A latitude beyond the pole: DENIED, said why, nothing sent.
        seq = _orders_seq(out)
        st.mav.command_int_send(3, 1, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0, 950000000, 0, 0)
        ack = st.recv(["COMMAND_ACK"], 5.0, lambda m: m.command == mav.MAV_CMD_DO_REPOSITION)
        assert ack is not None and ack.result == mav.MAV_RESULT_DENIED
        assert any("latitude" in t for t in st.texts) or st.recv(["STATUSTEXT"], 3.0, lambda m: "latitude" in m.text) is not None
        assert _orders_seq(out) == seq
        # A latitude in range but off the local frame (89.95°, 2950 km away): it once raised in the
        # link, and six of them took the fleet off every ground station. Each is DENIED, said why,
        # and the link stays up and commandable.
        for _ in range(8):
            st.mav.command_int_send(3, 1, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0, 899500000, 0, 0)
            ack = st.recv(["COMMAND_ACK"], 5.0, lambda m: m.command == mav.MAV_CMD_DO_REPOSITION)
            assert ack is not None and ack.result == mav.MAV_RESULT_DENIED
            st.mav.set_position_target_global_int_send(0, 3, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
                                                         0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)  # fmt: skip
        assert (
            any("off the local frame" in t for t in st.texts)
            or st.recv(["STATUSTEXT"], 3.0, lambda m: "off the local frame" in m.text) is not None
        ), st.texts
        assert _orders_seq(out) == seq
        lat, lon, _ = to_wgs84(DEFAULT_ORIGIN, 120.0, 130.0)
        st.mav.command_int_send(3, 1, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                                  int(round(lat * 1e7)), int(round(lon * 1e7)), 0)  # fmt: skip
        ack = st.recv(["COMMAND_ACK"], 20.0, lambda m: m.command == mav.MAV_CMD_DO_REPOSITION and m.result != mav.MAV_RESULT_IN_PROGRESS)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, st.texts
        assert _orders_seq(out) == seq + 1
    finally:
        st.close()


def _mission_file(path: Path, points: list[tuple[float, float]]) -> Path:
    lines = ["QGC WPL 110"]
    lat0, lon0, _ = to_wgs84(DEFAULT_ORIGIN, 0.0, 0.0)
    lines.append(f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.8f}\t{lon0:.8f}\t0\t1")
    for i, (x, y) in enumerate(points, 1):
        lat, lon, _ = to_wgs84(DEFAULT_ORIGIN, x, y)
        lines.append(f"{i}\t0\t3\t16\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t0\t1")
    path.write_text("\n".join(lines) + "\n")
    return path


def _centroid(out: Path) -> np.ndarray:
    return np.mean([[v["x"], v["y"]] for v in status(out)["vessels"] if v["alive"]], axis=0)


@pytest.mark.realtime
def test_mavsdk_reads_a_vessels_position_and_heading(fleet) -> None:
    idx = 2  # vessel 3: the per-vessel port base + 2
    port = fleet["ports"]["per_vessel"] + idx
    # A command line, option beside value: the formatter would put one token per line.
    run = subprocess.run([sys.executable, str(ROOT / "tools" / "mavsdk_probe.py"), "--url", f"udpin://127.0.0.1:{port}",
                          "--timeout", "30", "--samples", "3", "--hold"], capture_output=True, text=True, timeout=60)  # fmt: skip
    rep = json.loads(run.stdout.strip().splitlines()[-1])
    assert rep["ok"], (rep, run.stderr[-2000:])
    # MAVSDK's Action.hold(): acknowledged, the vessel shows HOLD, and the fleet holds.
    assert rep["hold"] == {"result": "SUCCESS", "flight_mode": "HOLD"}, rep["hold"]
    assert status(fleet["out"])["holding"], "MAVSDK's hold did not put the fleet on hold"
    assert rep.get("system_id") in (None, 3), rep
    # Coarsely here (the swarm runs at up to v_max while `status` takes a second); the samples are
    # checked against the vessel's trajectory at their own time once the run is over (below).
    row = next(v for v in status(fleet["out"])["vessels"] if v["id"] == 3)
    s = rep["samples"][-1]
    x, y, _ = from_wgs84(DEFAULT_ORIGIN, s["lat"], s["lon"])
    assert math.hypot(x - row["x"], y - row["y"]) < 30.0, (x, y, row)
    fleet["mavsdk"] = rep


@pytest.mark.realtime
def test_mavproxy_sees_the_fleet_uploads_a_mission_and_holds(fleet, tmp_path: Path) -> None:
    out = fleet["out"]
    # Behind the swarm (Simulation 1's target runs north-east from (20, 20)): the centroid comes
    # closer to the first waypoint only if the swarm follows the mission.
    points = [(30.0, 30.0), (60.0, 30.0)]
    mission = _mission_file(tmp_path / "mission.waypoints", points)
    before = float(np.hypot(*(_centroid(out) - points[0])))
    # A command line, option beside value: the formatter would put one token per line.
    run = subprocess.run([sys.executable, str(ROOT / "tools" / "mavproxy_drive.py"), "--port", str(fleet["ports"]["mavproxy"]),
                          "--vehicles", "6", "--mission", str(mission), "--target", "2", "--timeout", "100", "--dwell", "6",
                          "--readback", "--mavproxy", str(BIN / "mavproxy.py"), "--passphrase", PASSPHRASE],
                         capture_output=True, text=True, timeout=150)  # fmt: skip
    rep = json.loads(run.stdout.strip().splitlines()[-1])
    assert rep["ok"], rep
    assert sorted(int(s) for s in rep["detected"]) == [1, 2, 3, 4, 5, 6], rep["detected"]
    rows = {v["id"]: v for v in status(out)["vessels"]}
    for sid, (lat, lon) in rep["positions"].items():
        x, y, _ = from_wgs84(DEFAULT_ORIGIN, lat, lon)
        assert -50 < x < 400 and -50 < y < 400 and rows[int(sid)]["alive"], (sid, x, y)
    assert rep["upload_ok"], rep["log_tail"]
    assert "Got MISSION_ACK: TYPE_MISSION: ACCEPTED" in rep["acks"], rep["acks"]
    assert rep["acks"].count("Got COMMAND_ACK: DO_SET_MODE: ACCEPTED") == 2, rep["acks"]
    assert rep["modes_seen"][-2:] == ["AUTO", "HOLD"], rep["modes_seen"]
    # SYS_STATUS's GEOFENCE health bit as ArduPilot sets it: no false alarm on connecting.
    assert not any("breach" in line for line in rep["fence_said"]), rep["fence_said"]
    # The swarm followed the mission while in AUTO: the orders were its waypoints (1e-7° of
    # MAVProxy's truncation apart), the centroid came towards the first; HOLD holds the fleet.
    orders = [json.loads(json.loads(line)["orders"])["orders"] for line in (out / "orders.jsonl").read_text().splitlines()]
    missions = [o for o in orders if o["kind"] == "waypoints" and len(o["points"]) == 2]
    assert missions, "no order with the mission's two waypoints"
    got = np.array(missions[-1]["points"])
    assert np.allclose(got, points, atol=0.05), got
    after = float(np.hypot(*(_centroid(out) - points[0])))
    print(f"MAVProxy: centroid to the first waypoint {before:.1f} m before the upload, {after:.1f} m after AUTO and HOLD")
    assert after < before - 5.0, (before, after)
    assert status(out)["holding"], "HOLD did not put the fleet on hold"


@pytest.mark.slow
@pytest.mark.realtime
def test_a_hold_from_mavproxy_is_taken_at_once_after_a_flood_of_gotos(fleet, tmp_path: Path) -> None:
    """Issue 28: after 5000 DO_REPOSITION in 5 s from one station, an operator's HOLD got no verdict
    within 60 s and was overridden by the backlog. Here MAVProxy runs its mission (AUTO); once
    that is in force a signed pymavlink station sends 5000 gotos in about 5 s; MAVProxy's `mode
    HOLD` comes after them, is ACCEPTED within 2 s, and stays in force."""
    out = fleet["out"]
    points = [(35.0, 35.0), (65.0, 35.0)]
    mission = _mission_file(tmp_path / "mission.waypoints", points)
    # A command line, option beside value: the formatter would put one token per line.
    drive = subprocess.Popen([sys.executable, str(ROOT / "tools" / "mavproxy_drive.py"), "--port", str(fleet["ports"]["mavproxy"]),
                              "--vehicles", "6", "--mission", str(mission), "--target", "2", "--timeout", "120", "--dwell", "14",
                              "--mavproxy", str(BIN / "mavproxy.py"), "--passphrase", PASSPHRASE],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    st = Station(f"udpin:127.0.0.1:{fleet['ports']['pymavlink']}")
    try:

        def mission_in_force() -> tuple[bool, object]:
            last = json.loads(json.loads((out / "orders.jsonl").read_text().splitlines()[-1])["orders"])["orders"]
            return last["kind"] == "waypoints" and np.allclose(last["points"], points, atol=0.05), last["points"]

        wait_until(mission_in_force, 100, "MAVProxy's mission in force (AUTO)")
        # MAVProxy waits to see AUTO in vessel 2's HEARTBEAT: the flood (whose gotos are GUIDED)
        # starts once two of those HEARTBEATs, a second apart, have gone out to every station.
        for _ in range(2):
            hb = st.recv(["HEARTBEAT"], 10.0, lambda m: m.get_srcSystem() == 2 and m.custom_mode == G.MODES["AUTO"])
            assert hb is not None, "vessel 2 never showed AUTO"
        t0 = time.monotonic()
        lat, lon, _ = to_wgs84(DEFAULT_ORIGIN, 150.0, 160.0)
        for k in range(5000):
            st.m.mav.command_int_send(2, 1, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                                      int(round(lat * 1e7)) + k, int(round(lon * 1e7)), 0)  # fmt: skip
            if k % 100 == 99:
                st.drain()
                time.sleep(max(0.0, t0 + 5.0 * (k + 1) / 5000 - time.monotonic()))
        flood_s = time.monotonic() - t0
        stdout, stderr = drive.communicate(timeout=150)
    finally:
        st.close()
        if drive.poll() is None:
            drive.kill()
    rep = json.loads(stdout.strip().splitlines()[-1])
    print(f"5000 gotos in {flood_s:.1f} s; MAVProxy's HOLD acknowledged after {rep['mode_ack_s'].get('HOLD')} s")
    assert rep["ok"], (rep.get("error"), rep["log_tail"][-15:], stderr[-1000:])
    assert rep["mode_ack_s"]["HOLD"] <= 2.0, rep["mode_ack_s"]
    assert rep["modes_seen"][-1] == "HOLD" and status(out)["holding"], rep["modes_seen"]

    end = time.monotonic() + 2.0  # a window for what a backlog would bring after the hold (it used to within seconds)
    while time.monotonic() < end:
        assert status(out)["holding"], "a queued goto overrode the HOLD"
    last = json.loads(json.loads((out / "orders.jsonl").read_text().splitlines()[-1])["orders"])["orders"]
    assert last["kind"] == "waypoints" and len(last["points"]) == 1 and not np.allclose(last["points"][0], [150.0, 160.0], atol=5.0)


@pytest.mark.realtime
@pytest.mark.slow  # `make test-slow`: kept out of `make test`'s five minutes
def test_mavtogpx_gives_each_vessels_track_from_the_gcs_tlog(fleet, tmp_path: Path) -> None:
    out, proc = fleet["out"], fleet["proc"]
    rc, _, err = gcs("down", "--run", str(out))
    assert rc == 0, err
    proc.wait(timeout=60)
    rep = [
        json.loads(line.split(" ", 1)[1])
        for line in (out / "logs" / "gcs_link-0.log").read_text().splitlines()
        if line.startswith("REPORT ")
    ]
    assert rep, "the gateway wrote no REPORT"
    tcp = next(link for link in rep[0]["links"] if link["endpoint"].startswith("tcpin"))
    assert tcp["signing"]["refused"] + tcp["signing"]["badsig"] >= 1, tcp  # the unsigned command, counted
    # The per-vessel ports are unsigned (MAVSDK cannot sign) and take commands only by the opt-in
    # --mavlink-per-vessel-commands: MAVSDK's were taken, none refused.
    mavsdk_port = next(link for link in rep[0]["links"] if link["vessels"] == [3])
    assert mavsdk_port["frames_in"] > 0 and mavsdk_port["signing"] is None and mavsdk_port["commands"], mavsdk_port
    assert not mavsdk_port.get("refused") and not mavsdk_port.get("refused_unsigned"), mavsdk_port
    traj = np.load(out / "trajectory.npz")
    tlog = tmp_path / "gcs.tlog"
    shutil.copy(out / "gcs.tlog", tlog)
    # A command line, option beside value: the formatter would put one token per line.
    run = subprocess.run([sys.executable, str(BIN / "mavtogpx.py"), "--type", "GLOBAL_POSITION_INT", "--condition",
                          "GLOBAL_POSITION_INT.get_srcSystem()==5", str(tlog)], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stderr
    import re

    pts = [(float(a), float(b)) for a, b in re.findall(r'<trkpt lat="([-0-9.]+)" lon="([-0-9.]+)"', Path(str(tlog) + ".gpx").read_text())]
    assert len(pts) > 50, len(pts)
    xy = np.array([from_wgs84(DEFAULT_ORIGIN, la, lo)[:2] for la, lo in pts])
    col = list(traj["vessel_ids"]).index(5)
    track = traj["state"][traj["present"][:, col], col, :2]
    # Every point of the GPX track lies on the vessel's recorded trajectory (float32 on the
    # wire, 1e-7° in GLOBAL_POSITION_INT, and the 50 Hz sampling of the trajectory).
    d = np.min(np.linalg.norm(xy[:, None, :] - track[None, :, :], axis=2), axis=1)
    assert np.max(d) < 0.5, float(np.max(d))
    print(f"mavtogpx: {len(pts)} points of vessel 5, at most {np.max(d):.3f} m from its trajectory")
    # What MAVSDK read of vessel 3 is where vessel 3 was at that time, heading included (real
    # time: sim time = wall time - the orders' start instant; ±0.25 s for the link's latency).
    start_at = json.loads(json.loads((out / "orders.jsonl").read_text().splitlines()[0])["orders"])["start_at"]
    col = list(traj["vessel_ids"]).index(3)
    for s in fleet["mavsdk"]["samples"]:
        near = np.abs(traj["t"] - (s["t"] - start_at)) < 0.25
        assert near.any(), (s, start_at)
        x, y, _ = from_wgs84(DEFAULT_ORIGIN, s["lat"], s["lon"])
        states = traj["state"][near, col]
        assert np.min(np.hypot(states[:, 0] - x, states[:, 1] - y)) < 1.0, (s, states[:, :2])
        dh = (s["heading_deg"] - np.degrees(states[:, 2]) + 180.0) % 360.0 - 180.0
        print(f"MAVSDK sample: {np.min(np.hypot(states[:, 0] - x, states[:, 1] - y)):.3f} m, {np.min(np.abs(dh)):.2f}° from the trajectory")
        assert np.min(np.abs(dh)) < 3.0, (s["heading_deg"], np.degrees(states[:, 2]))
    # Its local-frame position (LOCAL_POSITION_NED) is the scenario's own x north, y east.
    ned = fleet["mavsdk"]["ned"]
    near = np.abs(traj["t"] - (ned["t"] - start_at)) < 0.5
    states = traj["state"][near, col]
    d_ned = float(np.min(np.hypot(states[:, 0] - ned["north_m"], states[:, 1] - ned["east_m"])))
    print(f"MAVSDK position_velocity_ned: {d_ned:.3f} m from the trajectory")
    assert d_ned < 1.5, (ned, states[:, :2])


def _pump(gw, st: "Station", until, timeout: float):  # type: ignore[no-untyped-def]
    """Run an in-process gateway's loop until the station receives a message ``until`` takes (or
    None at ``timeout``); the STATUSTEXTs on the way are kept in ``st.texts``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        gw.poll(0.01)
        gw.retry_transfers()
        gw.progress_acks()
        msg = st.m.recv_match(blocking=False)
        if msg is not None and msg.get_type() == "STATUSTEXT":
            st.texts.append(msg.text)
        if msg is not None and until(msg):
            return msg
    return None


def test_mission_download_set_current_and_clear_in_process(tmp_path: Path) -> None:
    """The gateway's mission protocol on a real udpin socket, without a fleet: a pymavlink ground
    station downloads the stored mission (home + the scenario's points), makes item 2 current (the
    message) and item 3 (the command) and clears it; a malformed MISSION_COUNT target is not ours and
    changes nothing; what the swarm cannot take (stick input, an ENU target, a bad pause) is
    refused in words; TIMESYNC is answered."""
    from model.scenario import load_scenario
    from services.gcs_link.gateway import Gateway, Link, Tlog

    scn = load_scenario(SIM1)
    port = free_port()
    link = Link(0, G.parse_endpoint(f"udpin:127.0.0.1:{port}"), None, None)
    link.open()
    gw = Gateway(scn, "t", None, [link], lockstep=True, epoch=1.7e9, tlog=Tlog(tmp_path / "gcs.tlog"))
    gw.mode = "HOLD"  # not running the mission: nothing here needs the supervisor
    st = Station(f"udpout:127.0.0.1:{port}", sign=False)

    def pump(until, timeout: float = 5.0):  # type: ignore[no-untyped-def]
        return _pump(gw, st, until, timeout)

    try:
        st.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        st.mav.mission_request_list_send(1, 1, 0)
        count = pump(lambda m: m.get_type() == "MISSION_COUNT")
        assert count is not None and count.count == len(scn.orders.points) + 1
        items = []
        for seq in range(count.count):
            st.mav.mission_request_int_send(1, 1, seq, 0)
            items.append(pump(lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq == s))
        assert all(it is not None for it in items)
        home = from_wgs84(DEFAULT_ORIGIN, items[0].x * 1e-7, items[0].y * 1e-7)
        assert np.allclose(home[:2], scn.vessels[0].state[:2], atol=0.02)
        for it, (x, y) in zip(items[1:], scn.orders.points):
            assert it.command == mav.MAV_CMD_NAV_WAYPOINT
            assert np.allclose(from_wgs84(DEFAULT_ORIGIN, it.x * 1e-7, it.y * 1e-7)[:2], (x, y), atol=0.02)
        st.mav.mission_request_int_send(1, 1, 99, 0)
        ack = pump(lambda m: m.get_type() == "MISSION_ACK")
        assert ack is not None and ack.type == mav.MAV_MISSION_INVALID_SEQUENCE
        st.mav.mission_set_current_send(1, 1, 2)
        cur = pump(lambda m: m.get_type() == "MISSION_CURRENT")
        assert cur is not None and cur.seq == 2 and gw.resume_from == 2
        st.mav.mission_count_send(77, 1, 3, 0)  # for a system that is not a vessel: ignored
        assert pump(lambda m: m.get_type() == "MISSION_REQUEST_INT", 1.0) is None and gw.transfers == {}
        # MAVProxy's `wp set N` is the command DO_SET_MISSION_CURRENT: acknowledged, item 3 current.
        st.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 3, 0, 0, 0, 0, 0, 0)
        ack = pump(lambda m: m.get_type() == "COMMAND_ACK")
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED and gw.resume_from == 3
        st.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 99, 0, 0, 0, 0, 0, 0)
        ack = pump(lambda m: m.get_type() == "COMMAND_ACK")
        assert ack is not None and ack.result == mav.MAV_RESULT_DENIED and gw.resume_from == 3
        st.mav.command_long_send(1, 1, mav.MAV_CMD_DO_PAUSE_CONTINUE, 0, 2, 0, 0, 0, 0, 0, 0)
        ack = pump(lambda m: m.get_type() == "COMMAND_ACK")
        assert ack is not None and ack.result == mav.MAV_RESULT_DENIED
        # Stick input: said once in words (it has no ACK), not again at its 10 Hz; nothing changes.
        texts = []
        for _ in range(5):
            st.mav.manual_control_send(1, 500, 0, 0, 0, 0)
            msg = pump(lambda m: m.get_type() == "STATUSTEXT", 0.3)
            texts += [msg.text] if msg is not None else []
        assert len(texts) == 1 and "MANUAL_CONTROL is not supported" in texts[0], texts
        assert gw.mode == "HOLD" and gw.jobs.empty()
        # A local position target in a frame the gateway does not take: refused by name.
        st.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_ENU, 0b110111111000, 5, 5, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        msg = pump(lambda m: m.get_type() == "STATUSTEXT")
        assert msg is not None and "coordinate_frame 4" in msg.text and gw.jobs.empty()
        # Streamed targets (MAVROS sends them at 10-50 Hz): one supervisor command waits, the newest.
        for k in range(5):
            st.mav.set_position_target_local_ned_send(
                0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, 10.0 + k, 5, 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        pump(lambda m: False, 0.5)
        assert gw.jobs.qsize() == 1 and gw.counts["targets_coalesced"] == 4, (gw.jobs.qsize(), gw.counts)
        assert gw.streamed_slot is not None and gw.streamed_slot[0][2] == PC.Goto(14.0, 5.0)
        gw.jobs.get_nowait()
        gw.streamed_slot = None
        # A verdict the supervisor is slow to give: MAV_RESULT_IN_PROGRESS after 0.25 s and every
        # second, then the verdict (MAVSDK would give up after 0.5 s otherwise).
        import threading

        gw._ask = lambda cmd: (time.sleep(1.7), {"ok": True, "seq": 7})[1]  # type: ignore[method-assign]
        worker = threading.Thread(target=gw.worker, daemon=True)
        worker.start()
        st.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, G.MODES["GUIDED"], 0, 0, 0, 0, 0)
        acks = []

        def ack_seen(m):  # type: ignore[no-untyped-def]
            if m.get_type() == "COMMAND_ACK":
                acks.append((m.result, time.monotonic()))
            return m.get_type() == "COMMAND_ACK" and m.result != mav.MAV_RESULT_IN_PROGRESS

        t0 = time.monotonic()
        pump(ack_seen, 5.0)
        results = [r for r, _ in acks]
        # One IN_PROGRESS at 0.25 s and one at 1.25 s on a quiet machine; at least one on a loaded one.
        assert results[-1] == mav.MAV_RESULT_ACCEPTED and results[:-1] and set(results[:-1]) == {mav.MAV_RESULT_IN_PROGRESS}, results
        assert 0.2 < acks[0][1] - t0 < 1.2 and gw.mode == "GUIDED", (acks, t0)
        gw.jobs.put(None)
        worker.join(timeout=5)
        gw.mode = "HOLD"
        # TIMESYNC is answered, as MAVSDK and MAVROS expect: our clock (that of time_boot_ms, sim
        # time: 0 here, as no state came, sent as 1 ns, for 0 would read as a request), their stamp back.
        st.mav.timesync_send(0, 123456789)
        ts = pump(lambda m: m.get_type() == "TIMESYNC")
        assert ts is not None and ts.ts1 == 123456789 and ts.tc1 == 1
        st.mav.mission_clear_all_send(1, 1, 0)
        ack = pump(lambda m: m.get_type() == "MISSION_ACK")
        assert ack is not None and ack.type == mav.MAV_MISSION_ACCEPTED and gw.mission == []
        st.mav.mission_request_list_send(1, 1, 0)
        count = pump(lambda m: m.get_type() == "MISSION_COUNT")
        assert count is not None and count.count == 1  # the home alone
        # Issue 28: a fence or rally list is answered as what it is (empty), not as a mission ...
        for mtype in (mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY):
            st.mav.mission_request_list_send(1, 1, mtype)
            count = pump(lambda m: m.get_type() == "MISSION_COUNT")
            assert count is not None and (count.count, count.mission_type) == (0, mtype)
        # ... MISSION_CLEAR_ALL of every type is done and acknowledged with its type ...
        st.mav.mission_clear_all_send(1, 1, mav.MAV_MISSION_TYPE_ALL)
        ack = pump(lambda m: m.get_type() == "MISSION_ACK")
        assert ack is not None and (ack.type, ack.mission_type) == (mav.MAV_MISSION_ACCEPTED, mav.MAV_MISSION_TYPE_ALL)
        # ... and a station that ends its own upload (a NACK of the item asked for) is asked no more
        # and hears no second ACK.
        st.mav.mission_count_send(1, 1, 3, 0)
        assert pump(lambda m: m.get_type() == "MISSION_REQUEST_INT" and m.seq == 0) is not None
        st.mav.mission_ack_send(1, 1, mav.MAV_MISSION_ERROR, 0)
        late = pump(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), 2.5)
        assert late is None and gw.transfers == {}, late
    finally:
        st.close()
        link.close()
        gw.tlog.close()


def test_a_flood_of_gotos_waits_as_one_and_a_hold_goes_first(tmp_path: Path) -> None:
    """Issue 28: 5000 DO_REPOSITION in a few seconds once queued without end (the link sent 2200
    IN_PROGRESS a second, and a HOLD got no verdict within 60 s). Now a newer goto replaces the
    one waiting (answered TEMPORARILY_REJECTED), and a HOLD goes before every goto and is
    acknowledged at once. The supervisor here answers each command after 50 ms."""
    import threading

    from model.scenario import load_scenario
    from services.gcs_link.gateway import Gateway, Link, Tlog
    from services.gcs_link.link import MAX_QUEUED_JOBS

    scn = load_scenario(SIM1)
    port = free_port()
    link = Link(0, G.parse_endpoint(f"udpin:127.0.0.1:{port}"), None, None)
    link.open()
    gw = Gateway(scn, "t", None, [link], lockstep=True, epoch=1.7e9, tlog=Tlog(tmp_path / "gcs.tlog"))
    gw.mode = "GUIDED"
    asked: list[PC.Command] = []

    def ask(cmd: PC.Command) -> dict:
        asked.append(cmd)
        time.sleep(0.05)
        return {"ok": True, "seq": len(asked)}

    gw._ask = ask  # type: ignore[method-assign]
    worker = threading.Thread(target=gw.worker, daemon=True)
    worker.start()
    st = Station(f"udpout:127.0.0.1:{port}", sign=False)
    finals: dict[int, list[int]] = {mav.MAV_CMD_DO_REPOSITION: [], mav.MAV_CMD_DO_SET_MODE: []}
    in_progress = 0

    def pump(seconds: float, until=lambda: False) -> bool:  # type: ignore[no-untyped-def]
        nonlocal in_progress
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            gw.poll(0.002)
            gw.progress_acks()
            while (m := st.m.recv_match(blocking=False)) is not None:
                if m.get_type() == "COMMAND_ACK" and m.command in finals:
                    if m.result == mav.MAV_RESULT_IN_PROGRESS:
                        in_progress += 1
                    else:
                        finals[m.command].append(m.result)
            if until():
                return True
        return until()

    try:
        st.m.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        lat0, lon0, _ = to_wgs84(DEFAULT_ORIGIN, 100.0, 100.0)
        n = 5000
        for k in range(n):
            st.m.mav.command_int_send(1, 1, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                                      int(round(lat0 * 1e7)) + k, int(round(lon0 * 1e7)), 0)  # fmt: skip
            if k % 10 == 9:
                pump(0.003)
            assert gw.jobs.qsize() <= MAX_QUEUED_JOBS
        t0 = time.monotonic()
        st.m.mav.command_long_send(1, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, G.MODES["HOLD"], 0, 0, 0, 0, 0)
        assert pump(2.0, lambda: bool(finals[mav.MAV_CMD_DO_SET_MODE])), (
            len(asked),
            gw.jobs.qsize(),
            dict(gw.counts),
            len(finals[mav.MAV_CMD_DO_REPOSITION]),
        )
        took = time.monotonic() - t0
        assert finals[mav.MAV_CMD_DO_SET_MODE] == [mav.MAV_RESULT_ACCEPTED] and gw.mode == "HOLD"
        hold_at = next(i for i, c in enumerate(asked) if isinstance(c, PC.Hold))
        assert all(not isinstance(c, PC.Goto) for c in asked[hold_at + 1 :]), asked[hold_at:]  # nothing queued overrode it
        # Every goto that reached the link got exactly one verdict: carried out, or replaced by a
        # newer one while it waited. (Counted on the link's side: on a loaded machine the kernel
        # drops a few datagrams of a 5000-datagram burst, either way, as it may on any network.)
        arrived = lambda: link.counts["frames_in"] - 2  # (the heartbeat and the HOLD apart)
        verdicts = lambda: gw.counts["ack_ACCEPTED"] + gw.counts["ack_TEMPORARILY_REJECTED"] - 1  # (the HOLD apart)
        assert pump(5.0, lambda: verdicts() >= arrived()), (verdicts(), arrived())
        assert verdicts() == arrived() >= 0.98 * n, (verdicts(), arrived())
        sent = sum(isinstance(c, PC.Goto) for c in asked)
        assert gw.counts["ack_ACCEPTED"] - 1 == sent and gw.counts["ack_TEMPORARILY_REJECTED"] == arrived() - sent
        got = finals[mav.MAV_CMD_DO_REPOSITION]  # what the station received of them
        assert len(got) >= 0.98 * n and got.count(mav.MAV_RESULT_ACCEPTED) <= sent, (len(got), sent)
        assert sent < n // 10 and in_progress < 5 * sent + 10, (sent, in_progress)
        print(f"{n} gotos: {sent} sent to the supervisor, {n - sent} replaced while waiting; HOLD acknowledged after {took:.2f} s")
        # COMMAND_INT's frame is read (it used to be ignored: every x, y was taken as lat, lon).
        finals[mav.MAV_CMD_DO_REPOSITION].clear()
        st.m.mav.command_int_send(1, 1, mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0, 1_200_000, 1_305_000, 0)
        assert pump(5.0, lambda: bool(finals[mav.MAV_CMD_DO_REPOSITION]))
        assert finals[mav.MAV_CMD_DO_REPOSITION] == [mav.MAV_RESULT_ACCEPTED] and asked[-1] == PC.Goto(120.0, 130.5), asked[-1]
        finals[mav.MAV_CMD_DO_REPOSITION].clear()
        st.m.mav.command_int_send(1, 1, mav.MAV_FRAME_BODY_FRD, mav.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0, 10_000, 0, 0)
        assert pump(5.0, lambda: bool(finals[mav.MAV_CMD_DO_REPOSITION]))
        assert finals[mav.MAV_CMD_DO_REPOSITION] == [mav.MAV_RESULT_DENIED] and asked[-1] == PC.Goto(120.0, 130.5)
    finally:
        gw.jobs.put(None)
        worker.join(timeout=5)
        st.close()
        link.close()
        gw.tlog.close()


def test_an_unsigned_per_vessel_port_of_a_signed_fleet_only_reports(tmp_path: Path) -> None:
    """With a passphrase the per-vessel ports stay unsigned (MAVSDK cannot sign): without the
    opt-in they answer reads and refuse every command, saying why, and nothing is sent on."""
    from model.scenario import load_scenario
    from services.gcs_link.gateway import Gateway, Link, Tlog

    scn = load_scenario(SIM1)
    port = free_port()
    link = Link(0, G.parse_endpoint(f"udpin:127.0.0.1:{port}"), frozenset({2}), None, commands=False)
    link.open()
    gw = Gateway(scn, "t", None, [link], lockstep=True, epoch=1.7e9, tlog=Tlog(tmp_path / "gcs.tlog"))
    st = Station(f"udpout:127.0.0.1:{port}", sign=False)

    def answer(kind: str, timeout: float = 3.0):  # type: ignore[no-untyped-def]
        return _pump(gw, st, lambda m: m.get_type() == kind, timeout)

    try:
        st.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        st.mav.command_long_send(2, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, G.MODES["HOLD"], 0, 0, 0, 0, 0)
        ack = answer("COMMAND_ACK")
        assert ack is not None and ack.result == mav.MAV_RESULT_DENIED
        assert answer("STATUSTEXT") is not None or st.texts
        assert any("unsigned" in t for t in st.texts), st.texts
        st.mav.param_set_send(2, 1, b"SWM_SIGMA_D", 9.0, mav.MAV_PARAM_TYPE_REAL32)
        st.mav.mission_count_send(2, 1, 2, 0)
        ack = answer("MISSION_ACK")
        assert ack is not None and ack.type == mav.MAV_MISSION_DENIED
        assert gw.jobs.empty() and gw.transfers == {} and link.counts["refused_unsigned"] == 3
        st.mav.param_request_list_send(2, 1)  # a read: answered
        assert answer("PARAM_VALUE") is not None
    finally:
        st.close()
        link.close()
        gw.tlog.close()


@pytest.mark.slow  # `make test-slow`: kept out of `make test`'s five minutes
def test_lockstep_gcs_tlog_runs_on_sim_time(tmp_path: Path) -> None:
    """In lockstep the GCS link is off unless asked for; asked for, its tlog's clock is the run's
    epoch + sim time (5 s of sim time span 5 s of tlog, however fast the machine ran them)."""
    out = tmp_path / "ls"
    port = free_port()
    # An endpoint that cannot be opened fails the start and says why.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        # A command line, option beside value: the formatter would put one token per line.
        rc, _, err = gcs("up", str(SIM1), "--out", str(tmp_path / "taken"), "--lockstep", "--duration", "2", "--quiet",
                         "--mavlink-out", f"udpin:127.0.0.1:{taken.getsockname()[1]}", timeout=120)  # fmt: skip
    assert rc != 0 and "the MAVLink GCS link did not start" in err and "Address already in use" in err, err[-1000:]
    # A command line, option beside value: the formatter would put one token per line.
    rc, _, err = gcs("up", str(SIM1), "--out", str(out), "--lockstep", "--duration", "5", "--quiet",
                     "--mavlink-out", f"udpout:127.0.0.1:{port}", "--mavlink-per-vessel", "none", timeout=180)  # fmt: skip
    assert rc == 0, err[-2000:]
    log = mavutil.mavlink_connection(str(out / "gcs.tlog"))
    rows = []
    while (m := log.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        rows.append((float(m._timestamp), m.time_boot_ms * 1e-3))
    # 6 vessels at 5 Hz of sim time from when the gateway's subscription reached the agents (1.5 s
    # of sim time in, in a lockstep run twice as fast as real time: Zenoh's routing, not the gateway).
    assert len(rows) > 60, len(rows)
    stamps, sim = np.array(rows).T
    offset = stamps - sim  # the epoch: one constant for the whole log
    assert np.ptp(offset) < 0.05, np.ptp(offset)
    assert sim.max() > 4.0 and np.ptp(stamps) == pytest.approx(np.ptp(sim), abs=0.05)
    # The plants' tlogs share that epoch.
    plant = mavutil.mavlink_connection(str(out / "vessel-1.tlog"))
    m = plant.recv_match(type="ODOMETRY")
    assert m is not None and float(m._timestamp) - m.time_usec * 1e-6 == pytest.approx(float(np.median(offset)), abs=0.05)


@pytest.mark.realtime
@pytest.mark.slow  # `make test-slow`: kept out of `make test`'s five minutes
def test_a_gcs_link_killed_mid_run_comes_back(tmp_path: Path) -> None:
    """kill -9 of the MAVLink gateway of a real-time fleet: the supervisor starts it again on the
    same endpoints; a ground station sees every vessel again, the fleet never stopped, and the
    GCS tlog goes on in the same file."""
    out, port = tmp_path / "run", free_port()
    # A command line, option beside value: the formatter would put one token per line.
    proc = subprocess.Popen([*GCS, "up", str(SIM1), "--out", str(out), "--realtime", "--duration", "0", "--quiet",
                             "--mavlink-out", f"udpout:127.0.0.1:{port}", "--mavlink-per-vessel", "none"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    st = None
    try:
        wait_until(lambda: (run_is_up(out), None), 60, "run.json: every process up")

        def links() -> list[dict]:
            return [p for p in json.loads((out / "run.json").read_text())["processes"] if p["role"] == "gcs_link"]

        st = Station(f"udpin:127.0.0.1:{port}", sign=False)
        assert st.recv(["HEARTBEAT"], 10.0) is not None
        (first,) = links()
        # The gateway's tlog is buffered: wait for its first write to reach the file (a loaded machine
        # runs the fleet slower, and an 8 KiB buffer fills later).
        tlog = out / "gcs.tlog"
        size_before = wait_until(lambda: (tlog.stat().st_size > 0, tlog.stat().st_size), 60, "the first write of gcs.tlog")
        os.kill(first["pid"], signal.SIGKILL)
        t_kill = time.monotonic()
        wait_until(lambda: (len(links()) == 2, links()), 20, "a second gcs_link in run.json")
        st.close()
        st = Station(f"udpin:127.0.0.1:{port}", sign=False)
        beats: set[int] = set()
        while len(beats) < 6 and time.monotonic() - t_kill < 30.0:
            if (msg := st.recv(["HEARTBEAT"], 1.0)) is not None:
                beats.add(msg.get_srcSystem())
        back = time.monotonic() - t_kill
        print(f"gcs_link kill -9: every vessel's HEARTBEAT back {back:.1f} s after the kill")
        assert beats == {1, 2, 3, 4, 5, 6}, beats
        assert proc.poll() is None and all(v["alive"] for v in status(out)["vessels"])
        # Appended to, not started afresh.
        wait_until(lambda: (tlog.stat().st_size > size_before, tlog.stat().st_size), 60, f"gcs.tlog beyond its {size_before} bytes")
        assert (out / "logs" / "gcs_link-0.1.log").exists()
    finally:
        if st is not None:
            st.close()
        interrupt(proc)
    assert "the MAVLink GCS link exited with code -9: restarted (1/5)" in proc.stderr.read()


def test_a_listen_only_tcp_station_is_kept_while_connected(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Issue 28: a TCP ground station that only listens (a logger, a plotter) was dropped after
    PEER_EXPIRY_S of silence; it stays while its connection does, and goes when it closes."""
    import services.gcs_link.gateway as GW
    import services.gcs_link.link as GL

    monkeypatch.setattr(GL, "PEER_EXPIRY_S", 0.3)
    port = free_port()
    link = GW.Link(0, G.parse_endpoint(f"tcpin:127.0.0.1:{port}"), None, None)
    link.open()
    gw = GW.Gateway(load_scenario_sim1(), "t", None, [link], lockstep=True, epoch=1.7e9, tlog=GW.Tlog(tmp_path / "gcs.tlog"))
    client = socket.create_connection(("127.0.0.1", port), timeout=5)
    try:
        end = time.monotonic() + 5.0
        while not link.peers and time.monotonic() < end:
            gw.poll(0.01)
        assert link.peers
        end = time.monotonic() + 1.2  # four expiry times of silence
        while time.monotonic() < end:
            gw.poll(0.01)
        frame = G.statustext(link.encoder(1), "still here")
        link.send(frame)
        client.settimeout(3.0)
        assert client.recv(4096) == b"".join(frame) and link.peers
        client.close()
        end = time.monotonic() + 5.0
        while link.peers and time.monotonic() < end:
            gw.poll(0.01)
            link.send(frame)
        assert not link.peers  # gone once it closed
    finally:
        client.close()
        link.close()
        gw.tlog.close()


def load_scenario_sim1():  # type: ignore[no-untyped-def]
    from model.scenario import load_scenario

    return load_scenario(SIM1)


def test_a_link_that_starts_while_the_fleet_holds_says_hold(tmp_path: Path) -> None:
    """Issue 28: a restarted GCS link read the hold point as a goto and said GUIDED. The link asks
    the supervisor (here a function that answers as it does while holding) about the first orders
    it hears, too."""
    from fleet_gcs.command_service import initial_orders
    from model.orders import Orders
    from model.scenario import load_scenario
    from protocols import payloads
    from services.gcs_link.gateway import Gateway, Link, Tlog

    scn = load_scenario(SIM1)
    link = Link(0, G.parse_endpoint(f"udpin:127.0.0.1:{free_port()}"), None, None)
    link.open()
    gw = Gateway(scn, "t", None, [link], lockstep=True, epoch=1.7e9, tlog=Tlog(tmp_path / "gcs.tlog"))
    try:
        hold = Orders("waypoints", (12.0,), ((40.0, 40.0),), (0.0,), (8.0,))
        msg = dataclasses.replace(initial_orders(scn, 0), seq=7, orders=hold)
        gw._ask = lambda cmd: {"ok": True, "holding": True, "orders_seq": 7}  # type: ignore[method-assign]
        gw.on_orders(payloads.seal(None, payloads.encode_orders(msg)))
        assert gw.mode == "GUIDED"  # what the orders alone look like ...
        while not gw.jobs.empty():
            gw.jobs.get_nowait().run()
        assert gw.mode == "HOLD"  # ... and what the fleet is doing
    finally:
        link.close()
        gw.tlog.close()
