"""`usv-traffic`: the scripted ships as a process of their own, reporting themselves as AIS would.

Run as ``python -m sitl_plant.traffic`` (the supervisor starts one for a scenario with
``[[contacts]]``). It reads the ships in force from the fleet's latched orders (the scenario's,
and those `fleet-gcs contact add` adds), follows the fleet's clock (lockstep: the highest tick any
vessel has published a state for; real time: the wall clock from the orders' common start) and
publishes each ship's state on ``usv/<fleet>/traffic/<id>/contact`` (CONTACT JSON, sealed with the
fleet key): every REPORT_TICKS ticks in lockstep, every REPORT_PERIOD_S in real time.

The agents follow the scripted ships by their schedule in the orders (exact, the same in every
agent, so lockstep stays deterministic); these reports are what a ground station, a recorder or
any other tool sees of them, and the agents avoid, as contacts dead-reckoned from their last
report, the ships reported on these keys that the orders do not script (an AIS bridge, another
simulator). The supervisor's `status` and `contact list` give each ship the age of its report.

A Zenoh client of the given endpoints (or of the ``--zenoh-config`` file's: the ground station's
login on a router with access control). It serves the run rather than being part of it: it stops
on SIGTERM or SIGINT, at the end of a run of fixed duration, or once orphaned and idle (no vessel
has published a newer state for 10 s: the run it served is over). Exit codes: 0 done, 2 bad arguments, 3 no orders within the timeout. On
exit it prints one line ``REPORT {json}`` (reports sent, ships, malformed samples).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from typing import Any

from protocols import payloads
from protocols import zenoh_keys as K
from protocols.child import EXIT_BAD_INPUT, EXIT_OK, EXIT_STARTUP, OrphanWatch, add_mode_flags, report_line
from protocols.contacts import contacts_at

from .beacon import REPORT_PERIOD_S, REPORT_TICKS

PROG = "usv-traffic"
ORDERS_TIMEOUT_S = 30.0


class Traffic:
    """The ships in force, the fleet's clock, and their reports."""

    def __init__(self, fleet: str, key: bytes | None, dt: float) -> None:
        self.fleet, self.key, self.dt = fleet, key, dt
        self.orders: payloads.OrdersMsg | None = None
        self.tick = -1  # the fleet's clock (lockstep), from the vessels' states
        self.moved = time.monotonic()  # when a vessel last published a newer state (orphaned and idle: stop)
        self.malformed = 0
        self.sent = 0
        self.skipped_ids: set[str] = set()
        self.lock = threading.Lock()

    def on_orders(self, data: bytes) -> None:
        try:
            msg = payloads.decode_orders(payloads.unseal(self.key, data))
        except payloads.PayloadError:
            with self.lock:
                self.malformed += 1
            return
        with self.lock:
            if self.orders is None or msg.seq > self.orders.seq:
                self.orders = msg

    def on_state(self, sample: Any) -> None:
        try:
            msg = payloads.decode_sealed_state(self.key, str(sample.key_expr), bytes(sample.payload))
        except payloads.PayloadError:
            with self.lock:
                self.malformed += 1
            return
        with self.lock:
            if msg.tick > self.tick:
                self.tick, self.moved = msg.tick, time.monotonic()

    def report(self, pub_for: Any, t: float) -> None:
        """Every ship in force, as of sim time ``t``."""
        with self.lock:
            ships = self.orders.contacts if self.orders is not None else ()
        for c in contacts_at(ships, t):
            try:
                key = K.traffic(self.fleet, c.id)
            except K.KeyError_:
                self.skipped_ids.add(c.id)  # an id that cannot be a key chunk: not reported
                continue
            pub_for(key).put(payloads.seal(self.key, payloads.encode_contact_report(c, round(t * 1e6))))
            self.sent += 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--fleet", default="default")
    ap.add_argument("--connect", action="append", default=None, help="Zenoh endpoint of the fleet (repeatable)")
    ap.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config (a login on a router with access control)")
    ap.add_argument("--fleet-key-file", default=None)
    ap.add_argument("--control-period", type=float, default=0.02, help="the fleet's control period [s]")
    ap.add_argument("--duration", type=float, default=0.0, help="sim time after which it stops [s] (0: none)")
    add_mode_flags(ap)
    args = ap.parse_args(argv)
    try:
        fleet = K.check_fleet(args.fleet)
        if not (0.0 < args.control_period <= 10.0) or not (args.duration >= 0.0):
            raise ValueError(f"--control-period must be in (0, 10] s and --duration >= 0, got {args.control_period}, {args.duration}")
        key = None
        if args.fleet_key_file:
            from protocols.mavlink import read_key_file

            key = read_key_file(args.fleet_key_file)
    except (K.KeyError_, ValueError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    import zenoh

    from protocols.zenoh_config import session_config

    traffic = Traffic(fleet, key, args.control_period)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    watch = OrphanWatch("traffic", idle=lambda: time.monotonic() - traffic.moved)
    conf = session_config(
        connect=args.connect or None, config_file=args.zenoh_config, mode="client", listen=None if args.zenoh_config else []
    )
    code = EXIT_OK
    with zenoh.open(conf) as session:
        pubs: dict[str, Any] = {}

        def pub_for(key_expr: str) -> Any:
            if key_expr not in pubs:
                pubs[key_expr] = session.declare_publisher(key_expr, congestion_control=zenoh.CongestionControl.DROP)
            return pubs[key_expr]

        subs = [
            session.declare_subscriber(K.orders(fleet), lambda s: traffic.on_orders(s.payload.to_bytes())),
            session.declare_subscriber(K.state(fleet), traffic.on_state),
        ]
        deadline = time.monotonic() + ORDERS_TIMEOUT_S
        while traffic.orders is None and not stop.is_set():
            for reply in session.get(K.orders(fleet), timeout=1.0):
                if reply.ok is not None:
                    traffic.on_orders(reply.ok.payload.to_bytes())
            if time.monotonic() > deadline:
                print(f"{PROG}: error: no orders from fleet {fleet!r} within {ORDERS_TIMEOUT_S:g} s", file=sys.stderr)
                code = EXIT_STARTUP
                break
            time.sleep(0.2)
        watch.started()  # the run has begun: from now on it outlives its supervisor while the clock moves
        last_tick = -REPORT_TICKS
        while code == EXIT_OK and not stop.is_set():
            if args.lockstep:
                tick = traffic.tick
                if tick >= last_tick + REPORT_TICKS:
                    traffic.report(pub_for, tick * args.control_period)
                    last_tick = tick - tick % REPORT_TICKS
                t = tick * args.control_period
                stop.wait(0.005)
            else:
                start = traffic.orders.start_at if traffic.orders is not None else None
                t = time.time() - start if start is not None else -1.0
                if t >= 0.0:
                    traffic.report(pub_for, t)
                stop.wait(REPORT_PERIOD_S)
            if args.duration > 0.0 and t >= args.duration:
                break
        for s in subs:
            s.undeclare()
    doc = {"role": "traffic", "reports": traffic.sent, "malformed": traffic.malformed, "unreportable_ids": sorted(traffic.skipped_ids)}
    print(report_line(doc), flush=True)
    # Done: the supervisor's SIGTERM at the run's end may still come, while the interpreter shuts
    # down with its default handlers back (it then killed this process, exit -15, after a clean end).
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, signal.SIG_IGN)
    return code


if __name__ == "__main__":
    raise SystemExit(main())
