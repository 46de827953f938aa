"""What a run leaves in its folder, written and read in one place.

``fleet-gcs simulate --out DIR`` writes ``summary.json`` and ``trajectory.npz``; ``fleet-gcs up
--out DIR`` also writes ``run.json`` (how to find and take over the running fleet: its Zenoh
endpoints, processes and supervisors), ``orders.jsonl`` (every order the supervisor latched, so a
supervisor that takes over serves the same ones), ``scenario.toml`` (the copy the children read),
``fleet.key`` and ``mavlink.key`` (0600), ``logs/``, ``ports/`` and one ``vessel-<id>.tlog`` per
plant; while it runs, ``record/`` holds the trajectory in parts (fleet_gcs.trajectory_store). JSON is written to a temporary file and renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import math
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from protocols import payloads

from .trajectory_store import DiskStore, write_npz

RUN_JSON = "run.json"
SUMMARY_JSON = "summary.json"
TRAJECTORY_NPZ = "trajectory.npz"
ORDERS_JSONL = "orders.jsonl"
SCENARIO_TOML = "scenario.toml"
FLEET_KEY = "fleet.key"
MAVLINK_KEY = "mavlink.key"
LOCK = "supervisor.lock"  # held (flock) by the one supervisor of the run; holds its pid


class RunFolderError(ValueError):
    """A run folder's file that cannot be used; the message names the file and the problem."""

    @classmethod
    def held(cls, out_dir: Path, holder: str) -> RunFolderError:
        """The refusal of a folder that another live supervisor (pid ``holder``) holds."""
        return cls(
            f"{out_dir} is the folder of a running fleet (its supervisor, pid {holder}, holds it): "
            "command it with `fleet-gcs status|down --run`, or choose another --out"
        )


def claim(out_dir: Path, *, overwrite: bool = False, takeover: bool = False) -> int:
    """Make ``out_dir`` this supervisor's run folder, and return the descriptor of its lock
    (keep it open: the kernel releases the lock when the process ends, even by kill -9).

    Refused (RunFolderError, nothing changed) when another live supervisor holds the folder, when
    it is not a directory or cannot be written, or, unless ``overwrite`` (which clears it) or
    ``takeover`` (`fleet-gcs attach`), when it holds files of another run."""
    if str(out_dir) in ("", "."):
        raise RunFolderError("--out must name a run folder (not the current directory)")
    if out_dir.exists() and not out_dir.is_dir():
        raise RunFolderError(f"--out {out_dir}: exists and is not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        created = not (out_dir / LOCK).exists()
        fd = os.open(out_dir / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise RunFolderError(f"--out {out_dir}: cannot be written ({exc.strerror or exc})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        raise RunFolderError.held(out_dir, holder) from None
    try:
        if not takeover:
            others = sorted(p.name for p in out_dir.iterdir() if p.name != LOCK)
            if others and not overwrite:
                shown = ", ".join(others[:5]) + (", …" if len(others) > 5 else "")
                raise RunFolderError(f"{out_dir} holds another run ({shown}): give --overwrite to clear it, or choose another --out")
            for name in others:  # --overwrite: nothing of the old run may mix into the new one
                path = out_dir / name
                shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
    except OSError as exc:
        os.close(fd)
        raise RunFolderError(f"--out {out_dir}: cannot be written ({exc.strerror or exc})") from None
    except RunFolderError:
        os.close(fd)
        if created:
            (out_dir / LOCK).unlink(missing_ok=True)  # a refused folder is left as it was
        raise
    return fd


def lock_holder(out_dir: Path) -> str | None:
    """The pid (as written) of the supervisor that holds ``out_dir`` now, or None when none does."""
    try:
        fd = os.open(out_dir / LOCK, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return os.read(fd, 64).decode(errors="replace").strip() or "unknown"
    finally:
        os.close(fd)
    return None


def json_safe(value: Any) -> Any:
    """Non-finite floats become null, so summary.json is strict JSON even for a diverged run."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: Path, doc: Any) -> None:
    """``doc`` as strict, indented JSON at ``path``, replaced at once (never half written)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(json_safe(doc), indent=2, allow_nan=False) + "\n")
    tmp.replace(path)


def tlog_path(out_dir: Path, vessel_id: int) -> Path:
    return out_dir / f"vessel-{vessel_id}.tlog"


def write_outputs(out_dir: Path, summary: dict[str, Any], traj: dict[str, np.ndarray], vessel_ids: Sequence[int]) -> None:
    """The scorecard and the trajectory of a run, as every engine writes them."""
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out_dir / TRAJECTORY_NPZ, vessel_ids=np.array(vessel_ids), **traj)
    write_json(out_dir / SUMMARY_JSON, summary)


def write_stored_outputs(out_dir: Path, summary: dict[str, Any], store: DiskStore, names: list[str], vessel_ids: Sequence[int]) -> None:
    """:func:`write_outputs` for a trajectory on disk (a `fleet-gcs up` run), streamed a window at
    a time. The scorecard first: it is small, and on a full disk the one file worth having."""
    write_json(out_dir / SUMMARY_JSON, summary)
    write_npz(out_dir / TRAJECTORY_NPZ, store, names, {"vessel_ids": np.array(vessel_ids)})


def append_orders(
    out_dir: Path,
    tick: int,
    orders: payloads.OrdersMsg,
    before_hold: payloads.OrdersMsg | None,
    previous: payloads.OrdersMsg | None = None,
) -> None:
    """One line of orders.jsonl: the orders in force from ``tick`` on and what `resume` would
    restore, on disk (fsync) before any vessel is told.

    Contacts are written as they change, not on every line (issue 28: with 500 contacts every
    order carried all of them, and the file grew quadratically): given the ``previous`` line's
    orders, a line says which ships were added (in full) and which ids were removed since; the
    first line (``previous`` None) lists them all. ``before_hold`` carries no contacts (`resume`
    keeps those in force)."""
    line: dict[str, Any] = {"tick": tick}
    if previous is None:
        line["orders"] = payloads.encode_orders(orders).decode()
    else:
        before = {c.id: c for c in previous.contacts}
        now = [c.id for c in orders.contacts]
        added = [c for c in orders.contacts if before.get(c.id) != c]  # new, or changed
        still = set(now)
        removed = [cid for cid in before if cid not in still]
        line["orders"] = payloads.encode_orders(dataclasses.replace(orders, contacts=tuple(added))).decode()
        line["contacts_removed"] = removed
        if _contact_order([c.id for c in previous.contacts], removed, [c.id for c in added]) != now:
            line["contacts_order"] = now  # only where the order is not the plain one
    line["before_hold"] = None if before_hold is None else payloads.encode_orders(dataclasses.replace(before_hold, contacts=())).decode()
    with open(out_dir / ORDERS_JSONL, "a") as fh:
        fh.write(json.dumps(line) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _contact_order(before: list[str], removed: list[str], added: list[str]) -> list[str]:
    """The plain order of contacts after a change: those before (less the removed, a changed one
    where it was), then the new ones."""
    gone = set(removed)
    out = [cid for cid in before if cid not in gone]
    return out + [cid for cid in added if cid not in set(out)]


def load_orders(out_dir: Path) -> tuple[list[tuple[int, payloads.OrdersMsg]], payloads.OrdersMsg | None]:
    """(history, before_hold) from orders.jsonl; every line must decode except a last one cut
    short by a crash. Raises RunFolderError."""
    path = out_dir / ORDERS_JSONL
    history: list[tuple[int, payloads.OrdersMsg]] = []
    before_hold = None
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file (the run's latched orders)") from None
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            doc = json.loads(line)
            msg = payloads.decode_orders(doc["orders"].encode())
            if "contacts_removed" in doc and history:  # contacts as they changed since the line before
                prev = history[-1][1].contacts
                kept = {c.id: c for c in prev}
                kept.update({c.id: c for c in msg.contacts})
                order = doc.get("contacts_order") or _contact_order(
                    [c.id for c in prev], doc["contacts_removed"], [c.id for c in msg.contacts]
                )
                msg = dataclasses.replace(msg, contacts=tuple(kept[cid] for cid in order))
            before_hold = payloads.decode_orders(doc["before_hold"].encode()) if doc.get("before_hold") else None
            history.append((int(doc["tick"]), msg))
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            if n == len(lines):
                break  # a line cut short by the crash: the one before it is in force
            raise RunFolderError(f"{path}, line {n}: not an orders record ({exc})") from None
    if not history:
        raise RunFolderError(f"{path}: holds no orders")
    return history, before_hold


def run_is_up(out_dir: Path) -> bool:
    """run.json says every child of the run has started (``phase`` running)."""
    try:
        return json.loads((out_dir / RUN_JSON).read_text()).get("phase") == "running"
    except (OSError, ValueError, AttributeError):
        return False


def read_run_json(out_dir: Path) -> dict[str, Any]:
    """run.json of a `fleet-gcs up` run, with the keys every reader needs checked. Raises RunFolderError."""
    path = out_dir / RUN_JSON
    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict):
            raise TypeError("not a JSON object")
        fleet, endpoints = doc["fleet"], doc["zenoh"]["endpoints"]  # what every reader uses
        if not isinstance(fleet, str) or not isinstance(endpoints, list):
            raise TypeError(f"fleet must be a string and zenoh.endpoints a list, got {fleet!r}, {endpoints!r}")
    except FileNotFoundError:
        raise RunFolderError(f"{path}: no such file (is it the folder of a fleet-gcs up run?)") from None
    except OSError as exc:  # a directory, unreadable, …
        raise RunFolderError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise RunFolderError(f"{path}: not a run.json written by fleet-gcs up ({exc})") from None
    return doc


def part_path(first: Path, k: int) -> Path:
    """The file of part ``k`` (0: the first) of the recording whose first file is ``first``:
    telemetry.rrd, telemetry.2.rrd, telemetry.3.rrd, ..."""
    return first if k == 0 else first.with_name(f"{first.stem}.{k + 1}{first.suffix}")


def recording_files(first: Path) -> list[Path]:
    """The files of the recording that starts at ``first``, in order, as far as they exist."""
    files = []
    while (path := part_path(first, len(files))).exists():
        files.append(path)
    return files


def open_command(files: Sequence[Path]) -> str:
    """The command that opens a recording's files in the viewer, as one recording."""
    if len(files) <= 1:
        return f"rerun {files[0]}" if files else "rerun"
    first = files[0]
    return f"rerun {first} {first.with_name(f'{first.stem}.[0-9]*{first.suffix}')}"
