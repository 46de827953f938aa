"""A `fleet-gcs up` run's trajectory on disk, so the supervisor's memory is bounded by a window
of ticks, whatever the run's length (issue 14: an endless run goes on for days).

During the run the collector hands its completed ticks over in parts
(``record/part-<k0>-<k1>.npz``, uncompressed, one per PART_ROWS vessel-ticks) and forgets them. At
the end :func:`assemble` lays every part into a :class:`DiskStore` (one ``.npy`` file per field,
row k = tick k), the tlog backfill and the scorecard read and write it a window at a time, and
:func:`write_npz` streams it into ``trajectory.npz`` (the same file ``simulate`` writes). A
supervisor killed mid-run leaves its parts, so one that takes over (`fleet-gcs attach`) scores
the whole run, not only what it saw.
"""

from __future__ import annotations

import os
import shutil
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

RECORD_DIR = "record"
PART_ROWS = 20_000  # vessel-ticks per part: about 4 MB on disk, a few tens of MB of telemetry in memory
WINDOW_ROWS = 100_000  # vessel-ticks per window when the record is assembled and scored
RESERVE_BYTES = 8 << 20  # room set aside for the end of a run on a disk that fills up


def part_ticks(n_vessels: int) -> int:
    """Ticks per part for a fleet of ``n_vessels``."""
    return max(100, PART_ROWS // max(n_vessels, 1))


def window_ticks(n_vessels: int) -> int:
    return max(256, WINDOW_ROWS // max(n_vessels, 1))


def write_part(out_dir: Path, k0: int, arrays: dict[str, np.ndarray]) -> Path:
    """Ticks k0… of the run (``arrays`` row 0 is tick k0), on disk before the collector forgets
    them. Written to a temporary name and renamed: a reader never sees half a part. Raises OSError
    (a full disk among others)."""
    folder = out_dir / RECORD_DIR
    folder.mkdir(exist_ok=True)
    k1 = k0 + len(arrays["present"]) - 1
    path = folder / f"part-{k0:010d}-{k1:010d}.npz"
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)  # a full disk: leave the room there was
        raise
    return path


def parts(out_dir: Path) -> list[tuple[int, int, Path]]:
    """(k0, k1, path) of every complete part in the run folder, in tick order."""
    found = []
    for path in sorted((out_dir / RECORD_DIR).glob("part-*-*.npz")):
        try:
            _, a, b = path.stem.split("-")
            found.append((int(a), int(b), path))
        except ValueError:
            continue  # not a part's name
    return sorted(found)


class _Store:
    """What both stores share: the windows, scratch columns and the membership test."""

    rows: int
    window: int
    fields: dict[str, tuple[tuple[int, ...], np.dtype]]

    def create(self, name: str, row_shape: tuple[int, ...], dtype: np.dtype | type, fill: float | int | bool = 0) -> None:
        raise NotImplementedError

    def __contains__(self, name: object) -> bool:
        return name in self.fields

    def scratch(self, name: str, row_shape: tuple[int, ...]) -> None:
        self.create(name, row_shape, np.float64, np.nan)

    def windows(self) -> Iterable[tuple[int, int]]:
        for a in range(0, self.rows, self.window):
            yield a, min(a + self.window, self.rows)


class DiskStore(_Store):
    """A trajectory as one ``.npy`` file per field, read and written a window of ticks at a time
    through short-lived memory maps (the pages go back to the page cache after each call)."""

    def __init__(self, folder: Path, rows: int, window: int) -> None:
        self.folder = folder
        self.rows = rows
        self.window = window
        self.fields = {}
        folder.mkdir(parents=True, exist_ok=True)

    def _path(self, name: str) -> Path:
        return self.folder / f"{name}.npy"

    def create(self, name: str, row_shape: tuple[int, ...], dtype: np.dtype | type, fill: float | int | bool = 0) -> None:
        dtype = np.dtype(dtype)
        m = np.lib.format.open_memmap(self._path(name), mode="w+", dtype=dtype, shape=(self.rows, *row_shape))
        for a in range(0, self.rows, self.window):
            m[a : a + self.window] = fill
        m.flush()
        del m
        self.fields[name] = (row_shape, dtype)

    def read(self, name: str, k0: int, k1: int) -> np.ndarray:
        m = np.load(self._path(name), mmap_mode="r")
        try:
            return np.array(m[k0:k1])
        finally:
            del m

    def write(self, name: str, k0: int, values: np.ndarray) -> None:
        m = np.load(self._path(name), mmap_mode="r+")
        try:
            m[k0 : k0 + len(values)] = values
            m.flush()
        finally:
            del m

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


class MemStore(_Store):
    """The same in memory: an in-process run's arrays (``arrays``, read in one window unless told
    otherwise), or the fallback when the disk cannot take the store (it is full). Reads are
    views of the arrays."""

    def __init__(self, rows: int, window: int | None = None, arrays: dict[str, np.ndarray] | None = None) -> None:
        self.rows = rows
        self.window = max(rows, 1) if window is None else window
        self.arrays = dict(arrays or {})
        self.fields = {name: (a.shape[1:], a.dtype) for name, a in self.arrays.items()}

    def create(self, name: str, row_shape: tuple[int, ...], dtype: np.dtype | type, fill: float | int | bool = 0) -> None:
        self.arrays[name] = np.full((self.rows, *row_shape), fill, dtype=dtype)
        self.fields[name] = (row_shape, np.dtype(dtype))

    def read(self, name: str, k0: int, k1: int) -> np.ndarray:
        return self.arrays[name][k0:k1]

    def write(self, name: str, k0: int, values: np.ndarray) -> None:
        self.arrays[name][k0 : k0 + len(values)] = values

    def remove(self) -> None:
        self.arrays.clear()


Store = DiskStore | MemStore


def reserve(out_dir: Path, nbytes: int = RESERVE_BYTES) -> None:
    """Set room aside in the run folder (``record/reserve``) for the end of the run: on a full
    disk, :func:`release` frees it so the summary and what the supervisor holds can still be
    written. Best effort: a disk already too full for it is noticed later."""
    folder = out_dir / RECORD_DIR
    try:
        folder.mkdir(exist_ok=True)
        fd = os.open(folder / "reserve", os.O_WRONLY | os.O_CREAT, 0o644)
        try:
            os.posix_fallocate(fd, 0, nbytes)
        finally:
            os.close(fd)
    except OSError:
        (folder / "reserve").unlink(missing_ok=True)


def release(out_dir: Path) -> None:
    (out_dir / RECORD_DIR / "reserve").unlink(missing_ok=True)


def assemble(
    out_dir: Path,
    rows: int,
    n_vessels: int,
    layout: dict[str, tuple[tuple[int, ...], type, float | int | bool]],
    derive: Callable[[int, int, dict[str, np.ndarray]], dict[str, np.ndarray]],
    *,
    held: Sequence[tuple[int, dict[str, np.ndarray]]] = (),
    in_memory: bool = False,
) -> tuple[Store, int]:
    """Every part of the run folder laid into a store of ``rows`` ticks (a later part's present
    rows over an earlier one's), and the columns ``derive(k0, k1, window)`` computes from the
    vessels' own (the time, the target, the applied τ). ``layout``: name → (shape of one tick's
    row, dtype, fill). ``held``: (k0, columns) not written as parts (the collector's, when the
    disk refused them), laid last. On disk (``record/store``) unless ``in_memory``. Returns the
    store and how many present vessel-ticks the parts held."""
    window = window_ticks(n_vessels)
    store: Store = MemStore(rows, window) if in_memory else DiskStore(out_dir / RECORD_DIR / "store", rows, window)
    for name, (shape, dtype, fill) in layout.items():
        store.create(name, shape, dtype, fill)
    filled = 0
    on_disk = [(k0, k1, path) for k0, k1, path in parts(out_dir)]
    in_mem = [(k0, k0 + len(cols["present"]) - 1, cols) for k0, cols in held]
    for k0, k1, src in [*on_disk, *in_mem]:
        a, b = max(k0, 0), min(k1 + 1, rows)
        if b <= a:
            continue
        if isinstance(src, Path):
            with np.load(src) as z:
                part = {name: z[name][a - k0 : b - k0] for name in layout if name in z.files}
        else:
            part = {name: src[name][a - k0 : b - k0] for name in layout if name in src}
        mask = part["present"]
        filled += int(mask.sum())
        for name, values in part.items():
            old = store.read(name, a, b)
            keep = mask.reshape(mask.shape + (1,) * (values.ndim - mask.ndim))
            store.write(name, a, np.where(keep, values, old))
    for a, b in store.windows():
        cols = {name: store.read(name, a, b) for name in layout}
        for name, values in derive(a, b, cols).items():
            if name not in store:
                store.create(name, values.shape[1:], values.dtype, np.nan if values.dtype.kind == "f" else 0)
            store.write(name, a, values)
    return store, filled


def _tlog_batches(store: Store, path: Path, vid: int, dt: float, after: int) -> Iterator[list[tuple[int, np.ndarray]]]:
    """The states vessel ``vid``'s plant logged for ticks after ``after`` within the store, as
    (tick, state), in batches of at most a store window."""
    from protocols import mavlink as pm  # pymavlink: loaded only where tlogs are read

    pending: list[tuple[int, np.ndarray]] = []
    for _, rep in pm.tlog_states(str(path), vid):
        k = round(rep.time_usec / (dt * 1e6))
        if after < k < store.rows:
            pending.append((k, rep.state))
        if len(pending) >= store.window:
            yield pending
            pending = []
    if pending:
        yield pending


def _first_missing(store: Store, col: int) -> int | None:
    """The first tick whose state of vessel column ``col`` is not present (None: none is missing)."""
    for a, b in store.windows():
        gaps = np.flatnonzero(~store.read("present", a, b)[:, col])
        if gaps.size:
            return a + int(gaps[0])
    return None


def backfill_from_tlogs(store: Store, tlogs: dict[int, Path], vessel_ids: list[int], dt: float, vessels: set[int]) -> int:
    """Ticks whose telemetry never arrived (the ground station was paused or overloaded) get
    their state from the plant's .tlog, which records every ODOMETRY it sent; only for
    ``vessels`` whose agent ran to the end (a lost vessel's record stops where it was lost).
    A window of ticks at a time. Returns how many vessel-ticks were filled."""
    filled = 0
    for i, vid in enumerate(vessel_ids):
        path = tlogs.get(vid)
        if vid not in vessels or path is None or not path.exists():
            continue
        first = _first_missing(store, i)
        if first is None:
            continue  # every tick arrived: its tlog is not read (pymavlink reads 3000 states a second)
        for pending in _tlog_batches(store, path, vid, dt, first - 1):
            a, b = min(k for k, _ in pending), max(k for k, _ in pending) + 1
            present, state = store.read("present", a, b), store.read("state", a, b)
            n = 0
            for k, st in pending:
                if not present[k - a, i]:
                    state[k - a, i], present[k - a, i] = st, True
                    n += 1
            if n:
                store.write("present", a, present)
                store.write("state", a, state)
            filled += n
    return filled


def backfill_adrift(store: Store, tlogs: dict[int, Path], vessel_ids: list[int], dt: float, lost: dict[int, int]) -> int:
    """The hulls of lost vessels after they were lost: ``lost`` maps a vessel to the last tick it
    reported; every state its plant's tlog holds for a later tick goes into ``state`` marked
    ``adrift`` (a hull on the water that the swarm must avoid, not a member of it). Returns how
    many vessel-ticks were filled."""
    filled = 0
    for i, vid in enumerate(vessel_ids):
        path = tlogs.get(vid)
        if vid not in lost or path is None or not path.exists():
            continue
        for pending in _tlog_batches(store, path, vid, dt, lost[vid]):
            a, b = min(k for k, _ in pending), max(k for k, _ in pending) + 1
            adrift, state = store.read("adrift", a, b), store.read("state", a, b)
            for k, st in pending:
                state[k - a, i], adrift[k - a, i] = st, True
            store.write("adrift", a, adrift)
            store.write("state", a, state)
            filled += len({k for k, _ in pending})
    return filled


def write_npz(path: Path, store: Store, names: list[str], extra: dict[str, np.ndarray]) -> None:
    """``names`` of the store (and the small arrays ``extra``) as a compressed .npz, the format
    ``np.savez_compressed`` writes, streamed a window at a time. Written to a temporary name and
    renamed. Raises OSError."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        _write_zip(tmp, store, names, extra)
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def _write_zip(tmp: Path, store: Store, names: list[str], extra: dict[str, np.ndarray]) -> None:
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for name, arr in extra.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(arr), allow_pickle=False)
        for name in names:
            row_shape, dtype = store.fields[name]
            header = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": (store.rows, *row_shape)}
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array_header_2_0(fh, header)
                for a, b in store.windows():
                    fh.write(np.ascontiguousarray(store.read(name, a, b), dtype=dtype).tobytes())
