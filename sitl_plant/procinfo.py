"""What a process reports about itself: CPU time and peak memory (for the REPORT lines)."""

from __future__ import annotations

import resource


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
