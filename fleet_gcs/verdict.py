"""The verdict of a fleet run, as pure functions of what the run left: which vessels left the fleet
before its end, and the exit code of `fleet-gcs up` (fleet_gcs/exit_codes.py). No I/O: the
supervisor (fleet_gcs/up.py) gathers the facts and applies them."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from .exit_codes import EXIT_INTERRUPTED, EXIT_LOST, EXIT_OK, EXIT_UNSAFE


def left_the_fleet(
    vessel_ids: Sequence[int], agent_last: Mapping[int, int | None], reported_last: Sequence[int], ticks: int, grace_ticks: int
) -> list[int]:
    """The vessels that did not run to the end: the last tick their agent says it ran
    (``agent_last``; None or absent: no report) and, without one, the last their telemetry and
    tlog reached (``reported_last``, in ``vessel_ids``' order; −1: never), before ``ticks −
    grace_ticks``."""
    last = dict(zip(vessel_ids, reported_last))
    return sorted(v for v in vessel_ids if max(agent_last.get(v) if agent_last.get(v) is not None else -1, last[v]) < ticks - grace_ticks)


def exit_code(
    outcome: str, *, lost: Sequence[int], scored_lost: Sequence[object], unsafe: bool, disk_error: bool, interrupted: bool
) -> int:
    """`fleet-gcs up`'s exit code: 3 when its record is incomplete (a full disk); for a run the
    operator brought down, 3 with a vessel lost, else 1 with a violation, else 0 (an ordinary
    end); 130 when interrupted; 3 when the run did not complete or a vessel was lost (by the
    scorecard, ``scored_lost``, or by its agent and telemetry, ``lost``); 1 with a violation;
    0 otherwise."""
    if disk_error:
        return EXIT_LOST
    if outcome == "down":
        return EXIT_LOST if scored_lost else EXIT_UNSAFE if unsafe else EXIT_OK
    if interrupted or outcome == "interrupted":
        return EXIT_INTERRUPTED
    if outcome != "complete" or scored_lost or lost:
        return EXIT_LOST
    return EXIT_UNSAFE if unsafe else EXIT_OK
