"""`python -m fleet_gcs.router`: a Zenoh router for one fleet (``fleet-gcs up --zenoh-router``).

A Zenoh session in router mode listening on one endpoint; every process of the fleet connects to
it in client mode. It runs until SIGTERM or SIGINT and then prints its ``REPORT`` line (the same
convention as the plants and agents, read by the supervisor from its log).

A router whose supervisor dies during start-up (before any process has connected) stops; after
that it serves the fleet while anything is connected, and stops once orphaned with no connection
for ROUTER_IDLE_S (protocols.child.OrphanWatch).

Exit codes: 0 stopped, 2 bad arguments or the endpoint cannot be listened on.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

ROUTER_IDLE_S = 4.0  # orphaned, with no connection for this long: the fleet it served is gone


def established(port: int) -> int:
    """TCP connections in state ESTABLISHED on local ``port`` (Linux /proc/net/tcp and tcp6)."""
    n = 0
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) > 3 and cols[3] == "01" and int(cols[1].rsplit(":", 1)[1], 16) == port:
                n += 1
    return n


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="usv-router", description="A Zenoh router for one USV fleet.")
    ap.add_argument("--listen", default="tcp/127.0.0.1:0", help="Zenoh endpoint to listen on (port 0: OS-assigned)")
    ap.add_argument("--port-file", default=None, help="write the endpoint actually listened on to this file")
    ap.add_argument(
        "--connect",
        action="append",
        default=None,
        help="another host's router of the same fleet (repeatable: `fleet-gcs join --zenoh-router`)",
    )
    args = ap.parse_args(argv)
    import zenoh

    from protocols.child import EXIT_BAD_INPUT, EXIT_OK, OrphanWatch, report_line, write_port_file
    from protocols.zenoh_config import free_tcp_port, session_config
    from protocols.procinfo import RtPriorityError, apply_rt_priority, cpu_seconds, end_rt_priority, peak_rss_kib, sched_policy

    try:
        apply_rt_priority()  # on the fleet's data path, as the hub (up --rt-priority)
    except RtPriorityError as exc:
        print(f"usv-router: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    listen = args.listen
    if listen.endswith(":0"):
        listen = f"{listen[:-2]}:{free_tcp_port(listen.split('/', 1)[-1].rsplit(':', 1)[0])}"
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    t0 = time.time()
    try:
        session = zenoh.open(session_config(listen=[listen], connect=args.connect or None, mode="router"))
    except Exception as exc:  # noqa: BLE001 - zenoh raises its own ZError
        print(f"usv-router: error: cannot listen on {listen}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    port = int(listen.rsplit(":", 1)[1])
    last_connected = time.monotonic()
    watch = OrphanWatch("usv-router", idle=lambda: time.monotonic() - last_connected, idle_s=ROUTER_IDLE_S)
    try:
        if args.port_file:
            write_port_file(args.port_file, listen)
        while not stop.wait(0.5):
            if established(port):
                last_connected = time.monotonic()
                watch.started()
    finally:
        end_rt_priority()
        session.close()
    print(
        report_line(
            {
                "role": "usv-router",
                "listen": listen,
                "wall_s": time.time() - t0,
                "cpu_s": cpu_seconds(),
                "max_rss_kib": peak_rss_kib(),
                "sched": sched_policy(),
            }
        ),
        flush=True,
    )
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
