"""Small things of issue 28: the agent's jitter record stays bounded, STATUSTEXT cuts between characters."""

from __future__ import annotations

from vessel_agent.process import JITTER_WINDOW, PeriodJitter


def test_the_jitter_record_is_bounded_and_counts_the_whole_run() -> None:
    j = PeriodJitter(0.02)
    t = 0.0
    n = JITTER_WINDOW + 50_000
    for k in range(n):
        t += 0.05 if k in (10, 20) else 0.021  # two missed deadlines, early in the run; 1 ms late otherwise
        j.tick(t)
    got = j.summary()
    assert len(j.devs) == JITTER_WINDOW  # not one float per tick for the whole run
    assert got["missed_deadlines"] == 2 and abs(got["max_ms"] - 30.0) < 1e-6  # both long gone from the window
    assert abs(got["p50_ms"] - 1.0) < 1e-6 and abs(got["p99_ms"] - 1.0) < 1e-6
    assert PeriodJitter(0.02).summary()["p50_ms"] is None


def test_a_long_statustext_is_cut_between_characters() -> None:
    """Issue 28: chunks of 50 bytes split multi-byte UTF-8 characters (σ, °, …)."""
    from pymavlink.dialects.v20 import common as mavlink2

    from protocols import mavlink as pm
    from protocols import mavlink_gcs as G

    text = "abcd" + "σ_d " * 20 + "— 3° to starboard, ØK"  # byte 50 falls inside a σ
    frames = G.statustext(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1), text)
    parts = []
    for f in frames:
        msgs, _ = pm.parse_datagram(mavlink2.MAVLink(None), f)
        part = bytes(msgs[0]._text_raw).rstrip(b"\0").decode("utf-8")  # pymavlink's .text is ASCII
        assert "\ufffd" not in part and len(part.encode("utf-8")) <= 50, part  # each chunk decodes on its own
        parts.append(part)
    assert "".join(parts) == text and len(frames) > 1
