"""The record keeping of a fleet's run (`fleet-gcs up`): telemetry from the channel to the
collector, ticks from the collector to the Rerun recording and to the record on disk, and at the
end the record laid out as one store, written as the files `simulate` writes.

A write to the run folder that fails (a full disk, most often) is said once and ends the run
(``on_failure``); the run is then scored from what the record holds.
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from model.scenario import Scenario

from .collector import Collector, RouteBoard, vessel_layout
from .command_service import CommandService
from .launcher import FleetOptions
from .run_folder import SUMMARY_JSON, recording_files, tlog_path, write_json, write_stored_outputs
from .trajectory_store import RECORD_DIR, DiskStore, Store, assemble, backfill_adrift, backfill_from_tlogs, part_ticks, release

# Samples queued between two drains of the monitor loop; a ring, so a slow supervisor drops the
# oldest telemetry and never holds Zenoh's threads (the agents publish it with DROP anyway). 6.5 s
# of 50 vessels in real time. Not more: zenoh's ring keeps each slot's last sample until it is
# overwritten, and at 1 << 16 slots that was 26 MB of the supervisor's memory, filled in the first
# 4 minutes of a 6-vessel run (the growth bench/ENDLESS.md once counted against the recording).
TELEMETRY_CHANNEL_CAPACITY = 1 << 14
# Completed ticks go to the record on disk a part at a time (trajectory_store.part_ticks), and at
# least this often: a supervisor killed -9 loses no more telemetry than that (the tlogs keep the states).
ARCHIVE_PERIOD_S = 10.0
DRAIN_BUDGET_S = 0.25  # the monitor loop's longest turn at handing telemetry to the collector
FLUSH_MIN_TICKS = 100  # lockstep: rows per Rerun flush (2 s of sim time at 50 Hz)
# Lockstep, a fleet too slow to fill FLUSH_MIN_TICKS in 2 s of wall time: flushed once it has
# this many vessel-ticks, at the latest after FLUSH_MAX_WAIT_S (Rerun's cost is per call, about 12
# per vessel and flush: 50 vessels flushed every 2 s at 0.06x sent 6 ticks a call).
FLUSH_MIN_ROWS = 600
FLUSH_MAX_WAIT_S = 10.0
# A run that ends early is scored over its planned duration (the vessels that stopped are lost)
# while that is at most this many vessel-ticks (about 0.2 kB each in the record on disk); a longer
# plan is cut to what ran, so a Ctrl-C'd `--duration 1e6` does not lay out 58 GB of empty rows.
RECORD_MAX_ROWS = 2_000_000


class RecordKeeper:
    """Where a run's telemetry goes: the collector, the Rerun recording (``telemetry``, once the
    run opens it) and the record on disk, flushed and archived as the run goes on."""

    def __init__(
        self,
        scn: Scenario,
        out: Path,
        options: FleetOptions,
        collector: Collector,
        commands: CommandService,
        routes: RouteBoard,
        *,
        took_over: bool,
        on_failure: Callable[[], None],
    ) -> None:
        self.scn = scn  # the run's scenario; its duration is cut to what ran when a run ends early
        self.out = out
        self.options = options
        self.collector = collector
        self.commands = commands
        self.routes = routes
        self.took_over = took_over  # a supervisor that took over records from what it has seen
        self.on_failure = on_failure
        self.telemetry: Any = None  # RerunTelemetry
        self.telemetry_sub: Any = None  # the Zenoh channel of the fleet's telemetry
        self.disk_error: str | None = None  # a write to the run folder failed: the run ends
        self.archived_at = time.monotonic()  # when completed ticks last went to the record on disk
        self.adrift_ticks = 0

    def drain(self, budget_s: float | None = DRAIN_BUDGET_S) -> bool:
        """Hand the telemetry samples queued on the channel to the collector, for at most
        ``budget_s`` (None: until it is empty): an overloaded supervisor still gets round its
        loop (the run's clock, commands, Ctrl-C) while the fleet keeps publishing. True: the
        channel is empty (the collector is as far as the fleet's telemetry has come)."""
        sub = self.telemetry_sub
        if sub is None:
            return True
        until = None if budget_s is None else time.monotonic() + budget_s
        while (sample := sub.try_recv()) is not None:
            self.collector.on_telemetry(sample)
            if until is not None and time.monotonic() > until:
                return False
        return True

    def flush(self, final: bool = False) -> None:
        """Send the ticks every reporting vessel has completed since the last flush to Rerun,
        then hand what is in the recording to the run's record on disk (:meth:`_archive`)."""
        last = self.collector.ticks if not self.options.endless else self.collector.max_tick
        k1 = last if final else min(self.collector.ready_tick(), last)
        if self.telemetry is not None:
            k0 = self.telemetry.sent_until + 1
            if self.took_over and self.telemetry.sent_until < 0:
                first = self.collector.first_held_tick()
                if first is None:
                    return
                k0 = first  # a supervisor that took over records from what it has seen
            if k1 >= k0:
                self.telemetry.send_ticks(self.collector.trajectory(self.scn, k0, k1), 0, k1 - k0)
                self.telemetry.sent_until = k1
                hulls = self.commands.hulls
                in_force = self.commands.orders_msg
                t1 = k1 * self.scn.timing.control_period_s
                if in_force.contacts != tuple(tr for tr, _ in self.telemetry.ships):
                    self.telemetry.set_ships(t1, in_force.contacts)  # `contact add|remove` since the last flush
                if hulls is not None and hulls.latest and not final:  # at the end every agent has left
                    self.telemetry.send_lost_hulls(t1, hulls.lost_hulls(set(self.collector.live_vessels()), t1, in_force.cleared))
                for route in self.routes.take_new():
                    self.telemetry.send_route(route.tick * self.scn.timing.control_period_s, route.vessel_id, route.points)
                if not final:
                    self.telemetry.sync()  # on disk now: a supervisor killed -9 loses at most a flush period
                    if self.telemetry.failed:
                        self.disk_failed(OSError(self.telemetry.failed))
            k1 = min(k1, self.telemetry.sent_until)
        self._archive(k1, final)

    def _archive(self, k1: int, final: bool) -> None:
        """Completed ticks up to ``k1`` to the run's record on disk, a part at a time (at the end,
        whatever is held): the supervisor's memory does not grow with the run's length."""
        c = self.collector
        now = time.monotonic()
        if final:
            with c.lock:
                k1 = max(c.max_tick, c.archived_until)
        elif k1 <= c.archived_until or (
            k1 - c.archived_until < part_ticks(len(self.scn.vessel_ids)) and now - self.archived_at < ARCHIVE_PERIOD_S
        ):
            return
        self.archived_at = now
        try:
            c.archive(self.out, self.scn, k1)
        except OSError as exc:
            self.disk_failed(exc)

    def disk_failed(self, exc: OSError) -> None:
        """A write to the run folder failed (a full disk, most often): end the run, saying so once."""
        if self.disk_error is None:
            self.disk_error = f"{exc.strerror or exc} ({getattr(exc, 'filename', None) or self.out})"
            print(f"fleet-gcs: error: cannot write the run folder: {self.disk_error}; ending the run", file=sys.stderr, flush=True)
        self.on_failure()

    def flush_due(self, since_flush: float) -> bool:
        """Lockstep: FLUSH_MIN_TICKS ticks are ready, or FLUSH_MIN_ROWS vessel-ticks after 2 s, or
        anything after FLUSH_MAX_WAIT_S of wall time since the last flush."""
        assert self.telemetry is not None
        ready = self.collector.ready_tick() - self.telemetry.sent_until
        return (
            ready >= FLUSH_MIN_TICKS
            or (since_flush > 2.0 and ready * len(self.scn.vessel_ids) >= FLUSH_MIN_ROWS)
            or since_flush > FLUSH_MAX_WAIT_S
        )

    def lay_out(self, finished: set[int], died: set[int], *, in_memory: bool) -> tuple[Store, list[int], int, int]:
        """The run's record as one store: every part on disk, what the collector still holds
        (the parts a full disk refused), and the tlogs' states where telemetry is missing.
        Returns (store, last tick each vessel reported, stale states used, states from tlogs)."""
        n = len(self.scn.vessel_ids)
        first = self.collector.first_held_tick()
        held = [] if first is None else [(first, self.collector.vessel_columns(first, max(self.collector.max_tick, first)))]
        store, _ = assemble(
            self.out,
            self.scn.ticks + 1,
            n,
            vessel_layout(n),
            lambda a, b, cols: self.collector.derived_columns(self.scn, a, b, cols),
            held=held,
            in_memory=in_memory,
        )
        reported, stale = last_reported(store)  # telemetry only, before the tlogs fill gaps
        tlogs = {v: tlog_path(self.out, v) for v in self.scn.vessel_ids}
        ids, dt = list(self.scn.vessel_ids), self.scn.timing.control_period_s
        backfilled = backfill_from_tlogs(store, tlogs, ids, dt, finished)
        # A lost vessel's hull stays on the water: its plant's track after the loss, marked adrift.
        # Lost: its agent died (``died``: it left no report); one that stopped in order is not adrift.
        lost = {v: k for v, k in zip(ids, reported) if v not in finished and v in died and k >= 0}
        self.adrift_ticks = backfill_adrift(store, tlogs, ids, dt, lost)
        return store, reported, stale, backfilled

    def write_outputs(self, summary: dict[str, Any], store: Store) -> None:
        """summary.json and trajectory.npz, the files `simulate` writes; then the parts and the store
        go. On a full disk the room set aside is freed for the summary, and the parts stay."""
        try:
            write_stored_outputs(self.out, summary, store, list(vessel_layout(1)) + ["t", "target", "tau_applied"], self.scn.vessel_ids)
        except OSError as exc:
            self.disk_failed(exc)
            if isinstance(store, DiskStore):
                store.remove()
            release(self.out)
            summary["record_error"] = self.disk_error
            try:
                write_json(self.out / SUMMARY_JSON, summary)
                print(
                    f"fleet-gcs: the summary is written; trajectory.npz is not (its parts stay in {self.out / RECORD_DIR})", file=sys.stderr
                )
            except OSError as again:
                print(f"fleet-gcs: error: no summary either: {again.strerror or again}", file=sys.stderr)
            return
        shutil.rmtree(self.out / RECORD_DIR, ignore_errors=True)

    def merge_recordings(self, recordings: list[str]) -> str | None:
        """After a take-over: every supervisor's .rrd merged into DIR/telemetry.full.rrd (one
        recording, compacted, with the footer a killed supervisor's file lacks), by the Rerun CLI."""
        from .telemetry import optimize

        parts = [path for rrd in recordings for path in recording_files(self.out / rrd)]  # each with its parts
        problem = optimize(parts, self.out / "telemetry.full.rrd")
        if problem is not None:
            print(f"fleet-gcs: could not merge the recordings: {problem}", file=sys.stderr)
            return None
        return "telemetry.full.rrd"


def last_reported(store: Store) -> tuple[list[int], int]:
    """(the last tick each vessel has a row at, -1 for none; how many stale states the law used)."""
    last = np.full(store.fields["present"][0][0], -1)
    stale = 0
    for a, b in store.windows():
        present = store.read("present", a, b)
        last = np.where(present.any(axis=0), a + (b - a - 1) - np.argmax(present[::-1], axis=0), last)
        stale += int(store.read("stale", a, b).sum())
    return [int(k) for k in last], stale
