"""rerun-sdk, imported once with this project's process settings: no analytics, and no warning
for each footerless file sink (the recording's files have none: fleet_gcs/telemetry.py says why).

The SDK's Rust logger reads ``RUST_LOG`` when it is first imported; a user's own ``RUST_LOG``
is left as it is, and ours is not left behind for the processes this one starts.
"""

from __future__ import annotations

import os

os.environ.setdefault("RERUN_ANALYTICS", "0")
_OURS = "RUST_LOG" not in os.environ
if _OURS:
    os.environ["RUST_LOG"] = "warn,re_log_encoding::rrd::file_sink=error"
try:
    import rerun as rr
    import rerun.blueprint as rrb
    from rerun.chunk import RrdReader
finally:
    if _OURS:
        os.environ.pop("RUST_LOG", None)

__all__ = ["RrdReader", "rr", "rrb"]
