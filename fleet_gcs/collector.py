"""The supervisor's record of a running fleet, filled by Zenoh callbacks: every vessel's telemetry
by tick, who joined and left (liveliness), and the orders in force from which tick on; read out as
arrays shaped like the in-process engine's trajectory.

Memory is bounded by what has not been archived yet: :meth:`Collector.archive` hands completed
ticks to the run folder (fleet_gcs.trajectory_store) and forgets them; telemetry that arrives for
a tick already archived is counted (``late``) and dropped."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from model.contacts import TrafficTrack
from model.obstacles import Obstacle
from model.orders import Orders
from model.scenario import Scenario
from protocols import payloads, zenoh_keys
from protocols.tick_record import TICK_FIELDS, record_layout

from .trajectory_store import part_ticks, write_part

TICK_NAMES = tuple(f.name for f in TICK_FIELDS)


def vessel_layout(n: int) -> dict[str, tuple[tuple[int, ...], type, float | int | bool]]:
    """The columns of a trajectory that come from the vessels' telemetry: name → (shape of one
    tick's row, dtype, value where a vessel did not report): whether it reported, whether its
    hull was adrift, and every field of the tick record (protocols/tick_record.py)."""
    return {
        "present": ((n,), bool, False),
        # The hull's state from its plant's tlog after its agent was gone (a contact, not in the swarm).
        "adrift": ((n,), bool, False),
        **record_layout(n),
    }


@dataclass
class Collector:
    """Telemetry and presence, filled by Zenoh callbacks."""

    ids: tuple[int, ...]
    ticks: int
    dt: float
    lock: threading.Lock = field(default_factory=threading.Lock)
    rows: dict[int, dict[int, payloads.TelemetryMsg]] = field(default_factory=dict)
    malformed: int = 0
    received: int = 0
    joined: dict[int, float] = field(default_factory=dict)
    left: dict[int, float] = field(default_factory=dict)
    last_rx: float = field(default_factory=time.monotonic)
    first_rx: float | None = None
    max_tick: int = -1
    history: list[tuple[int, Orders]] = field(default_factory=list)  # (from tick, orders)
    obstacle_history: list[tuple[int, tuple[Obstacle, ...]]] = field(default_factory=list)  # (from tick, obstacles in force)
    contact_history: list[tuple[int, tuple[TrafficTrack, ...]]] = field(default_factory=list)  # (from tick, scripted ships in force)
    key: bytes | None = None  # the fleet key: telemetry not sealed with it is dropped
    latest: dict[int, payloads.TelemetryMsg] = field(default_factory=dict)  # each vessel's newest
    archived_until: int = -1  # ticks up to this one are on disk (archive) and no longer held
    late: int = 0  # telemetry for a tick already archived: counted and dropped

    def on_telemetry(self, sample: zenoh.Sample) -> None:
        try:
            msgs = payloads.decode_telemetry(payloads.unseal(self.key, sample.payload.to_bytes()))
            vid = msgs[0].vessel_id
            if zenoh_keys.vessel_id_of(str(sample.key_expr)) != vid or vid not in self.ids:
                raise payloads.PayloadError("telemetry from a vessel that is not in this fleet's key")
        except (payloads.PayloadError, zenoh_keys.KeyError_):
            with self.lock:
                self.malformed += 1
            return
        self.add(*msgs)

    def add(self, *msgs: payloads.TelemetryMsg) -> None:
        """One vessel's telemetry of some ticks, in tick order (already checked)."""
        with self.lock:
            self.last_rx = time.monotonic()
            if self.first_rx is None:
                self.first_rx = self.last_rx
            for msg in msgs:
                self.received += 1
                self.max_tick = max(self.max_tick, msg.tick)
                if msg.tick <= self.archived_until:
                    self.late += 1
                    continue
                self.rows.setdefault(msg.vessel_id, {})[msg.tick] = msg
                newest = self.latest.get(msg.vessel_id)
                if newest is None or msg.tick >= newest.tick:
                    self.latest[msg.vessel_id] = msg

    def on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            vid = zenoh_keys.vessel_id_of(str(sample.key_expr))
        except zenoh_keys.KeyError_:
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.joined.setdefault(vid, time.monotonic())
            else:
                self.left.setdefault(vid, time.monotonic())

    def live_vessels(self) -> list[int]:
        """Vessels whose liveliness token is there (joined, and not left since)."""
        with self.lock:
            joined, left = dict(self.joined), dict(self.left)
        return sorted(v for v in joined if v not in left or left[v] < joined[v])

    def now_tick(self) -> int:
        """The newest tick any vessel has reported (0 before the first)."""
        with self.lock:
            return max(self.max_tick, 0)

    def orders_at(self, tick: int) -> Orders:
        """The orders in force at ``tick`` (the supervisor's record of what it sent and when)."""
        current = self.history[0][1]
        for k, o in self.history:
            if k <= tick:
                current = o
        return current

    def obstacles_in_force(self, ticks: int) -> list[tuple[Obstacle, int, int]]:
        """(obstacle, first tick, end tick) for every obstacle and the ticks 0…``ticks`` it was in
        force: the scenario's, and those added or removed at run time."""
        return _merged_spans(self.obstacle_history, ticks)

    def contacts_in_force(self, ticks: int) -> list[tuple[TrafficTrack, int, int]]:
        """(ship, first tick, end tick) for every scripted ship and the ticks 0…``ticks`` it was in
        force: the scenario's, and those added or removed at run time (one span per ship while
        it stays in force)."""
        return _merged_spans(self.contact_history, ticks)

    def ready_tick(self) -> int:
        """The newest tick for which every vessel still reporting has sent its telemetry."""
        with self.lock:
            tops = [m.tick for m in self.latest.values()]
        if not tops:
            return -1
        newest = max(tops)
        # A vessel that stopped reporting more than 2 s of ticks ago is not waited for.
        lag = round(2.0 / max(self.dt, 1e-9))
        live = [t for t in tops if t >= newest - lag]
        return min(live) if live else newest

    def first_held_tick(self) -> int | None:
        """The oldest tick the collector still holds telemetry of (None when it holds none)."""
        with self.lock:
            firsts = [min(r) for r in self.rows.values() if r]
        return min(firsts) if firsts else None

    def archive(self, out_dir: Path, scn: Scenario, k1: int) -> int:
        """Ticks up to ``k1`` on disk as parts of the run's record, then forgotten; returns how
        many ticks were written. Raises OSError (a full disk among others): nothing is forgotten."""
        first = self.first_held_tick()
        if first is None:
            return 0
        k0 = max(self.archived_until + 1, first)
        step = part_ticks(len(self.ids))
        written = 0
        for a in range(k0, k1 + 1, step):
            b = min(a + step - 1, k1)
            write_part(out_dir, a, self.vessel_columns(a, b))
            self.forget(b)
            written += b - a + 1
        return written

    def forget(self, k1: int) -> None:
        """Drop the telemetry of ticks up to ``k1`` (a recorder that has sent them on)."""
        with self.lock:
            for rows in self.rows.values():
                for k in [k for k in rows if k <= k1]:
                    del rows[k]
            self.archived_until = max(self.archived_until, k1)

    def vessel_columns(self, k0: int, k1: int) -> dict[str, np.ndarray]:
        """Ticks k0…k1 of the vessels' own columns (vessel_layout; row 0 is tick k0)."""
        n, K = len(self.ids), k1 - k0  # rows 0…K
        rec = {name: np.full((K + 1, *shape), fill, dtype=dtype) for name, (shape, dtype, fill) in vessel_layout(n).items()}
        with self.lock:
            for i, vid in enumerate(self.ids):
                rows = self.rows.get(vid, {})
                for k in range(max(k0, 0), k1 + 1):
                    m = rows.get(k)
                    if m is None:
                        continue
                    k -= k0
                    rec["present"][k, i] = True
                    for name in TICK_NAMES:
                        rec[name][k, i] = getattr(m, name)
        return rec

    def derived_columns(self, scn: Scenario, k0: int, k1: int, cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The columns of ticks k0…k1-1 computed from the vessels' (``cols``): time, the target
        the swarm was given (the orders in force at each tick, for the scorecard) and the τ each
        plant applied (the command within the scenario's actuator limits)."""
        t = np.arange(k0, k1) * scn.timing.control_period_s
        return {
            "t": t,
            "target": np.array([self.orders_at(k0 + j).target(tj)[0] for j, tj in enumerate(t)]).reshape(-1, 3),
            "tau_applied": np.nan_to_num(scn.limits.apply(np.nan_to_num(cols["tau"]))),
        }

    def trajectory(self, scn: Scenario, k0: int = 0, k1: int | None = None) -> dict[str, np.ndarray]:
        """Ticks k0…k1 as arrays shaped like the in-process engine's (row 0 is tick k0);
        ``present`` marks the rows that have telemetry."""
        k1 = self.ticks if k1 is None else k1
        rec = self.vessel_columns(k0, k1)
        rec.update(self.derived_columns(scn, k0, k1 + 1, rec))
        return rec


class RouteBoard:
    """The newest route of each vessel (``usv/<fleet>/vessel/<id>/route``), filled by a Zenoh
    callback; :meth:`take_new` hands each new one to the review once."""

    def __init__(self, ids: tuple[int, ...], key: bytes | None) -> None:
        self.ids, self.key = set(ids), key
        self.latest: dict[int, payloads.RouteMsg] = {}
        self.malformed = 0
        self._new: dict[int, payloads.RouteMsg] = {}
        self._lock = threading.Lock()

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg = payloads.decode_route(payloads.unseal(self.key, sample.payload.to_bytes()))
            if zenoh_keys.vessel_id_of(str(sample.key_expr)) != msg.vessel_id or msg.vessel_id not in self.ids:
                raise payloads.PayloadError("a route from a vessel that is not in this fleet's key")
        except (payloads.PayloadError, zenoh_keys.KeyError_):
            with self._lock:
                self.malformed += 1
            return
        with self._lock:
            old = self.latest.get(msg.vessel_id)
            if old is not None and (msg.seq, msg.tick) < (old.seq, old.tick):
                return  # an older one, overtaken on the way
            self.latest[msg.vessel_id] = msg
            if old is None or old.points != msg.points:
                self._new[msg.vessel_id] = msg

    def assigned(self) -> dict[str, str]:
        """The encounter class the lowest-numbered vessel that met each ship gave it (every
        agent's rules of the road reach the same classes in lockstep; in real time they may
        differ by a tick's view of the swarm)."""
        out: dict[str, str] = {}
        with self._lock:
            for vid in sorted(self.latest):
                for contact, kind in self.latest[vid].encounters:
                    out.setdefault(contact, kind)
        return out

    def take_new(self) -> list[payloads.RouteMsg]:
        with self._lock:
            out, self._new = sorted(self._new.values(), key=lambda m: m.vessel_id), {}
        return out


def _merged_spans(hist: list[tuple[int, Any]], ticks: int) -> list[tuple[Any, int, int]]:
    """(item, first tick, end tick) from a history of (tick, items in force from then): one span
    per item for as long as it stays in force unchanged, however many orders came meanwhile (issue
    28: one span per item and order made scoring grow with orders × run length). Items are told
    apart by id, and a changed item with the same id starts a new span."""
    spans: list[tuple[Any, int, int]] = []
    open_at: dict[str, int] = {}  # id → index in spans of its span still open
    for i, (k0, items) in enumerate(hist):
        k1 = hist[i + 1][0] if i + 1 < len(hist) else ticks + 1
        now: dict[str, int] = {}
        for item in items:
            j = open_at.get(item.id)
            if j is not None and spans[j][2] == k0 and (spans[j][0] is item or spans[j][0] == item):
                spans[j] = (spans[j][0], spans[j][1], k1)  # in force on: one span
            else:
                j = len(spans)
                spans.append((item, k0, k1))
            now[item.id] = j
        open_at = now
    return spans
