"""`vessel-agent`: one vessel's agent core as a process. MAVLink to its plant, Zenoh to the swarm.

Per control tick, in lockstep:

1. the plant's ODOMETRY for tick k arrives (the plant's address is learnt from it);
2. the agent publishes its tick-k state on ``usv/<fleet>/vessel/<id>/state``;
3. it waits until it holds the tick-k state of every roster member (the fleet's live vessels, from
   liveliness). The wait counts no wall time: sim time stands still while a member is slow,
   paused or stopped in a debugger. A vessel that dies leaves the roster (its Zenoh session
   closes, so its liveliness token goes at once; log line, counter) and the rest carry on. An
   optional ``wait_bound_s`` > 0 is a wall-clock deadlock guard for a member that is alive but
   hung: after it the newest states are used and counted stale;
4. it runs the law (``control_step`` with itself as the one own vessel), answers the plant with
   HIL_ACTUATOR_CONTROLS stamped t_k, and publishes its telemetry.
A re-sent ODOMETRY (same stamp) is answered with the same command, never recomputed.

In real time the agent computes on each plant state with the newest swarm states it has, counts
the ones older than two control periods as stale, and records the control-period jitter.

The plant link. The UDP socket is connected to the plant once its address is known, so a dead
plant's closed port comes back as "connection refused" at once: in lockstep that, not a wall
clock, is how the agent knows its plant is gone (it probes with a HEARTBEAT after each second of
silence). In real time three seconds without a plant state also count as lost. A plant that comes
back (a restart: a new ODOMETRY reset counter) is followed again: the law's filters restart from
the new state and the vessel rejoins the roster (real time; in lockstep a lost vessel stays out,
since the swarm's sim time has moved on without it).

The state exchange. By default a peer mesh: each agent subscribes to every vessel's state key
(n − 1 deliveries per agent and tick). With a state hub (``--state-exchange hub``,
vessel_agent/hub.py) it receives one STATES batch per tick instead; while the hub's liveliness
token is there. If the hub goes, the agent falls back to the mesh by itself: it subscribes to the
state keys and asks every agent's status queryable for its two newest states, so a lockstep tick
whose states went out before the fallback is not waited for in vain.

The orders (targets, σ_d schedule, obstacles and the fleet's expected roster) come from the
supervisor over Zenoh: fetched from its queryable at start (latched) and followed on updates.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from protocols import mavlink as pm
from protocols import payloads, zenoh_keys
from protocols.child import write_port_file
from protocols.zenoh_config import LocalWaker, session_config
from sitl_plant.hull import dead_reckon
from sitl_plant.links import LinkFaults, SwarmLink
from sitl_plant.procinfo import cpu_seconds, end_rt_priority, peak_rss_kib
from sitl_plant.server import parse_endpoint

from .law import FilterState, LawConfig, control_step, law_config, order_reference
from .orders import OrderReference

log = logging.getLogger("vessel-agent")


@dataclass
class AgentCounters:
    ticks: int = 0
    mav_received: int = 0
    mav_malformed: int = 0
    mav_wrong_system: int = 0
    mav_sent: int = 0
    commands_resent: int = 0
    zenoh_sent: int = 0
    zenoh_received: int = 0
    zenoh_malformed: int = 0
    orders_applied: int = 0
    orders_rejected: int = 0
    stale_states: int = 0
    wait_timeouts: int = 0
    vessels_lost: int = 0
    plant_lost: int = 0
    plant_unreachable: int = 0  # "connection refused" on the plant link: its port is closed
    plant_restarts: int = 0  # ODOMETRY with a new reset counter: the plant restarted
    batches_received: int = 0  # STATES batches from the state hub
    hub_fallbacks: int = 0  # the state hub went: fell back to the peer mesh
    ticks_skipped: int = 0  # real time: ticks with no state from the plant (dropped or overtaken); the filters coast over them
    clipped_commands: int = 0


@dataclass
class SwarmView:
    """What the Zenoh callbacks collect; guarded by ``cond``."""

    cond: threading.Condition = field(default_factory=threading.Condition)
    by_tick: dict[int, dict[int, np.ndarray]] = field(default_factory=dict)
    latest: dict[int, tuple[int, float, np.ndarray]] = field(default_factory=dict)  # id → (tick, wall, state)
    live: set[int] = field(default_factory=set)
    lost: list[int] = field(default_factory=list)
    orders: payloads.OrdersMsg | None = None
    hub_live: bool = False  # the state hub's liveliness token is there
    hub_lost: bool = False  # ... and has gone since


class Agent:
    def __init__(
        self,
        *,
        cfg: LawConfig,
        vessel_id: int,
        fleet: str,
        session: zenoh.Session,
        sock: socket.socket,
        lockstep: bool,
        duration_s: float,
        wait_bound_s: float = 0.0,
        start_timeout_s: float = 60.0,
        key: bytes | None = None,
        fleet_key: bytes | None = None,
        state_exchange: str = "mesh",
        swarm_link: SwarmLink | None = None,
    ) -> None:
        if state_exchange not in STATE_EXCHANGES:
            raise ValueError(f"state exchange must be one of {STATE_EXCHANGES}, got {state_exchange!r}")
        self.exchange = state_exchange
        # Seeded swarm link faults (issue 11): which tick of each neighbour's state this agent knows.
        self.swarm_link = swarm_link if swarm_link is not None and swarm_link.faults.active else None
        self.base_cfg = cfg
        self.cfg = cfg
        self.vessel_id = vessel_id
        self.fleet = fleet
        self.session = session
        self.sock = sock
        self.lockstep = lockstep
        self.ticks_total = round(duration_s / cfg.dt) if duration_s > 0 else sys.maxsize  # 0: no fixed end
        self.wait_bound_s = wait_bound_s
        self.start_timeout_s = start_timeout_s
        self.counters = AgentCounters()
        self.view = SwarmView()
        self.key = key
        self.fleet_key = fleet_key  # Zenoh payloads are sealed with it: a rogue peer cannot inject
        self.mav = pm.new_link(vessel_id, pm.AGENT_COMPONENT, key=key)
        self.filt = FilterState.initial(1)
        self.reference: OrderReference | None = None  # what the law follows for the orders in force
        self.reference_seq: int | None = None  # ... and their seq (new orders: a new reference)
        self.plant_addr: tuple[str, int] | None = None
        self.stop_flag = threading.Event()
        self.token: Any = None
        self.plant_timeout_s = 3.0  # real time: wall seconds without any plant datagram: the plant is lost
        self.plant_refused = False  # the plant's port was closed since its last datagram
        self.reset_counter: int | None = None
        self.started_wall = time.time()
        self.tick_walls: list[float] = []
        self.last_tick = -1
        self.last_state: np.ndarray | None = None
        self.last_state_wall: float | None = None
        self.recent: list[tuple[int, np.ndarray]] = []  # the two newest states published (tick, state)
        self.last_cmd: bytes | None = None
        self.last_tau: np.ndarray | None = None
        self.mode = "starting"
        self.mode_running = "lockstep" if lockstep else "realtime"
        self._decl: list[Any] = []
        self.swarm_sub: Any = None  # the ring channel of swarm states (or hub batches)
        self.waker = LocalWaker(session, "")  # its key: the channel's (_subscribe_swarm)

    # ------------------------------------------------------------------ Zenoh side

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            msg = payloads.decode_sealed_state(self.fleet_key, str(sample.key_expr), sample.payload.to_bytes())
        except payloads.PayloadError as exc:
            self.counters.zenoh_malformed += 1
            log.warning("dropped a malformed state on %s: %s", sample.key_expr, exc)
            return
        self._store_states([msg])

    def _on_batch(self, sample: zenoh.Sample) -> None:
        try:
            _tick, msgs = payloads.decode_state_batch(payloads.unseal(self.fleet_key, sample.payload.to_bytes()))
        except payloads.PayloadError as exc:
            self.counters.zenoh_malformed += 1
            log.warning("dropped a malformed state batch: %s", exc)
            return
        self.counters.batches_received += 1
        self._store_states(msgs)

    # The swarm's states are pulled by the control loop itself from a ring channel (no Python
    # callback thread: one thread hand-off and GIL transfer less per sample). Whatever must wake a
    # loop blocked in ``recv()`` (a vessel left, the hub left, the 1 s heartbeat that lets it see
    # SIGTERM and the wait bound) puts an empty sample on the channel's key, to this session only.

    def _subscribe_swarm(self) -> None:
        s, f = self.session, self.fleet
        if self.exchange == "hub":
            key, self.waker.key = zenoh_keys.hub_states(f), zenoh_keys.hub_states(f)
        else:
            key, self.waker.key = zenoh_keys.state(f), zenoh_keys.state(f, self.vessel_id)
        old, self.swarm_sub = self.swarm_sub, s.declare_subscriber(key, zenoh.handlers.RingChannel(SWARM_CHANNEL_CAPACITY))
        if old is not None:
            old.undeclare()

    def _heartbeat(self) -> None:
        # With a wait bound, often enough that a timeout fires within a quarter of the bound.
        period = min(1.0, max(self.wait_bound_s / 4.0, 0.01)) if self.wait_bound_s > 0 else 1.0
        while not self.waker.closed.wait(period):
            self.waker.wake()

    def _drain(self, block: bool) -> None:
        """Handle the swarm samples queued (``block``: wait for at least one first)."""
        sub = self.swarm_sub
        sample = sub.recv() if block else sub.try_recv()
        handle = self._on_batch if self.exchange == "hub" else self._on_state
        while sample is not None:
            if len(sample.payload):  # empty: a wake-up
                handle(sample)
            sample = sub.try_recv()

    def _store_states(self, msgs: list[payloads.StateMsg]) -> None:
        view = self.view
        now = time.monotonic()
        with view.cond:
            for msg in msgs:
                if msg.vessel_id == self.vessel_id:
                    continue
                self.counters.zenoh_received += 1
                view.by_tick.setdefault(msg.tick, {})[msg.vessel_id] = msg.state
                if msg.tick >= view.latest.get(msg.vessel_id, (-1, 0.0, None))[0]:
                    view.latest[msg.vessel_id] = (msg.tick, now, msg.state)

    def _on_hub_liveliness(self, sample: zenoh.Sample) -> None:
        with self.view.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.view.hub_live = True
            elif self.view.hub_live:
                self.view.hub_lost = True
                if self.mode == "finished":  # it leaves after the vessels: expected
                    log.info("the state hub left after the run")
                else:
                    log.warning("the state hub left")
            self.view.cond.notify_all()
        self.waker.wake()

    def _fallback_to_mesh(self) -> None:
        """The hub is gone: subscribe to every vessel's state, and fetch the two newest states each
        agent published before this subscription existed (its status queryable)."""
        log.warning("state exchange: falling back to the peer mesh")
        self.exchange = "mesh"
        self.counters.hub_fallbacks += 1
        self._subscribe_swarm()
        for reply in self.session.get(zenoh_keys.status(self.fleet), timeout=1.0):
            if reply.ok is None:
                continue
            try:
                doc = json.loads(payloads.unseal(self.fleet_key, reply.ok.payload.to_bytes()))
                msgs = payloads.decode_recent_states(doc)
            except (payloads.PayloadError, ValueError) as exc:
                self.counters.zenoh_malformed += 1
                log.warning("dropped a malformed status reply: %s", exc)
                continue
            self._store_states(msgs)

    def _on_orders(self, sample: zenoh.Sample) -> None:
        self._apply_orders(sample.payload.to_bytes(), origin=str(sample.key_expr))

    def _apply_orders(self, data: bytes, *, origin: str) -> tuple[bool, int | None, str]:
        """Validate and apply orders; (in force, seq in force, reason). Never raises."""
        try:
            msg = payloads.decode_orders(payloads.unseal(self.fleet_key, data))
        except payloads.PayloadError as exc:
            self.counters.orders_rejected += 1
            log.warning("rejected orders from %s: %s (the last good orders stay in force)", origin, exc)
            with self.view.cond:
                seq = self.view.orders.seq if self.view.orders else None
            return False, seq, str(exc)
        with self.view.cond:
            current = self.view.orders
            if current is not None and msg.seq <= current.seq:
                # A repeat (or an older one): acknowledged if it is the one in force.
                return msg.seq == current.seq, current.seq, "already in force" if msg.seq == current.seq else "stale seq"
            self.view.orders = msg
            self.cfg = dataclasses.replace(self.base_cfg, obstacles=msg.obstacles)
            self.counters.orders_applied += 1
            self.view.cond.notify_all()
        log.info("orders seq %d applied (%s, %d obstacles)", msg.seq, msg.orders.kind, len(msg.obstacles))
        return True, msg.seq, "applied"

    def _on_orders_query(self, query: zenoh.Query) -> None:
        """A ground-station order addressed to every vessel: apply it and answer (ack or nack)."""
        payload = query.payload.to_bytes() if query.payload is not None else b""
        ok, seq, reason = self._apply_orders(payload, origin="order query")
        doc = {"version": payloads.VERSION, "vessel_id": self.vessel_id, "ok": ok, "seq": seq, "reason": reason}
        query.reply(zenoh_keys.vessel_orders(self.fleet, self.vessel_id), payloads.seal(self.fleet_key, json.dumps(doc).encode()))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            vid = zenoh_keys.vessel_id_of(str(sample.key_expr))
        except zenoh_keys.KeyError_:
            return
        with self.view.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.view.live.add(vid)
            elif vid in self.view.live:
                self.view.live.discard(vid)
                # A vessel that reached its last second has finished, not died: at the end of a
                # run its liveliness can overtake its last states (another Zenoh channel).
                finished = self.view.latest.get(vid, (-1, 0.0, None))[0] >= self.ticks_total - round(1.0 / self.cfg.dt)
                if vid != self.vessel_id and not finished:
                    self.view.lost.append(vid)
                    self.counters.vessels_lost += 1
                    log.warning("vessel %d left the fleet (liveliness lost); carrying on without it", vid)
            self.view.cond.notify_all()
        if self.swarm_sub is not None:
            self.waker.wake()

    def _on_status_query(self, query: zenoh.Query) -> None:
        with self.view.cond:
            live = sorted(self.view.live)
            seq = self.view.orders.seq if self.view.orders else None
        doc = {
            "version": payloads.VERSION,
            "vessel_id": self.vessel_id,
            "zid": str(self.session.zid()),
            "started": self.started_wall,
            "mode": self.mode,
            "tick": self.last_tick,
            "state": None if self.last_state is None else [float(c) for c in self.last_state],
            "state_age_s": None if self.last_state_wall is None else time.monotonic() - self.last_state_wall,
            "orders_seq": seq,
            "recent_states": [[t, [float(c) for c in st]] for t, st in self.recent],
            "roster": live,
            "counters": dataclasses.asdict(self.counters),
        }
        query.reply(zenoh_keys.status(self.fleet, self.vessel_id), payloads.seal(self.fleet_key, json.dumps(doc).encode()))

    def declare(self) -> None:
        """Subscriptions, queryable, duplicate check and the liveliness token."""
        s, f = self.session, self.fleet
        # Duplicate ids are refused, not merged. A fresh session learns the others' tokens only
        # once it is connected and their declarations have arrived: wait for a peer, then ask twice.
        deadline = time.monotonic() + self.start_timeout_s
        while not (list(s.info.peers_zid()) or list(s.info.routers_zid())):
            if time.monotonic() > deadline:
                raise StartupError(f"no Zenoh peer or router reachable within {self.start_timeout_s:g} s")
            time.sleep(0.05)
        for _ in range(2):
            time.sleep(0.25)
            existing = [r for r in s.liveliness().get(zenoh_keys.alive(f, self.vessel_id), timeout=1.0) if r.ok]
            existing += [r for r in s.get(zenoh_keys.status(f, self.vessel_id), timeout=1.0) if r.ok]
            if existing:
                raise DuplicateVessel(
                    f"vessel id {self.vessel_id} is already live in fleet {f!r}: refusing to merge two vessels"
                )
        self._subscribe_swarm()
        if self.exchange == "hub":
            self._decl.append(s.liveliness().declare_subscriber(zenoh_keys.hub_alive(f), self._on_hub_liveliness, history=True))
        self._decl.append(s.declare_subscriber(zenoh_keys.orders(f), self._on_orders))
        self._decl.append(s.liveliness().declare_subscriber(zenoh_keys.alive(f), self._on_liveliness, history=True))
        self._decl.append(s.declare_queryable(zenoh_keys.status(f, self.vessel_id), self._on_status_query))
        self._decl.append(s.declare_queryable(zenoh_keys.vessel_orders(f, self.vessel_id), self._on_orders_query))
        # Not to itself (REMOTE): its own state never comes back through its own channel.
        self.state_pub = s.declare_publisher(zenoh_keys.state(f, self.vessel_id), congestion_control=zenoh.CongestionControl.BLOCK,
                                             allowed_destination=zenoh.Locality.REMOTE)
        # Telemetry never holds the swarm back: if the ground station stalls (paused, overloaded,
        # dead) samples are dropped at the congested link instead of blocking the control loop.
        # Swarm states block (CongestionControl.BLOCK): lockstep needs every one of them.
        self.telemetry_pub = s.declare_publisher(
            zenoh_keys.telemetry(f, self.vessel_id), congestion_control=zenoh.CongestionControl.DROP
        )
        self.token = s.liveliness().declare_token(zenoh_keys.alive(f, self.vessel_id))

    def fetch_orders(self) -> None:
        """Latched orders: ask the supervisor's queryable until it answers (bounded)."""
        deadline = time.monotonic() + self.start_timeout_s
        while self.view.orders is None and not self.stop_flag.is_set():
            for reply in self.session.get(zenoh_keys.orders(self.fleet), timeout=1.0):
                if reply.ok is not None:
                    self._apply_orders(reply.ok.payload.to_bytes(), origin="orders queryable")
            if self.view.orders is None:
                if time.monotonic() > deadline:
                    raise StartupError(f"no orders from the ground station within {self.start_timeout_s:g} s")
                time.sleep(0.1)

    def wait_for_roster(self) -> None:
        """Start barrier: every vessel of the fleet's expected roster is live (bounded)."""
        assert self.view.orders is not None
        expected = set(self.view.orders.vessels)
        deadline = time.monotonic() + self.start_timeout_s
        with self.view.cond:
            while not self.stop_flag.is_set():
                hub_missing = self.exchange == "hub" and not self.view.hub_live
                if expected <= self.view.live and not hub_missing:
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    if not expected <= self.view.live:
                        log.warning("start: vessels %s never joined; starting without them", sorted(expected - self.view.live))
                    if hub_missing:
                        log.warning("start: no state hub within %g s", self.start_timeout_s)
                        self.view.hub_lost = True  # the first tick falls back to the mesh
                    return
                self.view.cond.wait(min(left, 0.5))

    # ------------------------------------------------------------------ control side

    def _roster_states(self, tick: int, own_state: np.ndarray) -> tuple[np.ndarray, int, int, int]:
        """(states sorted by id, own index, roster size, stale count) for tick ``tick``."""
        view = self.view
        if self.lockstep:
            deadline = time.monotonic() + self.wait_bound_s if self.wait_bound_s > 0 else math.inf
            while not self._wait_tick(tick, deadline):
                self._fallback_to_mesh()
        else:
            if self.exchange == "hub" and view.hub_lost:
                self._fallback_to_mesh()
            self._drain(block=False)
        with view.cond:
            have = dict(view.by_tick.get(tick, {}))
            keep = self.swarm_link.history_ticks if self.swarm_link is not None else 1
            for old in [t for t in view.by_tick if t < tick - keep]:
                del view.by_tick[old]
            others = {}
            stale = 0
            now = time.monotonic()
            for vid in view.live:
                if vid == self.vessel_id:
                    continue
                if self.swarm_link is not None:
                    seen = self._through_swarm_link(vid, tick)
                    if seen is not None:
                        others[vid] = seen
                        continue
                if vid in have:
                    others[vid] = have[vid]
                elif vid in view.latest:
                    t_other, wall, st = view.latest[vid]
                    if not self.lockstep and 0 < tick - t_other <= MAX_EXTRAPOLATION_TICKS:
                        # Real time: the neighbour's tick-k state is not here yet; dead-reckon its
                        # newest one forward to t_k (at 12 m/s one period is 0.24 m).
                        st = dead_reckon(st, (tick - t_other) * self.cfg.dt)
                    others[vid] = st
                    if self.lockstep or now - wall > 2.0 * self.cfg.dt:
                        stale += 1
        ids = sorted([self.vessel_id, *others])
        states = np.array([own_state if v == self.vessel_id else others[v] for v in ids])
        return states, ids.index(self.vessel_id), len(ids), stale

    def _through_swarm_link(self, vid: int, tick: int) -> np.ndarray | None:
        """Vessel ``vid``'s state as the seeded swarm link lets this agent know it at ``tick``: the
        newest state of a tick m ≤ tick − K that was not lost, dead-reckoned to t_tick (the
        in-process engine does the same: fleet_gcs.engine). None if no such state is held (then
        the newest one is used, as without faults). Called with ``view.cond`` held."""
        assert self.swarm_link is not None
        m = self.swarm_link.source_tick(self.vessel_id, vid, tick)
        held = [t for t, states in self.view.by_tick.items() if t <= m and vid in states]
        if not held:
            return None
        best = max(held)
        state = self.view.by_tick[best][vid]
        return dead_reckon(state, (tick - best) * self.cfg.dt) if best < tick else state

    def _wait_tick(self, tick: int, deadline: float) -> bool:
        """Lockstep: wait until every roster member's tick-k state is in. False: the hub is gone
        (fall back, then wait again)."""
        view = self.view
        self._drain(block=False)
        while True:
            with view.cond:
                have = view.by_tick.get(tick, {})
                missing = [v for v in view.live if v != self.vessel_id and v not in have]
                if not missing or self.stop_flag.is_set():
                    return True
                if self.exchange == "hub" and view.hub_lost:
                    return False
            if time.monotonic() >= deadline:
                self.counters.wait_timeouts += 1
                log.warning("tick %d: no state from %s within %.1f s; using their newest", tick, missing, self.wait_bound_s)
                return True
            self._drain(block=True)  # a state, a batch or a wake-up (at least one a second)

    def _send(self, data: bytes) -> None:
        if self.plant_addr is None:
            return
        try:
            self.sock.send(data)
            self.counters.mav_sent += 1
        except ConnectionRefusedError:
            self._refused()
        except OSError:
            pass

    def _refused(self) -> None:
        if not self.plant_refused:
            log.warning("plant link: connection refused (the plant's port is closed)")
        self.plant_refused = True
        self.counters.plant_unreachable += 1

    def on_plant_state(self, rep: pm.StateReport) -> bool:
        """Handle one plant state; returns True when the run is complete."""
        dt_us = self.cfg.dt * 1e6
        tick = round(rep.time_usec / dt_us)
        if self.reset_counter is not None and rep.reset_counter != self.reset_counter:
            # The plant restarted (its state may jump): start the law's filters afresh from the
            # new state, as at the first tick, and forget the last command.
            log.warning("plant restarted (reset counter %d -> %d) at tick %d: filters restart", self.reset_counter, rep.reset_counter, tick)
            self.counters.plant_restarts += 1
            self.filt = FilterState.initial(1)
            self.last_tick, self.last_cmd = min(self.last_tick, tick - 1), None
        self.reset_counter = rep.reset_counter
        if tick == self.last_tick and self.last_cmd is not None:
            # The plant re-sent: the same command, never recomputed; encoded afresh so that its
            # signature timestamp is new (a signed frame sent twice would be refused as a replay).
            self._send(pm.actuator_controls(self.mav, rep.time_usec, self.last_tau, lockstep=self.lockstep)[0])
            self.counters.commands_resent += 1
            return False
        if tick < self.last_tick:
            log.warning("plant state for tick %d after tick %d: ignored", tick, self.last_tick)
            return False
        self.last_state, self.last_state_wall = rep.state, time.monotonic()
        self.recent = [*self.recent[-1:], (tick, rep.state)]
        self.state_pub.put(payloads.seal(self.fleet_key, payloads.encode_state(self.vessel_id, tick, rep.time_usec, rep.state)))
        self.counters.zenoh_sent += 1
        states, own_idx, roster, stale = self._roster_states(tick, rep.state)
        self.counters.stale_states += stale
        with self.view.cond:
            orders = self.view.orders
            cfg = self.cfg
        assert orders is not None
        t = tick * cfg.dt
        if self.reference is None or self.reference_seq != orders.seq:
            # New orders come into force now (late orders restart their route from where the swarm is).
            self.reference = order_reference(cfg, orders.orders, t, vessels=len(states))
            self.reference_seq = orders.seq
        x_h, x_h_dot = self.reference(t, states[:, :2].mean(axis=0))
        # Real time: ticks without a state (dropped, or overtaken by a newer one) are time the
        # law's filters must still account for. Lockstep handles every tick: always one period.
        gap = tick - self.last_tick if self.last_tick >= 0 else 1
        if gap > 1:
            self.counters.ticks_skipped += gap - 1
        tau, internals, self.filt = control_step(
            cfg, states, np.array([own_idx]), x_h, x_h_dot, self.filt,
            elapsed_s=gap * cfg.dt if gap > 1 else None, heading_hint=self.reference.heading,
        )
        data, clipped = pm.actuator_controls(self.mav, rep.time_usec, tau[0], lockstep=self.lockstep)
        self.counters.clipped_commands += int(clipped)
        self._send(data)
        self.last_cmd, self.last_tick, self.last_tau = data, tick, tau[0]
        self.counters.ticks += 1
        self.tick_walls.append(time.monotonic())
        self.telemetry_pub.put(payloads.seal(self.fleet_key,
            payloads.encode_telemetry(
                payloads.TelemetryMsg(
                    vessel_id=self.vessel_id, tick=tick, time_usec=rep.time_usec, state=rep.state, tau=tau[0],
                    theta=float(internals.theta[0]), speed=float(internals.speed[0]), speed_d=float(internals.speed_d[0]),
                    surge_d=float(internals.surge_d[0]), psi_d=float(internals.psi_d[0]), s1=float(internals.s1[0]),
                    s2=float(internals.s2[0]), e_h=internals.e_h, grad=internals.grad[0], pdot_d=internals.pdot_d[0],
                    pair_clamps=int(internals.pair_clamps[0]), obstacle_clamps=int(internals.obstacle_clamps[0]),
                    roster=roster, stale=stale,
                )
            ))
        )  # fmt: skip
        self.counters.zenoh_sent += 1
        return tick >= self.ticks_total

    def run(self) -> dict[str, Any]:
        self.declare()
        threading.Thread(target=self._heartbeat, name="swarm-heartbeat", daemon=True).start()
        self.fetch_orders()
        self.wait_for_roster()
        self.mode = self.mode_running = "lockstep" if self.lockstep else "realtime"
        log.info("started in %s with roster %s", self.mode, sorted(self.view.live))
        done = False
        if not self.lockstep:
            done = self._start_realtime()
        last_plant = last_probe = time.monotonic()
        while not done and not self.stop_flag.is_set():
            got = self._receive_plant(0.2)
            self._drain(block=False)  # also while holding: the newest states stay at hand
            now = time.monotonic()
            if got is not None:
                if self.mode == "plant lost":
                    if self.lockstep:
                        continue  # the swarm's sim time moved on without this vessel: it stays out
                    if got.reset_counter != self.reset_counter:
                        self._rejoin()  # a restarted plant
                    # Else a state the plant sent before its port closed, still queued (an agent
                    # that fell behind its plant's wall clock): used, so the agent can reach the
                    # end of the run, but the vessel does not rejoin the roster on it.
                done = self.on_plant_state(got) or done
                last_plant = last_probe = time.monotonic()  # silence counts from the end of our own work
                continue
            if self.lockstep and self.plant_addr is not None and now - last_probe > 1.0:
                # No wall-clock verdict in lockstep: a probe, so a closed port says "refused".
                last_probe = now
                self._send(pm.heartbeat(self.mav))
            silent = (not self.lockstep) and now - last_plant > self.plant_timeout_s
            if self.token is not None and (self.plant_refused or silent):
                # The plant is gone. Hold, leave the roster so the swarm stops waiting for this
                # vessel, and keep answering status (and, in real time, wait for a restart).
                why = "its port is closed" if self.plant_refused else f"no state for {self.plant_timeout_s:g} s"
                log.error("plant lost (%s): leaving the roster and holding", why)
                self.mode = "plant lost"
                self.counters.plant_lost += 1
                self.token.undeclare()
                self.token = None
        if self.mode != "plant lost":
            self.mode = "finished"
        # Off real-time priority first: building the report takes ~10 ms of CPU (measured), and at
        # SCHED_FIFO two agents doing it held the others' last tick off both cores for as long.
        end_rt_priority()
        return self.report()

    def _rejoin(self) -> None:
        """Real time: the plant is back (restarted): declare liveliness again and carry on."""
        log.warning("plant back: rejoining the roster")
        self.token = self.session.liveliness().declare_token(zenoh_keys.alive(self.fleet, self.vessel_id))
        self.mode = self.mode_running

    def _start_realtime(self) -> bool:
        """Real time: answer the plant's held t = 0 state at the fleet's common start instant, so
        every plant starts its clock within about a millisecond of the others."""
        deadline = time.monotonic() + self.start_timeout_s
        held: pm.StateReport | None = None
        while not self.stop_flag.is_set():
            with self.view.cond:
                start_at = self.view.orders.start_at if self.view.orders else None
            now_wall = time.time()
            if start_at is not None and held is not None and now_wall >= start_at:
                return self.on_plant_state(held)
            if time.monotonic() > deadline:
                raise StartupError("real time: no common start time (or no plant state) from the ground station")
            # Until the start instant, or (past it) until the plant's first state: never a busy wait.
            wait = 0.05 if start_at is None or now_wall >= start_at else min(0.05, start_at - now_wall)
            got = self._receive_plant(wait)
            if got is not None:
                held = got
        return True

    def _receive_plant(self, timeout: float) -> pm.StateReport | None:
        """One datagram from the plant: the newest valid ODOMETRY in it, or None."""
        readable, _, _ = select.select([self.sock], [], [], timeout)
        if not readable:
            return None
        try:
            data, addr = self.sock.recvfrom(65535)
        except ConnectionRefusedError:
            self._refused()
            return None
        except OSError:
            return None
        self.counters.mav_received += 1
        got = pm.read_datagram(self.mav, data, self.vessel_id, "ODOMETRY", pm.decode_odometry)
        self.counters.mav_malformed += got.malformed
        self.counters.mav_wrong_system += got.wrong_system
        for why in got.errors:
            log.warning("dropped plant state: %s", why)
        if not got.messages:
            return None
        if addr != self.plant_addr:
            # Connected from now on: only this address is heard, and a closed port is reported.
            self.sock.connect(addr)
            self.plant_addr = addr
        self.plant_refused = False
        return got.messages[-1]

    def report(self) -> dict[str, Any]:
        walls = np.array(self.tick_walls)
        jitter: dict[str, float | int | None] = {"p50_ms": None, "p99_ms": None, "max_ms": None, "missed_deadlines": None}
        if len(walls) > 2:
            gaps = np.diff(walls)
            dev = np.abs(gaps - self.cfg.dt) * 1e3
            # A missed deadline: a control period with no command at all (a gap of 1.5 periods or more).
            jitter = {"p50_ms": float(np.percentile(dev, 50)), "p99_ms": float(np.percentile(dev, 99)), "max_ms": float(dev.max()),
                      "missed_deadlines": int((gaps >= 1.5 * self.cfg.dt).sum())}  # fmt: skip
        return {
            "role": "vessel-agent",
            "vessel_id": self.vessel_id,
            "mode": "lockstep" if self.lockstep else "realtime",
            "last_tick": self.last_tick,
            "lost_vessels": list(self.view.lost),
            "period_jitter": jitter,
            "cpu_s": cpu_seconds(),
            "max_rss_kib": peak_rss_kib(),
            "counters": dataclasses.asdict(self.counters),
            "signing": pm.signing_counters(self.mav) if self.key is not None else None,
        }

    def close(self) -> None:
        self.waker.close()
        if self.swarm_sub is not None:
            try:
                self.swarm_sub.undeclare()
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass
        if self.token is not None:
            self.token.undeclare()
            self.token = None
        for d in reversed(self._decl):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass


MAX_EXTRAPOLATION_TICKS = 5
# Samples queued for the control loop. A ring: when full (a loop that is not stepping: its plant
# is lost) the oldest go, and Zenoh's threads are never held back. Stepping, the loop drains it
# every tick, far below this.
SWARM_CHANNEL_CAPACITY = 1 << 16
STATE_EXCHANGES = ("mesh", "hub")


class DuplicateVessel(RuntimeError):
    pass


class StartupError(RuntimeError):
    pass


def serve(
    *,
    scenario_path: str,
    vessel_id: int,
    fleet: str,
    bind: str,
    connect: list[str] | None,
    zenoh_config: str | None,
    lockstep: bool,
    duration_s: float | None,
    wait_bound_s: float,
    start_timeout_s: float,
    port_file: str | None,
    key_file: str | None = None,
    fleet_key_file: str | None = None,
    zenoh_mode: str = "peer",
    state_exchange: str = "mesh",
    seed: int | None = None,
    swarm_faults: LinkFaults | None = None,
) -> dict[str, Any]:
    from fleet_gcs.scenario import load_scenario

    scn = load_scenario(scenario_path)
    if vessel_id not in scn.vessel_ids:
        raise ValueError(f"vessel id {vessel_id} is not in {scenario_path} (ids: {list(scn.vessel_ids)})")
    zenoh_keys.check_fleet(fleet)
    cfg = dataclasses.replace(law_config(scn), obstacles=())  # obstacles come with the orders
    duration = scn.duration_s if duration_s is None else duration_s
    if not (math.isfinite(duration) and duration >= 0):
        raise ValueError(f"duration must be >= 0 (0: no fixed end), got {duration}")
    key = pm.read_key_file(key_file) if key_file else None
    fleet_key = pm.read_key_file(fleet_key_file) if fleet_key_file else None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(parse_endpoint(bind))
    try:
        conf = session_config(connect=connect, config_file=zenoh_config, mode=zenoh_mode)
        with zenoh.open(conf) as session:
            agent = Agent(
                cfg=cfg, vessel_id=vessel_id, fleet=fleet, session=session, sock=sock, lockstep=lockstep,
                duration_s=duration, wait_bound_s=wait_bound_s, start_timeout_s=start_timeout_s, key=key, fleet_key=fleet_key,
                state_exchange=state_exchange,
                swarm_link=SwarmLink(swarm_faults, scn.seed if seed is None else seed) if swarm_faults is not None else None,
            )  # fmt: skip
            signal.signal(signal.SIGTERM, lambda *_: agent.stop_flag.set())
            signal.signal(signal.SIGINT, lambda *_: agent.stop_flag.set())
            if port_file:
                write_port_file(port_file, sock.getsockname()[1])
            try:
                return agent.run()
            finally:
                end_rt_priority()  # (again, if run() raised) the session's close is no deadline work
                agent.close()
    finally:
        sock.close()
