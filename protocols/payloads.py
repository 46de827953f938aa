"""Zenoh payloads: versioned, validated on decode. Decoders raise :class:`PayloadError` naming the
problem; receivers log, count and drop, and never apply a rejected payload.

Binary (per tick, on the hot path), little-endian, header ``b"USV"`` + version + type:

STATE      'S'  vessel_id u16, tick u32, time_usec u64, state [x, y, ψ, u, v, r] 6×f64
STATES     'B'  tick u32, count u16, then count × (vessel_id u16, tick u32, time_usec u64,
                6×f64): every vessel's state at one tick, from the state hub
TELEMETRY  'T'  the STATE fields, then τ_u, τ_r, θ, V, V_id, u_d, ψ_id, S₁, S₂ (9×f64),
                e_h (3×f64), ∇Φ (2×f64), Ṗ_id (2×f64), pair clamps u16, obstacle clamps u16,
                roster size u16, stale states used u16

JSON (rare): ORDERS ``{"version": 1, "type": "orders", "seq", "vessels", "orders", "obstacles",
"start_at", "contacts", "cleared"}``; ``start_at`` (Unix time or null) is when a real-time fleet
starts, all at once; ``contacts`` the scripted ships in force, ``cleared`` the lost vessels whose
hull reports the operator cleared ([vessel id, up to time_usec]).
CONTACT ``{"version": 1, "type": "contact", "id", "kind", "length", "beam", "x", "y", "course",
"speed", "r_o", "R_o", "time_usec"}``: a ship's report as AIS or a radar would give it (the
traffic process, services/traffic.py, for the scripted ships; anything else on the fleet's
network may report ships the same way).
ROUTE ``{"version": 1, "type": "route", "vessel_id", "tick", "seq", "points", "replans"}``: the
route an agent's reference follows (from the last checkpoint passed, around the obstacles) for the
orders of sequence ``seq``, sent when it changes; ``replans`` counts the routes planned afresh on
a stall.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, make_dataclass
from typing import Any

import numpy as np

from model.contacts import Contact, ContactError, TrafficTrack
from model.obstacles import Circle, Obstacle, ObstacleError, Polygon
from model.orders import OrderError, Orders

from . import tick_record as TR

MAGIC = b"USV"
VERSION = 1
_HEAD = struct.Struct("<3sBc")
_STATE = struct.Struct("<3sBcHIQ6d")
_BATCH_HEAD = struct.Struct("<3sBcIH")
_BATCH_ENTRY = struct.Struct("<HIQ6d")
_BATCH_DTYPE = np.dtype([("id", "<u2"), ("tick", "<u4"), ("time_usec", "<u8"), ("state", "<f8", (6,))])
assert _BATCH_DTYPE.itemsize == _BATCH_ENTRY.size
# TELEMETRY: one vessel's ticks in one sample. The header (with the vessel id and how many ticks),
# then per tick its tick, time stamp, the tick record's floats and its counts (protocols/tick_record.py).
_TELEMETRY_HEAD = struct.Struct("<3sBcHB")
_TELEMETRY_RECORD = struct.Struct(f"<IQ{TR.WIRE_FLOATS}d{'H' * len(TR.COUNT_FIELDS)}")
MAX_TELEMETRY_TICKS = 50  # ticks in one TELEMETRY sample at most (an agent sends 0.1 s of ticks: 5 at 50 Hz)
MAX_COORD = 1.0e7  # [m] anything farther from the origin is absurd
MAX_ORDER_POINTS = 10_000
MAX_VESSELS = 250


class PayloadError(ValueError):
    """A payload that cannot be used; the message says why."""


@dataclass(frozen=True, slots=True)
class StateMsg:
    vessel_id: int
    tick: int
    time_usec: int
    state: np.ndarray  # (6,)


# One vessel's tick as its agent publishes it: the header fields, then every field of the tick
# record (protocols/tick_record.py), in its order.
TelemetryMsg = make_dataclass(
    "TelemetryMsg",
    [("vessel_id", int), ("tick", int), ("time_usec", int)]
    + [(f.name, np.ndarray if f.shape else float if f.kind == "f" else int) for f in TR.TICK_FIELDS],
    frozen=True,
    slots=True,
)
TelemetryMsg.__module__ = __name__
TelemetryMsg.__doc__ = "One vessel's tick: vessel_id, tick, time_usec and the fields of protocols.tick_record.TICK_FIELDS."
# Where each field sits among the decoded floats: (name, start, stop; None for a scalar).
_FLOAT_SLOTS: list[tuple[str, int, int | None]] = []
_at = 0
for _f in TR.FLOAT_FIELDS:
    _FLOAT_SLOTS.append((_f.name, _at, _at + _f.size if _f.shape else None))
    _at += _f.size
_COUNT_NAMES = tuple(f.name for f in TR.COUNT_FIELDS)


def _check_header(data: bytes, kind: bytes, size: int) -> None:
    if len(data) < _HEAD.size:
        raise PayloadError(f"payload too short ({len(data)} bytes)")
    magic, version, typ = _HEAD.unpack_from(data)
    if magic != MAGIC:
        raise PayloadError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise PayloadError(f"unsupported payload version {version} (this build speaks {VERSION})")
    if typ != kind:
        raise PayloadError(f"expected payload type {kind!r}, got {typ!r}")
    if len(data) != size:
        raise PayloadError(f"{kind.decode()} payload must be {size} bytes, got {len(data)}")


def _check_state(vessel_id: int, state: Sequence[float]) -> None:
    # Plain floats, not numpy: this runs for every state every agent receives (n - 1 a tick), and
    # numpy's reductions cost more than the whole decode on six numbers (bench/bench_floor.py).
    if not 1 <= vessel_id <= MAX_VESSELS:
        raise PayloadError(f"vessel_id {vessel_id} out of range 1…{MAX_VESSELS}")
    if not all(map(math.isfinite, state)):
        raise PayloadError(f"state of vessel {vessel_id} is not finite")
    if abs(state[0]) > MAX_COORD or abs(state[1]) > MAX_COORD:
        raise PayloadError(f"position of vessel {vessel_id} is absurd ({state[0]:.3g}, {state[1]:.3g})")


def encode_state(vessel_id: int, tick: int, time_usec: int, state: np.ndarray) -> bytes:
    return _STATE.pack(MAGIC, VERSION, b"S", vessel_id, tick, time_usec, *map(float, state))


def decode_state(data: bytes) -> StateMsg:
    data = bytes(data)  # header and exact length are checked first, so unpack cannot fail
    _check_header(data, b"S", _STATE.size)
    fields = _STATE.unpack(data)
    vid, tick, t_us = fields[3:6]
    _check_state(vid, fields[6:12])
    return StateMsg(vid, tick, t_us, np.array(fields[6:12]))


def decode_sealed_state(key: bytes | None, key_expr: str, data: bytes) -> StateMsg:
    """A STATE as it arrives on ``usv/<fleet>/vessel/<id>/state``: the fleet key's seal checked,
    the payload decoded, and its vessel id the one in the key."""
    from . import zenoh_keys

    msg = decode_state(unseal(key, data))
    try:
        key_id = zenoh_keys.vessel_id_of(key_expr)
    except zenoh_keys.KeyError_ as exc:
        raise PayloadError(str(exc)) from None
    if key_id != msg.vessel_id:
        raise PayloadError("vessel id in payload does not match its key")
    return msg


# Lockstep: a tick whose states have not all come this long [s wall] makes each agent put its last
# two STATEs again and a hub its last STATES batch (protocols/README.md, "Lockstep copies"). No tick
# of a live fleet waits this long but on a lost sample or an overloaded machine.
LOCKSTEP_RESEND_S = 2.0


def encode_state_batch(tick: int, msgs: list[StateMsg]) -> bytes:
    """STATES: the hub's batch for ``tick``, in vessel id order."""
    parts = [_BATCH_HEAD.pack(MAGIC, VERSION, b"B", tick, len(msgs))]
    parts += [_BATCH_ENTRY.pack(m.vessel_id, m.tick, m.time_usec, *map(float, m.state)) for m in sorted(msgs, key=lambda m: m.vessel_id)]
    return b"".join(parts)


def decode_state_batch(data: bytes) -> tuple[int, list[StateMsg]]:
    """(batch tick, states); every entry checked as a STATE is, ids unique, none from the future."""
    data = bytes(data)
    if len(data) < _BATCH_HEAD.size:
        raise PayloadError(f"STATES payload too short ({len(data)} bytes)")
    _check_header(data[: _HEAD.size], b"B", _HEAD.size)
    _, _, _, tick, count = _BATCH_HEAD.unpack_from(data)
    if count > MAX_VESSELS:
        raise PayloadError(f"STATES batch of {count} vessels (at most {MAX_VESSELS})")
    size = _BATCH_HEAD.size + count * _BATCH_ENTRY.size
    if len(data) != size:
        raise PayloadError(f"STATES payload of {count} vessels must be {size} bytes, got {len(data)}")
    rows = np.frombuffer(data, dtype=_BATCH_DTYPE, offset=_BATCH_HEAD.size)  # one pass, checked as a whole
    ids, ticks, states = rows["id"].astype(int), rows["tick"].astype(int), rows["state"]
    bad = (ids < 1) | (ids > MAX_VESSELS) | ~np.isfinite(states).all(axis=1) | (np.abs(states[:, :2]) > MAX_COORD).any(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        _check_state(int(ids[i]), states[i])  # raises, naming the vessel and the fault
    uniq, counts = np.unique(ids, return_counts=True)
    if (counts > 1).any():
        raise PayloadError(f"STATES batch lists vessel {int(uniq[np.argmax(counts > 1)])} twice")
    if count and ticks.max() > tick:
        i = int(np.argmax(ticks))
        raise PayloadError(f"STATES batch for tick {tick} holds vessel {ids[i]}'s state of tick {ticks[i]}")
    t_us = rows["time_usec"].tolist()
    return tick, [StateMsg(v, t, u, np.array(st)) for v, t, u, st in zip(ids.tolist(), ticks.tolist(), t_us, states)]


def decode_recent_states(doc: Any) -> list[StateMsg]:
    """The ``recent_states`` of an agent's status reply (JSON: ``[[tick, [x, y, ψ, u, v, r]], …]``,
    its newest published states), checked as STATE payloads are."""
    if not isinstance(doc, dict):
        raise PayloadError("status reply is not a JSON object")
    vid, recent = doc.get("vessel_id"), doc.get("recent_states")
    if not isinstance(vid, int) or isinstance(vid, bool):
        raise PayloadError(f"status reply: vessel_id must be an integer, got {vid!r}")
    if not isinstance(recent, list) or len(recent) > 2:
        raise PayloadError("status reply: recent_states must be a list of at most 2 [tick, state] pairs")
    out = []
    for item in recent:
        if not (
            isinstance(item, list)
            and len(item) == 2
            and isinstance(item[0], int)
            and not isinstance(item[0], bool)
            and item[0] >= 0
            and isinstance(item[1], list)
            and len(item[1]) == 6
        ):
            raise PayloadError(f"status reply: recent state {item!r} is not [tick >= 0, 6 numbers]")
        state = np.array(_nums(item[1], "recent_states"), dtype=float)
        _check_state(vid, state)
        out.append(StateMsg(vid, item[0], 0, state))
    return out


# ------------------------------------------------------------------------------------ replies (JSON)


@dataclass(frozen=True, slots=True)
class OrderAck:
    """A vessel's answer to orders sent to its ``usv/<fleet>/vessel/<id>/orders`` queryable."""

    vessel_id: int
    ok: bool  # the orders (of ``seq``) are in force on this vessel
    seq: int | None  # the sequence number in force after them
    reason: str  # "applied", "already in force", "stale seq", or what was wrong


def encode_order_ack(ack: OrderAck) -> bytes:
    doc = {"version": VERSION, "vessel_id": ack.vessel_id, "ok": ack.ok, "seq": ack.seq, "reason": ack.reason}
    return json.dumps(doc).encode()


def _reply_doc(data: bytes, what: str) -> dict[str, Any]:
    try:
        doc = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PayloadError(f"{what} is not UTF-8 JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise PayloadError(f"{what} is not a JSON object")
    vid = doc.get("vessel_id")
    if not isinstance(vid, int) or isinstance(vid, bool) or not 1 <= vid <= MAX_VESSELS:
        raise PayloadError(f"{what}: vessel_id must be an integer in 1…{MAX_VESSELS}, got {vid!r}")
    return doc


def _optional_int(doc: dict[str, Any], key: str, what: str) -> int | None:
    value = doc.get(key)
    if value is not None and (not isinstance(value, int) or isinstance(value, bool)):
        raise PayloadError(f"{what}: {key} must be an integer or null, got {value!r}")
    return value


def decode_order_ack(data: bytes) -> OrderAck:
    doc = _reply_doc(data, "order acknowledgement")
    ok, reason = doc.get("ok"), doc.get("reason", "")
    if not isinstance(ok, bool) or not isinstance(reason, str):
        raise PayloadError(f"order acknowledgement: ok must be true or false and reason a string, got {ok!r}, {reason!r}")
    return OrderAck(doc["vessel_id"], ok, _optional_int(doc, "seq", "order acknowledgement"), reason)


@dataclass(frozen=True, slots=True)
class VesselStatus:
    """An agent's answer on its ``usv/<fleet>/vessel/<id>/status`` queryable."""

    vessel_id: int
    zid: str  # its Zenoh session id
    started: float  # when the agent started [s since the epoch]
    mode: str  # "starting", "running", "holding", … (the agent's own word)
    tick: int  # its last control tick
    state: tuple[float, ...] | None  # its vessel's newest state [x, y, ψ, u, v, r]
    state_age_s: float | None  # how old that state was when it answered [s]
    orders_seq: int | None  # the orders in force on it
    recent_states: tuple[StateMsg, ...]  # its two newest published states (the hub fallback reads them)
    roster: tuple[int, ...]  # the vessels it counts as live
    counters: dict[str, int]


def encode_status(st: VesselStatus) -> bytes:
    doc = {
        "version": VERSION,
        "vessel_id": st.vessel_id,
        "zid": st.zid,
        "started": st.started,
        "mode": st.mode,
        "tick": st.tick,
        "state": None if st.state is None else [float(c) for c in st.state],
        "state_age_s": st.state_age_s,
        "orders_seq": st.orders_seq,
        "recent_states": [[m.tick, [float(c) for c in m.state]] for m in st.recent_states],
        "roster": list(st.roster),
        "counters": dict(st.counters),
    }
    return json.dumps(doc).encode()


def decode_status(data: bytes) -> VesselStatus:
    """An agent's status reply, checked: a state as STATE payloads are, every field's type."""
    what = "status reply"
    doc = _reply_doc(data, what)
    vid = doc["vessel_id"]
    state = doc.get("state")
    if state is not None:
        if not (isinstance(state, list) and len(state) == 6):
            raise PayloadError(f"{what}: state must be 6 numbers or null")
        arr = np.array(_nums(state, "state"), dtype=float)
        _check_state(vid, arr)
        state = tuple(float(c) for c in arr)
    age = doc.get("state_age_s")
    if age is not None and (isinstance(age, bool) or not isinstance(age, (int, float)) or not math.isfinite(age)):
        raise PayloadError(f"{what}: state_age_s must be a finite number or null, got {age!r}")
    mode, zid, started, tick = doc.get("mode"), doc.get("zid", ""), doc.get("started", 0.0), doc.get("tick", -1)
    roster, counters = doc.get("roster", []), doc.get("counters", {})
    if not isinstance(mode, str) or not isinstance(zid, str):
        raise PayloadError(f"{what}: mode and zid must be strings, got {mode!r}, {zid!r}")
    if isinstance(started, bool) or not isinstance(started, (int, float)) or isinstance(tick, bool) or not isinstance(tick, int):
        raise PayloadError(f"{what}: started must be a number and tick an integer, got {started!r}, {tick!r}")
    if not (isinstance(roster, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in roster)):
        raise PayloadError(f"{what}: roster must be a list of vessel ids")
    if not (isinstance(counters, dict) and all(isinstance(v, int) for v in counters.values())):
        raise PayloadError(f"{what}: counters must map names to integers")
    return VesselStatus(
        vid,
        zid,
        float(started),
        mode,
        tick,
        state,
        None if age is None else float(age),
        _optional_int(doc, "orders_seq", what),
        tuple(decode_recent_states(doc)),
        tuple(roster),
        dict(counters),
    )


def encode_telemetry_record(msg: Any) -> bytes:
    """One tick of a vessel's telemetry, as it goes into a TELEMETRY sample (:func:`telemetry_sample`)."""
    values: list[float] = []
    for name, _, stop in _FLOAT_SLOTS:
        v = getattr(msg, name)
        if stop is None:
            values.append(v)
        else:
            values.extend(map(float, v))
    counts = [min(getattr(msg, name), 65535) for name in _COUNT_NAMES]
    return _TELEMETRY_RECORD.pack(msg.tick, msg.time_usec, *values, *counts)


def telemetry_sample(vessel_id: int, records: Sequence[bytes]) -> bytes:
    """TELEMETRY: vessel ``vessel_id``'s ticks (:func:`encode_telemetry_record`, in tick order)."""
    if not 1 <= len(records) <= MAX_TELEMETRY_TICKS:
        raise ValueError(f"a TELEMETRY sample holds 1…{MAX_TELEMETRY_TICKS} ticks, got {len(records)}")
    return _TELEMETRY_HEAD.pack(MAGIC, VERSION, b"T", vessel_id, len(records)) + b"".join(records)


def encode_telemetry(*msgs: Any) -> bytes:
    """TELEMETRY of one vessel's ticks ``msgs`` (in tick order)."""
    return telemetry_sample(msgs[0].vessel_id, [encode_telemetry_record(m) for m in msgs])


def decode_telemetry(data: bytes) -> list[Any]:
    """A TELEMETRY sample's ticks, each checked (ids, finite values, sane positions), their ticks
    strictly increasing (a real-time agent may skip a tick that had no state)."""
    data = bytes(data)
    if len(data) < _TELEMETRY_HEAD.size:
        raise PayloadError(f"payload too short ({len(data)} bytes)")
    _check_header(data, b"T", len(data))
    vid, count = _TELEMETRY_HEAD.unpack_from(data)[3:]
    if not 1 <= count <= MAX_TELEMETRY_TICKS:
        raise PayloadError(f"TELEMETRY must hold 1…{MAX_TELEMETRY_TICKS} ticks, says {count}")
    size = _TELEMETRY_HEAD.size + count * _TELEMETRY_RECORD.size
    if len(data) != size:
        raise PayloadError(f"TELEMETRY of {count} ticks must be {size} bytes, got {len(data)}")
    out: list[Any] = []
    for f in _TELEMETRY_RECORD.iter_unpack(memoryview(data)[_TELEMETRY_HEAD.size :]):
        tick, t_us = f[0], f[1]
        if out and tick <= out[-1].tick:
            raise PayloadError(f"TELEMETRY ticks must increase (tick {tick} after {out[-1].tick})")
        floats = np.array(f[2 : 2 + TR.WIRE_FLOATS])
        state = floats[0:6]
        _check_state(vid, state)
        if not np.all(np.isfinite(floats)):
            raise PayloadError(f"telemetry of vessel {vid} has non-finite values")
        fields: dict[str, Any] = {name: floats[a:b] if b is not None else float(floats[a]) for name, a, b in _FLOAT_SLOTS}
        fields.update(zip(_COUNT_NAMES, f[2 + TR.WIRE_FLOATS :]))
        out.append(TelemetryMsg(vessel_id=vid, tick=tick, time_usec=t_us, **fields))
    return out


# ------------------------------------------------------------------------------------ orders


@dataclass(frozen=True, slots=True)
class OrdersMsg:
    seq: int
    vessels: tuple[int, ...]  # the fleet's expected roster
    orders: Orders
    obstacles: tuple[Obstacle, ...]
    start_at: float | None = None  # real time: the wall-clock instant (Unix s) every vessel starts
    contacts: tuple[TrafficTrack, ...] = ()  # scripted ships in force (the scenario's, and those added since)
    cleared: tuple[tuple[int, int], ...] = ()  # (vessel id, time_usec): its hull reports up to then cleared by the operator


def obstacle_to_json(obs: Obstacle) -> dict[str, Any]:
    if isinstance(obs, Circle):
        return {"kind": "circle", "id": obs.id, "x": obs.x, "y": obs.y, "radius": obs.radius, "R_o": obs.R_o, "r_o": obs.r_o}
    return {
        "kind": "polygon",
        "id": obs.id,
        "points": [list(p) for p in obs.vertices],
        "R_o": obs.R_o,
        "r_o": obs.r_o,
        "distance": obs.distance,
        "spacing_m": obs.spacing_m,
    }


def track_to_json(track: TrafficTrack) -> dict[str, Any]:
    return {
        "id": track.id,
        "length": track.length,
        "beam": track.beam,
        "points": [list(p) for p in track.points],
        "r_o": track.r_o,
        "R_o": track.R_o,
        "extends": track.extends,
        "course": track.course,
        "ais_class": track.ais_class,
    }


def decode_track(doc: Any, where: str = "contact") -> TrafficTrack:
    """One scripted ship from its JSON form (as in ORDERS); raises PayloadError naming ``where``."""
    if not isinstance(doc, dict):
        raise PayloadError(f"{where} must be an object")
    _keys(doc, where, {"id", "length", "beam", "points", "r_o", "R_o", "extends", "course", "ais_class"})
    cid, extends, raw, ais_class = doc["id"], doc["extends"], doc["points"], doc["ais_class"]
    if not isinstance(ais_class, str):
        raise PayloadError(f"{where}.ais_class must be a string, got {ais_class!r}")
    if not isinstance(cid, str) or not 1 <= len(cid) <= 64:
        raise PayloadError(f"{where}.id must be a string of 1…64 characters, got {cid!r}")
    if not isinstance(extends, bool):
        raise PayloadError(f"{where}.extends must be true or false, got {extends!r}")
    if not isinstance(raw, list) or not 2 <= len(raw) <= MAX_ORDER_POINTS:
        raise PayloadError(f"{where}.points must be a list of 2…{MAX_ORDER_POINTS} [t, x, y] triples")
    points = []
    for i, p in enumerate(raw):
        if not isinstance(p, list) or len(p) != 3:
            raise PayloadError(f"{where}.points[{i}] must be a [t, x, y] triple, got {p!r}")
        points.append(tuple(_num(v, f"{where}.points[{i}][{j}]") for j, v in enumerate(p)))
    try:
        return TrafficTrack(
            cid,
            _num(doc["length"], f"{where}.length"),
            _num(doc["beam"], f"{where}.beam"),
            tuple(points),  # type: ignore[arg-type]
            r_o=_num(doc["r_o"], f"{where}.r_o"),
            R_o=_num(doc["R_o"], f"{where}.R_o"),
            extends=extends,
            course=_num(doc["course"], f"{where}.course"),
            ais_class=ais_class,
        )
    except ContactError as exc:
        raise PayloadError(f"{where}: {exc}") from None


def encode_orders(msg: OrdersMsg) -> bytes:
    o = msg.orders
    doc = {
        "version": VERSION,
        "type": "orders",
        "seq": msg.seq,
        "vessels": list(msg.vessels),
        "orders": {
            "kind": o.kind,
            "times": list(o.times),
            "points": [list(p) for p in o.points],
            "sigma_times": list(o.sigma_times),
            "sigma_values": list(o.sigma_values),
        },
        "obstacles": [obstacle_to_json(ob) for ob in msg.obstacles],
        "start_at": msg.start_at,
        "contacts": [track_to_json(tr) for tr in msg.contacts],
        "cleared": [[vid, t_us] for vid, t_us in msg.cleared],
    }
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()


def _num(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PayloadError(f"{where} must be a finite number, got {value!r}")
    if abs(value) > MAX_COORD:
        raise PayloadError(f"{where} = {value!r} is absurd (|value| > {MAX_COORD:g})")
    return float(value)


def _nums(value: Any, where: str, *, limit: int = MAX_ORDER_POINTS) -> list[float]:
    if not isinstance(value, list) or len(value) > limit:
        raise PayloadError(f"{where} must be a list of at most {limit} numbers")
    return [_num(v, f"{where}[{i}]") for i, v in enumerate(value)]


def _points(value: Any, where: str) -> list[tuple[float, float]]:
    if not isinstance(value, list) or len(value) > MAX_ORDER_POINTS:
        raise PayloadError(f"{where} must be a list of at most {MAX_ORDER_POINTS} [x, y] pairs")
    out = []
    for i, p in enumerate(value):
        if not isinstance(p, list) or len(p) != 2:
            raise PayloadError(f"{where}[{i}] must be an [x, y] pair, got {p!r}")
        out.append((_num(p[0], f"{where}[{i}][0]"), _num(p[1], f"{where}[{i}][1]")))
    return out


def _keys(doc: dict[str, Any], where: str, allowed: set[str]) -> None:
    missing = allowed - set(doc)
    extra = set(doc) - allowed
    if missing:
        raise PayloadError(f"{where} is missing {sorted(missing)}")
    if extra:
        raise PayloadError(f"{where} has unknown fields {sorted(extra)}")


def _json_message(data: bytes, noun: str, fields: set[str]) -> dict[str, Any]:
    """A versioned JSON message (orders, route) with exactly ``fields``; raises PayloadError."""
    try:
        doc = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PayloadError(f"the {noun} payload is not valid UTF-8 JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise PayloadError(f"the {noun} payload must be a JSON object")
    if doc.get("version") != VERSION:
        raise PayloadError(f"unsupported {noun} version {doc.get('version')!r} (this build speaks {VERSION})")
    _keys(doc, f"{noun} message", fields)
    return doc


def decode_orders(data: bytes) -> OrdersMsg:
    doc = _json_message(data, "orders", {"version", "type", "seq", "vessels", "orders", "obstacles", "start_at", "contacts", "cleared"})
    start_at = doc["start_at"]
    if start_at is not None and (
        isinstance(start_at, bool) or not isinstance(start_at, (int, float)) or not math.isfinite(start_at) or start_at <= 0
    ):
        raise PayloadError(f"start_at must be null or a positive Unix time, got {start_at!r}")
    if doc["type"] != "orders":
        raise PayloadError(f"expected type 'orders', got {doc['type']!r}")
    seq = doc["seq"]
    if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
        raise PayloadError(f"seq must be an integer >= 0, got {seq!r}")
    vessels = doc["vessels"]
    if (
        not isinstance(vessels, list)
        or not 1 <= len(vessels) <= MAX_VESSELS
        or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_VESSELS for v in vessels)
    ):
        raise PayloadError(f"vessels must be a list of 1…{MAX_VESSELS} ids in 1…{MAX_VESSELS}")
    if len(set(vessels)) != len(vessels):
        raise PayloadError("vessels has duplicate ids")
    od = doc["orders"]
    if not isinstance(od, dict):
        raise PayloadError("orders.orders must be an object")
    _keys(od, "orders.orders", {"kind", "times", "points", "sigma_times", "sigma_values"})
    try:
        orders = Orders(
            od["kind"],
            tuple(_nums(od["times"], "orders.times")),
            tuple(_points(od["points"], "orders.points")),
            tuple(_nums(od["sigma_times"], "orders.sigma_times")),
            tuple(_nums(od["sigma_values"], "orders.sigma_values")),
        )
    except OrderError as exc:
        raise PayloadError(f"orders: {exc}") from None
    obstacles: list[Obstacle] = []
    raw = doc["obstacles"]
    if not isinstance(raw, list) or len(raw) > 1000:
        raise PayloadError("obstacles must be a list of at most 1000 obstacles")
    for i, ob in enumerate(raw):
        obstacles.append(decode_obstacle(ob, f"obstacles[{i}]"))
    raw = doc["contacts"]
    if not isinstance(raw, list) or len(raw) > 1000:
        raise PayloadError("contacts must be a list of at most 1000 scripted ships")
    contacts = tuple(decode_track(tr, f"contacts[{i}]") for i, tr in enumerate(raw))
    if len({c.id for c in contacts}) != len(contacts):
        raise PayloadError("contacts has duplicate ids")
    raw = doc["cleared"]
    if not isinstance(raw, list) or len(raw) > MAX_VESSELS:
        raise PayloadError(f"cleared must be a list of at most {MAX_VESSELS} [vessel id, time_usec] pairs")
    cleared = []
    for i, item in enumerate(raw):
        if (
            not isinstance(item, list)
            or len(item) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in item)
            or not 1 <= item[0] <= MAX_VESSELS
            or not 0 <= item[1] < 2**64
        ):
            raise PayloadError(f"cleared[{i}] must be [vessel id 1…{MAX_VESSELS}, time_usec >= 0], got {item!r}")
        cleared.append((item[0], item[1]))
    return OrdersMsg(seq, tuple(vessels), orders, tuple(obstacles), None if start_at is None else float(start_at), contacts, tuple(cleared))


def decode_obstacle(ob: Any, where: str = "obstacle") -> Obstacle:
    """One obstacle from its JSON form (as in ORDERS); raises PayloadError naming ``where``."""
    if not isinstance(ob, dict):
        raise PayloadError(f"{where} must be an object")
    try:
        if ob.get("kind") == "circle":
            _keys(ob, where, {"kind", "id", "x", "y", "radius", "R_o", "r_o"})
            return Circle(
                str(ob["id"]),
                _num(ob["x"], f"{where}.x"),
                _num(ob["y"], f"{where}.y"),
                _num(ob["radius"], f"{where}.radius"),
                _num(ob["R_o"], f"{where}.R_o"),
                _num(ob["r_o"], f"{where}.r_o"),
            )
        if ob.get("kind") == "polygon":
            _keys(ob, where, {"kind", "id", "points", "R_o", "r_o", "distance", "spacing_m"})
            return Polygon(
                str(ob["id"]),
                tuple(_points(ob["points"], f"{where}.points")),
                _num(ob["R_o"], f"{where}.R_o"),
                _num(ob["r_o"], f"{where}.r_o"),
                distance=ob["distance"],
                spacing_m=_num(ob["spacing_m"], f"{where}.spacing_m"),
            )
    except ObstacleError as exc:
        raise PayloadError(f"{where}: {exc}") from None
    raise PayloadError(f"{where}.kind must be 'circle' or 'polygon', got {ob.get('kind')!r}")


# ------------------------------------------------------------------------------------ route

MAX_ROUTE_POINTS = 1000


@dataclass(frozen=True, slots=True)
class RouteMsg:
    vessel_id: int
    tick: int
    seq: int  # the orders the route is for
    points: tuple[tuple[float, float], ...]  # at least two
    replans: int = 0
    # The encounter class the vessel's rules of the road gave each ship (contact id, class), the
    # newest MAX_ROUTE_ENCOUNTERS (vessel_agent.law.colregs; the scorecard's "assigned").
    encounters: tuple[tuple[str, str], ...] = ()


MAX_ROUTE_ENCOUNTERS = 64


def encode_route(msg: RouteMsg) -> bytes:
    doc = {
        "version": VERSION,
        "type": "route",
        "vessel_id": msg.vessel_id,
        "tick": msg.tick,
        "seq": msg.seq,
        "points": [list(p) for p in msg.points],
        "replans": msg.replans,
        "encounters": [list(e) for e in msg.encounters[-MAX_ROUTE_ENCOUNTERS:]],
    }
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()


def _count(doc: dict[str, Any], name: str, low: int, high: int) -> int:
    value = doc[name]
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise PayloadError(f"{name} must be an integer in {low}…{high}, got {value!r}")
    return value


def decode_route(data: bytes) -> RouteMsg:
    doc = _json_message(data, "route", {"version", "type", "vessel_id", "tick", "seq", "points", "replans", "encounters"})
    if doc["type"] != "route":
        raise PayloadError(f"expected type 'route', got {doc['type']!r}")
    raw = doc["points"]
    if not isinstance(raw, list) or not 2 <= len(raw) <= MAX_ROUTE_POINTS:
        raise PayloadError(f"route points must be a list of 2…{MAX_ROUTE_POINTS} [x, y] pairs")
    enc = doc["encounters"]
    if not isinstance(enc, list) or len(enc) > MAX_ROUTE_ENCOUNTERS:
        raise PayloadError(f"route encounters must be a list of at most {MAX_ROUTE_ENCOUNTERS} [contact, class] pairs")
    pairs = []
    for i, e in enumerate(enc):
        ok = isinstance(e, list) and len(e) == 2 and all(isinstance(v, str) and 1 <= len(v) <= 64 and v.isprintable() for v in e)
        if not ok:
            raise PayloadError(f"route encounters[{i}] must be a [contact id, class] pair of 1…64 printable characters, got {e!r}")
        pairs.append((e[0], e[1]))
    return RouteMsg(
        _count(doc, "vessel_id", 1, MAX_VESSELS),
        _count(doc, "tick", 0, 2**32 - 1),
        _count(doc, "seq", 0, 2**63 - 1),
        tuple(_points(raw, "route.points")),
        _count(doc, "replans", 0, 2**32 - 1),
        tuple(pairs),
    )


# ------------------------------------------------------------------------------------ contact report

_CONTACT_FIELDS = {"version", "type", "id", "kind", "length", "beam", "x", "y", "course", "speed", "r_o", "R_o", "time_usec"}


def encode_contact_report(contact: Contact, time_usec: int) -> bytes:
    doc = {
        "version": VERSION,
        "type": "contact",
        "id": contact.id,
        "kind": contact.kind,
        "length": contact.length,
        "beam": contact.beam,
        "x": contact.x,
        "y": contact.y,
        "course": contact.course,
        "speed": contact.speed,
        "r_o": contact.r_o,
        "R_o": contact.R_o,
        "time_usec": int(time_usec),
    }
    return json.dumps(doc, allow_nan=False, separators=(",", ":")).encode()


def decode_contact_report(data: bytes) -> tuple[Contact, int]:
    """(the contact as of its report, the report's time_usec); raises PayloadError."""
    doc = _json_message(data, "contact report", _CONTACT_FIELDS)
    if doc["type"] != "contact":
        raise PayloadError(f"expected type 'contact', got {doc['type']!r}")
    t_us = _count(doc, "time_usec", 0, 2**63 - 1)
    if not isinstance(doc["id"], str) or not isinstance(doc["kind"], str):
        raise PayloadError("contact report id and kind must be strings")
    try:
        c = Contact(
            doc["id"],
            doc["kind"],
            _num(doc["length"], "length"),
            _num(doc["beam"], "beam"),
            _num(doc["x"], "x"),
            _num(doc["y"], "y"),
            _num(doc["course"], "course"),
            _num(doc["speed"], "speed"),
            t_us / 1e6,
            r_o=_num(doc["r_o"], "r_o"),
            R_o=_num(doc["R_o"], "R_o"),
        )
    except ContactError as exc:
        raise PayloadError(f"contact report: {exc}") from None
    return c, t_us


# ------------------------------------------------------------------------------------ run end

MAX_OUTCOME_CHARS = 500


def encode_run_end(outcome: str, at: float) -> bytes:
    """RUN_END: the supervisor ended the run (``outcome``, as summary.json says it; ``at``: when,
    s since the epoch). Every agent of every host stops on it (a fleet over several hosts)."""
    return json.dumps({"version": VERSION, "outcome": str(outcome)[:MAX_OUTCOME_CHARS], "at": float(at)}).encode()


def decode_run_end(data: bytes) -> tuple[str, float]:
    """(outcome, at) of a RUN_END; PayloadError says what is wrong."""
    try:
        doc = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PayloadError(f"run end is not UTF-8 JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("version") != VERSION:
        raise PayloadError(f"run end must be a JSON object of version {VERSION}")
    outcome, at = doc.get("outcome"), doc.get("at")
    if not isinstance(outcome, str) or not 0 < len(outcome) <= MAX_OUTCOME_CHARS:
        raise PayloadError(f"run end: outcome must be a string of 1…{MAX_OUTCOME_CHARS} characters, got {outcome!r}")
    if isinstance(at, bool) or not isinstance(at, (int, float)) or not math.isfinite(at):
        raise PayloadError(f"run end: at must be a finite number, got {at!r}")
    return outcome, float(at)


# ------------------------------------------------------------------------------------ fleet key

TAG_BYTES = 16  # HMAC-SHA256 truncated to 128 bits
# A fleet key's HMAC with its key already absorbed, copied for each payload: hmac.digest sets the
# key up again on every call (OpenSSL's one-shot), 2.7× the cost of a copy (4.8 against 1.8 µs,
# measured), for every state an agent receives. A process has one key or two; a few are kept.
_MACS: dict[bytes, Any] = {}
_MAX_MACS = 8


def _tag(key: bytes, body: bytes) -> bytes:
    base = _MACS.get(key)
    if base is None:
        if len(_MACS) >= _MAX_MACS:
            _MACS.clear()
        base = _MACS[key] = hmac.new(key, digestmod=hashlib.sha256)
    mac = base.copy()
    mac.update(body)
    return mac.digest()[:TAG_BYTES]


def seal(key: bytes | None, data: bytes) -> bytes:
    """Append the fleet key's HMAC-SHA256 tag (nothing without a key: an open fleet)."""
    if key is None:
        return data
    return data + _tag(key, data)


def unseal(key: bytes | None, data: bytes) -> bytes:
    """Check and strip the tag; raises PayloadError if the payload was not sealed with ``key``."""
    if key is None:
        return bytes(data)
    data = bytes(data)
    if len(data) < TAG_BYTES:
        raise PayloadError("payload has no fleet signature")
    body, tag = data[:-TAG_BYTES], data[-TAG_BYTES:]
    if not hmac.compare_digest(_tag(key, body), tag):
        raise PayloadError("bad fleet signature (not from this fleet's key)")
    return body
