"""The supervisor's record of a running fleet, filled by Zenoh callbacks: every vessel's telemetry
by tick, who joined and left (liveliness), and the orders in force from which tick on; read out as
arrays shaped like the in-process engine's trajectory."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from protocols import payloads, zenoh_keys
from protocols.obstacles import Obstacle
from protocols.orders import Orders
from protocols.scenario import Scenario
from vessel_agent.law_state import SCALAR_INTERNALS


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
    key: bytes | None = None  # the fleet key: telemetry not sealed with it is dropped

    def on_telemetry(self, sample: zenoh.Sample) -> None:
        try:
            msg = payloads.decode_telemetry(payloads.unseal(self.key, sample.payload.to_bytes()))
            if zenoh_keys.vessel_id_of(str(sample.key_expr)) != msg.vessel_id or msg.vessel_id not in self.ids:
                raise payloads.PayloadError("telemetry from a vessel that is not in this fleet's key")
        except (payloads.PayloadError, zenoh_keys.KeyError_):
            with self.lock:
                self.malformed += 1
            return
        with self.lock:
            self.received += 1
            self.rows.setdefault(msg.vessel_id, {})[msg.tick] = msg
            self.last_rx = time.monotonic()
            if self.first_rx is None:
                self.first_rx = self.last_rx
            self.max_tick = max(self.max_tick, msg.tick)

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
        spans = []
        hist = self.obstacle_history
        for i, (k0, obstacles) in enumerate(hist):
            k1 = hist[i + 1][0] if i + 1 < len(hist) else ticks + 1
            spans += [(obs, k0, k1) for obs in obstacles]
        return spans

    def ready_tick(self) -> int:
        """The newest tick for which every vessel still reporting has sent its telemetry."""
        with self.lock:
            tops = [max(r) for r in self.rows.values() if r]
        if not tops:
            return -1
        newest = max(tops)
        # A vessel that stopped reporting more than 2 s of ticks ago is not waited for.
        lag = round(2.0 / max(self.dt, 1e-9))
        live = [t for t in tops if t >= newest - lag]
        return min(live) if live else newest

    def trajectory(self, scn: Scenario, k0: int = 0, k1: int | None = None) -> dict[str, np.ndarray]:
        """Ticks k0…k1 as arrays shaped like the in-process engine's (row 0 is tick k0);
        ``present`` marks the rows that have telemetry."""
        n, dt = len(self.ids), scn.timing.control_period_s
        k1 = self.ticks if k1 is None else k1
        K = k1 - k0  # rows 0…K
        rec: dict[str, np.ndarray] = {
            "t": (k0 + np.arange(K + 1)) * dt,
            "present": np.zeros((K + 1, n), dtype=bool),
            "state": np.full((K + 1, n, 6), np.nan),
            "tau": np.full((K + 1, n, 2), np.nan),
            "e_h": np.full((K + 1, n, 3), np.nan),
            "grad": np.full((K + 1, n, 2), np.nan),
            "pdot_d": np.full((K + 1, n, 2), np.nan),
            "pair_clamps": np.zeros((K + 1, n), dtype=np.int32),
            "obstacle_clamps": np.zeros((K + 1, n), dtype=np.int32),
            "roster": np.zeros((K + 1, n), dtype=np.int32),
            "stale": np.zeros((K + 1, n), dtype=np.int32),
        }
        for name in SCALAR_INTERNALS:
            rec[name] = np.full((K + 1, n), np.nan)
        with self.lock:
            for i, vid in enumerate(self.ids):
                rows = self.rows.get(vid, {})
                for k in range(max(k0, 0), k1 + 1):
                    m = rows.get(k)
                    if m is None:
                        continue
                    k -= k0
                    rec["present"][k, i] = True
                    rec["state"][k, i] = m.state
                    rec["tau"][k, i] = m.tau
                    rec["e_h"][k, i] = m.e_h
                    rec["grad"][k, i] = m.grad
                    rec["pdot_d"][k, i] = m.pdot_d
                    rec["pair_clamps"][k, i] = m.pair_clamps
                    rec["obstacle_clamps"][k, i] = m.obstacle_clamps
                    rec["roster"][k, i] = m.roster
                    rec["stale"][k, i] = m.stale
                    for name in SCALAR_INTERNALS:
                        rec[name][k, i] = getattr(m, name)
        # The target the swarm was given (the orders in force at each tick), for the scorecard.
        rec["target"] = np.array([self.orders_at(k0 + j).target(t)[0] for j, t in enumerate(rec["t"])])
        # A vessel's commanded τ is what its plant applied (the paper's scenarios have no limits).
        rec["tau_applied"] = np.nan_to_num(scn.limits.apply(np.nan_to_num(rec["tau"])))
        return rec
