"""The `fleet-gcs` console script. It loads the command line (numpy, Zenoh and Rerun: about 0.4 s)
under its own Ctrl-C guard, so an interrupt while that loads ends with one line and exit 130,
not a traceback (issue 14); the guard remembers it (fleet_gcs/interrupt.py)."""

from __future__ import annotations

import sys

from .interrupt import guard


def main() -> int:
    guard()
    try:
        from .cli import main as cli_main
    except KeyboardInterrupt:
        print("fleet-gcs: interrupted", file=sys.stderr)
        return 130
    return cli_main()
