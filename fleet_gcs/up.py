"""`fleet-gcs up`: launch a fleet as 2N OS processes, command it over Zenoh, collect its run.

Start-up: open the supervisor's Zenoh session (by default a peer listening on a loopback port,
multicast scouting off), declare the orders queryable (late joiners get the current orders) and
publisher, the ground station's liveliness token, a liveliness subscriber (presence) and the
telemetry subscriber; spawn one `vessel-agent` per vessel, then one `sitl-plant` per vessel
pointed at its agent's UDP port; write ``run.json``.

Run: follow presence and telemetry until every agent has finished; a lost vessel is logged and
named in the summary. Shutdown (end of run, Ctrl-C or SIGTERM): SIGTERM every child, SIGKILL
what is left after a bound, so no process is orphaned and no port stays bound.

Outputs in the run folder: run.json, summary.json (the same scorecard as `simulate`, plus
processes and counters), trajectory.npz (from the agents' telemetry), logs/<role>-<id>.log,
vessel-<id>.tlog (each plant's MAVLink traffic), telemetry.rrd (Rerun; ``--viewer`` adds live
viewing).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from protocols import mavlink as pm
from protocols import payloads, zenoh_keys
from protocols.child import read_report
from vessel_agent.law import SCALAR_INTERNALS
from protocols.zenoh_config import free_tcp_port, session_config
from sitl_plant import procinfo

from vessel_agent.orders import Orders

from .scenario import Scenario
from .summary import summarize

EXIT_OK, EXIT_UNSAFE, EXIT_BAD_INPUT, EXIT_LOST, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
STARTUP_TIMEOUT_S = 60.0
STALL_TIMEOUT_S = 30.0  # real time: no telemetry at all for this long ends the run as stalled (lockstep: a note)
KILL_GRACE_S = 5.0
REALTIME_START_DELAY_S = 1.5
COMMAND_MAX_AGE_S = 30.0
ACK_TIMEOUT_S = 3.0  # how long an order waits for every vessel's acknowledgement
STATUS_TIMEOUT_S = 2.0


class CommandError(ValueError):
    """A ground-station command that cannot be carried out; nothing was changed."""  # between the last process being up and the common real-time start


@dataclass
class Child:
    role: str
    vessel_id: int
    proc: subprocess.Popen
    log_path: Path
    endpoint: str | None = None
    args: list[str] = field(default_factory=list)
    restarts: int = 0  # how many times this process has been restarted (its predecessors stay listed)
    replaced: bool = False  # a dead plant that has been dealt with (restarted, or out of restarts)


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

    def orders_at(self, tick: int) -> Orders:
        """The orders in force at ``tick`` (the supervisor's record of what it sent and when)."""
        current = self.history[0][1]
        for k, o in self.history:
            if k <= tick:
                current = o
        return current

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


# Samples queued between two drains of the monitor loop; a ring, so a slow supervisor drops the
# oldest telemetry and never holds Zenoh's threads (the agents publish it with DROP anyway).
TELEMETRY_CHANNEL_CAPACITY = 1 << 16
FLUSH_MIN_TICKS = 100  # lockstep: rows per Rerun flush (2 s of sim time at 50 Hz)


def _orders_msg(scn: Scenario, seq: int) -> payloads.OrdersMsg:
    return payloads.OrdersMsg(seq=seq, vessels=scn.vessel_ids, orders=scn.orders, obstacles=scn.obstacles)




def _without_options(args: list[str], *options: str) -> list[str]:
    """``args`` without each of ``options`` and the value that follows it."""
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
        elif a in options:
            skip = True
        else:
            out.append(a)
    return out


def _wait_file(path: Path, proc: subprocess.Popen, deadline: float) -> str:
    while time.monotonic() < deadline:
        if path.exists():
            return path.read_text().strip()
        if proc.poll() is not None:
            raise RuntimeError(f"process exited with code {proc.returncode} before writing {path.name}")
        time.sleep(0.02)
    raise TimeoutError(f"{path} did not appear within {STARTUP_TIMEOUT_S:g} s")


class FleetRun:
    def __init__(
        self,
        scn: Scenario,
        out_dir: Path,
        *,
        lockstep: bool,
        fleet: str,
        connect: list[str] | None,
        zenoh_config: str | None,
        wait_bound_s: float,
        progress: bool,
        viewer: str = "none",
        viewer_url: str | None = None,
        endless: bool = False,
        restart_plants: int = 0,
        vessel_zenoh_config: str | None = None,
        link_fault: tuple[float, float] | None = None,
        zenoh_router: bool = False,
        state_exchange: str = "mesh",
        hub_zenoh_config: str | None = None,
        rt_priority: int | None = None,
    ) -> None:
        self.scn = scn
        self.out = out_dir
        self.lockstep = lockstep
        self.fleet = zenoh_keys.check_fleet(fleet)
        self.connect = connect
        self.zenoh_config = zenoh_config
        self.vessel_zenoh_config = vessel_zenoh_config  # a path template with {id}: one config per vessel
        self.link_fault = link_fault  # (drop probability, max delay [s]): a relay on every agent-plant link
        self.zenoh_router = zenoh_router  # start a router; every session is its client (no peer mesh)
        if state_exchange not in ("mesh", "hub"):
            raise ValueError(f"state exchange must be 'mesh' or 'hub', got {state_exchange!r}")
        self.state_exchange = state_exchange  # hub: a state hub process batches the swarm's states
        self.hub_zenoh_config = hub_zenoh_config  # the hub's own Zenoh config (its login); default: zenoh_config
        self.wait_bound_s = wait_bound_s
        self.progress = progress
        self.viewer, self.viewer_url = viewer, viewer_url
        self.endless = endless  # real time with no fixed end: runs until `fleet-gcs down`
        self.restart_plants = restart_plants  # real time: a plant that dies is restarted this many times
        # Real time: every child runs SCHED_FIFO (plants and relays at rt_priority + 1, agents, the
        # hub and the router at rt_priority); the supervisor itself stays SCHED_OTHER (nothing of it
        # is on a deadline, and Rerun's encoding threads must not preempt a control loop).
        self.rt_priority = rt_priority
        self.plant_restarts: list[dict[str, Any]] = []
        self.telemetry: Any = None
        self.telemetry_sub: Any = None
        self.children: list[Child] = []
        self.stop = threading.Event()
        self.interrupted = False
        self.down_requested = False
        self.commands_refused = 0
        self.session: zenoh.Session | None = None
        self.collector = Collector(scn.vessel_ids, scn.ticks, scn.timing.control_period_s)
        self.collector.history.append((0, scn.orders))
        self.orders_msg = _orders_msg(scn, 1)
        self.before_hold: payloads.OrdersMsg | None = None
        self.command_lock = threading.Lock()
        self.fleet_key: bytes | None = None
        self.orders_bytes = b""
        self.seen_nonces: dict[str, float] = {}
        self.scenario_file = out_dir / "scenario.toml"
        self.recording_id = str(uuid.uuid4())  # every supervisor of this run records into one recording
        self.attached: dict[str, Any] | None = None  # set by `fleet-gcs attach`: the run.json it took over
        self.listen: list[str] | None = None
        self.endpoints: list[str] = []
        self.rrd_path = out_dir / "telemetry.rrd"

    # ------------------------------------------------------------------ processes

    def _spawn(self, role: str, vid: int, args: list[str], restarts: int = 0) -> Child:
        suffix = f".{restarts}" if restarts else ""
        log_path = self.out / "logs" / f"{role}-{vid}{suffix}.log"
        fh = open(log_path, "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop(procinfo.RT_PRIORITY_ENV, None)
        if self.rt_priority is not None:
            env[procinfo.RT_PRIORITY_ENV] = str(self.rt_priority)
        proc = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        fh.close()
        child = Child(role, vid, proc, log_path, args=args, restarts=restarts)
        self.children.append(child)
        return child

    def _restart_dead_plants(self) -> None:
        """Real time, ``restart_plants`` > 0: a plant that died mid-run is started again on its
        port, from the last state in its tlog (``sitl-plant --resume``); its agent follows it."""
        for c in list(self.children):
            if c.role != "plant" or c.proc.poll() is None or c.proc.returncode == 0 or c.replaced:
                continue
            c.replaced = True
            if c.restarts >= self.restart_plants or c.endpoint is None or not c.args:
                continue
            port = c.endpoint.rsplit(":", 1)[1]
            args = _without_options(c.args, "--bind", "--resume")  # a restart of a restart: set afresh
            args = [*args, "--bind", f"127.0.0.1:{port}", "--resume", str(self.out / f"vessel-{c.vessel_id}.tlog")]
            new = self._spawn("plant", c.vessel_id, args, restarts=c.restarts + 1)
            new.endpoint = c.endpoint
            self.plant_restarts.append({"vessel_id": c.vessel_id, "exit_code": c.proc.returncode, "wall": time.time()})
            print(f"fleet-gcs: plant {c.vessel_id} exited with code {c.proc.returncode}: restarted from its tlog "
                  f"({new.restarts}/{self.restart_plants})", file=sys.stderr, flush=True)  # fmt: skip
            self._write_run_json(self.endpoints)

    def _launch(self, zenoh_endpoint: list[str]) -> None:
        py = sys.executable
        ports = self.out / "ports"
        ports.mkdir(exist_ok=True)
        for stale in ports.iterdir():  # a reused run folder: an old port file would be read as new
            stale.unlink()
        mode = "--lockstep" if self.lockstep else "--realtime"
        dur = "0" if self.endless else repr(self.scn.duration_s)
        zargs: list[str] = ["--zenoh-mode", "client"] if self.zenoh_router else []
        for ep in zenoh_endpoint:
            zargs += ["--connect", ep]
        # One MAVLink 2 signing key per run, readable by this user only.
        key_file = self.out / "mavlink.key"
        if not key_file.exists():
            pm.create_key_file(str(key_file))
        kargs = ["--key-file", str(key_file)]
        fkargs = ["--fleet-key-file", str(self.out / "fleet.key")]
        akargs = [*kargs, *fkargs, "--state-exchange", self.state_exchange, "--seed", str(self.scn.seed)]
        sf, lf = self.scn.swarm_faults, self.scn.link_faults
        if sf.active:  # seeded, in ticks: the agents filter what they use (sitl_plant/links.py)
            akargs += ["--swarm-delay-ticks", str(sf.delay_ticks), "--swarm-loss", repr(sf.loss)]
        # Seeded command faults, in ticks: the plants apply them (sitl_plant/links.py).
        lfargs = ["--link-delay-ticks", str(lf.delay_ticks), "--link-loss", repr(lf.loss)] if lf.active else []
        if self.state_exchange == "hub":
            # Before the agents: they wait for its liveliness token at their start barrier.
            self._spawn("hub", 0, [py, "-m", "vessel_agent.hub", str(self.scenario_file), "--fleet", self.fleet,
                                   "--duration", dur, mode, *(["--zenoh-config", hub_conf] if (hub_conf := self.hub_zenoh_config or self.zenoh_config) else []),
                                   *zargs, *fkargs])  # fmt: skip
        agents = []
        for vid in self.scn.vessel_ids:
            pf = ports / f"agent-{vid}"
            agents.append((vid, pf, self._spawn("agent", vid, [
                py, "-m", "vessel_agent", str(self.scenario_file), "--id", str(vid), "--fleet", self.fleet,
                "--port-file", str(pf), "--duration", dur, mode, "--wait-bound", repr(self.wait_bound_s),
                *self._agent_zenoh_config(vid), *zargs, *akargs,
            ])))  # fmt: skip
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        for vid, pf, child in agents:
            port = _wait_file(pf, child.proc, deadline)
            child.endpoint = f"udp:127.0.0.1:{port}"
            if self.link_fault is not None:
                port = self._spawn_relay(vid, port, ports, deadline)
            pf_plant = ports / f"plant-{vid}"
            plant = self._spawn("plant", vid, [
                py, "-m", "sitl_plant", str(self.scenario_file), "--id", str(vid), "--agent", f"127.0.0.1:{port}",
                "--port-file", str(pf_plant), "--tlog", str(self.out / f"vessel-{vid}.tlog"), "--duration", dur,
                "--seed", str(self.scn.seed), mode, *kargs, *lfargs,
            ])  # fmt: skip
            plant.endpoint = f"udp:127.0.0.1:{_wait_file(pf_plant, plant.proc, deadline)}"

    def _start_router(self) -> str:
        """``--zenoh-router``: a Zenoh router process (fleet_gcs.router); returns its endpoint."""
        (self.out / "ports").mkdir(parents=True, exist_ok=True)
        pf = self.out / "ports" / "router"
        pf.unlink(missing_ok=True)
        router = self._spawn("router", 0, [sys.executable, "-m", "fleet_gcs.router", "--port-file", str(pf)])
        router.endpoint = _wait_file(pf, router.proc, time.monotonic() + STARTUP_TIMEOUT_S)
        return router.endpoint

    def _spawn_relay(self, vid: int, agent_port: int | str, ports: Path, deadline: float) -> int:
        """A lossy, delayed link between agent ``vid`` and its plant (fleet_gcs.relay); returns
        the port the plant is to send its states to."""
        drop, delay = self.link_fault  # type: ignore[misc]
        pf = ports / f"relay-{vid}"
        relay = self._spawn("relay", vid, [
            sys.executable, "-m", "fleet_gcs.relay", "--listen-agent", "127.0.0.1:0", "--listen-plant", "127.0.0.1:0",
            "--agent", f"127.0.0.1:{agent_port}", "--drop", repr(drop), "--delay-max", repr(delay),
            "--seed", str(self.scn.seed * 1000 + vid), "--port-file", str(pf),
        ])  # fmt: skip
        layout = json.loads(_wait_file(pf, relay.proc, deadline))
        relay.endpoint = f"udp:127.0.0.1:{layout['listen_agent']}"
        return int(layout["listen_plant"])

    def _agent_zenoh_config(self, vid: int) -> list[str]:
        """The agent's Zenoh config: ``vessel_zenoh_config`` with {id} filled in (one login per
        vessel on a router with access control), else the supervisor's own file, else none."""
        if self.vessel_zenoh_config:
            return ["--zenoh-config", self.vessel_zenoh_config.replace("{id}", str(vid))]
        return ["--zenoh-config", self.zenoh_config] if self.zenoh_config else []

    def _finished_agents(self, grace_ticks: int = 0) -> set[int]:
        """Vessels whose agent ran to the end of the run (its own report says so; a fleet brought
        down stops its vessels up to ``grace_ticks`` apart)."""
        done = set()
        for c in self.children:
            rep = read_report(c.log_path) if c.role == "agent" else None
            if rep and rep.get("last_tick", -1) >= self.scn.ticks - grace_ticks:
                done.add(c.vessel_id)
        return done

    def _backfill_from_tlogs(self, traj: dict[str, np.ndarray], vessels: set[int]) -> int:
        """Ticks whose telemetry never arrived (the ground station was paused or overloaded) get
        their state from the plant's .tlog, which records every ODOMETRY it sent; only for
        ``vessels`` whose agent ran to the end (a lost vessel's record stops where it was lost)."""
        from pymavlink import mavutil

        filled = 0
        dt_us = self.scn.timing.control_period_s * 1e6
        for i, vid in enumerate(self.scn.vessel_ids):
            missing = ~traj["present"][:, i]
            path = self.out / f"vessel-{vid}.tlog"
            if vid not in vessels or not missing.any() or not path.exists():
                continue
            log = mavutil.mavlink_connection(str(path))
            while (msg := log.recv_match(type="ODOMETRY")) is not None:
                try:
                    rep = pm.decode_odometry(msg)
                except pm.MavlinkPayloadError:
                    continue
                k = round(rep.time_usec / dt_us)
                if 0 <= k < len(missing) and missing[k]:
                    traj["state"][k, i] = rep.state
                    traj["present"][k, i] = True
                    missing[k] = False
                    filled += 1
        return filled

    def _write_run_json(self, endpoints: list[str]) -> None:
        supervisors = list((self.attached or {}).get("supervisors", []))
        supervisors.append({"pid": os.getpid(), "started": time.time(), "rrd": self.rrd_path.name})
        doc = {
            "fleet": self.fleet,
            "mode": "lockstep" if self.lockstep else "realtime",
            "scenario": self.scn.name,
            "scenario_file": self.scn.path,
            "seed": self.scn.seed,
            "duration_s": self.scn.duration_s,
            "endless": self.endless,
            "restart_plants": self.restart_plants,
            "rt_priority": self.rt_priority,
            "link_fault": None if self.link_fault is None else {"drop": self.link_fault[0], "delay_max_s": self.link_fault[1]},
            "recording_id": self.recording_id,
            "zenoh": {"endpoints": endpoints, "listen": self.listen, "config_file": self.zenoh_config, "router": self.zenoh_router,
                      "state_exchange": self.state_exchange},
            "supervisor": {"pid": os.getpid()},
            "supervisors": supervisors,
            "processes": [
                {"role": c.role, "vessel_id": c.vessel_id, "pid": c.proc.pid, "mavlink": c.endpoint, "log": str(c.log_path)}
                for c in self.children
            ],
        }
        tmp = self.out / "run.json.tmp"
        tmp.write_text(json.dumps(doc, indent=2) + "\n")
        tmp.replace(self.out / "run.json")

    def terminate_children(self) -> None:
        for c in self.children:
            if c.proc.poll() is None:
                c.proc.terminate()
        deadline = time.monotonic() + KILL_GRACE_S
        for c in self.children:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.proc.kill()
                c.proc.wait()

    # ------------------------------------------------------------------ the run

    def _monitor(self) -> str:
        """Until every agent has exited; returns how the run ended."""
        agents = [c for c in self.children if c.role == "agent"]
        K = self.scn.ticks
        last_print = last_flush = last_stall_note = 0.0
        t0 = time.monotonic()
        while not self.stop.is_set():
            # Done when every agent has exited, or has left the fleet (an agent whose plant died
            # holds and leaves the roster; it is stopped with the rest at the end).
            live = set(self._live_vessels())
            if all(c.proc.poll() is not None or (c.vessel_id not in live and c.vessel_id in self.collector.left) for c in agents) \
                    and any(c.proc.poll() is not None for c in agents):
                return "complete"
            now = time.monotonic()
            with self.collector.lock:
                idle = now - self.collector.last_rx
                tick = self.collector.max_tick
            if idle > STALL_TIMEOUT_S and now - t0 > STARTUP_TIMEOUT_S and not self.endless:
                if not self.lockstep:
                    return "stalled"
                # Lockstep counts sim time only: a paused or debugged process is waited for.
                if now - last_stall_note > STALL_TIMEOUT_S:
                    print(f"fleet-gcs: no progress for {idle:.0f} s of wall time at tick {tick} (lockstep waits; "
                          "`fleet-gcs down` or Ctrl-C ends the run)", file=sys.stderr, flush=True)  # fmt: skip
                    last_stall_note = now
            # Rerun's cost is per column chunk (~11 per vessel and flush), not per row: a slow
            # lockstep fleet is flushed in chunks of at least FLUSH_MIN_TICKS (or every 2 s of wall
            # time); real time every 0.5 s, so a supervisor killed -9 loses at most that.
            if now - last_flush > 0.5 and (not self.lockstep or now - last_flush > 2.0
                                           or self.telemetry is None
                                           or self.collector.ready_tick() - self.telemetry.sent_until >= FLUSH_MIN_TICKS):  # fmt: skip
                self._flush_telemetry()
                last_flush = now
            if self.restart_plants:
                self._restart_dead_plants()
            if self.progress and now - last_print > 0.5:
                alive = sum(c.proc.poll() is None for c in agents)
                sim_t = max(tick, 0) * self.scn.timing.control_period_s
                print(f"\r  sim {sim_t:7.2f} / {self.scn.duration_s:.2f} s   {sim_t / max(now - t0, 1e-9):6.1f}× real time"
                      f"   vessels alive {alive}/{len(agents)}", end="", file=sys.stderr, flush=True)  # fmt: skip
                last_print = now
            time.sleep(0.05)
            self._drain_telemetry()
            if tick >= K and all(c.proc.poll() is not None for c in agents):
                return "complete"
        return "down" if self.down_requested else "interrupted"

    # ------------------------------------------------------------------ ground-station commands

    def _on_command(self, query: zenoh.Query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            payload = payloads.unseal(self.fleet_key, payload)
        except payloads.PayloadError as exc:
            # Not from a holder of the fleet key: refused, nothing changes.
            query.reply(zenoh_keys.gcs_command(self.fleet), payloads.seal(self.fleet_key, json.dumps({"ok": False, "error": str(exc)}).encode()))
            self.commands_refused += 1
            return
        # Orders wait for acknowledgements: do it off the Zenoh callback thread.
        threading.Thread(target=self._answer_command, args=(query, payload), daemon=True).start()

    def _answer_command(self, query: zenoh.Query, payload: bytes) -> None:
        try:
            result = self.command(payload)
        except CommandError as exc:
            result = {"ok": False, "error": str(exc)}
        except Exception as exc:  # noqa: BLE001 - a bad command must never take the supervisor down
            result = {"ok": False, "error": f"internal error: {exc!r}"}
        query.reply(zenoh_keys.gcs_command(self.fleet), payloads.seal(self.fleet_key, json.dumps(result).encode()))

    def _live_vessels(self) -> list[int]:
        with self.collector.lock:
            joined, left = dict(self.collector.joined), dict(self.collector.left)
        return sorted(v for v in joined if v not in left or left[v] < joined[v])

    def _now_tick(self) -> int:
        with self.collector.lock:
            return max(self.collector.max_tick, 0)

    def _centroid(self) -> tuple[float, float]:
        with self.collector.lock:
            latest = [rows[max(rows)].state[:2] for vid, rows in self.collector.rows.items() if rows]
        if not latest:
            raise CommandError("no vessel has reported a state yet")
        c = np.mean(latest, axis=0)
        return float(c[0]), float(c[1])

    def command(self, payload: bytes) -> dict[str, Any]:
        """Validate and carry out one ground-station command (JSON); returns the reply."""
        from .commands import parse_command

        cmd = parse_command(payload)
        name = cmd["cmd"]
        self._check_fresh(cmd)
        if name == "down":
            self.down_requested = True
            self.stop.set()
            return {"ok": True, "cmd": "down"}
        if name == "obstacle_list":
            return {"ok": True, "cmd": name, "obstacles": [payloads.obstacle_to_json(o) for o in self.orders_msg.obstacles]}
        if name == "status":
            return self._status()
        with self.command_lock:
            tick = self._now_tick()
            t_now = tick * self.scn.timing.control_period_s
            cur = self.orders_msg
            orders, obstacles = cur.orders, cur.obstacles
            sigma_now = orders.sigma_d(t_now)
            if name == "goto":
                sigma = cmd.get("sigma", sigma_now)
                orders = Orders("waypoints", (t_now,), ((cmd["x"], cmd["y"]),), (0.0,), (sigma,))
            elif name == "sigma":
                orders = dataclasses.replace(orders, sigma_times=(0.0,), sigma_values=(cmd["sigma"],))
            elif name == "track":
                times = tuple(t_now + t for t in cmd["times"])
                orders = Orders("track", times, tuple(map(tuple, cmd["points"])), (0.0,), (cmd.get("sigma", sigma_now),))
            elif name == "hold":
                self.before_hold = cur
                cx, cy = self._centroid()
                orders = Orders("waypoints", (t_now,), ((cx, cy),), (0.0,), (sigma_now,))
            elif name == "resume":
                if self.before_hold is None:
                    raise CommandError("nothing to resume: the fleet is not holding")
                orders, obstacles = self.before_hold.orders, self.before_hold.obstacles
                self.before_hold = None
            elif name == "obstacle_add":
                obs = cmd["obstacle"]
                if any(o.id == obs.id for o in obstacles):
                    raise CommandError(f"an obstacle with id {obs.id!r} exists already")
                obstacles = (*obstacles, obs)
            elif name == "obstacle_remove":
                if not any(o.id == cmd["id"] for o in obstacles):
                    raise CommandError(f"no obstacle with id {cmd['id']!r}")
                obstacles = tuple(o for o in obstacles if o.id != cmd["id"])
            new = payloads.OrdersMsg(cur.seq + 1, cur.vessels, orders, obstacles, cur.start_at)
            return self._send_orders(name, new, tick)

    def _check_fresh(self, cmd: dict[str, Any]) -> None:
        """A sealed command is accepted once, and only within COMMAND_MAX_AGE_S of being issued:
        a captured genuine command replayed later is refused."""
        now = time.time()
        for nonce, seen in list(self.seen_nonces.items()):
            if now - seen > 2 * COMMAND_MAX_AGE_S:
                del self.seen_nonces[nonce]
        if abs(now - cmd["issued_at"]) > COMMAND_MAX_AGE_S:
            self.commands_refused += 1
            raise CommandError(f"command issued {now - cmd['issued_at']:.0f} s ago: too old (a replay?)")
        if cmd["nonce"] in self.seen_nonces:
            self.commands_refused += 1
            raise CommandError("command already carried out once (a replay)")
        self.seen_nonces[cmd["nonce"]] = now

    def _supervisors(self) -> list[dict[str, Any]]:
        return [*(self.attached or {}).get("supervisors", []), {"rrd": self.rrd_path.name}]

    def _merge_recordings(self) -> str | None:
        """After a take-over: every supervisor's .rrd merged into DIR/telemetry.full.rrd (one
        recording, compacted, with the footer a killed supervisor's file lacks), by the Rerun CLI."""
        from .telemetry import optimize

        parts = [self.out / sv["rrd"] for sv in self._supervisors() if (self.out / sv["rrd"]).exists()]
        problem = optimize(parts, self.out / "telemetry.full.rrd")
        if problem is not None:
            print(f"fleet-gcs: could not merge the recordings: {problem}", file=sys.stderr)
            return None
        return "telemetry.full.rrd"

    def _persist_orders(self, tick: int) -> None:
        """Append the orders in force (and what `resume` would restore) to DIR/orders.jsonl, so a
        supervisor that takes over after a crash (`fleet-gcs attach`) serves the same latched orders."""
        line = {
            "tick": tick,
            "orders": payloads.encode_orders(self.orders_msg).decode(),
            "before_hold": None if self.before_hold is None else payloads.encode_orders(self.before_hold).decode(),
        }
        with open(self.out / "orders.jsonl", "a") as fh:
            fh.write(json.dumps(line) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def _send_orders(self, name: str, msg: payloads.OrdersMsg, tick: int) -> dict[str, Any]:
        """Latch the new orders, send them to every vessel's queryable, collect the answers."""
        data = payloads.seal(self.fleet_key, payloads.encode_orders(msg))
        self.orders_msg, self.orders_bytes = msg, data
        self._persist_orders(tick)
        with self.collector.lock:
            self.collector.history.append((tick, msg.orders))
        expected = self._live_vessels()
        acked, rejected = [], {}
        assert self.session is not None
        replies = self.session.get(
            zenoh_keys.vessel_orders(self.fleet), payload=data, timeout=ACK_TIMEOUT_S,
            target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
        )  # fmt: skip
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                ans = json.loads(payloads.unseal(self.fleet_key, reply.ok.payload.to_bytes()))
                vid = int(ans["vessel_id"])
            except (ValueError, KeyError, TypeError):  # PayloadError is a ValueError: a forged ack
                continue
            if ans.get("ok") and ans.get("seq") == msg.seq:
                acked.append(vid)
            else:
                rejected[str(vid)] = ans.get("reason", "rejected")
        self.orders_pub.put(data)  # late joiners and anyone who missed the query
        missing = sorted(set(expected) - set(acked) - {int(k) for k in rejected})
        expected_all = sorted(set(self.scn.vessel_ids))
        dead = sorted(set(expected_all) - set(expected))
        return {
            "ok": not missing and not rejected and not dead,
            "cmd": name,
            "seq": msg.seq,
            "acknowledged": sorted(acked),
            "missing": sorted(set(missing) | set(dead)),
            "rejected": rejected,
        }

    def _status(self) -> dict[str, Any]:
        assert self.session is not None
        live = set(self._live_vessels())
        rows = {}
        for reply in self.session.get(zenoh_keys.status(self.fleet), timeout=STATUS_TIMEOUT_S,
                                      target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE):  # fmt: skip
            if reply.ok is None:
                continue
            try:
                doc = json.loads(payloads.unseal(self.fleet_key, reply.ok.payload.to_bytes()))
                rows[int(doc["vessel_id"])] = doc
            except (ValueError, KeyError, TypeError):
                continue
        vessels = []
        for vid in self.scn.vessel_ids:
            doc = rows.get(vid)
            st = doc.get("state") if doc else None
            vessels.append({
                "id": vid,
                "alive": vid in live and doc is not None,
                "x": st[0] if st else None, "y": st[1] if st else None,
                "speed": math.hypot(st[3], st[4]) if st else None,
                "heading_deg": math.degrees(math.atan2(math.sin(st[2]), math.cos(st[2]))) if st else None,
                "state_age_s": doc.get("state_age_s") if doc else None,
                "mode": doc.get("mode") if doc else "lost",
                "orders_seq": doc.get("orders_seq") if doc else None,
            })  # fmt: skip
        return {"ok": True, "cmd": "status", "fleet": self.fleet, "sim_time_s": self._now_tick() * self.scn.timing.control_period_s,
                "orders_seq": self.orders_msg.seq, "holding": self.before_hold is not None, "vessels": vessels}  # fmt: skip

    def _drain_telemetry(self) -> None:
        """Hand every telemetry sample queued on the channel to the collector."""
        sub = self.telemetry_sub
        if sub is None:
            return
        while (sample := sub.try_recv()) is not None:
            self.collector.on_telemetry(sample)

    def _flush_telemetry(self, final: bool = False) -> None:
        """Send the ticks every reporting vessel has completed since the last flush to Rerun."""
        if self.telemetry is None:
            return
        last = self.collector.ticks if not self.endless else self.collector.max_tick
        k1 = last if final else min(self.collector.ready_tick(), last)
        k0 = self.telemetry.sent_until + 1
        if self.attached is not None and self.telemetry.sent_until < 0:
            with self.collector.lock:
                firsts = [min(r) for r in self.collector.rows.values() if r]
            if not firsts:
                return
            k0 = min(firsts)  # a supervisor that took over records from what it has seen
        if k1 >= k0:
            self.telemetry.send_ticks(self.collector.trajectory(self.scn, k0, k1), 0, k1 - k0)
            self.telemetry.sent_until = k1
            if not final:
                self.telemetry.sync()  # on disk now: a supervisor killed -9 loses at most a flush period

    def run(self) -> tuple[dict[str, Any], int]:
        (self.out / "logs").mkdir(parents=True, exist_ok=True)
        # The fleet key seals every Zenoh payload (orders, states, telemetry, commands): a peer
        # without it can neither command nor impersonate a vessel. 0600, in the run folder.
        fleet_key_file = self.out / "fleet.key"
        self.fleet_key = pm.read_key_file(str(fleet_key_file)) if fleet_key_file.exists() else pm.create_key_file(str(fleet_key_file))
        self.collector.key = self.fleet_key
        self.orders_bytes = payloads.seal(self.fleet_key, payloads.encode_orders(self.orders_msg))
        from .telemetry import RerunTelemetry

        self.telemetry = RerunTelemetry(
            self.scn, self.rrd_path, engine="sitl-" + ("lockstep" if self.lockstep else "realtime"),
            seed=self.scn.seed, viewer=self.viewer, url=self.viewer_url, recording_id=self.recording_id,
        )  # fmt: skip
        if self.telemetry.viewer_uri and self.progress:
            print(f"Rerun viewer: rerun --connect {self.telemetry.viewer_uri}", file=sys.stderr)
        if self.attached is not None:
            # Taking over: the children connect to the endpoint the dead supervisor listened on.
            listen, endpoints = self.attached["zenoh"].get("listen"), list(self.attached["zenoh"]["endpoints"])
            self.zenoh_router = bool(self.attached["zenoh"].get("router"))
        elif self.zenoh_router:
            listen, endpoints = None, [self._start_router()]
        elif self.connect or self.zenoh_config:
            listen, endpoints = None, list(self.connect or [])
        else:
            port = free_tcp_port()
            listen, endpoints = [f"tcp/127.0.0.1:{port}"], [f"tcp/127.0.0.1:{port}"]
        if self.attached is None:
            self.scenario_file.write_bytes(Path(self.scn.path).read_bytes())
        self.listen = listen
        connect = endpoints if self.zenoh_router else self.connect
        conf = session_config(listen=listen, connect=connect, config_file=self.zenoh_config,
                              mode="client" if self.zenoh_router else "peer")  # fmt: skip
        wall0 = time.perf_counter()
        outcome = "failed to start"
        with zenoh.open(conf) as session:
            self.session = session
            f = self.fleet
            self.telemetry_sub = session.declare_subscriber(zenoh_keys.telemetry(f), zenoh.handlers.RingChannel(TELEMETRY_CHANNEL_CAPACITY))
            decl = [
                session.declare_queryable(zenoh_keys.orders(f), lambda q: q.reply(zenoh_keys.orders(f), self.orders_bytes)),
                session.declare_queryable(zenoh_keys.gcs_command(f), self._on_command),
                # Pulled by the monitor loop (_drain_telemetry): no Python callback thread per sample.
                self.telemetry_sub,
                session.liveliness().declare_subscriber(zenoh_keys.alive(f), self.collector.on_liveliness, history=True),
                session.liveliness().declare_token(zenoh_keys.gcs_alive(f)),
            ]
            orders_pub = session.declare_publisher(zenoh_keys.orders(f))
            try:
                self.endpoints = endpoints
                self.orders_pub = orders_pub
                if self.attached is None:
                    self._launch(endpoints)
                    self._write_run_json(endpoints)
                    if not self.lockstep:
                        # One start instant for the whole fleet, a moment after every process is up.
                        self.orders_msg = dataclasses.replace(_orders_msg(self.scn, 2), start_at=time.time() + REALTIME_START_DELAY_S)
                        self.orders_bytes = payloads.seal(self.fleet_key, payloads.encode_orders(self.orders_msg))
                    self._persist_orders(0)
                    orders_pub.put(self.orders_bytes)
                else:
                    self._write_run_json(endpoints)
                outcome = self._monitor()
            except (RuntimeError, TimeoutError, OSError) as exc:
                print(f"fleet-gcs: error: {exc}", file=sys.stderr)
                outcome = f"failed to start: {exc}"
            finally:
                if self.progress:
                    print(file=sys.stderr)
                wall = time.perf_counter() - wall0
                if outcome != "complete":
                    self.terminate_children()
                else:
                    # Plants linger a moment for a lost final datagram, then exit by themselves.
                    for c in self.children:
                        if c.role in ("router", "relay"):
                            continue  # they serve until told to stop
                        try:
                            c.proc.wait(timeout=KILL_GRACE_S)
                        except subprocess.TimeoutExpired:
                            pass
                    self.terminate_children()
                self._drain_telemetry()
                for d in decl:
                    d.undeclare()
        return self._finish(outcome, wall)

    def _finish(self, outcome: str, wall: float) -> tuple[dict[str, Any], int]:
        if self.endless:
            # No fixed end: the run is as long as the fleet ran.
            K = max(self.collector.max_tick, 1)
            self.collector.ticks = K
            self.scn = dataclasses.replace(self.scn, duration_s=K * self.scn.timing.control_period_s)
        self._flush_telemetry(final=True)
        if self.telemetry is not None:
            self.telemetry.close()
        merged = self._merge_recordings() if self.attached is not None else None
        traj = self.collector.trajectory(self.scn)
        reported = {v: bool(traj["present"][:, i].any()) and int(np.nonzero(traj["present"][:, i])[0][-1])
                    for i, v in enumerate(self.scn.vessel_ids)}  # fmt: skip
        grace_ticks = round(2.0 / self.scn.timing.control_period_s) if self.endless or outcome == "down" else 0
        backfilled = self._backfill_from_tlogs(traj, self._finished_agents(grace_ticks))
        np.savez_compressed(self.out / "trajectory.npz", vessel_ids=np.array(self.scn.vessel_ids), **traj)
        processes = []
        for c in self.children:
            rep = read_report(c.log_path)
            processes.append({
                "role": c.role, "vessel_id": c.vessel_id, "pid": c.proc.pid, "exit_code": c.proc.returncode, "restarts": c.restarts,
                "counters": (rep or {}).get("counters"), "report": rep,
            })  # fmt: skip
        # Lost: its agent did not run to the end (it says so in its report), or, without a report,
        # its telemetry and tlog stop before the last tick.
        agent_last = {p["vessel_id"]: (p["report"] or {}).get("last_tick") for p in processes if p["role"] == "agent"}
        present_last = {v: (k if k is not False else -1) for v, k in reported.items()}  # telemetry only
        lost = sorted(
            v for v in self.scn.vessel_ids
            if max(agent_last.get(v) if agent_last.get(v) is not None else -1, present_last[v]) < self.scn.ticks - grace_ticks
        )  # fmt: skip
        agent_reports = [p["report"] for p in processes if p["role"] == "agent" and p["report"]]
        jit = [r["period_jitter"] for r in agent_reports if r.get("period_jitter", {}).get("p50_ms") is not None]
        extra = {
            "mode": "lockstep" if self.lockstep else "realtime",
            "fleet": self.fleet,
            "outcome": outcome,
            "supervisor_pid": os.getpid(),
            "processes": processes,
            "telemetry": {"received": self.collector.received, "malformed": self.collector.malformed,
                          "states_backfilled_from_tlogs": backfilled},  # fmt: skip
            "commands_refused": self.commands_refused,
            "plant_restarts": self.plant_restarts,
            "recordings": [sv["rrd"] for sv in self._supervisors()] + ([merged] if merged else []),
            "vessels_left_fleet": lost,
            "stale_states_used": int(traj["stale"].sum()),
        }
        c = self.collector
        if c.first_rx is not None and c.max_tick > 0 and c.last_rx > c.first_rx:
            # Wall time from the first to the last telemetry: the stepping itself, without the
            # seconds it takes to start 2N Python processes.
            stepping = c.last_rx - c.first_rx
            extra["stepping_wall_s"] = stepping
            extra["stepping_real_time_factor"] = c.max_tick * self.scn.timing.control_period_s / stepping
        if jit:
            extra["period_jitter_ms"] = {
                "p50": float(np.median([j["p50_ms"] for j in jit])),
                "p99": float(max(j["p99_ms"] for j in jit)),
                "max": float(max(j["max_ms"] for j in jit)),
                "missed_deadlines": int(sum(j.get("missed_deadlines") or 0 for j in jit)),
            }
        # A fleet brought down mid-run stops its vessels a tick or two apart: not lost.
        grace = 2.0 if self.endless or outcome == "down" else 0.0
        summary = summarize(self.scn, traj, engine="sitl-" + extra["mode"], seed=self.scn.seed, wall_time_s=wall,
                            extra=extra, lost_grace_s=grace)  # fmt: skip
        from .cli import _json_safe  # one JSON writer for every engine

        tmp = self.out / "summary.json.tmp"
        tmp.write_text(json.dumps(_json_safe(summary), indent=2, allow_nan=False) + "\n")
        tmp.replace(self.out / "summary.json")
        if outcome == "down":
            code = EXIT_OK if not summary["lost_vessels"] else EXIT_LOST
        elif self.interrupted or outcome == "interrupted":
            code = EXIT_INTERRUPTED
        elif outcome != "complete" or summary["lost_vessels"] or lost:
            code = EXIT_LOST
        elif summary["pair_violations"] or summary["obstacle_violations"]:
            code = EXIT_UNSAFE
        else:
            code = EXIT_OK
        return summary, code


def run_fleet(run: FleetRun) -> tuple[dict[str, Any], int]:
    """Run with SIGINT/SIGTERM turned into an orderly shutdown."""

    def _stop(signum: int, _frame: object) -> None:
        run.interrupted = True
        run.stop.set()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return run.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
