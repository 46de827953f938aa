"""Process entry point for `vessel-agent`.

The multi-process SITL (MAVLink between plant and agent, Zenoh between agents and supervisor) is
issue 3 and is not implemented yet; until then this command refuses to run rather than pretend.
The pure core it will wrap is importable today (see the package's modules).
"""

from __future__ import annotations

import sys


def main() -> int:
    print("vessel-agent: the multi-process SITL is not implemented yet (issue 3); use 'fleet-gcs simulate'", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
