"""Read a MAVLink vehicle's position and heading with a real client: MAVSDK-Python (4.x, the native binding).

    python tools/mavsdk_probe.py --url udpin://0.0.0.0:14541 --timeout 20 [--samples 5]

Our tests run this in a separate venv (one with `mavsdk` installed, which the fleet itself does not depend on)
to check the fleet's MAVLink GCS link against a real ground station: it connects as a ground station, waits for
a system with an autopilot, reads --samples position updates (with the latest heading and attitude yaw) and the
local-frame position, with --hold commands HOLD (MAVSDK's Action.hold) and waits for the vehicle to show it, and
prints exactly one JSON line on stdout:

    {"ok": true, "system_id": 3, "autopilot": "ARDUPILOT", "samples": [{"lat": .., "lon": .., "rel_alt_m": ..,
     "abs_alt_m": .., "heading_deg": .., "yaw_deg": .., "t": <wall clock>}, ...], "ned": {"north_m": ..,
     "east_m": .., "t": ..}, "hold": {"result": "SUCCESS", "flight_mode": "HOLD"}, "mavsdk_version": "4.1.0"}

or {"ok": false, "error": "..."} with exit code 1. A watchdog ends the process at --timeout whatever MAVSDK is
doing, so it never hangs past it. MAVSDK's own log goes to stderr. Only mavsdk and the standard library.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from typing import Any

_emit_lock = threading.Lock()
_emitted: list[int] = []  # the exit code of the one line printed, once it is out


def emit(result: dict[str, Any]) -> int:
    """Print the one JSON line (the first caller wins: the main thread or the watchdog) and return the exit code."""
    with _emit_lock:
        if not _emitted:
            sys.stdout.write(json.dumps(result) + "\n")
            sys.stdout.flush()
            _emitted.append(0 if result.get("ok") else 1)
        return _emitted[0]


def watchdog(timeout: float) -> None:
    code = emit({"ok": False, "error": f"hard deadline: the probe did not finish within {timeout:g} s"})
    os._exit(code)


def number(x: float) -> float | None:
    """MAVSDK reports a value it has not got as NaN, which JSON has no word for."""
    return None if x is None or math.isnan(x) else x


def probe(url: str, wait_s: float, n_samples: int, hold: bool = False) -> dict[str, Any]:
    """Connect, wait up to wait_s (in all) for the autopilot and the samples (then, with ``hold``,
    command HOLD and wait for the vehicle to show it), clean up; the result to print."""
    deadline = time.monotonic() + wait_s
    import mavsdk
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk, log_subscribe
    from mavsdk.plugins.telemetry import Telemetry

    def to_stderr(level: Any, message: str, _file: str | None, _line: int) -> bool:
        print(f"[mavsdk {level.name}] {message}", file=sys.stderr)
        return True  # handled: plain lines on stderr (4.1.0 logs there too, in colour; stdout is the JSON line's alone)

    log_subscribe(to_stderr)
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    sdk = Mavsdk(config)
    try:
        result = sdk.add_any_connection(url)
        if result != ConnectionResult.SUCCESS:
            return {"ok": False, "error": f"add_any_connection({url}): {result.name}"}
        system = sdk.first_autopilot(max(0.0, deadline - time.monotonic()))
        if system is None:
            # A system MAVSDK has seen but not as an autopilot: MAVLink from it, but no HEARTBEAT from component 1 with an autopilot.
            heard = f" ({n} system(s) heard, none an autopilot)" if (n := sdk.system_count()) else ""
            return {"ok": False, "error": f"no system with an autopilot discovered on {url} within {wait_s:g} s{heard}"}
        telemetry = Telemetry(system)
        cond = threading.Condition()
        latest: dict[str, float] = {}
        seen = {"position": 0, "heading": 0, "attitude_euler": 0}  # updates received, for the error message
        samples: list[dict[str, Any]] = []

        def on_heading(h: Any, _ud: Any) -> None:
            with cond:
                seen["heading"] += 1
                latest["heading_deg"] = h.heading_deg

        def on_euler(e: Any, _ud: Any) -> None:
            with cond:
                seen["attitude_euler"] += 1
                latest["yaw_deg"] = e.yaw_deg

        def on_position(p: Any, _ud: Any) -> None:
            with cond:
                seen["position"] += 1
                # Both come from GLOBAL_POSITION_INT, but the heading callback may run after this one: a sample waits for it.
                if "heading_deg" in latest and len(samples) < n_samples:
                    samples.append(
                        {
                            "lat": number(p.latitude_deg),
                            "lon": number(p.longitude_deg),
                            "rel_alt_m": number(p.relative_altitude_m),
                            "abs_alt_m": number(p.absolute_altitude_m),
                            "heading_deg": number(latest["heading_deg"]),
                            "yaw_deg": number(latest.get("yaw_deg", math.nan)),
                            "t": time.time(),
                        }
                    )
                    cond.notify_all()

        telemetry.subscribe_heading(on_heading)
        telemetry.subscribe_attitude_euler(on_euler)
        telemetry.subscribe_position(on_position)
        with cond:
            cond.wait_for(lambda: len(samples) >= n_samples, timeout=max(0.0, deadline - time.monotonic()))
            got, updates = list(samples), dict(seen)
        if len(got) < n_samples:
            return {"ok": False, "error": f"{len(got)} of {n_samples} samples within {wait_s:g} s (updates received: {updates})"}
        ned = telemetry.position_velocity_ned()  # LOCAL_POSITION_NED: the vehicle's local frame
        out: dict[str, Any] = {
            "ok": True,
            "system_id": system.get_system_id(),
            "autopilot": system.autopilot_type().name,
            "samples": got,
            "ned": {"north_m": number(ned.position.north_m), "east_m": number(ned.position.east_m), "t": time.time()},
            "mavsdk_version": mavsdk.__version__,
        }
        if hold:
            from mavsdk.plugins.action import Action

            result = Action(system).hold()  # a blocking call: MAVSDK waits for the COMMAND_ACK
            mode = telemetry.flight_mode()
            while mode.name != "HOLD" and time.monotonic() < deadline:
                time.sleep(0.1)
                mode = telemetry.flight_mode()
            out["hold"] = {"result": getattr(result, "name", str(result)), "flight_mode": mode.name}
            out["ok"] = out["hold"]["result"] == "SUCCESS" and mode.name == "HOLD"
            if not out["ok"]:
                out["error"] = f"hold: {out['hold']}"
        return out
    finally:
        sdk.destroy()  # also unsubscribes and destroys the system and its plugins
        config.destroy()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="udpin://0.0.0.0:14541", help="MAVSDK connection url (default: %(default)s)")
    ap.add_argument("--timeout", type=float, default=20.0, help="hard deadline for the whole probe, s (default: %(default)s)")
    ap.add_argument("--samples", type=int, default=5, help="position samples to read (default: %(default)s)")
    ap.add_argument("--hold", action="store_true", help="then command HOLD (Action.hold) and wait for the vehicle to show it")
    args = ap.parse_args()
    timer = threading.Timer(args.timeout, watchdog, args=(args.timeout,))
    timer.daemon = True
    timer.start()
    try:
        # The waits end a little before the hard deadline, leaving MAVSDK time to shut down and a failure its own words.
        result = probe(args.url, args.timeout - min(2.0, args.timeout / 4), max(1, args.samples), args.hold)
    except Exception as exc:  # noqa: BLE001 - any failure (no mavsdk, a bad url, a ctypes error) is reported as the JSON line
        result = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    code = emit(result)
    timer.cancel()
    return code


if __name__ == "__main__":
    sys.exit(main())
