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


# Real-time scheduling (``fleet-gcs up --realtime --rt-priority P``). The supervisor passes the
# priority to its children in this variable; each applies it to itself first thing in main(),
# before any thread exists (Zenoh's, the relay's), so every thread of the process inherits it.
RT_PRIORITY_ENV = "USV_RT_PRIORITY"
RT_PRIORITY_MIN, RT_PRIORITY_MAX = 1, 98  # the plants and relays run at P + 1 (Linux: 1..99)


class RtPriorityError(RuntimeError):
    """A real-time priority that is out of range or that this process may not take."""


def _set_fifo(prio: int, level: int) -> None:
    """This thread to SCHED_FIFO at ``level`` (``prio`` checked in range first, and named in the
    error); RtPriorityError if that is not possible here."""
    if not (isinstance(prio, int) and RT_PRIORITY_MIN <= prio <= RT_PRIORITY_MAX):
        raise RtPriorityError(f"real-time priority must be an integer in [{RT_PRIORITY_MIN}, {RT_PRIORITY_MAX}], got {prio!r}")
    if not hasattr(os, "sched_setscheduler"):
        raise RtPriorityError("real-time priority: this platform has no SCHED_FIFO (Linux only)")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(level))
    except PermissionError as exc:
        raise RtPriorityError(
            f"real-time priority {prio}: SCHED_FIFO not permitted ({exc.strerror}); it needs root, CAP_SYS_NICE, "
            f"or an rtprio limit of at least {level} (/etc/security/limits.conf)"
        ) from None


def check_rt_priority(prio: int) -> None:
    """Raise RtPriorityError if ``prio`` is out of range or this user may not use SCHED_FIFO at
    ``prio + 1``; a probe on this process, which keeps its own policy."""
    policy, param = (os.sched_getscheduler(0), os.sched_getparam(0)) if hasattr(os, "sched_getscheduler") else (None, None)
    try:
        _set_fifo(prio, prio + 1)
    finally:
        if policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, policy, param)


def apply_rt_priority(boost: int = 0) -> int | None:
    """With USV_RT_PRIORITY=P: this process (and every thread it starts from now on) runs SCHED_FIFO
    at P + ``boost``; returns that priority. Without it: nothing, None. RtPriorityError if the
    variable is malformed or the priority not permitted."""
    raw = os.environ.get(RT_PRIORITY_ENV)
    if not raw:
        return None
    try:
        prio = int(raw)
    except ValueError:
        raise RtPriorityError(f"{RT_PRIORITY_ENV}={raw!r}: not an integer") from None
    _set_fifo(prio, prio + boost)
    return prio + boost


_run_policy: str | None = None  # set by end_rt_priority(): what the run itself ran under


def end_rt_priority() -> None:
    """The deadline work is over: every thread of this process back to SCHED_OTHER. Teardown
    (closing a Zenoh session takes tens of ms of CPU) must not hold the processes that are still
    running off a core: SCHED_FIFO has no time slice among equals, and an agent building its report
    (~10 ms of CPU) at SCHED_FIFO held the last tick of the fleet's slower vessels 10-25 ms late.
    sched_policy() still reports the run's policy."""
    global _run_policy
    if _run_policy is not None:
        return  # once is enough
    _run_policy = sched_policy()
    if not _run_policy.startswith("fifo"):
        return
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError, ValueError):
            os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))


def sched_policy() -> str:
    """The scheduling this process ran under (its main thread's, read from the kernel; after
    end_rt_priority(), what it was before), for its REPORT line: "fifo:P" or "other"."""
    if _run_policy is not None:
        return _run_policy
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    if os.sched_getscheduler(0) == getattr(os, "SCHED_FIFO", None):
        return f"fifo:{os.sched_getparam(0).sched_priority}"
    return "other"
