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

A lost plant (vessel_agent/plant_link.py says when: its port is closed, or in real time it has been
silent too long) takes the vessel out of the roster; the agent holds and keeps answering status.
A plant that comes back (a restart: a new ODOMETRY reset counter) is followed again: the law's
filters restart from the new state and the vessel rejoins the roster (real time; in lockstep a
lost vessel stays out, since the swarm's sim time has moved on without it).

The :class:`Agent` runs the tick and composes its parts, each built and testable on its own:

- :class:`~vessel_agent.plant_link.PlantLink` (plant_link.py): the UDP socket to the plant,
  MAVLink receive and send, the "refused" and "silent" verdicts, the lockstep HEARTBEAT probe;
- :class:`~vessel_agent.swarm_exchange.SwarmExchange` (swarm_exchange.py): the state exchange
  (mesh or hub, and the fallback from one to the other), the states of the roster for a tick,
  the roster from liveliness and this vessel's own token;
- :class:`~vessel_agent.orders_latch.OrdersLatch` (orders_latch.py): the orders in force, from
  the supervisor, validated before they replace the last good ones;
- vessel_agent/status.py: the counters they share, and the status queryable's answer.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from model.contacts import Contact
from model.links import LinkFaults, SwarmLink
from protocols import mavlink as pm
from protocols import payloads, zenoh_keys
from protocols.child import OrphanWatch, parse_endpoint, write_port_file
from protocols.hull_reports import HullReports, ShipReports
from protocols.procinfo import cpu_seconds, end_rt_priority, peak_rss_kib
from protocols.tick_record import internals_row
from protocols.zenoh_config import session_config
from vessel_agent.law.controller import VesselController
from vessel_agent.law.state import Internals, LawConfig
from vessel_agent.law.step import law_config

from .orders_latch import OrdersLatch
from .plant_link import PlantLink
from .status import AgentCounters, status_doc
from .swarm_exchange import SwarmExchange

log = logging.getLogger("vessel-agent")

ROUTE_RESEND_S = 5.0  # [s of sim time] an unchanged route is published again this often
# Telemetry goes to the supervisor this much sim time at a time, one sample per vessel (5 ticks at
# 50 Hz): a Zenoh sample costs ~0.1 ms of CPU on each side whatever its size, and the supervisor
# received n of them a tick. The live view lags by as much; the last ticks go at the end.
TELEMETRY_BATCH_S = 0.1


def _floor_internals() -> Internals:
    """The internals of a no-op law (the transport floor): zeros, shaped as one own vessel's."""
    z1 = np.zeros(1)
    return Internals(np.zeros(3), np.zeros(2), 0.0, z1, z1, z1, z1, z1, z1, z1, np.zeros((1, 2)), np.zeros((1, 2)), z1, z1)


JITTER_WINDOW = 100_000  # periods whose deviations the jitter percentiles are taken over (33 min at 50 Hz)


class PeriodJitter:
    """The control period's jitter in bounded memory: |gap − dt| of the newest JITTER_WINDOW
    periods (for p50 and p99), and over the whole run the largest and the missed deadlines (a
    period with no command at all: a gap of 1.5 periods or more)."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.last: float | None = None
        self.devs: deque[float] = deque(maxlen=JITTER_WINDOW)
        self.periods = 0
        self.max_ms = 0.0
        self.missed = 0

    def tick(self, wall: float) -> None:
        if self.last is not None:
            gap = wall - self.last
            dev = abs(gap - self.dt) * 1e3
            self.devs.append(dev)
            self.periods += 1
            self.max_ms = max(self.max_ms, dev)
            self.missed += int(gap >= 1.5 * self.dt)
        self.last = wall

    def summary(self) -> dict[str, float | int | None]:
        if self.periods < 2:
            return {"p50_ms": None, "p99_ms": None, "max_ms": None, "missed_deadlines": None}
        dev = np.fromiter(self.devs, dtype=float, count=len(self.devs))
        return {
            "p50_ms": float(np.percentile(dev, 50)),
            "p99_ms": float(np.percentile(dev, 99)),
            "max_ms": self.max_ms,
            "missed_deadlines": self.missed,
        }


class Agent:
    """One vessel's agent: wires its parts to the Zenoh session (:meth:`declare`), runs the start
    sequence (orders, roster barrier, the real-time common start) and the tick, and reports."""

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
        hub: str = "v1",
        swarm_link: SwarmLink | None = None,
        transport_floor: bool = False,
        seed: int = 0,
    ) -> None:
        self.dt = cfg.dt  # the control period (orders change the law's obstacles, never its period)
        # Benchmarks only (bench/bench_floor.py): the law is a no-op (zero command, zero internals),
        # every message still goes where and when it goes: what the transport alone costs.
        self.transport_floor = transport_floor
        self.vessel_id = vessel_id
        self.fleet = fleet
        self.session = session
        self.lockstep = lockstep
        self.ticks_total = round(duration_s / cfg.dt) if duration_s > 0 else sys.maxsize  # 0: no fixed end
        self.start_timeout_s = start_timeout_s
        self.counters = AgentCounters()  # shared by the parts
        # The scenario's scripted ships, known to every agent as a published schedule is (the same
        # states at the same tick as the in-process engine's, so lockstep equals simulate).
        self.stop_flag = threading.Event()
        self.key = key
        self.fleet_key = fleet_key  # Zenoh payloads are sealed with it: a rogue peer cannot inject
        # The plants' reports of their hulls: a vessel that left the roster is still avoided.
        self.hulls = HullReports(vessel_id, fleet_key, r_o=cfg.safe.r_r, R_o=cfg.safe.R_r)
        # Ships reported on the traffic keys: those the orders do not script are avoided too (the
        # scripted ones' reports are dropped unread: the agent has their schedule).
        self.ships = ShipReports(fleet_key, keep_scripted=False)
        self._scripted_of: tuple[Any, ...] | None = None  # the orders' ships that ``ships`` was told are scripted
        # The reference, the scripted ships as this vessel's AIS receiver knows them (the same
        # reports, from the run's seed, as in the in-process engine) and the law's filters.
        self.controller = VesselController(cfg, seed)
        self.mode = "starting"
        self.mode_running = "lockstep" if lockstep else "realtime"
        self.swarm = SwarmExchange(
            session=session,
            fleet=fleet,
            vessel_id=vessel_id,
            dt=cfg.dt,
            ticks_total=self.ticks_total,
            lockstep=lockstep,
            wait_bound_s=wait_bound_s,
            fleet_key=fleet_key,
            state_exchange=state_exchange,
            hub=hub,
            swarm_link=swarm_link,
            stop_flag=self.stop_flag,
            counters=self.counters,
            run_finished=lambda: self.mode == "finished",
        )
        # One lock for what the Zenoh callbacks collect: the latch shares the swarm view's.
        self.latch = OrdersLatch(
            cfg, vessel_id=vessel_id, fleet=fleet, fleet_key=fleet_key, counters=self.counters, cond=self.swarm.view.cond
        )
        self.plant = PlantLink(sock, vessel_id=vessel_id, lockstep=lockstep, key=key, counters=self.counters)
        self.reference_seq: int | None = None  # the seq of the orders the controller follows
        self.reset_counter: int | None = None
        self.started_wall = time.time()
        # Period jitter, bounded for a run of days (issue 28: a float per tick for the whole run):
        # the deviations of the newest JITTER_WINDOW periods, and the whole run's worst and misses.
        self.jitter = PeriodJitter(self.dt)
        self.last_tick = -1
        self.last_state: np.ndarray | None = None
        self.last_state_wall: float | None = None
        self.recent: list[tuple[int, np.ndarray]] = []  # the two newest states published (tick, state)
        self.last_cmd: bytes | None = None
        self.last_tau: np.ndarray | None = None
        self._decl: list[Any] = []
        self.on_started: Callable[[], None] | None = None  # called once, with the first command sent
        self._route_sent: tuple[tuple[float, float], ...] | None = None  # the route last published ...
        self._route_tick = -1  # ... at this tick
        self._met_sent: tuple[tuple[str, str], ...] = ()  # ... with these encounters
        self.telemetry_ticks = min(max(1, round(TELEMETRY_BATCH_S / cfg.dt)), payloads.MAX_TELEMETRY_TICKS)
        self._telemetry: list[bytes] = []  # ticks not yet sent (payloads.encode_telemetry_record)

    # ------------------------------------------------------------------ Zenoh side

    def _on_run_end(self, sample: zenoh.Sample) -> None:
        """The supervisor ended the run (fleet-gcs down, Ctrl-C, its clock, a fault): stop, as on
        SIGTERM. On another host than the supervisor's nothing else would tell this agent."""
        try:
            outcome, _ = payloads.decode_run_end(payloads.unseal(self.fleet_key, sample.payload.to_bytes()))
        except payloads.PayloadError as exc:
            self.counters.zenoh_malformed += 1
            log.warning("dropped a malformed run end: %s", exc)
            return
        if not self.stop_flag.is_set():
            log.info("the ground station ended the run (%s): stopping", outcome)
        self.stop_flag.set()
        self.swarm.waker.wake()

    def _on_status_query(self, query: zenoh.Query) -> None:
        with self.swarm.view.cond:  # (the latch's lock too: roster and orders of one instant)
            live = sorted(self.swarm.view.live)
            seq = self.latch.orders.seq if self.latch.orders else None
        doc = status_doc(
            vessel_id=self.vessel_id,
            zid=str(self.session.zid()),
            started=self.started_wall,
            mode=self.mode,
            tick=self.last_tick,
            state=self.last_state,
            state_wall=self.last_state_wall,
            orders_seq=seq,
            recent=self.recent,
            roster=live,
            counters=self.counters,
        )
        query.reply(zenoh_keys.status(self.fleet, self.vessel_id), payloads.seal(self.fleet_key, payloads.encode_status(doc)))

    def _send_route(self, tick: int, seq: int, dt: float) -> None:
        """The reference's route, when it changed (new orders, a leg added, a checkpoint passed, a
        re-plan) or its rules of the road met a new ship, and every ROUTE_RESEND_S of sim time (a
        supervisor that attached later sees it)."""
        ref = self.controller.reference
        route = ref.route if ref is not None else None
        if route is None:
            return
        every = max(int(round(ROUTE_RESEND_S / dt)), 1)
        met = tuple(ref.rules.assigned.items()) if ref.rules is not None else ()
        if route is self._route_sent and met == self._met_sent and tick - self._route_tick < every:
            return
        self._route_sent, self._route_tick, self._met_sent = route, tick, met
        msg = payloads.RouteMsg(self.vessel_id, tick, seq, route, ref.replans, met)
        self.route_pub.put(payloads.seal(self.fleet_key, payloads.encode_route(msg)))

    def declare(self) -> None:
        """Duplicate check, then every declaration of the agent, in this order: the swarm channel,
        subscriptions, queryables, publishers and the liveliness token."""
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
                raise DuplicateVessel(f"vessel id {self.vessel_id} is already live in fleet {f!r}: refusing to merge two vessels")
        self.swarm.subscribe()
        if self.swarm.exchange == "hub":
            self._decl.append(
                s.liveliness().declare_subscriber(zenoh_keys.hub_alive(f, self.swarm.hub), self.swarm.on_hub_liveliness, history=True)
            )
        self._decl.append(s.declare_subscriber(zenoh_keys.orders(f), self.latch.on_sample))
        self._decl.append(s.declare_subscriber(zenoh_keys.gcs_ended(f), self._on_run_end))
        self._decl.append(s.declare_subscriber(zenoh_keys.contact(f), self.hulls.on_sample))
        self._decl.append(s.declare_subscriber(zenoh_keys.traffic(f), self.ships.on_sample))
        self._decl.append(s.liveliness().declare_subscriber(zenoh_keys.alive(f), self.swarm.on_liveliness, history=True))
        self._decl.append(s.declare_queryable(zenoh_keys.status(f, self.vessel_id), self._on_status_query))
        self._decl.append(s.declare_queryable(zenoh_keys.vessel_orders(f, self.vessel_id), self.latch.on_query))
        self.swarm.declare_state_publisher()
        # Telemetry never holds the swarm back: if the ground station stalls (paused, overloaded,
        # dead) samples are dropped at the congested link instead of blocking the control loop.
        # Swarm states block (CongestionControl.BLOCK): lockstep needs every one of them.
        self.telemetry_pub = s.declare_publisher(zenoh_keys.telemetry(f, self.vessel_id), congestion_control=zenoh.CongestionControl.DROP)
        self.route_pub = s.declare_publisher(zenoh_keys.route(f, self.vessel_id), congestion_control=zenoh.CongestionControl.DROP)
        self.swarm.join()

    def _contacts(self, t: float, orders: payloads.OrdersMsg) -> tuple[Contact, ...]:
        """The hulls to avoid at time ``t`` besides the orders' scripted ships (which the
        controller sees through its AIS picture): the ships reported on the traffic keys that the
        orders do not script (dead-reckoned from their report), and every vessel that left the
        roster (its agent is gone) as its plant last reported it, unless the operator cleared it."""
        # The roster of this tick's states: a vessel is either a neighbour or a contact, never both.
        roster = set(self.swarm.last_roster)
        if orders.contacts is not self._scripted_of:  # the orders' ships changed: named once, not every tick
            self._scripted_of = orders.contacts
            self.ships.script(frozenset(c.id for c in orders.contacts))
        reported = tuple(c for c, _ in self.ships.unscripted(t)) if self.ships.latest else ()
        return (*reported, *self.hulls.lost_hulls(roster, t, orders.cleared))

    def fetch_orders(self) -> None:
        """Latched orders: ask the supervisor's queryable until it answers (bounded)."""
        deadline = time.monotonic() + self.start_timeout_s
        while self.latch.orders is None and not self.stop_flag.is_set():
            for reply in self.session.get(zenoh_keys.orders(self.fleet), timeout=1.0):
                if reply.ok is not None:
                    self.latch.apply(reply.ok.payload.to_bytes(), origin="orders queryable")
            if self.latch.orders is None:
                if time.monotonic() > deadline:
                    raise StartupError(f"no orders from the ground station within {self.start_timeout_s:g} s")
                time.sleep(0.1)
        if self.latch.orders is None:  # told to stop (the supervisor gave up on the start) before any came
            raise StartupError("stopped before the ground station's orders came")

    def wait_for_roster(self) -> None:
        """Start barrier: every vessel of the fleet's expected roster is live (bounded)."""
        assert self.latch.orders is not None
        self.swarm.wait_for_roster(set(self.latch.orders.vessels), self.start_timeout_s)

    # ------------------------------------------------------------------ control side

    def _law(self, tick: int, t: float, states: np.ndarray, own_idx: int, orders: Any, cfg: LawConfig) -> tuple[np.ndarray, Internals]:
        """One tick of the paper's upper layers for this vessel: the reference, then the law."""
        if self.controller.reference is None or self.reference_seq != orders.seq:
            # New orders come into force now (late orders restart their route from where the swarm is).
            self.controller.follow(cfg, orders.orders, t, vessels=len(states))
            self.reference_seq = orders.seq
        # Real time: ticks without a state (dropped, or overtaken by a newer one) are time the
        # law's filters must still account for. Lockstep handles every tick: always one period.
        gap = tick - self.last_tick if self.last_tick >= 0 else 1
        if gap > 1:
            self.counters.ticks_skipped += gap - 1
        tau, internals, _ = self.controller.tick(
            t,
            states,
            np.array([own_idx]),
            tracks=orders.contacts,
            others=self._contacts(t, orders),
            elapsed_s=gap * cfg.dt if gap > 1 else None,
        )
        self.counters.contacts = len(self.controller.hulls)
        self._send_route(tick, orders.seq, cfg.dt)
        return tau, internals

    def on_plant_state(self, rep: pm.StateReport) -> bool:
        """Handle one plant state; returns True when the run is complete."""
        dt_us = self.dt * 1e6
        tick = round(rep.time_usec / dt_us)
        if self.reset_counter is not None and rep.reset_counter != self.reset_counter:
            # The plant restarted (its state may jump): start the law's filters afresh from the
            # new state, as at the first tick, and forget the last command.
            log.warning("plant restarted (reset counter %d -> %d) at tick %d: filters restart", self.reset_counter, rep.reset_counter, tick)
            self.counters.plant_restarts += 1
            self.controller.restart()
            self.last_tick, self.last_cmd = min(self.last_tick, tick - 1), None
        self.reset_counter = rep.reset_counter
        if tick == self.last_tick and self.last_cmd is not None:
            # The plant re-sent: the same command, never recomputed; encoded afresh so that its
            # signature timestamp is new (a signed frame sent twice would be refused as a replay).
            self.plant.send(self.plant.encode_command(rep.time_usec, self.last_tau)[0])
            self.counters.commands_resent += 1
            return False
        if tick < self.last_tick:
            log.warning("plant state for tick %d after tick %d: ignored", tick, self.last_tick)
            return False
        self.last_state, self.last_state_wall = rep.state, time.monotonic()
        self.recent = [*self.recent[-1:], (tick, rep.state)]
        self.swarm.publish_state(tick, rep.time_usec, rep.state)
        states, own_idx, roster, stale = self.swarm.roster_states(tick, rep.state)
        self.counters.stale_states += stale
        orders, cfg = self.latch.in_force()
        assert orders is not None
        t = tick * cfg.dt
        if self.transport_floor:
            tau, internals = np.zeros((1, 2)), _floor_internals()
        else:
            tau, internals = self._law(tick, t, states, own_idx, orders, cfg)
        data, clipped = self.plant.encode_command(rep.time_usec, tau[0])
        self.counters.clipped_commands += int(clipped)
        self.plant.send(data)
        if self.on_started is not None:
            # The first command: the whole fleet is up (in lockstep it waited for every vessel's
            # first state; in real time for the common start). From now on it outlives its supervisor.
            hook, self.on_started = self.on_started, None
            hook()
        self.last_cmd, self.last_tick, self.last_tau = data, tick, tau[0]
        self.counters.ticks += 1
        self.jitter.tick(time.monotonic())
        self._telemetry.append(
            payloads.encode_telemetry_record(
                payloads.TelemetryMsg(
                    vessel_id=self.vessel_id,
                    tick=tick,
                    time_usec=rep.time_usec,
                    state=rep.state,
                    tau=tau[0],
                    roster=roster,
                    stale=stale,
                    **internals_row(internals, 0),
                )
            )
        )
        done = tick >= self.ticks_total
        if done or len(self._telemetry) >= self.telemetry_ticks:
            self.send_telemetry()
        return done

    def send_telemetry(self) -> None:
        """The ticks not yet sent, as one TELEMETRY sample (full, at the end, or on the way out)."""
        if self._telemetry:
            data = payloads.telemetry_sample(self.vessel_id, self._telemetry)
            self._telemetry = []
            self.telemetry_pub.put(payloads.seal(self.fleet_key, data))
            self.counters.zenoh_sent += 1

    def run(self) -> dict[str, Any]:
        self.declare()
        threading.Thread(target=self.swarm.heartbeat, name="swarm-heartbeat", daemon=True).start()
        self.fetch_orders()
        self.wait_for_roster()
        self.mode = self.mode_running = "lockstep" if self.lockstep else "realtime"
        log.info("started in %s with roster %s", self.mode, sorted(self.swarm.view.live))
        done = False
        if not self.lockstep:
            done = self._start_realtime()
        self.plant.reset_silence()
        while not done and not self.stop_flag.is_set():
            got = self.plant.receive(0.2)
            self.swarm.drain(block=False)  # also while holding: the newest states stay at hand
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
                self.plant.reset_silence()  # silence counts from the end of our own work
                continue
            self.plant.probe_if_silent(now)
            why = self.plant.lost_reason(now)
            if self.swarm.token is not None and why is not None:
                # The plant is gone. Hold, leave the roster so the swarm stops waiting for this
                # vessel, and keep answering status (and, in real time, wait for a restart).
                log.error("plant lost (%s): leaving the roster and holding", why)
                self.send_telemetry()
                self.mode = "plant lost"
                self.counters.plant_lost += 1
                self.swarm.leave()
        self.send_telemetry()  # stopped before the end (SIGTERM, the run's end): what is left
        if self.mode != "plant lost":
            self.mode = "finished"
        # Off real-time priority first: building the report takes ~10 ms of CPU (measured), and at
        # SCHED_FIFO two agents doing it held the others' last tick off both cores for as long.
        end_rt_priority()
        return self.report()

    def _rejoin(self) -> None:
        """Real time: the plant is back (restarted): declare liveliness again and carry on."""
        log.warning("plant back: rejoining the roster")
        self.swarm.join()
        self.mode = self.mode_running

    def _start_realtime(self) -> bool:
        """Real time: answer the plant's held t = 0 state at the fleet's common start instant, so
        every plant starts its clock within about a millisecond of the others."""
        deadline = time.monotonic() + self.start_timeout_s
        held: pm.StateReport | None = None
        while not self.stop_flag.is_set():
            start_at = self.latch.start_at()
            now_wall = time.time()
            if start_at is not None and held is not None and now_wall >= start_at:
                return self.on_plant_state(held)
            if time.monotonic() > deadline:
                raise StartupError("real time: no common start time (or no plant state) from the ground station")
            # Until the start instant, or (past it) until the plant's first state: never a busy wait.
            wait = 0.05 if start_at is None or now_wall >= start_at else min(0.05, start_at - now_wall)
            got = self.plant.receive(wait)
            if got is not None:
                held = got
        return True

    def report(self) -> dict[str, Any]:
        jitter = self.jitter.summary()
        return {
            "role": "vessel-agent",
            "vessel_id": self.vessel_id,
            "mode": "lockstep" if self.lockstep else "realtime",
            "last_tick": self.last_tick,
            "lost_vessels": list(self.swarm.view.lost),
            "period_jitter": jitter,
            "cpu_s": cpu_seconds(),
            "max_rss_kib": peak_rss_kib(),
            "counters": dataclasses.asdict(self.counters),
            "signing": pm.signing_counters(self.plant.mav) if self.key is not None else None,
        }

    def close(self) -> None:
        self.swarm.close()  # the waker, the swarm channel, the token
        for d in reversed(self._decl):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass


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
    hub: str | None = None,
    seed: int | None = None,
    swarm_faults: LinkFaults | None = None,
    transport_floor: bool = False,
) -> dict[str, Any]:
    from model.scenario import load_scenario

    watch = OrphanWatch(f"vessel-agent[{vessel_id}]")  # a supervisor that dies during start-up takes us along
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
                cfg=cfg,
                vessel_id=vessel_id,
                fleet=fleet,
                session=session,
                sock=sock,
                lockstep=lockstep,
                duration_s=duration,
                wait_bound_s=wait_bound_s,
                start_timeout_s=start_timeout_s,
                key=key,
                fleet_key=fleet_key,
                state_exchange=state_exchange,
                hub=zenoh_keys.hub_name(scn.vessel_ids) if hub is None else hub,  # checked by SwarmExchange
                swarm_link=SwarmLink(swarm_faults, scn.seed if seed is None else seed) if swarm_faults is not None else None,
                transport_floor=transport_floor,
                seed=scn.seed if seed is None else seed,
            )
            agent.on_started = watch.started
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
