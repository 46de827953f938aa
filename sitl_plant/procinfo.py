"""What a process reports about itself: CPU time and peak memory (for the REPORT lines), and an
opt-in profile of its main thread."""

from __future__ import annotations

import contextlib
import os
import resource
import time
from collections.abc import Iterator


def cpu_seconds() -> float:
    """User + system CPU time of this process [s]."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return float(ru.ru_utime + ru.ru_stime)


def peak_rss_kib() -> int:
    """This process's own peak resident set [KiB]: VmHWM from /proc. getrusage's ru_maxrss is
    not it on Linux: a process started by fork + exec keeps its parent's high-water mark, so
    every child of a 120 MiB supervisor would report 120 MiB."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


@contextlib.contextmanager
def profiled(name: str) -> Iterator[None]:
    """With USV_PROFILE_DIR set: cProfile this thread into DIR/NAME.pstats, timed by the thread's
    own CPU clock, not the wall (2N processes share the cores: wall time would count the waits).
    Without it: nothing."""
    folder = os.environ.get("USV_PROFILE_DIR")
    if not folder:
        yield
        return
    import cProfile

    prof = cProfile.Profile(time.thread_time)
    prof.enable()
    try:
        yield
    finally:
        prof.disable()
        prof.dump_stats(os.path.join(folder, f"{name}.pstats"))
