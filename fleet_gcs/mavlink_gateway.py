"""`usv-mavlink-gateway`: the fleet as MAVLink vehicles for standard ground stations (issue 16).

Run as ``python -m fleet_gcs.mavlink_gateway SCENARIO …`` (``fleet-gcs up`` starts one, in real
time by default towards ``udpout:127.0.0.1:14550``, QGroundControl's port, and towards
``udpout:127.0.0.1:14540 + i`` for vessel i (0-based), MAVSDK's ports, as PX4 multi-vehicle SITL).

One process for the whole fleet, as mavlink-router is for several PX4 instances: every vessel is
its own MAVLink system (system id = vessel id, component 1) on every endpoint, all from one socket
per endpoint, so a ground station that answers "the last address it heard from" (MAVProxy,
pymavlink's udpin) reaches every vessel. It is a Zenoh client of the fleet like the ground-station
CLI: it reads the vessels' states and the orders, and it carries out what a ground station asks by
sending the CLI's own commands (`protocols.commands`) to the supervisor, which validates them as
it does the CLI's; the reply decides the COMMAND_ACK / MISSION_ACK, and a refusal is also said in a
STATUSTEXT. The mapping is in `protocols/mavlink_gcs.py` and `protocols/README.md`.

Commands to any vessel are commands to the swarm: its orders are one. Modes: HOLD (the CLI's
``hold``), GUIDED (a goto: DO_REPOSITION, SET_POSITION_TARGET_GLOBAL_INT or _LOCAL_NED; entering it holds
station until a target comes), AUTO (the mission: uploaded with the MISSION protocol, item 0 the
home as in ArduPilot, NAV_WAYPOINT items, sent as the CLI's ``waypoints`` when AUTO starts or, in
AUTO, when uploaded). Parameters: ``SWM_SIGMA_D`` (σ_d, settable) and read-only facts.

It stops on SIGTERM or SIGINT, at the end of a run of fixed duration, or once orphaned and idle.
On exit it prints one line ``REPORT {json}`` (frames out and in per endpoint, commands by result,
malformed and foreign datagrams, signing counters).
"""

from __future__ import annotations

import argparse
import dataclasses
import collections
import math
import select
import socket
import sys
import threading
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from protocols import commands as PC
from protocols import mavlink as pm
from protocols import mavlink_gcs as G
from protocols import payloads
from protocols import zenoh_keys as K
from protocols.child import EXIT_BAD_INPUT, EXIT_OK, EXIT_STARTUP, OrphanWatch, add_mode_flags, finish, stop_on_signals, write_port_file
from protocols.feasibility import InfeasibleOrder, check_orders
from protocols.geodetic import GeodeticError, from_wgs84, to_wgs84
from protocols.orders import OrderError, Orders
from protocols.scenario import Scenario, ScenarioError, load_scenario
from protocols.vessel import earth_velocity

PROG = "usv-mavlink-gateway"
mav2 = G.mavlink2
LOST_S = 3.0  # a vessel without a state this long is not reported (its heartbeat stops)
PEER_EXPIRY_S = 30.0  # a udpin ground station silent this long is forgotten (a TCP one: when it disconnects)
MAX_PEERS = 16
COMMAND_TIMEOUT_S = 15.0
MISSION_RETRY_S = 1.0
MISSION_RETRIES = 5
PARAMS_RO = ("SWM_N", "SWM_V_MAX", "SWM_R_R", "SYSID_THISMAV")
MISSION_TYPE = mav2.MAV_MISSION_TYPE_MISSION
UNSUPPORTED_REPEAT_S = 5.0
IN_PROGRESS_AFTER_S = 0.25  # a verdict slower than this is announced as MAV_RESULT_IN_PROGRESS ...
IN_PROGRESS_EVERY_S = 1.0  # ... and again this often until it comes
MAX_QUEUED_JOBS = 32  # commands waiting for the supervisor; one more is TEMPORARILY_REJECTED


@dataclasses.dataclass(slots=True)
class Job:
    """One command waiting for the worker. ``kind``: "target" (a goto: a newer one replaces it),
    "urgent" (a mode change: it goes before every target, and drops the waiting ones) or "other";
    ``cancel(why)`` answers it without running it (None: nothing to answer)."""

    run: Callable[[], None]
    kind: str = "other"
    cancel: Callable[[str], None] | None = None


class JobQueue:
    """The gateway's commands for the supervisor, bounded, with the operator first (issue 28: 5000
    gotos in 5 s once queued without end, and a HOLD waited behind them for minutes).

    * A new target replaces every target still waiting (each is answered by its ``cancel``).
    * An urgent job (HOLD, GUIDED, AUTO) drops every waiting target and goes before the rest.
    * Beyond ``limit`` waiting jobs, :meth:`put` refuses (the caller answers TEMPORARILY_REJECTED);
      urgent jobs are always taken.
    * ``None`` (the end) is taken last, whatever waits."""

    def __init__(self, limit: int = MAX_QUEUED_JOBS) -> None:
        self.limit = limit
        self.items: collections.deque[Job] = collections.deque()
        self.cv = threading.Condition()
        self.closed = False

    def put(self, job: Job | Callable[[], None] | None) -> bool:
        dropped: list[Job] = []
        with self.cv:
            if job is None:
                self.closed = True
                self.cv.notify_all()
                return True
            if not isinstance(job, Job):
                job = Job(job)
            if job.kind in ("target", "urgent"):
                dropped = [j for j in self.items if j.kind == "target"]
                self.items = collections.deque(j for j in self.items if j.kind != "target")
            full = job.kind != "urgent" and len(self.items) >= self.limit
            if full:
                pass  # refused below, after the targets it replaced are answered
            elif job.kind == "urgent":
                n = sum(1 for j in self.items if j.kind == "urgent")  # after the urgent ones already waiting
                self.items.insert(n, job)
            else:
                self.items.append(job)
            self.cv.notify()
        why = "overtaken by a mode change" if job.kind == "urgent" else "superseded by a newer target"
        for j in dropped:  # every job taken out is answered, whether or not the new one is taken
            if j.cancel is not None:
                j.cancel(why)
        return not full

    def drop_targets(self, why: str) -> int:
        """Answer and drop every waiting target (someone else's later order overrides them)."""
        with self.cv:
            dropped = [j for j in self.items if j.kind == "target"]
            self.items = collections.deque(j for j in self.items if j.kind != "target")
        for j in dropped:
            if j.cancel is not None:
                j.cancel(why)
        return len(dropped)

    def get(self) -> Job | None:
        with self.cv:
            while not self.items and not self.closed:
                self.cv.wait()
            return self.items.popleft() if self.items else None

    def __len__(self) -> int:
        with self.cv:
            return len(self.items)

    def qsize(self) -> int:
        return len(self)

    def empty(self) -> bool:
        return len(self) == 0

    def get_nowait(self) -> Job:
        with self.cv:
            if not self.items:
                raise IndexError("no job waits")
            return self.items.popleft()


class Tlog:
    """A tlog as a ground station writes it (MAVProxy's format): each frame sent or received,
    after a big-endian uint64 time [µs]: wall time in real time, the run's epoch + sim time in
    lockstep. Foreign datagrams go to a file of their own."""

    def __init__(self, path: Path | None) -> None:
        self.fh = open(path, "ab") if path else None
        self.foreign = open(path.with_suffix(".foreign.tlog"), "ab") if path else None

    def write(self, data: bytes, stamp_s: float, *, foreign: bool = False) -> None:
        fh = self.foreign if foreign else self.fh
        if fh is not None:
            fh.write(pm.tlog_record(data, stamp_s))

    def close(self) -> None:
        for fh in (self.fh, self.foreign):
            if fh is not None:
                fh.close()


@dataclass
class Peer:
    addr: Any
    seen: float
    conn: socket.socket | None = None  # tcpin
    parser: Any = None  # tcpin: a stream parser of its own


@dataclass
class Link:
    """One endpoint: its socket(s), ground stations, per-vessel encoders and stream rates."""

    index: int
    endpoint: G.Endpoint
    vessels: frozenset[int] | None  # None: every vessel
    key: bytes | None
    commands: bool = True  # False: a report-only endpoint (an unsigned per-vessel port of a signed fleet)
    sock: socket.socket | None = None
    peers: dict[Any, Peer] = field(default_factory=dict)
    encoders: dict[int, Any] = field(default_factory=dict)
    decoder: Any = None
    intervals: dict[tuple[int, str], float] = field(default_factory=dict)  # (vessel, stream) → s (≤ 0: off)
    due: dict[tuple[int, str], float] = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)
    signing_gone: Counter = field(default_factory=Counter)  # the signing counters of closed TCP connections

    def open(self) -> None:
        ep = self.endpoint
        self.decoder = pm.new_link(255, 0, key=self.key, link_id=self.index)
        if ep.kind == "tcpin":
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((ep.host, ep.port))
            self.sock.listen(MAX_PEERS)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if ep.kind == "udpin":
                self.sock.bind((ep.host, ep.port))
            else:
                addr = (socket.gethostbyname(ep.host), ep.port)
                self.peers[addr] = Peer(addr, time.monotonic())
        self.sock.setblocking(False)

    def carries(self, vid: int) -> bool:
        return self.vessels is None or vid in self.vessels

    def encoder(self, vid: int) -> Any:
        if vid not in self.encoders:
            self.encoders[vid] = pm.new_link(vid, G.COMPONENT, key=self.key, link_id=self.index)
        return self.encoders[vid]

    def send(self, frames: list[bytes]) -> None:
        now = time.monotonic()
        for peer in list(self.peers.values()):
            # A silent udpin station is forgotten; a TCP one stays while its connection does (a
            # listen-only station, a logger or a plotter, sends nothing: issue 28).
            if self.endpoint.kind == "udpin" and now - peer.seen > PEER_EXPIRY_S:
                self.drop(peer)
                continue
            for data in frames:
                try:
                    if peer.conn is not None:
                        peer.conn.sendall(data)
                    else:
                        self.sock.sendto(data, peer.addr)  # type: ignore[union-attr]
                    self.counts["frames_out"] += 1
                except BlockingIOError:
                    self.counts["send_dropped"] += 1
                except OSError:
                    self.counts["send_errors"] += 1  # nobody listening (ICMP refused): normal for udpout
                    if peer.conn is not None:
                        self.drop(peer)
                        break

    def drop(self, peer: Peer) -> None:
        self.peers.pop(peer.addr, None)
        if peer.conn is not None:
            peer.conn.close()
        if peer.parser is not None and self.key is not None:
            self.signing_gone.update(pm.signing_counters(peer.parser))

    def signing(self) -> dict[str, int] | None:
        """The signing counters of this endpoint: its datagram parser's and every TCP connection's (gone ones too)."""
        if self.key is None:
            return None
        total = Counter(pm.signing_counters(self.decoder)) + self.signing_gone
        for peer in self.peers.values():
            if peer.parser is not None:
                total.update(pm.signing_counters(peer.parser))
        return {k: total.get(k, 0) for k in ("goodsig", "badsig", "unsigned_accepted", "refused")}

    def close(self) -> None:
        for peer in list(self.peers.values()):
            if peer.conn is not None:
                peer.conn.close()
        if self.sock is not None:
            self.sock.close()


@dataclass(eq=False)
class PendingAck:
    """A command whose COMMAND_ACK waits for the supervisor's verdict."""

    link: Link
    vid: int
    command: int
    source: tuple[int, int]
    due: float  # when the next IN_PROGRESS is sent [monotonic]


@dataclass
class Transfer:
    """A mission upload in progress from one ground station to one vessel."""

    link: Link
    peer: Any
    source: tuple[int, int]
    vessel: int
    count: int
    items: list[G.MissionItem | None]
    next_seq: int = 0
    asked: float = 0.0
    tries: int = 0
    as_int: bool = True


class Gateway:
    def __init__(
        self, scn: Scenario, fleet: str, key: bytes | None, links: list[Link], *, lockstep: bool, epoch: float, tlog: Tlog
    ) -> None:
        self.scn, self.fleet, self.key, self.links = scn, fleet, key, links
        self.lockstep, self.epoch, self.tlog = lockstep, epoch, tlog
        self.origin = scn.geodetic
        self.dt = scn.timing.control_period_s
        self.lock = threading.RLock()  # the Zenoh callbacks', the worker's and the loop's shared state
        self.states: dict[int, tuple[int, int, Any, float]] = {}  # id → (tick, time_usec, state, received [monotonic])
        self.orders: payloads.OrdersMsg | None = None
        self.holding = False
        self.our_seq = -1  # the orders seq our last command produced (its mode is the one we set)
        self.mode = "AUTO"
        self.mission: list[G.MissionItem] = []  # without item 0 (home)
        self.mission_seq = -1  # the orders seq that runs the stored mission (-1: none)
        self.mission_start = 1  # the mission item the running mission started from
        self.resume_from = 1  # where AUTO starts the stored mission (after HOLD: the item it left)
        self.transfers: dict[tuple[int, Any, int], Transfer] = {}
        self.unsupported_said: dict[tuple[int, int, str], float] = {}  # (link, vessel, message) → when last said
        self.pending_acks: list[PendingAck] = []
        # The last job queued when it is a streamed target not yet run: a newer target replaces it.
        self.streamed_slot: list[tuple[Link, int, PC.Command]] | None = None
        self.homes = {v.id: to_wgs84(self.origin, float(v.state[0]), float(v.state[1])) for v in scn.vessels}
        self.jobs = JobQueue()
        self.session: Any = None
        self.counts: Counter = Counter()
        self.moved = time.monotonic()
        self.newest_usec = 0  # the newest state's sim time [µs]: the fleet's clock (every tlog record reads it)
        self._mission_from_orders(scn.orders)

    # ------------------------------------------------------------------ the fleet (Zenoh side)

    def on_state(self, sample: Any) -> None:
        try:
            msg = payloads.decode_sealed_state(self.key, str(sample.key_expr), bytes(sample.payload))
        except payloads.PayloadError:
            self.counts["malformed_states"] += 1
            return
        with self.lock:
            old = self.states.get(msg.vessel_id)
            if old is None or msg.tick > old[0]:
                self.states[msg.vessel_id] = (msg.tick, msg.time_usec, msg.state, time.monotonic())
                self.moved = time.monotonic()
                self.newest_usec = max(self.newest_usec, msg.time_usec)

    def on_orders(self, data: bytes) -> None:
        try:
            msg = payloads.decode_orders(payloads.unseal(self.key, data))
        except payloads.PayloadError:
            self.counts["malformed_orders"] += 1
            return
        with self.lock:
            if self.orders is not None and msg.seq <= self.orders.seq:
                return
            first = self.orders is None
            self.orders = msg
            if first:
                self.mission_seq = msg.seq  # the scenario's mission (or the one in force when we joined)
                self._mission_from_orders(msg.orders)
            # Someone else's orders, or the ones in force when this link (re)started: a fleet on
            # hold is in HOLD, whatever the orders look like (a restarted link once said GUIDED).
            foreign = msg.seq != self.our_seq
            if msg.seq != self.our_seq:
                self.mode = self._mode_of(msg.orders)
        if foreign:
            # Someone else (the CLI, another station) changed the orders: a goto queued before
            # them never overrides them.
            n = self.jobs.drop_targets("overridden by a later order from another station")
            self.counts["targets_overridden"] += n
            self.jobs.put(self._refresh_holding)

    def _mode_of(self, orders: Orders) -> str:
        return "AUTO" if orders.kind == "track" or len(orders.points) > 1 else "GUIDED"

    def _refresh_holding(self) -> None:
        reply = self._ask(PC.Status())
        with self.lock:
            seq = self.orders.seq if self.orders is not None else None
            # Still someone else's orders (ours, which arrive before their reply, set their own mode).
            if reply and reply.get("ok") and reply.get("holding") and reply.get("orders_seq") == seq and seq != self.our_seq:
                self.mode = "HOLD"

    def _mission_from_orders(self, orders: Orders) -> None:
        self.mission = [self._item(i + 1, x, y) for i, (x, y) in enumerate(orders.points)]

    def _item(self, seq: int, x: float, y: float, hold: float = 0.0) -> G.MissionItem:
        lat, lon, _ = to_wgs84(self.origin, x, y)
        return G.MissionItem(seq, mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav2.MAV_CMD_NAV_WAYPOINT, (hold, 0.0, 0.0, 0.0), lat, lon, 0.0)

    def sim_time(self) -> float:
        return self.newest_usec * 1e-6

    def stamp(self) -> float:
        return self.epoch + self.sim_time() if self.lockstep else time.time()

    # ------------------------------------------------------------------ what the links report

    def view(self, vid: int, swarm: dict[str, float] | None = None) -> G.VesselView | None:
        """Vessel ``vid`` as the link reports it (``swarm``: the swarm's values, if already computed this round)."""
        with self.lock:
            st = self.states.get(vid)
            if st is None or time.monotonic() - st[3] > LOST_S:
                return None
            tick, tus, s, _ = st
            x, y, psi, u, v, r = (float(c) for c in s)
            lat, lon, alt = to_wgs84(self.origin, x, y)
            vn, ve = earth_velocity(u, v, math.cos(psi), math.sin(psi))
            return G.VesselView(vid, tus // 1000, lat, lon, alt, x, y, vn, ve, psi, r, u, self.mode, self.homes.get(vid, (lat, lon, alt)),
                                (self.origin.lat, self.origin.lon, self.origin.alt), self._mission_current(tus * 1e-6),
                                len(self.mission) + 1, self._swarm(tus * 1e-6) if swarm is None else swarm)  # fmt: skip

    def _mission_current(self, t: float) -> int:
        if self.orders is None or self.orders.seq != self.mission_seq or self.orders.orders.kind != "waypoints":
            return 0
        started = sum(1 for tk in self.orders.orders.times if tk <= t)
        return self.mission_start + max(0, started - 1)

    def _swarm(self, t: float) -> dict[str, float]:
        now = time.monotonic()
        live = [s[2] for s in self.states.values() if now - s[3] <= LOST_S]
        out: dict[str, float] = {"SWM_N": float(len(live))}
        if live:
            cx = sum(float(s[0]) for s in live) / len(live)
            cy = sum(float(s[1]) for s in live) / len(live)
            out |= {
                "SWM_CX": cx,
                "SWM_CY": cy,
                "SWM_SIGMA": sum((float(s[0]) - cx) ** 2 + (float(s[1]) - cy) ** 2 for s in live) / len(live),
            }
        if self.orders is not None:
            out |= {"SWM_SIG_D": self.orders.orders.sigma_d(t), "SWM_SEQ": float(self.orders.seq)}
        return out

    def emit_streams(self) -> None:
        wall = time.monotonic()
        swarm: dict[str, float] | None = None  # once a round, not once a vessel: it sums over the fleet
        for vid in self.scn.vessel_ids:
            with self.lock:
                st = self.states.get(vid)
            if st is None or wall - st[3] > LOST_S:
                continue
            t = st[1] * 1e-6
            view: G.VesselView | None = None
            for link in self.links:
                if not link.carries(vid) or not link.peers:
                    continue
                for name, rate in G.STREAMS.items():
                    interval = link.intervals.get((vid, name), 1.0 / rate)
                    now = wall if name == "HEARTBEAT" else t  # presence on the wall clock, data on sim time
                    due = link.due.get((vid, name), -math.inf)
                    if interval <= 0 or now + 1e-9 < due:
                        continue
                    link.due[(vid, name)] = now + interval if now - due > interval else due + interval
                    if view is None:
                        with self.lock:
                            swarm = self._swarm(t) if swarm is None else swarm
                        view = self.view(vid, swarm)
                    if view is not None:
                        self.send(link, vid, G.stream(link.encoder(vid), name, view))

    def send(self, link: Link, vid: int, frames: list[bytes]) -> None:
        with self.lock:
            link.send(frames)
            if link.index == 0:
                stamp = self.stamp()
                for data in frames:
                    self.tlog.write(data, stamp)

    def say(self, link: Link, vid: int, text: str, severity: int = mav2.MAV_SEVERITY_WARNING) -> None:
        self.counts["statustext"] += 1
        self.send(link, vid, G.statustext(link.encoder(vid), text, severity=severity))

    # ------------------------------------------------------------------ what the links receive

    def receive(self, link: Link, data: bytes, addr: Any, peer: Peer | None = None) -> None:
        if link.endpoint.kind == "udpout" and addr not in link.peers:
            link.counts["foreign_datagrams"] += 1
            self.tlog.write(data, self.stamp(), foreign=True)
            return
        if peer is not None and peer.parser is not None:
            msgs = list(peer.parser.parse_buffer(data) or [])
        else:
            msgs, leftover = pm.parse_datagram(link.decoder, data)
            link.counts["truncated"] += int(leftover > 0)
        good = False
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                link.counts["malformed"] += 1
                continue
            good = True
            link.counts["frames_in"] += 1
            self.tlog.write(msg.get_msgbuf(), self.stamp())
            try:
                req = G.decode_request(msg)
            except pm.MavlinkPayloadError as exc:
                link.counts["refused"] += 1
                self._refuse_malformed(link, msg, str(exc))
                continue
            if req is not None:
                self.handle(link, addr, req)
        if good and link.endpoint.kind == "udpin":
            if addr in link.peers:
                link.peers[addr].seen = time.monotonic()
            elif len(link.peers) < MAX_PEERS:
                link.peers[addr] = Peer(addr, time.monotonic())
        elif good and peer is not None:
            peer.seen = time.monotonic()

    def _refuse_malformed(self, link: Link, msg: Any, why: str) -> None:
        target = int(getattr(msg, "target_system", 0))
        vid = target if target in self.scn.vessel_ids else self.scn.vessel_ids[0]
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() in ("COMMAND_LONG", "COMMAND_INT"):
            self.send(link, vid, [G.command_ack(link.encoder(vid), int(msg.command), mav2.MAV_RESULT_DENIED, src)])
        elif msg.get_type().startswith("MISSION_ITEM"):
            self.send(link, vid, [G.mission_ack(link.encoder(vid), mav2.MAV_MISSION_INVALID, src)])
        elif msg.get_type() == "PARAM_SET":
            # A refused PARAM_SET (a NaN or infinite value) is answered as every other refusal is:
            # with the value in force, so that the station stops retrying.
            raw = getattr(msg, "param_id", b"")
            name = (raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)).split("\x00")[0]
            table = self.params(vid)
            names = [n for n, _ in table]
            if name in names:
                i = names.index(name)
                self.send(link, vid, [G.param_value(link.encoder(vid), name, table[i][1], len(table), i)])
        self.say(link, vid, why)

    def _target(self, link: Link, req: G.Request) -> int | None:
        """The vessel that answers ``req`` on ``link``: a broadcast is answered once, by the first
        vessel the link carries."""
        if req.target == 0:
            return next((v for v in self.scn.vessel_ids if link.carries(v)), None)
        if req.target in self.scn.vessel_ids and req.target_component in (0, G.COMPONENT) and link.carries(req.target):
            return req.target
        return None

    def handle(self, link: Link, addr: Any, req: G.Request) -> None:
        """Answer one decoded request. No input may stop the link: a handler that fails all the
        same (a bug) is counted, answered with MAV_RESULT_FAILED (a command) or a STATUSTEXT, and
        logged, and the link goes on."""
        try:
            self._handle(link, addr, req)
        except Exception as exc:  # noqa: BLE001 - the link outlives any one message
            self.counts["handler_errors"] += 1
            print(f"{PROG}: {req.kind} from {req.source} failed:\n{traceback.format_exc()}", file=sys.stderr, flush=True)
            vid = self._target(link, req) or self.scn.vessel_ids[0]
            if req.kind in ("COMMAND_LONG", "COMMAND_INT"):
                self._ack_now(link, vid, int(req.fields.get("command", 0)), req.source, mav2.MAV_RESULT_FAILED)
            self.say(link, vid, f"{req.kind} failed: {type(exc).__name__}: {exc}")

    def _handle(self, link: Link, addr: Any, req: G.Request) -> None:
        self.counts[f"in_{req.kind}"] += 1
        if req.kind in ("HEARTBEAT", "REQUEST_DATA_STREAM"):
            return
        vid = self._target(link, req)
        if vid is None:
            self.counts["not_ours"] += 1
            return
        k = req.kind
        if not link.commands and not _reads_only(req):
            link.counts["refused_unsigned"] += 1
            if k in ("COMMAND_LONG", "COMMAND_INT"):
                self._ack_now(link, vid, req.fields["command"], req.source, mav2.MAV_RESULT_DENIED)
            elif k in ("MISSION_COUNT", "MISSION_CLEAR_ALL"):
                self.send(link, vid, [G.mission_ack(link.encoder(vid), mav2.MAV_MISSION_DENIED, req.source)])
            self.say_limited(link, vid, k, f"{k} refused: this unsigned port only reports; command on the signed link")
            return
        if k in ("COMMAND_LONG", "COMMAND_INT"):
            self.command(link, vid, req)
        elif k == "SET_MODE":
            self.set_mode(link, vid, req.source, mav2.MAV_CMD_DO_SET_MODE, req.fields["custom_mode"], ack_as=11)
        elif k == "SET_POSITION_TARGET_GLOBAL_INT":
            self.goto(link, vid, req.source, None, req.fields["lat"], req.fields["lon"])
        elif k == "SET_POSITION_TARGET_LOCAL_NED":
            self.goto_local(link, vid, req.fields)
        elif k == "TIMESYNC":
            if req.fields["tc1"] == 0:  # a request (a reply to one of ours would carry tc1; we send none)
                # Our clock is the one of time_boot_ms (sim time), as an autopilot answers with its
                # boot time; never 0, which would read as a request.
                self.send(link, vid, [G.timesync(link.encoder(vid), max(1, self.newest_usec * 1000), req.fields["ts1"])])
        elif k in G.NOT_SUPPORTED:
            if k == "MISSION_WRITE_PARTIAL_LIST":  # the mission protocol's own answer, besides the words
                self.send(link, vid, [G.mission_ack(link.encoder(vid), mav2.MAV_MISSION_UNSUPPORTED, req.source)])
            self.say_unsupported(link, vid, k, req.fields["why"])
        elif k.startswith("MISSION_"):
            self.mission_message(link, addr, vid, req)
        elif k.startswith("PARAM_"):
            self.param_message(link, vid, req)
        elif k == "FILE_TRANSFER_PROTOCOL":
            self.send(link, vid, [G.ftp_reply(link.encoder(vid), req)])

    # ------------------------------------------------------------------ commands

    def _ask(self, cmd: PC.Command) -> dict[str, Any] | None:
        from .commands import ask

        try:
            return ask(self.session, self.fleet, PC.encode_command(cmd), COMMAND_TIMEOUT_S, self.key)
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own ZError (a session closing under us at the end of a run)
            return {"ok": False, "error": f"the ground station could not be reached: {exc}"}

    def _apply(
        self,
        link: Link,
        vid: int,
        cmd: PC.Command,
        done: Callable[..., None],
        mode: str | None = None,
        *,
        kind: str = "other",
    ) -> None:
        """Send ``cmd`` to the supervisor from the worker; ``done(ok, why)`` with its verdict.
        ``kind``: see :class:`Job` (a target that waits may be answered TEMPORARILY_REJECTED,
        through ``done(False, why, result)``, without being sent)."""

        def refuse(why: str) -> None:  # answered without being sent: TEMPORARILY_REJECTED where it is a COMMAND_ACK
            if getattr(done, "takes_result", False):
                done(False, why, mav2.MAV_RESULT_TEMPORARILY_REJECTED)
            else:
                done(False, why)

        def cancel(why: str) -> None:
            self.counts["targets_superseded"] += 1
            refuse(why)

        with self.lock:
            self.streamed_slot = None  # a streamed target after this one must not be taken before it
        job = Job(lambda: self._run(link, vid, cmd, done, mode), kind, cancel)
        if not self.jobs.put(job):
            self.counts["jobs_refused_full"] += 1
            self.say_limited(link, vid, "queue", f"{cmd.NAME}: {MAX_QUEUED_JOBS} commands wait already; try again")
            refuse("queue full")

    def _apply_streamed(self, link: Link, vid: int, cmd: PC.Command) -> None:
        """A target from a message with no ACK (SET_POSITION_TARGET_*, which MAVROS and companion
        computers stream at 10-50 Hz): only the newest one not yet sent waits, so the queue of
        supervisor commands cannot grow without end."""
        with self.lock:
            slot = self.streamed_slot  # the last job queued, if it is a streamed target not yet run
            if slot is not None:
                slot[0] = (link, vid, cmd)
                self.counts["targets_coalesced"] += 1
                return
            slot = self.streamed_slot = [(link, vid, cmd)]

            def job() -> None:
                with self.lock:
                    if self.streamed_slot is slot:
                        self.streamed_slot = None
                    ln, v, c = slot[0]
                self._run(ln, v, c, lambda ok, why: None, "GUIDED")

            def cancel(_why: str) -> None:
                with self.lock:
                    if self.streamed_slot is slot:
                        self.streamed_slot = None
                self.counts["targets_superseded"] += 1

            if not self.jobs.put(Job(job, "target", cancel)):
                self.streamed_slot = None
                self.counts["jobs_refused_full"] += 1

    def _run(self, link: Link, vid: int, cmd: PC.Command, done: Callable[[bool, str], None], mode: str | None) -> None:
        """In the worker: ``cmd`` to the supervisor, then ``done(ok, why)`` with its verdict."""
        ok, why = False, "the gateway failed to carry it out"
        try:
            reply = self._ask(cmd)
            ok = bool(reply and reply.get("ok"))
            why = "no answer from the fleet's supervisor" if reply is None else str(reply.get("error") or "")
            if reply and not ok and not why:
                why = f"not every vessel acknowledged (missing {reply.get('missing')}, rejected {reply.get('rejected')})"
            with self.lock:
                if ok and reply is not None and "seq" in reply:
                    self.our_seq = int(reply["seq"])
                    if mode is not None:
                        self.mode = mode
            self.counts["commands_ok" if ok else "commands_refused"] += 1
            if not ok:  # the supervisor's words often name the command already: not twice
                self.say(link, vid, (why if why.startswith(f"{cmd.NAME}:") else f"{cmd.NAME}: {why}")[:200])
        finally:
            done(ok, why)  # whatever happened above: a pending ACK must end (IN_PROGRESS would go on for ever)

    def _ack(self, link: Link, vid: int, command: int, source: tuple[int, int]) -> Callable[[bool, str], None]:
        """The final COMMAND_ACK of a command the supervisor decides, as ``done(ok, why)``. Until it
        comes, the station hears MAV_RESULT_IN_PROGRESS (`progress_acks`), so a client with a short
        command timeout (MAVSDK's is 0.5 s) waits for the verdict instead of giving up."""
        pending = PendingAck(link, vid, command, source, time.monotonic() + IN_PROGRESS_AFTER_S)
        with self.lock:
            self.pending_acks.append(pending)

        def done(ok: bool, _why: str, result: int | None = None) -> None:
            if result is None:
                result = mav2.MAV_RESULT_ACCEPTED if ok else mav2.MAV_RESULT_DENIED
            with self.lock:
                if pending in self.pending_acks:
                    self.pending_acks.remove(pending)
                self.counts[_result_name(result)] += 1
                self.send(link, vid, [G.command_ack(link.encoder(vid), command, result, source)])

        done.takes_result = True  # type: ignore[attr-defined]
        return done

    def progress_acks(self) -> None:
        """MAV_RESULT_IN_PROGRESS for every command still waiting for the supervisor: first
        IN_PROGRESS_AFTER_S after it came (a quick verdict is one ACK, as ArduPilot sends), then
        every IN_PROGRESS_EVERY_S (MAVSDK waits 3 s after each one)."""
        now = time.monotonic()
        with self.lock:  # held through the send: the verdict (done(), the worker) cannot slip in before it
            for p in [p for p in self.pending_acks if p.due <= now]:
                p.due = now + IN_PROGRESS_EVERY_S
                self.counts["ack_IN_PROGRESS"] += 1
                self.send(p.link, p.vid, [G.command_ack(p.link.encoder(p.vid), p.command, mav2.MAV_RESULT_IN_PROGRESS, p.source, 255)])

    def _ack_now(self, link: Link, vid: int, command: int, source: tuple[int, int], result: int, why: str = "") -> None:
        self.counts[_result_name(result)] += 1
        self.send(link, vid, [G.command_ack(link.encoder(vid), command, result, source)])
        if why:
            self.say(link, vid, why)

    def command(self, link: Link, vid: int, req: G.Request) -> None:
        cmd, p, src = req.fields["command"], req.fields["params"], req.source
        if cmd == mav2.MAV_CMD_DO_SET_MODE:
            self.set_mode(link, vid, src, cmd, p[1])
        elif cmd == mav2.MAV_CMD_DO_REPOSITION:
            frame = req.fields.get("frame")
            if req.kind == "COMMAND_INT" and frame not in G.GLOBAL_FRAMES:
                # COMMAND_INT's frame says what x and y are: a local NED point (metres · 1e4) of the
                # scenario's frame, or nothing the swarm can take.
                if frame == mav2.MAV_FRAME_LOCAL_NED:
                    self.goto_xy(link, vid, src, cmd, req.fields["x_m"], req.fields["y_m"])
                else:
                    self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_DENIED,
                                  f"DO_REPOSITION: frame {frame} is not supported: a global frame or LOCAL_NED (1)")  # fmt: skip
                return
            lat, lon = (req.fields["lat"], req.fields["lon"]) if req.kind == "COMMAND_INT" else (p[4], p[5])
            if not (math.isfinite(lat) and math.isfinite(lon)) or not (-90 <= lat <= 90 and -180 <= lon <= 180):
                self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_DENIED, f"DO_REPOSITION: no valid latitude/longitude ({lat}, {lon})")
                return
            self.goto(link, vid, src, cmd, lat, lon)
        elif cmd in (mav2.MAV_CMD_REQUEST_MESSAGE, mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION if cmd == mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else p[0]
            name = G.MSG_NAMES.get(int(mid)) if math.isfinite(mid) else None
            v = self.view(vid)
            if name is None or v is None:
                why = f"message {mid:g} cannot be sent" if v is not None else f"vessel {vid} has no state"
                self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_DENIED, f"REQUEST_MESSAGE: {why}")
                return
            self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_ACCEPTED)
            self.send(link, vid, G.stream(link.encoder(vid), name, v))
        elif cmd == mav2.MAV_CMD_GET_HOME_POSITION:
            v = self.view(vid)
            if v is None:
                self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_DENIED, f"GET_HOME_POSITION: vessel {vid} has no state")
                return
            self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_ACCEPTED)
            self.send(link, vid, G.stream(link.encoder(vid), "HOME_POSITION", v))
        elif cmd == mav2.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = G.MSG_NAMES.get(int(p[0])) if math.isfinite(p[0]) else None
            if name not in G.STREAMS or not math.isfinite(p[1]):
                self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_DENIED, f"SET_MESSAGE_INTERVAL: message {p[0]:g} is not streamed")
                return
            interval = 1.0 / G.STREAMS[name] if p[1] == 0 else (-1.0 if p[1] < 0 else max(0.01, p[1] * 1e-6))
            with self.lock:
                link.intervals[(vid, name)] = interval
            self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_ACCEPTED)
        elif cmd == mav2.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1:
                self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_ACCEPTED)
            else:
                why = "the vessels stay armed while the fleet runs: HOLD stops the swarm, `fleet-gcs down` ends the run"
                self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_DENIED, why)
        elif cmd == mav2.MAV_CMD_MISSION_START:
            self.set_mode(link, vid, src, cmd, G.MODES["AUTO"])
        elif cmd == mav2.MAV_CMD_DO_SET_MISSION_CURRENT:  # what MAVProxy's `wp set N` sends
            if not math.isfinite(p[0]) or p[0] != int(p[0]):
                self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_DENIED, f"DO_SET_MISSION_CURRENT: no item {p[0]:g}")
                return
            self.set_current(link, vid, int(p[0]), self._ack(link, vid, cmd, src))
        elif cmd == mav2.MAV_CMD_DO_PAUSE_CONTINUE:  # pause: HOLD; continue: AUTO from the item in force
            if p[0] not in (0.0, 1.0):
                self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_DENIED, f"DO_PAUSE_CONTINUE: param1 {p[0]:g} is neither 0 nor 1")
                return
            self.set_mode(link, vid, src, cmd, G.MODES["AUTO" if p[0] == 1.0 else "HOLD"])
        else:
            self._ack_now(link, vid, cmd, src, mav2.MAV_RESULT_UNSUPPORTED, f"command {cmd} is not supported")

    def set_mode(self, link: Link, vid: int, src: tuple[int, int], command: int, custom: float, ack_as: int | None = None) -> None:
        ack_cmd = command if ack_as is None else ack_as
        name = G.MODE_NAMES.get(int(custom)) if math.isfinite(custom) else None
        if name is None:
            known = {v: k for k, v in G.ROVER_MODE_NUMBERS.items()}.get(int(custom) if math.isfinite(custom) else -1, str(custom))
            self._ack_now(link, vid, ack_cmd, src, mav2.MAV_RESULT_UNSUPPORTED, f"mode {known} is not supported: HOLD, GUIDED or AUTO")
            return
        with self.lock:
            current, holding_seq = self.mode, self.orders.seq if self.orders else -1
        if name == current and (name != "AUTO" or self.mission_seq == holding_seq or not self.mission):
            self._ack_now(link, vid, ack_cmd, src, mav2.MAV_RESULT_ACCEPTED)
            return
        if name in ("HOLD", "GUIDED"):
            if current == "AUTO":  # AUTO later resumes from the item in force now, as ArduPilot does
                with self.lock:
                    self.resume_from = max(1, self._mission_current(self.sim_time()))
            self._apply(link, vid, PC.Hold(), self._ack(link, vid, ack_cmd, src), mode=name, kind="urgent")
            return
        self.start_mission(link, vid, self.resume_from, self._ack(link, vid, ack_cmd, src), urgent=True)

    def start_mission(self, link: Link, vid: int, first: int, done: Callable[..., None], *, urgent: bool = False) -> None:
        with self.lock:
            items = [it for it in self.mission if it.seq >= first]
        if not items:
            self.say(link, vid, "AUTO: no mission to run (upload one first)")
            done(False, "no mission")
            return
        try:
            cmd = self._waypoints(items)
        except (PC.CommandError, ValueError) as exc:
            self.say(link, vid, f"AUTO: {exc}")
            done(False, str(exc))
            return

        def started(ok: bool, why: str, result: int | None = None) -> None:
            if ok:
                with self.lock:
                    self.mission_seq, self.mission_start = self.our_seq, first
            done(ok, why) if result is None else done(ok, why, result)

        started.takes_result = getattr(done, "takes_result", False)  # type: ignore[attr-defined]
        self._apply(link, vid, cmd, started, mode="AUTO", kind="urgent" if urgent else "other")

    def _waypoints(self, items: list[G.MissionItem]) -> PC.Waypoints:
        pts = []
        for it in items:
            x, y, _ = from_wgs84(self.origin, it.lat, it.lon)
            pts.append((x, y))
        return PC.Waypoints(tuple(pts), tuple(max(0.0, it.params[0]) for it in items))

    def goto(self, link: Link, vid: int, src: tuple[int, int], command: int | None, lat: float, lon: float) -> None:
        try:
            x, y, _ = from_wgs84(self.origin, lat, lon)
        except GeodeticError as exc:
            if command is not None:
                self._ack_now(link, vid, command, src, mav2.MAV_RESULT_DENIED)
            self.say(link, vid, f"goto: {exc}")
            return
        self.goto_xy(link, vid, src, command, x, y)

    def goto_xy(self, link: Link, vid: int, src: tuple[int, int], command: int | None, x: float, y: float) -> None:
        """The swarm's goto to (x, y) of the local frame [m]; ``command``: what to acknowledge (None: a
        message with no ACK, where only a refusal is said, in a STATUSTEXT)."""
        try:
            cmd = PC.Goto(x, y)
        except PC.CommandError as exc:
            if command is not None:
                self._ack_now(link, vid, command, src, mav2.MAV_RESULT_DENIED)
            self.say(link, vid, f"goto: {exc}")
            return
        if command is None:
            self._apply_streamed(link, vid, cmd)
        else:
            self._apply(link, vid, cmd, self._ack(link, vid, command, src), mode="GUIDED", kind="target")

    def goto_local(self, link: Link, vid: int, f: dict[str, Any]) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: LOCAL_NED is a point of the scenario's frame; the other
        frames are offsets from where vessel ``vid`` is (LOCAL_OFFSET_NED north/east; BODY_NED,
        BODY_OFFSET_NED and BODY_FRD forward along its heading and to its right, as ArduPilot Rover)."""
        frame = G.LOCAL_FRAMES[f["frame"]]
        x, y = f["x"], f["y"]
        if frame != "local":
            with self.lock:
                st = self.states.get(vid)
            if st is None:
                self.say(link, vid, f"goto: vessel {vid} has no state to offset the target from")
                return
            px, py, psi = (float(c) for c in st[2][:3])
            if frame == "body":
                x, y = earth_velocity(x, y, math.cos(psi), math.sin(psi))
            x, y = px + x, py + y
        self.goto_xy(link, vid, (0, 0), None, x, y)

    def say_unsupported(self, link: Link, vid: int, kind: str, why: str) -> None:
        """A STATUSTEXT for a message the swarm cannot take, at most once per UNSUPPORTED_REPEAT_S per
        link, vessel and message (stick and RC inputs come at 10 Hz and more)."""
        self.counts["unsupported_messages"] += 1
        self.say_limited(link, vid, kind, f"{kind} is not supported: {why}")

    def say_limited(self, link: Link, vid: int, kind: str, text: str) -> None:
        """``text`` in a STATUSTEXT, at most once per UNSUPPORTED_REPEAT_S per link, vessel and message kind."""
        now = time.monotonic()
        key = (link.index, vid, kind)
        if now - self.unsupported_said.get(key, -math.inf) >= UNSUPPORTED_REPEAT_S:
            self.unsupported_said[key] = now
            self.say(link, vid, text)

    # ------------------------------------------------------------------ the mission protocol

    def mission_message(self, link: Link, addr: Any, vid: int, req: G.Request) -> None:
        k, f, src = req.kind, req.fields, req.source
        enc = link.encoder(vid)
        if k == "MISSION_CLEAR_ALL" and f.get("mission_type") == mav2.MAV_MISSION_TYPE_ALL:
            self.clear_mission(link, vid, src, mav2.MAV_MISSION_TYPE_ALL)  # the mission; there is no fence nor rally list
            return
        if f.get("mission_type", 0) != MISSION_TYPE and k != "MISSION_SET_CURRENT":
            if k in ("MISSION_REQUEST_LIST",):
                self.send(link, vid, [G.mission_count(enc, 0, src, f["mission_type"])])  # no fence, no rally points
            elif k != "MISSION_ACK":
                self.send(link, vid, [G.mission_ack(enc, mav2.MAV_MISSION_UNSUPPORTED, src, f["mission_type"])])
            return
        if k == "MISSION_ACK":
            # The station ends an upload it is sending (a NACK of an item, or its own cancel):
            # no more requests for it, and no ACK of ours after its own.
            if self.transfers.pop((link.index, addr, vid), None) is not None:
                self.counts["uploads_ended_by_station"] += 1
            return
        if k == "MISSION_REQUEST_LIST":
            with self.lock:
                n = len(self.mission) + 1
            self.send(link, vid, [G.mission_count(enc, n, src)])
        elif k in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            with self.lock:
                items = [self._home_item(vid), *self.mission]
            seq = f["seq"]
            if not 0 <= seq < len(items):
                self.send(link, vid, [G.mission_ack(enc, mav2.MAV_MISSION_INVALID_SEQUENCE, src)])
                return
            make = G.mission_item_int if k == "MISSION_REQUEST_INT" else G.mission_item
            self.send(link, vid, [make(enc, items[seq], self._mission_current(self.sim_time()), src)])
        elif k == "MISSION_COUNT":
            n = f["count"]
            if n == 0:
                self.clear_mission(link, vid, src)
                return
            if n > PC.Waypoints.MAX_POINTS + 1:
                self.send(link, vid, [G.mission_ack(enc, mav2.MAV_MISSION_NO_SPACE, src)])
                self.say(link, vid, f"mission: {n} items, at most {PC.Waypoints.MAX_POINTS + 1}")
                return
            tr = Transfer(link, addr, src, vid, n, [None] * n)
            self.transfers[(link.index, addr, vid)] = tr
            self._ask_item(tr)
        elif k in ("MISSION_ITEM", "MISSION_ITEM_INT"):
            tr = self.transfers.get((link.index, addr, vid))
            if tr is None:
                return  # an item we did not ask for (a late retry): dropped, as ArduPilot does
            if f["seq"] != tr.next_seq:
                return
            tr.items[f["seq"]] = G.MissionItem(f["seq"], f["frame"], f["command"], f["params"], f["lat"], f["lon"], f["alt"])
            tr.next_seq += 1
            tr.tries = 0
            if tr.next_seq < tr.count:
                self._ask_item(tr)
            else:
                del self.transfers[(link.index, addr, vid)]
                self.finish_upload(tr)
        elif k == "MISSION_CLEAR_ALL":
            self.clear_mission(link, vid, src)
        elif k == "MISSION_SET_CURRENT":
            self.set_current(link, vid, f["seq"], lambda ok, why: None)

    def set_current(self, link: Link, vid: int, seq: int, done: Callable[[bool, str], None]) -> None:
        """Mission item ``seq`` current: in AUTO the mission restarts from it, otherwise AUTO will
        start from it. A MISSION_CURRENT says the item in force; ``done(ok, why)`` the verdict."""
        enc = link.encoder(vid)
        with self.lock:
            n = len(self.mission)
        if not 1 <= seq <= n:
            self.say(link, vid, f"mission: no item {seq} to make current (items 1…{n})")
            done(False, "no such item")
            return

        def current(ok: bool, why: str) -> None:
            if ok:
                self.send(link, vid, [G.mission_current(enc, seq, n + 1)])
            done(ok, why)

        if self.mode == "AUTO":
            self.start_mission(link, vid, seq, current)
        else:
            with self.lock:
                self.resume_from = seq
            current(True, "")

    def _home_item(self, vid: int) -> G.MissionItem:
        lat, lon, alt = self.homes[vid]
        return G.MissionItem(0, mav2.MAV_FRAME_GLOBAL, mav2.MAV_CMD_NAV_WAYPOINT, (0.0, 0.0, 0.0, 0.0), lat, lon, alt)

    def _ask_item(self, tr: Transfer) -> None:
        tr.asked = time.monotonic()
        self.send(tr.link, tr.vessel, [G.mission_request(tr.link.encoder(tr.vessel), tr.next_seq, tr.source, as_int=tr.as_int)])

    def retry_transfers(self) -> None:
        now = time.monotonic()
        for key, tr in list(self.transfers.items()):
            if now - tr.asked < MISSION_RETRY_S:
                continue
            tr.tries += 1
            if tr.tries > MISSION_RETRIES:
                del self.transfers[key]
                self.send(tr.link, tr.vessel, [G.mission_ack(tr.link.encoder(tr.vessel), mav2.MAV_MISSION_OPERATION_CANCELLED, tr.source)])
                self.say(tr.link, tr.vessel, f"mission upload abandoned: no item {tr.next_seq} after {MISSION_RETRIES} requests")
            else:
                self._ask_item(tr)

    def finish_upload(self, tr: Transfer) -> None:
        link, vid, src = tr.link, tr.vessel, tr.source
        enc = link.encoder(vid)
        items = [it for it in tr.items if it is not None]
        bad = [it for it in items[1:] if it.command != mav2.MAV_CMD_NAV_WAYPOINT or it.frame not in G.GLOBAL_FRAMES]
        if bad:
            self.send(link, vid, [G.mission_ack(enc, mav2.MAV_MISSION_UNSUPPORTED, src)])
            self.say(link, vid, f"mission refused: item {bad[0].seq} is command {bad[0].command} in frame {bad[0].frame}; "
                                "only NAV_WAYPOINT (16) in a global frame")  # fmt: skip
            return
        mission = items[1:]
        if not mission:
            self.clear_mission(link, vid, src)
            return
        try:
            cmd = self._waypoints(mission)
            with self.lock:
                om = self.orders
            if om is not None:  # the supervisor's own feasibility check, against the obstacles in force
                t0 = om.start_at or 0.0
                check_orders(Orders("waypoints", tuple(float(i) for i in range(len(cmd.points))), cmd.points, (0.0,),
                                    (om.orders.sigma_d(t0),)), om.obstacles, n_vessels=len(self.scn.vessels), r_r=self.scn.safe.r_r,
                             v_max=self.scn.gains.v_max, what="mission")  # fmt: skip
        except (PC.CommandError, InfeasibleOrder, OrderError, ValueError) as exc:
            self.send(link, vid, [G.mission_ack(enc, mav2.MAV_MISSION_INVALID, src)])
            self.say(link, vid, f"mission refused: {exc}"[:200])
            return
        if self.mode != "AUTO":
            with self.lock:
                self.mission, self.resume_from, self.mission_seq = mission, 1, -1
            self.send(link, vid, [G.mission_ack(enc, mav2.MAV_MISSION_ACCEPTED, src)])
            self.counts["missions_stored"] += 1
            return

        previous = self.mission

        def applied(ok: bool, why: str) -> None:
            with self.lock:
                if not ok:
                    self.mission = previous
            result = mav2.MAV_MISSION_ACCEPTED if ok else mav2.MAV_MISSION_DENIED
            self.send(link, vid, [G.mission_ack(enc, result, src)])

        with self.lock:
            self.mission = mission
        self.start_mission(link, vid, 1, applied)

    def clear_mission(self, link: Link, vid: int, src: tuple[int, int], mission_type: int = 0) -> None:
        enc = link.encoder(vid)
        if self.mode == "AUTO" and self.mission_seq >= 0 and self.orders is not None and self.orders.seq == self.mission_seq:
            # ArduPilot stops a running mission that is cleared: the swarm holds where it is.
            self._apply(link, vid, PC.Hold(), lambda ok, why: None, mode="HOLD")
        with self.lock:
            self.mission, self.resume_from, self.mission_seq = [], 1, -1
        self.send(link, vid, [G.mission_ack(enc, mav2.MAV_MISSION_ACCEPTED, src, mission_type)])

    # ------------------------------------------------------------------ parameters

    def params(self, vid: int) -> list[tuple[str, float]]:
        t = self.sim_time()
        with self.lock:
            sigma = self.orders.orders.sigma_d(t) if self.orders else self.scn.orders.sigma_d(t)
        return [("SWM_SIGMA_D", sigma), ("SWM_N", float(len(self.scn.vessels))), ("SWM_V_MAX", self.scn.gains.v_max),
                ("SWM_R_R", self.scn.safe.r_r), ("SYSID_THISMAV", float(vid))]  # fmt: skip

    def param_message(self, link: Link, vid: int, req: G.Request) -> None:
        enc = link.encoder(vid)
        table = self.params(vid)
        names = [n for n, _ in table]
        if req.kind == "PARAM_REQUEST_LIST":
            self.send(link, vid, [G.param_value(enc, n, v, len(table), i) for i, (n, v) in enumerate(table)])
            return
        name = req.fields["name"]
        if req.kind == "PARAM_REQUEST_READ" and req.fields["index"] >= 0:
            i = req.fields["index"]
            if i >= len(table):
                self.say(link, vid, f"no parameter with index {i}")
                return
            name = names[i]
        if name not in names:
            self.say(link, vid, f"no parameter {name!r} (known: {', '.join(names)})")
            return
        i = names.index(name)
        if req.kind == "PARAM_REQUEST_READ":
            self.send(link, vid, [G.param_value(enc, name, table[i][1], len(table), i)])
            return
        if name != "SWM_SIGMA_D":
            self.say(link, vid, f"{name} is read-only")
            self.send(link, vid, [G.param_value(enc, name, table[i][1], len(table), i)])
            return
        try:
            cmd = PC.SetSigma(req.fields["value"])
        except PC.CommandError as exc:
            self.say(link, vid, f"SWM_SIGMA_D: {exc}")
            self.send(link, vid, [G.param_value(enc, name, table[i][1], len(table), i)])
            return

        def done(ok: bool, why: str) -> None:
            # PARAM_VALUE with the value in force afterwards: the new one, or the old on a refusal.
            value = req.fields["value"] if ok else table[i][1]
            self.send(link, vid, [G.param_value(enc, name, value, len(table), i)])

        self._apply(link, vid, cmd, done)

    # ------------------------------------------------------------------ the loop

    def worker(self) -> None:
        while (job := self.jobs.get()) is not None:
            try:
                job.run()
            except Exception as exc:  # noqa: BLE001 - a job must never take the gateway down
                self.counts["job_errors"] += 1
                print(f"{PROG}: job failed: {exc!r}", file=sys.stderr, flush=True)

    def poll(self, timeout: float) -> None:
        socks: dict[Any, tuple[Link, Peer | None]] = {}
        for link in self.links:
            socks[link.sock] = (link, None)
            for peer in link.peers.values():
                if peer.conn is not None:
                    socks[peer.conn] = (link, peer)
        ready, _, _ = select.select(list(socks), [], [], timeout)
        for s in ready:
            link, peer = socks[s]
            try:
                if link.endpoint.kind == "tcpin" and peer is None:
                    conn, addr = s.accept()
                    conn.setblocking(False)
                    if len(link.peers) >= MAX_PEERS:
                        conn.close()
                        continue
                    link.peers[addr] = Peer(addr, time.monotonic(), conn, pm.new_link(255, 0, key=link.key, link_id=link.index))
                    continue
                if peer is not None:
                    data = s.recv(65536)
                    if not data:
                        link.drop(peer)
                        continue
                    self.receive(link, data, peer.addr, peer)
                else:
                    data, addr = s.recvfrom(65536)
                    self.receive(link, data, addr)
            except (BlockingIOError, InterruptedError):
                continue
            except ConnectionRefusedError:
                link.counts["refused_by_peer"] += 1  # ICMP port unreachable on a udpout socket: nobody listens yet
            except OSError:
                link.counts["receive_errors"] += 1
                if peer is not None:
                    link.drop(peer)

    def report(self) -> dict[str, Any]:
        links = []
        for link in self.links:
            signing = link.signing()
            links.append({"endpoint": str(link.endpoint), "vessels": sorted(link.vessels) if link.vessels else "all",
                          "peers": len(link.peers), "commands": link.commands, **dict(link.counts), "signing": signing})  # fmt: skip
        return {"role": "gcs_link", "links": links, **dict(self.counts)}


READ_COMMANDS = frozenset(
    {
        mav2.MAV_CMD_REQUEST_MESSAGE,
        mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
        mav2.MAV_CMD_GET_HOME_POSITION,
        mav2.MAV_CMD_SET_MESSAGE_INTERVAL,  # this endpoint's own streams
    }
)
READ_MESSAGES = frozenset(
    {"TIMESYNC", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "MISSION_REQUEST_LIST", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK",
     "FILE_TRANSFER_PROTOCOL"}
)  # fmt: skip


def _reads_only(req: G.Request) -> bool:
    """Whether ``req`` only reads (what a report-only endpoint still answers)."""
    if req.kind in ("COMMAND_LONG", "COMMAND_INT"):
        return req.fields["command"] in READ_COMMANDS
    return req.kind in READ_MESSAGES


def _result_name(result: int) -> str:
    """The REPORT counter of a COMMAND_ACK result: ack_ACCEPTED, ack_DENIED, …"""
    entry = mav2.enums["MAV_RESULT"].get(result)
    return "ack_" + (entry.name.removeprefix("MAV_RESULT_") if entry is not None else str(result))


def _vessel_links(spec: str, scn: Scenario) -> list[tuple[G.Endpoint, frozenset[int]]]:
    """``udpout:HOST:BASE``: vessel i (0-based, in the scenario's order) on BASE + i."""
    ep = G.parse_endpoint(spec)
    if ep.kind != "udpout":
        raise ValueError(f"--per-vessel takes udpout:HOST:BASE_PORT, got {spec!r}")
    if ep.port + len(scn.vessels) - 1 > 65535:
        raise ValueError(f"--per-vessel {spec}: ports up to {ep.port + len(scn.vessels) - 1} do not exist")
    return [(G.Endpoint("udpout", ep.host, ep.port + i), frozenset({vid})) for i, vid in enumerate(scn.vessel_ids)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--fleet", default="default")
    ap.add_argument("--connect", action="append", default=None, help="Zenoh endpoint of the fleet (repeatable)")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config (a login on a router with access control)")
    ap.add_argument("--fleet-key-file", default=None)
    ap.add_argument(
        "--out", action="append", default=[], metavar="ENDPOINT", help="udpout|udpin|tcpin:HOST:PORT, every vessel (repeatable)"
    )
    ap.add_argument("--per-vessel", default=None, metavar="udpout:HOST:BASE", help="vessel i (0-based) alone on BASE + i")
    ap.add_argument(
        "--per-vessel-commands", action="store_true", help="with --passphrase-file: the unsigned per-vessel ports take commands too"
    )
    ap.add_argument("--passphrase-file", default=None, help="sign the GCS links with SHA-256 of this file's first line (as MAVProxy)")
    ap.add_argument("--tlog", default=None, help="record the first endpoint's traffic here (foreign datagrams: *.foreign.tlog)")
    ap.add_argument("--epoch", type=float, default=None, help="lockstep: tlog time = EPOCH + sim time [s since the epoch]")
    ap.add_argument("--duration", type=float, default=0.0, help="sim time after which it stops [s] (0: none)")
    ap.add_argument("--port-file", default=None, help="written once every endpoint is open (JSON: endpoint → bound port)")
    add_mode_flags(ap)
    args = ap.parse_args(argv)
    try:
        fleet = K.check_fleet(args.fleet)
        scn = load_scenario(args.scenario)
        specs = [(G.parse_endpoint(e), None) for e in args.out]
        if args.per_vessel:
            specs += _vessel_links(args.per_vessel, scn)
        if not specs:
            raise ValueError("no endpoint: give --out and/or --per-vessel")
        key = None
        if args.fleet_key_file:
            key = pm.read_key_file(args.fleet_key_file)
        sign = None
        if args.passphrase_file:
            st = Path(args.passphrase_file).stat()
            if st.st_mode & 0o077:
                raise ValueError(f"{args.passphrase_file}: a passphrase file must not be readable by group or others")
            sign = G.passphrase_key(
                Path(args.passphrase_file).read_text().splitlines()[0] if Path(args.passphrase_file).read_text() else ""
            )
        # The passphrase signs the --out endpoints only: the per-vessel ports are MAVSDK's and
        # MAVROS's, which cannot sign. Unsigned, they then only report (and answer reads), unless
        # --per-vessel-commands: otherwise anyone who can send to them would steer the swarm.
        links = [
            Link(i, ep, vessels, sign if vessels is None else None, commands=vessels is None or sign is None or args.per_vessel_commands)
            for i, (ep, vessels) in enumerate(specs)
        ]
        for link in links:
            try:
                link.open()
            except OSError as exc:
                raise OSError(f"cannot open {link.endpoint}: {exc.strerror or exc}") from None
    except (K.KeyError_, ScenarioError, ValueError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    import zenoh

    from protocols.zenoh_config import session_config

    tlog = Tlog(Path(args.tlog) if args.tlog else None)
    gw = Gateway(scn, fleet, key, links, lockstep=args.lockstep, epoch=args.epoch or time.time(), tlog=tlog)
    stop = stop_on_signals()
    watch = OrphanWatch("gcs_link", idle=lambda: time.monotonic() - gw.moved)
    conf = session_config(
        connect=args.connect or None, config_file=args.zenoh_config, mode="client", listen=None if args.zenoh_config else []
    )
    code = EXIT_OK
    worker = threading.Thread(target=gw.worker, name="gcs-commands", daemon=True)
    with zenoh.open(conf) as session:
        gw.session = session
        # The states into a ring the loop drains: only the newest matter, and a Python callback per
        # sample would queue up behind the loop (the GIL) and report ever older states.
        states = session.declare_subscriber(K.state(fleet), zenoh.handlers.RingChannel(8 * len(scn.vessels)))
        subs = [session.declare_subscriber(K.orders(fleet), lambda s: gw.on_orders(s.payload.to_bytes())), states]
        if args.port_file:
            # Once the endpoints are open and the states subscribed: the supervisor starts the fleet
            # after it, so a ground station (and gcs.tlog) has the run from its first tick.
            write_port_file(args.port_file, {str(link.endpoint): link.sock.getsockname()[1] for link in links})  # type: ignore[union-attr]
        no_orders = threading.Event()

        def ask_orders() -> None:
            # Beside the loop, not before it: the fleet steps as soon as its orders are out, and
            # the loop must take its states from the first tick on (in lockstep, 1-2 s of sim time
            # went by while the gateway still waited for the orders' queryable).
            deadline = time.monotonic() + 30.0
            while gw.orders is None and not stop.is_set():
                for reply in session.get(K.orders(fleet), timeout=1.0):
                    if reply.ok is not None:
                        gw.on_orders(reply.ok.payload.to_bytes())
                if gw.orders is None and time.monotonic() > deadline:
                    print(f"{PROG}: error: no orders from fleet {fleet!r} within 30 s", file=sys.stderr)
                    no_orders.set()
                    return
                time.sleep(0.1)

        threading.Thread(target=ask_orders, name="gcs-orders", daemon=True).start()
        worker.start()
        print(f"{PROG}: serving {', '.join(str(link.endpoint) for link in links)}", file=sys.stderr, flush=True)
        started = False
        while not stop.is_set():
            if no_orders.is_set():
                code = EXIT_STARTUP
                break
            while (sample := states.try_recv()) is not None:
                gw.on_state(sample)
            if not started and gw.states:
                # The run is on once a vessel steps: from then on the gateway outlives its
                # supervisor while the fleet moves. A supervisor killed before that (the fleet
                # never started) takes it along at once, as the hub and the relays.
                watch.started()
                started = True
            gw.poll(0.01)
            gw.emit_streams()
            gw.retry_transfers()
            gw.progress_acks()
            if args.duration > 0.0 and gw.sim_time() >= args.duration:
                break
        gw.jobs.put(None)
        worker.join(timeout=COMMAND_TIMEOUT_S + 1)
        for s in subs:
            s.undeclare()
    for link in links:
        link.close()
    tlog.close()
    finish(gw.report())
    return code


if __name__ == "__main__":
    raise SystemExit(main())
