"""A vessel agent's exchange of states with the swarm over Zenoh, and the roster it follows.

The state exchange. By default a peer mesh: each agent subscribes to every vessel's state key
(n − 1 deliveries per agent and tick). With state hubs (``--state-exchange hub``,
services/hub.py) it receives one STATES batch per tick from its own host's hub instead, while
that hub's liveliness token is there. If the hub goes, the agent falls back to the mesh by
itself: it subscribes to the state keys and asks every agent's status queryable for its two
newest states, so a lockstep tick whose states went out before the fallback is not waited for
in vain.

The roster: the fleet's live vessels, from liveliness (``usv/<fleet>/vessel/<id>/alive``). A
vessel that dies leaves it (its Zenoh session closes, so its liveliness token goes at once; log
line, counter) and the rest carry on; one that reached its last second has finished, not died.
This agent is in the roster while it holds its own token (:meth:`SwarmExchange.join`,
:meth:`SwarmExchange.leave`).

Per tick (:meth:`SwarmExchange.roster_states`): in lockstep, wait until the tick-k state of every
roster member is held (no wall time counts, except an optional ``wait_bound_s`` > 0, a deadlock
guard for a member that is alive but hung: after it the newest states are used and counted
stale). In real time, use the newest states there are, a neighbour's dead-reckoned to t_k when it
is at most ``MAX_EXTRAPOLATION_TICKS`` behind, and count those older than two control periods as
stale. With seeded swarm link faults (model/links.py) a neighbour's state is the one the
link lets this agent know.

The swarm's states are pulled by the control loop itself from a ring channel (no Python callback
thread: one thread hand-off and GIL transfer less per sample). Whatever must wake a loop blocked
in ``recv()`` (a vessel left, the hub left, the 1 s heartbeat that lets it see SIGTERM and the
wait bound) puts an empty sample on the channel's key, to this session only.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from model.links import SwarmLink
from model.vessel import dead_reckon
from protocols import payloads, zenoh_keys
from protocols.zenoh_config import LocalWaker

from .status import AgentCounters

log = logging.getLogger("vessel-agent")

MAX_EXTRAPOLATION_TICKS = 5
RESEND_AFTER_S = payloads.LOCKSTEP_RESEND_S  # lockstep: this vessel's last states again after a stall this long
# Samples queued for the control loop. A ring: when full (a loop that is not stepping: its plant
# is lost) the oldest go, and Zenoh's threads are never held back. Stepping, the loop drains it
# every tick, far below this (80 ticks of 50 vessels' states). Not more: zenoh's ring keeps each
# slot's last sample until it is overwritten, so its memory grows until as many samples as it has
# slots have passed (65 536 slots of 260-byte samples: 16 MB, measured with eclipse-zenoh 1.10.2).
SWARM_CHANNEL_CAPACITY = 1 << 12
STATE_EXCHANGES = ("mesh", "hub")


@dataclass
class SwarmView:
    """What the Zenoh callbacks collect; guarded by ``cond``."""

    cond: threading.Condition = field(default_factory=threading.Condition)
    by_tick: dict[int, dict[int, np.ndarray]] = field(default_factory=dict)
    latest: dict[int, tuple[int, float, np.ndarray]] = field(default_factory=dict)  # id → (tick, wall, state)
    live: set[int] = field(default_factory=set)
    lost: list[int] = field(default_factory=list)
    hub_live: bool = False  # the state hub's liveliness token is there
    hub_lost: bool = False  # ... and has gone since


class SwarmExchange:
    """The swarm channel (states, or hub batches), the state store, the fallback from the hub to
    the mesh, the roster, this vessel's state publisher and its liveliness token.

    The agent declares the Zenoh handlers below (``on_liveliness``, ``on_hub_liveliness``) in its
    own order of declarations; the exchange declares what it uses or re-declares itself (the swarm
    channel, the state publisher, the token). Built with ``session=None`` it holds and serves
    states handed to it (``store_states``, the liveliness handlers) but declares nothing."""

    def __init__(
        self,
        *,
        session: zenoh.Session,
        fleet: str,
        vessel_id: int,
        dt: float,
        ticks_total: int,
        lockstep: bool,
        wait_bound_s: float = 0.0,
        fleet_key: bytes | None = None,
        state_exchange: str = "mesh",
        hub: str = "v1",
        swarm_link: SwarmLink | None = None,
        stop_flag: threading.Event | None = None,
        counters: AgentCounters | None = None,
        run_finished: Callable[[], bool] | None = None,
    ) -> None:
        if state_exchange not in STATE_EXCHANGES:
            raise ValueError(f"state exchange must be one of {STATE_EXCHANGES}, got {state_exchange!r}")
        self.exchange = state_exchange
        self.hub = zenoh_keys.check_hub(hub)  # the name of this host's state hub (with the hub exchange)
        # Seeded swarm link faults (issue 11): which tick of each neighbour's state this agent knows.
        self.swarm_link = swarm_link if swarm_link is not None and swarm_link.faults.active else None
        self.session = session
        self.fleet = fleet
        self.vessel_id = vessel_id
        self.dt = dt
        self.ticks_total = ticks_total  # a vessel whose state reached its last second has finished
        self.lockstep = lockstep
        self.wait_bound_s = wait_bound_s
        self.fleet_key = fleet_key  # Zenoh payloads are sealed with it: a rogue peer cannot inject
        self.stop_flag = stop_flag if stop_flag is not None else threading.Event()
        self.counters = counters if counters is not None else AgentCounters()
        self.run_finished = run_finished if run_finished is not None else (lambda: False)  # the hub may leave after it
        self.view = SwarmView()
        self.last_roster: frozenset[int] = frozenset({vessel_id})  # set by roster_states
        self.swarm_sub: Any = None  # the ring channel of swarm states (or hub batches)
        self.waker = LocalWaker(session, "")  # its key: the channel's (subscribe)
        self.state_pub: Any = None
        self.token: Any = None  # this vessel's liveliness token: it is in the roster
        self.own_sent: deque[bytes] = deque(maxlen=2)  # this vessel's last two states as sent (lockstep: resent when a tick stalls)
        self.newest_batch_tick = -1  # the newest tick of a hub batch received (an older one is a resend)
        self.ticks_waited = 0  # lockstep ticks whose states all came

    # ------------------------------------------------------------------ declarations

    def subscribe(self) -> None:
        """(Re)declare the swarm channel: every vessel's state (mesh), or the hub's batches."""
        s, f = self.session, self.fleet
        if self.exchange == "hub":
            key = self.waker.key = zenoh_keys.hub_states(f, self.hub)
        else:
            key, self.waker.key = zenoh_keys.state(f), zenoh_keys.state(f, self.vessel_id)
        old, self.swarm_sub = self.swarm_sub, s.declare_subscriber(key, zenoh.handlers.RingChannel(SWARM_CHANNEL_CAPACITY))
        if old is not None:
            old.undeclare()

    def declare_state_publisher(self) -> None:
        # Not to itself (REMOTE): its own state never comes back through its own channel.
        # Swarm states block (CongestionControl.BLOCK): lockstep needs every one of them.
        self.state_pub = self.session.declare_publisher(
            zenoh_keys.state(self.fleet, self.vessel_id),
            congestion_control=zenoh.CongestionControl.BLOCK,
            allowed_destination=zenoh.Locality.REMOTE,
        )

    def join(self) -> None:
        """Declare this vessel's liveliness token: the swarm waits for its states."""
        self.token = self.session.liveliness().declare_token(zenoh_keys.alive(self.fleet, self.vessel_id))

    def leave(self) -> None:
        """Undeclare the token, so the swarm stops waiting for this vessel."""
        self.token.undeclare()
        self.token = None

    def publish_state(self, tick: int, time_usec: int, state: np.ndarray) -> None:
        data = payloads.seal(self.fleet_key, payloads.encode_state(self.vessel_id, tick, time_usec, state))
        self.state_pub.put(data)
        self.counters.zenoh_sent += 1
        self.own_sent.append(data)

    def resend_states(self) -> None:
        """Lockstep, a tick that stalls: this vessel's last two states again. A peer one tick behind
        may have lost the older, the hub or a peer at this tick the newer; a copy of one already
        held changes nothing (states are keyed by vessel and tick)."""
        for data in self.own_sent:
            self.state_pub.put(data)
            self.counters.states_resent += 1

    def close(self) -> None:
        """The waker, the swarm channel and the token (best effort, on the way out)."""
        self.waker.close()
        if self.swarm_sub is not None:
            try:
                self.swarm_sub.undeclare()
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass
        if self.token is not None:
            self.token.undeclare()
            self.token = None

    # ------------------------------------------------------------------ receiving

    def on_state(self, sample: zenoh.Sample) -> None:
        try:
            msg = payloads.decode_sealed_state(self.fleet_key, str(sample.key_expr), sample.payload.to_bytes())
        except payloads.PayloadError as exc:
            self.counters.zenoh_malformed += 1
            log.warning("dropped a malformed state on %s: %s", sample.key_expr, exc)
            return
        self.store_states([msg])

    def on_batch(self, sample: zenoh.Sample) -> None:
        try:
            tick, msgs = payloads.decode_state_batch(payloads.unseal(self.fleet_key, sample.payload.to_bytes()))
        except payloads.PayloadError as exc:
            self.counters.zenoh_malformed += 1
            log.warning("dropped a malformed state batch: %s", exc)
            return
        if tick <= self.newest_batch_tick:
            self.counters.batches_resent += 1  # the hub sent a batch again (a tick stalled): held already, or now
        else:
            self.newest_batch_tick = tick
            self.counters.batches_received += 1
        self.store_states(msgs)

    def heartbeat(self) -> None:
        """Wake the loop at least once a second (a thread: it lets the loop see SIGTERM)."""
        # With a wait bound, often enough that a timeout fires within a quarter of the bound.
        period = min(1.0, max(self.wait_bound_s / 4.0, 0.01)) if self.wait_bound_s > 0 else 1.0
        while not self.waker.closed.wait(period):
            self.waker.wake()

    def drain(self, block: bool) -> None:
        """Handle the swarm samples queued (``block``: wait for at least one first)."""
        sub = self.swarm_sub
        sample = sub.recv() if block else sub.try_recv()
        handle = self.on_batch if self.exchange == "hub" else self.on_state
        while sample is not None:
            if len(sample.payload):  # empty: a wake-up
                handle(sample)
            sample = sub.try_recv()

    def store_states(self, msgs: list[payloads.StateMsg]) -> None:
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

    def on_hub_liveliness(self, sample: zenoh.Sample) -> None:
        with self.view.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.view.hub_live = True
            elif self.view.hub_live:
                self.view.hub_lost = True
                if self.run_finished():  # it leaves after the vessels: expected
                    log.info("the state hub left after the run")
                else:
                    log.warning("the state hub left")
            self.view.cond.notify_all()
        self.waker.wake()

    def fallback_to_mesh(self) -> None:
        """The hub is gone: subscribe to every vessel's state, and fetch the two newest states each
        agent published before this subscription existed (its status queryable)."""
        log.warning("state exchange: falling back to the peer mesh")
        self.exchange = "mesh"
        self.counters.hub_fallbacks += 1
        self.subscribe()
        for reply in self.session.get(zenoh_keys.status(self.fleet), timeout=1.0):
            if reply.ok is None:
                continue
            try:
                msgs = list(payloads.decode_status(payloads.unseal(self.fleet_key, reply.ok.payload.to_bytes())).recent_states)
            except payloads.PayloadError as exc:
                self.counters.zenoh_malformed += 1
                log.warning("dropped a malformed status reply: %s", exc)
                continue
            self.store_states(msgs)

    def on_liveliness(self, sample: zenoh.Sample) -> None:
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
                finished = self.view.latest.get(vid, (-1, 0.0, None))[0] >= self.ticks_total - round(1.0 / self.dt)
                if vid != self.vessel_id and not finished:
                    self.view.lost.append(vid)
                    self.counters.vessels_lost += 1
                    log.warning("vessel %d left the fleet (liveliness lost); carrying on without it", vid)
            self.view.cond.notify_all()
        if self.swarm_sub is not None:
            self.waker.wake()

    # ------------------------------------------------------------------ the roster

    def wait_for_roster(self, expected: set[int], timeout_s: float) -> None:
        """Start barrier: every vessel of the fleet's expected roster is live (bounded)."""
        deadline = time.monotonic() + timeout_s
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
                        log.warning("start: no state hub within %g s", timeout_s)
                        self.view.hub_lost = True  # the first tick falls back to the mesh
                    return
                self.view.cond.wait(min(left, 0.5))

    def roster_states(self, tick: int, own_state: np.ndarray) -> tuple[np.ndarray, int, int, int]:
        """(states sorted by id, own index, roster size, stale count) for tick ``tick``."""
        view = self.view
        if self.lockstep:
            deadline = time.monotonic() + self.wait_bound_s if self.wait_bound_s > 0 else math.inf
            while not self._wait_tick(tick, deadline):
                self.fallback_to_mesh()
        else:
            if self.exchange == "hub" and view.hub_lost:
                self.fallback_to_mesh()
            self.drain(block=False)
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
                        st = dead_reckon(st, (tick - t_other) * self.dt)
                    others[vid] = st
                    if self.lockstep or now - wall > 2.0 * self.dt:
                        stale += 1
        ids = sorted([self.vessel_id, *others])
        self.last_roster = frozenset(ids)  # what the law sees as the swarm this tick (the rest are contacts)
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
        return dead_reckon(state, (tick - best) * self.dt) if best < tick else state

    def _wait_tick(self, tick: int, deadline: float) -> bool:
        """Lockstep: wait until every roster member's tick-k state is in. False: the hub is gone
        (fall back, then wait again)."""
        view = self.view
        self.drain(block=False)
        resend_at = time.monotonic() + RESEND_AFTER_S
        while True:
            with view.cond:
                have = view.by_tick.get(tick, {})
                missing = [v for v in view.live if v != self.vessel_id and v not in have]
                if not missing or self.stop_flag.is_set():
                    self.ticks_waited += 1
                    return True
                if self.exchange == "hub" and view.hub_lost:
                    return False
            now = time.monotonic()
            if now >= deadline:
                self.counters.wait_timeouts += 1
                log.warning("tick %d: no state from %s within %.1f s; using their newest", tick, missing, self.wait_bound_s)
                return True
            if now >= resend_at:
                # A state or a batch can be lost between live sessions (a link closed and opened
                # again under load): without a copy every vessel would wait for ever. The hub
                # resends its last batch as well (services/hub.py).
                if not self.counters.states_resent:  # said once (the first tick: the others may still be starting)
                    log.log(logging.WARNING if self.ticks_waited else logging.INFO, "tick %d: waiting %.1f s for %s; sending this "
                            "vessel's states again", tick, RESEND_AFTER_S, missing[:8])  # fmt: skip
                self.resend_states()
                resend_at = now + RESEND_AFTER_S
            self.drain(block=True)  # a state, a batch or a wake-up (at least one a second)
