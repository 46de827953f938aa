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
import os
import shutil
import signal
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from model.scenario import Scenario
from protocols import mavlink as pm
from protocols import payloads, zenoh_keys
from protocols.zenoh_config import free_tcp_port, session_config

from . import package_version
from .collector import Collector, RouteBoard
from .command_service import CommandService, initial_orders
from .exit_codes import EXIT_LOST
from .launcher import STARTUP_TIMEOUT_S, Child, FleetOptions, Launcher
from .other_hosts import OtherHosts
from .record_keeper import RECORD_MAX_ROWS, TELEMETRY_CHANNEL_CAPACITY, RecordKeeper
from .run_folder import FLEET_KEY, RUN_JSON, SCENARIO_TOML, SUMMARY_JSON, claim, recording_files, write_json
from .summary import SCHEMA_VERSION, score
from .trajectory_store import RECORD_DIR, release, reserve
from .verdict import exit_code, left_the_fleet

ALL_HOLDING_S = 2.0  # every agent out of the roster for this long before the end: the run cannot advance
STALL_TIMEOUT_S = 30.0  # real time: no telemetry at all for this long ends the run as stalled (lockstep: a note)
REALTIME_START_DELAY_S = 1.5  # between the last process being up and the common real-time start
# Real time: this long after the run's planned end (its common start + duration, by the wall
# clock) the run is over, whoever is still running: an agent that far behind real time (an
# overloaded machine) is stopped with the rest instead of working off its backlog.
REALTIME_END_GRACE_S = 2.0


@dataclass
class Takeover:
    """What `fleet-gcs attach` found in a run folder whose supervisor died: the run goes on under
    a new supervisor with the same processes, orders and recording."""

    run_json: dict[str, Any]  # the dead supervisor's run.json
    children: list[Child]  # its processes, adopted
    history: list[tuple[int, payloads.OrdersMsg]]  # orders.jsonl: every order latched, and from which tick
    before_hold: payloads.OrdersMsg | None  # what `resume` would restore
    rrd_path: Path  # this supervisor's own recording (telemetry.attach-<n>.rrd)


class FleetRun:
    """One run of a fleet: its processes (Launcher), its record (Collector), its orders and
    commands (CommandService) and its Rerun recording; :meth:`run` runs it to the end."""

    def __init__(
        self,
        scn: Scenario,
        out_dir: Path,
        options: FleetOptions,
        *,
        progress: bool,
        viewer: str = "none",
        viewer_url: str | None = None,
        takeover: Takeover | None = None,
    ) -> None:
        self.scn = scn
        self.out = out_dir
        self.options = options
        self.fleet = options.fleet
        self.lockstep = options.lockstep
        self.progress = progress
        self.viewer, self.viewer_url = viewer, viewer_url
        self.stop = threading.Event()
        self.interrupted = False
        self.down_requested = False
        self.scenario_file = out_dir / SCENARIO_TOML
        self.launcher = Launcher(scn, out_dir, options, self.scenario_file)
        self.collector = Collector(scn.vessel_ids, scn.ticks, scn.timing.control_period_s)
        self.collector.history.append((0, scn.orders))
        self.collector.obstacle_history.append((0, scn.obstacles))
        self.collector.contact_history.append((0, scn.contacts))
        self.commands = CommandService(scn, self.fleet, self.collector, out_dir, self._on_down)
        self.takeover = takeover
        self.recording_id = str(uuid.uuid4())  # every supervisor of this run records into one recording
        self.rrd_path = out_dir / "telemetry.rrd"
        self.zenoh_router = options.zenoh_router
        if takeover is not None:
            self.recording_id = takeover.run_json.get("recording_id") or self.recording_id
            self.rrd_path = takeover.rrd_path
            self.zenoh_router = bool(takeover.run_json["zenoh"].get("router"))
            self.commands.take_over(takeover.history, takeover.before_hold)
            for child in takeover.children:
                self.launcher.adopt(child)
        self.listen: list[str] | None = None
        self.endpoints: list[str] = []
        self.folder_lock: int | None = None
        self.routes = RouteBoard(self.scn.vessel_ids, None)  # the fleet key is set with the collector's
        self.hosts = OtherHosts(scn, self.launcher, self.collector)
        self.record = RecordKeeper(
            scn, out_dir, options, self.collector, self.commands, self.routes, took_over=takeover is not None, on_failure=self.stop.set
        )
        self.phase = "running" if takeover is not None else "starting"
        self.unsupervised_end = False  # attach found the run over: its fleet finished without a supervisor
        self.ended_by_clock = False  # real time: the run's time ran out with agents still behind

    def claim_folder(self, *, overwrite: bool = False) -> None:
        """Own the run folder for the life of this process (run_folder.claim); raises RunFolderError."""
        self.folder_lock = claim(self.out, overwrite=overwrite, takeover=self.takeover is not None)

    @property
    def children(self) -> list[Child]:
        return self.launcher.children

    def _on_down(self) -> None:
        self.down_requested = True
        self.stop.set()

    # ------------------------------------------------------------------ the run folder

    def _supervisors(self) -> list[dict[str, Any]]:
        """Every supervisor of the run with its recording (this one's only if it records)."""
        mine = [] if self.unsupervised_end else [{"rrd": self.rrd_path.name}]
        return [*(self.takeover.run_json.get("supervisors", []) if self.takeover else []), *mine]

    def _write_run_json(self) -> None:
        opts = self.options
        supervisors = list(self.takeover.run_json.get("supervisors", [])) if self.takeover else []
        supervisors.append({"pid": os.getpid(), "started": time.time(), "rrd": self.rrd_path.name})
        doc = {
            "fleet": self.fleet,
            "phase": self.phase,  # "starting" while the children are started, then "running"
            "mode": opts.mode,
            "scenario": self.scn.name,
            "scenario_file": self.scn.path,
            "seed": self.scn.seed,
            "duration_s": self.scn.duration_s,
            "endless": opts.endless,
            "restart_plants": opts.restart_plants,
            "rt_priority": opts.rt_priority,
            "link_fault": None if opts.link_fault is None else {"drop": opts.link_fault[0], "delay_max_s": opts.link_fault[1]},
            "recording_id": self.recording_id,
            "zenoh": {
                "endpoints": self.endpoints,
                "listen": self.listen,
                "config_file": opts.zenoh_config,
                "router": self.zenoh_router,
                "state_exchange": opts.state_exchange,
            },
            "supervisor": {"pid": os.getpid()},
            "supervisors": supervisors,
            # Each child's endpoint ("mavlink", its first name, is kept for the tools that read it;
            # "endpoint" says the same for every role: a plant's MAVLink, the router's Zenoh, the
            # AIS link's UDP address).
            "processes": [
                {
                    "role": c.role,
                    "vessel_id": c.vessel_id,
                    "pid": c.proc.pid,
                    "mavlink": c.endpoint,
                    "endpoint": c.endpoint,
                    "log": str(c.log_path),
                }
                for c in self.children
            ],
        }
        write_json(self.out / RUN_JSON, doc)

    # ------------------------------------------------------------------ telemetry

    # ------------------------------------------------------------------ the run

    def _monitor(self) -> str:
        """Until every agent has exited; returns how the run ended."""
        agents = self.launcher.of_role("agent")
        remote = self.hosts.vessels()
        K = self.scn.ticks
        last_print = last_flush = last_stall_note = 0.0
        t0 = time.monotonic()
        all_holding_since: float | None = None
        caught_up = False  # the telemetry channel was empty at the last drain
        while not self.stop.is_set():
            # Done when every agent has exited, or has left the fleet (an agent whose plant died
            # holds and leaves the roster; it is stopped with the rest at the end).
            live = set(self.collector.live_vessels())
            if remote and not agents and self.hosts.done(remote, K):
                return "complete"  # a supervisor with no vessel of its own: the others' hosts ran them to the end
            if (
                agents
                and all(not c.alive() or (c.vessel_id not in live and c.vessel_id in self.collector.left) for c in agents)
                and (not remote or self.hosts.done(remote, K))
            ):
                if any(not c.alive() for c in agents):
                    return "complete"
                # Every agent is out of the roster and still running. At the end of a run that is
                # a moment (they are writing their reports); before the end, every one of them
                # holds without its plant, and nothing can advance any more. Judged on the
                # telemetry drained to the end: a supervisor behind the fleet (a 50-vessel lockstep
                # run) has the last ticks still queued when the agents leave.
                if not caught_up or self.collector.now_tick() >= K - 1:
                    all_holding_since = None
                else:
                    all_holding_since = all_holding_since or time.monotonic()
                    if time.monotonic() - all_holding_since > ALL_HOLDING_S:
                        return "no vessel left in the fleet"
            else:
                all_holding_since = None
            now = time.monotonic()
            with self.collector.lock:
                idle = now - self.collector.last_rx
                tick = self.collector.max_tick
            if idle > STALL_TIMEOUT_S and now - t0 > STARTUP_TIMEOUT_S and not self.options.endless:
                if not self.lockstep:
                    return "stalled"
                # Lockstep counts sim time only: a paused or debugged process is waited for.
                if now - last_stall_note > STALL_TIMEOUT_S:
                    with self.collector.lock:
                        newest = {vid: m.tick for vid, m in self.collector.latest.items()}
                    low = min(newest.values(), default=tick)
                    behind = sorted(v for v, k in newest.items() if k == low)
                    where = f"vessels {behind} at tick {low}, the others at {tick}" if low < tick else f"every vessel at tick {tick}"
                    print(
                        f"fleet-gcs: no progress for {idle:.0f} s of wall time: {where} (lockstep waits; "
                        "`fleet-gcs down` or Ctrl-C ends the run)",
                        file=sys.stderr,
                        flush=True,
                    )
                    last_stall_note = now
            # Rerun's cost is per column chunk (~12 per vessel and flush), not per row: a lockstep
            # fleet is flushed in chunks of at least FLUSH_MIN_TICKS, or after 2 s of wall time
            # once FLUSH_MIN_ROWS vessel-ticks are in, or after FLUSH_MAX_WAIT_S; real time every
            # 0.5 s, so a supervisor killed -9 loses at most that.
            if now - last_flush > 0.5 and (not self.lockstep or self.record.telemetry is None or self.record.flush_due(now - last_flush)):
                self.record.flush()
                last_flush = now
            if self.options.restart_plants:
                self.launcher.restart_dead_plants()  # run.json follows each new process (on_spawn)
            self.launcher.restart_dead_gcs_link()
            if self.progress and now - last_print > 0.5:
                alive = sum(c.alive() for c in agents)
                sim_t = max(tick, 0) * self.scn.timing.control_period_s
                print(
                    f"\r  sim {sim_t:7.2f} / {self.scn.duration_s:.2f} s   {sim_t / max(now - t0, 1e-9):6.1f}× real time"
                    f"   vessels alive {alive}/{len(agents)}",
                    end="",
                    file=sys.stderr,
                    flush=True,
                )
                last_print = now
            time.sleep(0.05)
            caught_up = self.record.drain()
            if tick >= K and all(not c.alive() for c in agents) and (not remote or self.hosts.done(remote, K)):
                return "complete"
            if self._past_realtime_end():
                late = sorted(c.vessel_id for c in agents if c.alive())
                print(f"fleet-gcs: the run's time is over; vessels {late} are behind real time and are stopped", file=sys.stderr)
                self.ended_by_clock = True
                return "complete"
        if self.record.disk_error is not None:
            return f"disk error: {self.record.disk_error}"
        return "down" if self.down_requested else "interrupted"

    def _announce_end(self, session: zenoh.Session, key: bytes, outcome: str) -> None:
        """Tell every agent that the run is over (RUN_END): those of the other hosts (`fleet-gcs
        join`) are no children of this process, and an endless fleet's would otherwise run on after
        `fleet-gcs down`. This host's own children are stopped by signal as well."""
        try:
            session.put(zenoh_keys.gcs_ended(self.fleet), payloads.seal(key, payloads.encode_run_end(outcome, time.time())))
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own ZError; the local stop goes on
            print(f"fleet-gcs: could not announce the run's end to the fleet: {exc}", file=sys.stderr)

    def _died(self) -> set[int]:
        """The vessels whose agent died: it left no report (one that stopped in order is not lost)."""
        return {c.vessel_id for c in self.launcher.of_role("agent") if c.report() is None}

    def _past_realtime_end(self) -> bool:
        """Real time with a fixed duration: the wall clock is past the run's end and its grace."""
        start = self.commands.orders_msg.start_at
        if self.lockstep or self.options.endless or start is None:
            return False
        return time.time() > start + self.scn.duration_s + REALTIME_END_GRACE_S

    def _endpoints(self) -> tuple[list[str] | None, list[str]]:
        """(listen, endpoints): where the supervisor's session listens and where the children connect."""
        opts = self.options
        if self.takeover is not None:
            # Taking over: the children connect to the endpoint the dead supervisor listened on.
            zen = self.takeover.run_json["zenoh"]
            return zen.get("listen"), list(zen["endpoints"])
        if opts.zenoh_router:
            return None, [self.launcher.start_router()]
        if opts.connect or opts.zenoh_config:
            return None, list(opts.connect or [])
        port = free_tcp_port()
        return [f"tcp/127.0.0.1:{port}"], [f"tcp/127.0.0.1:{port}"]

    def run(self) -> tuple[dict[str, Any], int]:
        if self.folder_lock is None:
            self.claim_folder()
        if self.takeover is not None and not any(c.alive() for c in self.children):
            # `attach` of a run its fleet finished unsupervised: nothing to command or record,
            # only the scorecard to write, from the dead supervisor's parts and the tlogs.
            self.unsupervised_end = True
            return self._finish("complete", 0.0)
        (self.out / "logs").mkdir(parents=True, exist_ok=True)
        reserve(self.out)  # room for the summary if the disk fills up during the run
        # The fleet key seals every Zenoh payload (orders, states, telemetry, commands): a peer
        # without it can neither command nor impersonate a vessel. 0600, in the run folder.
        fleet_key_file = self.out / FLEET_KEY
        fleet_key = pm.read_key_file(str(fleet_key_file)) if fleet_key_file.exists() else pm.create_key_file(str(fleet_key_file))
        self.collector.key = self.routes.key = fleet_key
        from .telemetry import RerunTelemetry

        self.record.telemetry = RerunTelemetry(
            self.scn,
            self.rrd_path,
            engine="sitl-" + self.options.mode,
            seed=self.scn.seed,
            viewer=self.viewer,
            url=self.viewer_url,
            recording_id=self.recording_id,
        )
        if self.record.telemetry.viewer_uri and self.progress:
            print(f"Rerun viewer: rerun --connect {self.record.telemetry.viewer_uri}", file=sys.stderr)
        # run.json before the first child, and again after each (Launcher.on_spawn): whatever
        # happens to this process, `fleet-gcs down --run DIR` finds every child it started.
        self.launcher.on_spawn = self._write_run_json
        if self.takeover is None:
            self._write_run_json()
        listen, endpoints = self._endpoints()
        if self.takeover is None:
            self.scenario_file.write_bytes(Path(self.scn.path).read_bytes())
        self.listen, self.endpoints = listen, endpoints
        connect = endpoints if self.zenoh_router else (list(self.options.connect) if self.options.connect else None)
        conf = session_config(
            listen=listen, connect=connect, config_file=self.options.zenoh_config, mode="client" if self.zenoh_router else "peer"
        )
        wall0 = time.perf_counter()
        outcome = "failed to start"
        with zenoh.open(conf) as session:
            f = self.fleet
            decl = self.commands.declare(session, fleet_key)
            # Pulled by the monitor loop (_drain_telemetry): no Python callback thread per sample.
            self.record.telemetry_sub = session.declare_subscriber(
                zenoh_keys.telemetry(f), zenoh.handlers.RingChannel(TELEMETRY_CHANNEL_CAPACITY)
            )
            decl += [
                self.record.telemetry_sub,
                session.declare_subscriber(zenoh_keys.route(f), self.routes.on_sample),
                session.liveliness().declare_subscriber(zenoh_keys.alive(f), self.collector.on_liveliness, history=True),
                session.liveliness().declare_token(zenoh_keys.gcs_alive(f)),
            ]
            try:
                self.endpoints = endpoints
                if self.takeover is None:
                    self.launcher.launch(endpoints)
                    self.phase = "running"
                    self._write_run_json()
                    if not self.lockstep:
                        self.hosts.wait_for_them(self.stop)
                        # One start instant for the whole fleet, a moment after every process is up.
                        self.commands.latch(dataclasses.replace(initial_orders(self.scn, 2), start_at=time.time() + REALTIME_START_DELAY_S))
                    self.commands.persist(0)
                    self.commands.publish()
                else:
                    self._write_run_json()
                outcome = self._monitor()
            except (RuntimeError, TimeoutError, OSError) as exc:
                print(f"fleet-gcs: error: {exc}", file=sys.stderr)
                outcome = f"failed to start: {exc}"
            finally:
                if self.progress:
                    print(file=sys.stderr)
                wall = time.perf_counter() - wall0
                self._announce_end(session, fleet_key, outcome)
                if outcome == "complete" and not self.ended_by_clock:
                    self.launcher.wait_for_exit()
                self.launcher.terminate()
                self.record.drain(budget_s=None)  # what the fleet sent before it stopped
                for d in decl:
                    d.undeclare()
        return self._finish(outcome, wall)

    def _finish(self, outcome: str, wall: float) -> tuple[dict[str, Any], int]:
        if outcome == "complete" and self.collector.received == 0 and not self.unsupervised_end:
            outcome = "nothing ran: no vessel reported a single tick"  # every agent exited without running
        planned_rows = (self.collector.ticks + 1) * len(self.scn.vessel_ids)
        if self.options.endless or (
            outcome != "complete"
            and self.collector.max_tick < self.collector.ticks
            and (outcome == "down" or planned_rows > RECORD_MAX_ROWS)
        ):
            # No fixed end, brought down by the operator (an ordinary end: nobody is lost for
            # stopping when told to, and nothing after the end is scored), or ended early with a
            # plan too long to hold: the run is as long as the fleet ran, so the record and the
            # scorecard are what ran, never what --duration planned.
            K = max(self.collector.max_tick, 1)
            self.collector.ticks = K
            self.scn = self.record.scn = dataclasses.replace(self.scn, duration_s=K * self.scn.timing.control_period_s)
        self.record.flush(final=True)
        if self.record.telemetry is not None:
            self.record.telemetry.close()
            if self.record.telemetry.failed and self.record.disk_error is None:
                print(f"fleet-gcs: error: {self.record.telemetry.failed}", file=sys.stderr)
        merged = self.record.merge_recordings([sv["rrd"] for sv in self._supervisors()]) if self.takeover is not None else None
        grace_ticks = round(2.0 / self.scn.timing.control_period_s) if self.options.endless or outcome == "down" else 0
        finished = self.launcher.finished_agents(self.scn.ticks, grace_ticks)
        try:
            store, reported, stale, backfilled = self.record.lay_out(finished, self._died(), in_memory=False)
        except OSError as exc:
            # A full disk: the record is laid out in memory instead (it holds at most
            # RECORD_MAX_ROWS vessel-ticks here), with the room set aside at the start freed.
            self.record.disk_failed(exc)
            shutil.rmtree(self.out / RECORD_DIR / "store", ignore_errors=True)
            release(self.out)
            if (self.collector.ticks + 1) * len(self.scn.vessel_ids) > RECORD_MAX_ROWS:
                return self._finish_without_record(outcome, exc)
            store, reported, stale, backfilled = self.record.lay_out(finished, self._died(), in_memory=True)
        processes = []
        for c in self.children:
            rep = c.report()
            processes.append(
                {
                    "role": c.role,
                    "vessel_id": c.vessel_id,
                    "pid": c.proc.pid,
                    "exit_code": c.proc.returncode,
                    "restarts": c.restarts,
                    "counters": (rep or {}).get("counters"),
                    "report": rep,
                }
            )
        # Lost: its agent did not run to the end (it says so in its report), or, without a report,
        # its telemetry and tlog stop before the last tick.
        agent_last = {p["vessel_id"]: (p["report"] or {}).get("last_tick") for p in processes if p["role"] == "agent"}
        lost = left_the_fleet(self.scn.vessel_ids, agent_last, reported, self.scn.ticks, grace_ticks)
        agent_reports = [p["report"] for p in processes if p["role"] == "agent" and p["report"]]
        jit = [r["period_jitter"] for r in agent_reports if r.get("period_jitter", {}).get("p50_ms") is not None]
        extra = {
            "mode": self.options.mode,
            "fleet": self.fleet,
            "outcome": outcome,
            "supervisor_pid": os.getpid(),
            "host": socket.gethostname(),
            "processes": processes,  # this host's; another host's are in its `fleet-gcs join` run folder's host.json
            "vessels_on_other_hosts": sorted(self.hosts.vessels()),
            "telemetry": {
                "received": self.collector.received,
                "malformed": self.collector.malformed,
                "states_backfilled_from_tlogs": backfilled,
                "adrift_states_from_tlogs": self.record.adrift_ticks,  # lost vessels' hulls after the loss
                "late_dropped": self.collector.late,
            },
            "commands_refused": self.commands.refused,
            "plant_restarts": self.launcher.plant_restarts,
            "recordings": [p.name for sv in self._supervisors() for p in recording_files(self.out / sv["rrd"])]
            + ([merged] if merged else []),
            "scored_after_the_run": self.unsupervised_end,  # by `attach`: the fleet finished unsupervised
            "vessels_left_fleet": lost,
            "stale_states_used": stale,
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
        grace = 2.0 if self.options.endless or outcome == "down" else 0.0
        try:
            summary = score(
                self.scn,
                store,
                engine="sitl-" + extra["mode"],
                seed=self.scn.seed,
                wall_time_s=wall,
                extra=extra,
                lost_grace_s=grace,
                obstacles_in_force=self.collector.obstacles_in_force(self.collector.ticks),
                contacts_in_force=self.collector.contacts_in_force(self.collector.ticks),
                assigned=self.routes.assigned(),
            )
        except OSError as exc:  # the disk store's scratch columns
            return self._finish_without_record(outcome, exc, extra)
        self.record.write_outputs(summary, store)
        unsafe = bool(summary["pair_violations"] or summary["obstacle_violations"] or summary["contact_violations"])
        code = exit_code(
            outcome,
            lost=lost,
            scored_lost=summary["lost_vessels"],
            unsafe=unsafe,
            disk_error=self.record.disk_error is not None,
            interrupted=self.interrupted,
        )
        return summary, code

    def _finish_without_record(self, outcome: str, exc: OSError, extra: dict[str, Any] | None = None) -> tuple[dict[str, Any], int]:
        """The run folder could not take the record (a full disk): say what was lost, keep the
        parts already on disk (`fleet-gcs attach` or a second try once there is room can still
        score them) and write the shortest summary that fits, if any does."""
        problem = f"{exc.strerror or exc} ({getattr(exc, 'filename', None) or self.out})"
        print(f"fleet-gcs: error: cannot write the run's record: {problem}; its parts stay in {self.out / RECORD_DIR}", file=sys.stderr)
        summary = {
            "schema_version": SCHEMA_VERSION,
            "package_version": package_version(),
            "scenario": self.scn.name,
            "engine": "sitl-" + self.options.mode,
            "seed": self.scn.seed,
            "outcome": outcome,
            "record_error": problem,
            "sim_time_s": self.collector.max_tick * self.scn.timing.control_period_s,
            **({k: extra[k] for k in ("processes", "telemetry", "vessels_left_fleet") if k in extra} if extra else {}),
        }
        try:
            write_json(self.out / SUMMARY_JSON, summary)
        except OSError as again:
            print(f"fleet-gcs: error: no summary either: {again.strerror or again}", file=sys.stderr)
        return summary, EXIT_LOST


def run_fleet(run: FleetRun) -> tuple[dict[str, Any], int]:
    """Run with SIGINT/SIGTERM turned into an orderly shutdown."""

    def _stop(signum: int, _frame: object) -> None:
        run.interrupted = True
        run.stop.set()

    from .interrupt import interrupted

    if interrupted():  # Ctrl-C while the command loaded, swallowed by a library: nothing starts
        raise KeyboardInterrupt
    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return run.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
