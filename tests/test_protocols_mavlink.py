"""Round trips of the plant ↔ agent MAVLink mapping, through real MAVLink 2 bytes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocols import mavlink as pm


@pytest.fixture()
def links():
    return pm.new_link(3, pm.PLANT_COMPONENT), pm.new_link(3, pm.AGENT_COMPONENT)


@pytest.mark.parametrize("psi", [0.0, 1.0, -2.5, math.pi - 1e-6, -math.pi + 1e-6, 7.0, -9.0])
def test_odometry_round_trip(links, psi: float) -> None:
    plant, agent = links
    state = np.array([251.123456, -49.875, psi, 6.25, -0.375, 0.0625])
    data = pm.odometry(plant, 1_234_567, state, reset_counter=3)
    msgs, leftover = pm.parse_datagram(agent, data)
    assert leftover == 0 and [m.get_type() for m in msgs] == ["ODOMETRY"]
    report = pm.decode_odometry(msgs[0])
    assert report.time_usec == 1_234_567 and report.reset_counter == 3
    # float32 fields: position to ~3e-5 m at 250 m, heading wrapped to (−π, π].
    assert report.state[:2] == pytest.approx(state[:2], abs=3e-5)
    assert math.remainder(report.state[2] - psi, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
    assert -math.pi < report.state[2] <= math.pi
    assert report.state[3:] == pytest.approx(state[3:], abs=1e-6)
    assert msgs[0].get_srcSystem() == 3


def test_actuator_round_trip_and_quantisation(links) -> None:
    plant, agent = links
    tau = np.array([1.2345e6, -3.21e8])
    data, clipped = pm.actuator_controls(agent, 20_000, tau, lockstep=True)
    assert not clipped
    msgs, _ = pm.parse_datagram(plant, data)
    cmd = pm.decode_actuator_controls(msgs[0])
    assert cmd.time_usec == 20_000 and cmd.lockstep and cmd.armed
    # Quantisation is bounded by 2^-24 of full scale.
    assert abs(cmd.tau[0] - tau[0]) <= pm.TAU_U_SCALE * 2.0**-23
    assert abs(cmd.tau[1] - tau[1]) <= pm.TAU_R_SCALE * 2.0**-23


def test_actuator_clipping_is_reported(links) -> None:
    _, agent = links
    _, clipped = pm.actuator_controls(agent, 0, np.array([2.0 * pm.TAU_U_SCALE, 0.0]), lockstep=False)
    assert clipped
    with pytest.raises(pm.MavlinkPayloadError, match="non-finite"):
        pm.actuator_controls(agent, 0, np.array([math.nan, 0.0]), lockstep=False)


def test_bad_crc_and_truncation_are_not_messages(links) -> None:
    plant, agent = links
    data = pm.odometry(plant, 1, np.zeros(6))
    corrupt = bytearray(data)
    corrupt[-3] ^= 0xFF
    msgs, _ = pm.parse_datagram(agent, bytes(corrupt))
    assert [m.get_type() for m in msgs] == ["BAD_DATA"]
    # A truncated datagram is discarded whole, and does not swallow the next good one.
    msgs, leftover = pm.parse_datagram(agent, data[:20])
    assert msgs == [] and leftover == 20
    msgs, leftover = pm.parse_datagram(agent, data)
    assert [m.get_type() for m in msgs] == ["ODOMETRY"] and leftover == 0


def test_decoders_reject_wrong_content(links) -> None:
    plant, agent = links
    msg = plant.odometry_encode(1, 8, 12, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21)
    with pytest.raises(pm.MavlinkPayloadError, match="frame_id"):
        pm.decode_odometry(msg)
    msg = plant.odometry_encode(1, 1, 12, math.nan, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21)
    with pytest.raises(pm.MavlinkPayloadError, match="ODOMETRY.x"):
        pm.decode_odometry(msg)
    msg = plant.odometry_encode(1, 1, 12, 0.0, 0.0, 0.0, [0.5, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21)
    with pytest.raises(pm.MavlinkPayloadError, match="unit quaternion"):
        pm.decode_odometry(msg)
    controls = [0.0] * 16
    controls[2] = 1.5
    msg = agent.hil_actuator_controls_encode(0, controls, 0, 0)
    with pytest.raises(pm.MavlinkPayloadError, match=r"controls\[2\]"):
        pm.decode_actuator_controls(msg)
    controls[2] = math.inf
    with pytest.raises(pm.MavlinkPayloadError, match="not finite"):
        pm.decode_actuator_controls(agent.hil_actuator_controls_encode(0, controls, 0, 0))
    with pytest.raises(pm.MavlinkPayloadError, match="expected HIL_ACTUATOR_CONTROLS"):
        pm.decode_actuator_controls(msg_of_type_heartbeat(agent))


def msg_of_type_heartbeat(mav):
    return mav.heartbeat_encode(pm.MAV_TYPE, 0, 0, 0, 0)


def test_signing_refuses_unsigned_forged_and_replayed_frames() -> None:
    key = bytes(range(32))
    agent = pm.new_link(2, pm.AGENT_COMPONENT, key=key)
    plant = pm.new_link(2, pm.PLANT_COMPONENT, key=key)
    forger = pm.new_link(2, pm.AGENT_COMPONENT, key=bytes(32))
    forger.signing.timestamp += 10**9  # far in the future
    unsigned = pm.new_link(2, pm.AGENT_COMPONENT)

    def kinds(data: bytes) -> list[str]:
        return [m.get_type() for m in pm.parse_datagram(plant, data)[0]]

    genuine, _ = pm.actuator_controls(agent, 0, np.array([1.0, 2.0]), lockstep=True)
    assert kinds(genuine) == ["HIL_ACTUATOR_CONTROLS"]
    assert kinds(pm.actuator_controls(forger, 0, np.array([9e7, 0.0]), lockstep=True)[0]) == ["BAD_DATA"]
    assert kinds(pm.actuator_controls(unsigned, 0, np.array([9e7, 0.0]), lockstep=True)[0]) == ["BAD_DATA"]
    assert kinds(genuine) == ["BAD_DATA"]  # a replay
    # The forged frame's future timestamp did not poison the stream (pymavlink alone would refuse
    # every genuine frame from here on).
    assert kinds(pm.actuator_controls(agent, 0, np.array([1.0, 2.0]), lockstep=True)[0]) == ["HIL_ACTUATOR_CONTROLS"]
    hb = unsigned.heartbeat_encode(pm.MAV_TYPE, 0, 0, 0, 0).pack(unsigned)
    assert kinds(hb) == ["HEARTBEAT"]  # presence may come unsigned, as in PX4
    c = pm.signing_counters(plant)
    assert c["goodsig"] == 2 and c["badsig"] == 2 and c["refused"] >= 3 and c["unsigned_accepted"] == 1


def test_key_files(tmp_path) -> None:
    path = tmp_path / "k"
    key = pm.create_key_file(str(path))
    assert (path.stat().st_mode & 0o777) == 0o600 and pm.read_key_file(str(path)) == key
    path.chmod(0o644)
    with pytest.raises(ValueError, match="600"):
        pm.read_key_file(str(path))
    bad = tmp_path / "bad"
    bad.write_text("zz")
    bad.chmod(0o600)
    with pytest.raises(ValueError, match="hex"):
        pm.read_key_file(str(bad))
    with pytest.raises(FileExistsError):
        pm.create_key_file(str(path))
