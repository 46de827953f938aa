"""Ground-station commands to a running fleet: the wire format (validated on both sides) and the
client that sends them to the supervisor's ``usv/<fleet>/gcs/command`` queryable.

An order (goto, sigma, track, hold, resume, obstacle add/remove) returns when every live vessel
has acknowledged it, or names the ones that did not (missing, rejected, lost) and exits 1.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

from protocols import payloads, zenoh_keys
from vessel_agent.obstacles import Circle, ObstacleError, Polygon
from vessel_agent.orders import OrderError, Orders

COMMANDS = ("goto", "sigma", "track", "hold", "resume", "obstacle_add", "obstacle_remove", "obstacle_list", "down", "status")
EXIT_OK, EXIT_NOT_ACKED, EXIT_BAD_INPUT, EXIT_NO_FLEET = 0, 1, 2, 3
REPLY_TIMEOUT_S = 15.0


class CommandInputError(ValueError):
    """A malformed command (or command file); the message says what is wrong."""


def _num(value: Any, name: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CommandInputError(f"{name} must be a finite number, got {value!r}")
    if abs(value) > payloads.MAX_COORD:
        raise CommandInputError(f"{name} = {value!r} is absurd (|value| > {payloads.MAX_COORD:g})")
    if positive and value <= 0:
        raise CommandInputError(f"{name} must be > 0, got {value!r}")
    return float(value)


def parse_command(data: bytes) -> dict[str, Any]:
    """Decode and validate a command; obstacles come back as Circle/Polygon objects."""
    from .up import CommandError

    try:
        doc = json.loads(bytes(data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CommandError(f"command is not UTF-8 JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("version") != payloads.VERSION:
        raise CommandError(f"command must be a JSON object with version {payloads.VERSION}")
    name = doc.get("cmd")
    if name not in COMMANDS:
        raise CommandError(f"unknown command {name!r} (known: {', '.join(COMMANDS)})")
    try:
        out: dict[str, Any] = {"cmd": name}
        nonce, issued = doc.get("nonce"), doc.get("issued_at")
        if not isinstance(nonce, str) or not 8 <= len(nonce) <= 64:
            raise CommandInputError("a command needs a nonce (8–64 characters)")
        if isinstance(issued, bool) or not isinstance(issued, (int, float)) or not math.isfinite(issued) or issued <= 0:
            raise CommandInputError(f"issued_at must be a Unix time, got {issued!r}")
        out["nonce"], out["issued_at"] = nonce, float(issued)
        if name == "goto":
            out["x"], out["y"] = _num(doc.get("x"), "x"), _num(doc.get("y"), "y")
            if doc.get("sigma") is not None:
                out["sigma"] = _num(doc["sigma"], "sigma", positive=True)
        elif name == "sigma":
            out["sigma"] = _num(doc.get("sigma"), "sigma", positive=True)
        elif name == "track":
            times = [_num(t, f"times[{i}]") for i, t in enumerate(doc.get("times") or [])]
            points = [[_num(p[0], f"points[{i}].x"), _num(p[1], f"points[{i}].y")] for i, p in enumerate(doc.get("points") or [])
                      if isinstance(p, list) and len(p) == 2]  # fmt: skip
            if len(points) != len(doc.get("points") or []):
                raise CommandInputError("points must be [x, y] pairs")
            Orders("track", tuple(times), tuple(map(tuple, points)), (0.0,), (1.0,))  # validates times and points
            out["times"], out["points"] = times, points
            if doc.get("sigma") is not None:
                out["sigma"] = _num(doc["sigma"], "sigma", positive=True)
        elif name == "obstacle_add":
            out["obstacle"] = payloads.decode_obstacle(doc.get("obstacle"))
        elif name == "obstacle_remove":
            if not isinstance(doc.get("id"), str) or not doc["id"]:
                raise CommandInputError("obstacle remove needs an id")
            out["id"] = doc["id"]
        return out
    except (CommandInputError, OrderError, payloads.PayloadError, ObstacleError) as exc:
        raise CommandError(f"{name}: {exc}") from None


# ------------------------------------------------------------------------------------ client


def command_payload(cmd: str, **fields: Any) -> bytes:
    """A command, with a fresh nonce and issue time (the supervisor accepts each once)."""
    doc = {"version": payloads.VERSION, "cmd": cmd, "nonce": os.urandom(12).hex(), "issued_at": time.time(), **fields}
    return json.dumps(doc, allow_nan=False).encode()


def _load_toml(path: str) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise CommandInputError(f"{path}: no such file") from None
    except (tomllib.TOMLDecodeError, OSError) as exc:
        raise CommandInputError(f"{path}: not a readable TOML file: {exc}") from None


def load_track(path: str) -> dict[str, Any]:
    """A moving target file: TOML with ``[[points]] t, x, y`` (t in s from now) and optional ``sigma_d``."""
    doc = _load_toml(path)
    unknown = set(doc) - {"points", "sigma_d"}
    if unknown:
        raise CommandInputError(f"{path}: unknown keys {sorted(unknown)} (allowed: points, sigma_d)")
    pts = doc.get("points")
    if not isinstance(pts, list) or not pts or not all(isinstance(p, dict) for p in pts):
        raise CommandInputError(f"{path}: [[points]] with t, x, y is missing")
    times, points = [], []
    for i, p in enumerate(pts):
        if set(p) != {"t", "x", "y"}:
            raise CommandInputError(f"{path}: points[{i}] must have exactly t, x, y, got {sorted(p)}")
        times.append(_num(p["t"], f"{path}: points[{i}].t"))
        points.append([_num(p["x"], f"{path}: points[{i}].x"), _num(p["y"], f"{path}: points[{i}].y")])
    try:
        Orders("track", tuple(times), tuple(map(tuple, points)), (0.0,), (1.0,))
    except OrderError as exc:
        raise CommandInputError(f"{path}: {exc}") from None
    out: dict[str, Any] = {"times": times, "points": points}
    if "sigma_d" in doc:
        out["sigma"] = _num(doc["sigma_d"], f"{path}: sigma_d", positive=True)
    return out


def load_polygon(path: str) -> dict[str, Any]:
    """A polygon obstacle file: TOML with ``id``, ``points = [[x, y], …]``, ``R_o``, ``r_o``."""
    doc = _load_toml(path)
    allowed = {"id", "points", "R_o", "r_o", "distance", "spacing_m"}
    if set(doc) - allowed or not {"id", "points", "R_o", "r_o"} <= set(doc):
        raise CommandInputError(f"{path}: needs id, points, R_o, r_o (optional distance, spacing_m); got {sorted(doc)}")
    try:
        poly = Polygon(str(doc["id"]), tuple(tuple(map(float, p)) for p in doc["points"]), float(doc["R_o"]), float(doc["r_o"]),
                       distance=doc.get("distance", "exact"), spacing_m=float(doc.get("spacing_m", 0.5)))  # fmt: skip
    except (ObstacleError, TypeError, ValueError) as exc:
        raise CommandInputError(f"{path}: {exc}") from None
    return payloads.obstacle_to_json(poly)


def circle_obstacle(oid: str, x: float, y: float, R_o: float, r_o: float, radius: float) -> dict[str, Any]:
    try:
        return payloads.obstacle_to_json(Circle(oid, x, y, radius, R_o, r_o))
    except ObstacleError as exc:
        raise CommandInputError(str(exc)) from None


def fleet_key(run_dir: str | None, key_file: str | None) -> bytes | None:
    """The fleet key: --fleet-key-file, else DIR/fleet.key of --run (None: an open fleet)."""
    from protocols.mavlink import read_key_file

    path = key_file or (str(Path(run_dir) / "fleet.key") if run_dir and (Path(run_dir) / "fleet.key").exists() else None)
    if path is None:
        return None
    try:
        return read_key_file(path)
    except (OSError, ValueError) as exc:
        raise CommandInputError(str(exc)) from None


def resolve_fleet(*, run_dir: str | None, fleet: str | None, connect: list[str] | None, zenoh_config: str | None) -> tuple[str, list[str] | None, str | None]:
    """(fleet, connect endpoints, config file) from --run DIR (run.json) or the explicit options."""
    if run_dir:
        path = Path(run_dir) / "run.json"
        try:
            run = json.loads(path.read_text())
            fleet = fleet or run["fleet"]
            # An empty list would wipe the config file's own connect endpoints: None keeps them.
            connect = connect or list(run["zenoh"]["endpoints"]) or None
            zenoh_config = zenoh_config or run["zenoh"].get("config_file")
        except FileNotFoundError:
            raise CommandInputError(f"{path}: no such file (is --run the folder of a fleet-gcs up run?)") from None
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            raise CommandInputError(f"{path}: not a run.json written by fleet-gcs up ({exc})") from None
    fleet = zenoh_keys.check_fleet(fleet or "default")
    if not connect and not zenoh_config:
        raise CommandInputError("say where the fleet is: --run DIR, --connect ENDPOINT or --zenoh-config FILE")
    return fleet, connect, zenoh_config


def send(
    fleet: str, connect: list[str] | None, zenoh_config: str | None, payload: bytes, timeout: float, key: bytes | None = None
) -> dict[str, Any] | None:
    """Send one command to the supervisor and return its reply (None: no supervisor answered)."""
    import zenoh

    from protocols.zenoh_config import session_config

    conf = session_config(listen=[], connect=connect, config_file=zenoh_config) if not zenoh_config else session_config(
        connect=connect, config_file=zenoh_config
    )
    with zenoh.open(conf) as session:
        deadline = time.monotonic() + min(timeout, 5.0)
        while not (list(session.info.peers_zid()) or list(session.info.routers_zid())) and time.monotonic() < deadline:
            time.sleep(0.02)
        for reply in session.get(zenoh_keys.gcs_command(fleet), payload=payloads.seal(key, payload), timeout=timeout):
            if reply.ok is not None:
                try:
                    return json.loads(payloads.unseal(key, reply.ok.payload.to_bytes()))
                except payloads.PayloadError:
                    continue  # not our ground station's answer
                except json.JSONDecodeError:
                    return {"ok": False, "error": "the supervisor's reply is not JSON"}
    return None


def print_reply(reply: dict[str, Any], *, as_json: bool) -> None:
    if as_json:
        print(json.dumps(reply, indent=2))
        return
    if not reply.get("ok") and "error" in reply:
        print(f"refused: {reply['error']}")
        return
    cmd = reply.get("cmd")
    if cmd == "status":
        print(f"fleet {reply['fleet']}   sim time {reply['sim_time_s']:.2f} s   orders seq {reply['orders_seq']}"
              f"{'   HOLDING' if reply.get('holding') else ''}")  # fmt: skip
        print(f"{'id':>3} {'alive':>5} {'x [m]':>9} {'y [m]':>9} {'speed [m/s]':>11} {'heading [°]':>11} {'age [s]':>8}  mode")
        for v in reply["vessels"]:
            def f(x: Any, d: int = 1) -> str:
                return "-" if x is None else f"{x:.{d}f}"
            print(f"{v['id']:>3} {'yes' if v['alive'] else 'NO':>5} {f(v['x']):>9} {f(v['y']):>9} {f(v['speed'], 2):>11} "
                  f"{f(v['heading_deg']):>11} {f(v['state_age_s'], 2):>8}  {v['mode']}")  # fmt: skip
        return
    if cmd == "obstacle_list":
        for o in reply["obstacles"]:
            if o["kind"] == "circle":
                print(f"{o['id']}: circle at ({o['x']:g}, {o['y']:g}), radius {o['radius']:g} m, R_o {o['R_o']:g} m, r_o {o['r_o']:g} m")
            else:
                print(f"{o['id']}: polygon of {len(o['points'])} points, R_o {o['R_o']:g} m, r_o {o['r_o']:g} m")
        if not reply["obstacles"]:
            print("no obstacles")
        return
    if cmd == "down":
        print("fleet going down")
        return
    acked = reply.get("acknowledged", [])
    line = f"{cmd}: orders seq {reply.get('seq')} acknowledged by {len(acked)} vessel(s) {acked}"
    print(line)
    if reply.get("missing"):
        print(f"NOT acknowledged (no answer): vessels {reply['missing']}")
    for vid, why in (reply.get("rejected") or {}).items():
        print(f"REJECTED by vessel {vid}: {why}")


def _check_before_sending(payload: bytes) -> None:
    """The supervisor's own validation, run here first: a command it would refuse is not sent."""
    from .up import CommandError

    try:
        parse_command(payload)
    except CommandError as exc:
        raise CommandInputError(str(exc)) from None


def run_client(args: Any, payload_fn: Any) -> int:
    try:
        fleet, connect, zconf = resolve_fleet(run_dir=args.run, fleet=args.fleet, connect=args.connect, zenoh_config=args.zenoh_config)
        key = fleet_key(args.run, args.fleet_key_file)
        payload = payload_fn()
        _check_before_sending(payload)
    except (CommandInputError, zenoh_keys.KeyError_) as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    reply = send(fleet, connect, zconf, payload, args.timeout, key)
    if reply is None:
        print(f"fleet-gcs: error: no ground station of fleet {fleet!r} answered within {args.timeout:g} s", file=sys.stderr)
        return EXIT_NO_FLEET
    print_reply(reply, as_json=args.json)
    return EXIT_OK if reply.get("ok") else EXIT_NOT_ACKED
