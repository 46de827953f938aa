"""Ctrl-C while `fleet-gcs` loads (fleet_gcs/entry.py): the handler, and whether it fired.

A library that swallows the interrupt in a bare ``except:`` while it loads (pymavlink's
``from curses import ascii`` does) must not turn Ctrl-C into a whole run: the flag stays set,
and `up` checks it before it starts anything (fleet_gcs/up.py: run_fleet).
"""

from __future__ import annotations

import signal

_interrupted = False


def _on_sigint(_signum: int, _frame: object) -> None:
    global _interrupted
    _interrupted = True
    raise KeyboardInterrupt


def guard() -> None:
    """Install the handler (the console script does, before it loads the command line)."""
    signal.signal(signal.SIGINT, _on_sigint)


def interrupted() -> bool:
    """Whether Ctrl-C came while the command line loaded (even if something swallowed it)."""
    return _interrupted
