"""`fleet-gcs` exit codes, one table for every subcommand (the README lists them).

``simulate``, ``up``, ``attach``: 0 complete and safe, 1 complete with a pair or obstacle
violation, 2 bad input (nothing was run), 3 a vessel was lost or the run did not complete,
130 interrupted (Ctrl-C or SIGTERM). Ground-station commands: 0 done (every live vessel
acknowledged an order), 1 not acknowledged by every vessel, 2 bad input (nothing was sent),
3 no ground station of the fleet answered. Bad input is 2 for the children too (protocols.child).
"""

from __future__ import annotations

from protocols.child import EXIT_BAD_INPUT, EXIT_OK

EXIT_UNSAFE = 1  # the run completed with a pair or obstacle violation
EXIT_LOST = 3  # a vessel was lost, or the run did not complete
EXIT_INTERRUPTED = 130  # 128 + SIGINT
EXIT_NOT_ACKED = 1  # an order some live vessel did not acknowledge (or rejected)
EXIT_NO_FLEET = 3  # no ground station of the fleet answered

__all__ = ["EXIT_OK", "EXIT_BAD_INPUT", "EXIT_UNSAFE", "EXIT_LOST", "EXIT_INTERRUPTED", "EXIT_NOT_ACKED", "EXIT_NO_FLEET"]
