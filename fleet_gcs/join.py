"""`fleet-gcs join`: start a share of a fleet's vessels on this host, in a fleet supervised elsewhere.

The supervisor runs with ``fleet-gcs up … --vessels 1-12`` (its own host starts those) and every
other host runs ``fleet-gcs join SCENARIO --vessels 13-24 --connect ENDPOINT --fleet-key-file
KEY --out DIR`` with the same scenario, seed, duration and mode. Each vessel's agent and plant
then run on the host that started them. They talk MAVLink over loopback there, and Zenoh to the
rest of the fleet through ``--connect`` (the supervisor's endpoint, or this host's router joined
to the others). The orders, the start barrier, the lockstep clock, the telemetry, the recording
and the scorecard are the supervisor's, as on one host.

This host supervises only what it started: it waits for its agents to end (or SIGINT / SIGTERM)
and stops its processes. Its run folder ``DIR`` holds what they write on this host: ``logs/``, the
plants' tlogs, this host's MAVLink signing key (agent and plant links never leave the host) and
``host.json`` (every process, its exit code and report). Exit codes: 0 every agent ended
normally, 1 some did not, 2 bad input, 3 a process failed to start.
"""

from __future__ import annotations

import json
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from model.scenario import Scenario
from protocols.child import EXIT_BAD_INPUT, EXIT_OK, EXIT_STARTUP

from .exit_codes import EXIT_NOT_ACKED
from .launcher import FleetOptions, Launcher
from .run_folder import FLEET_KEY, RunFolderError, claim, write_json

HOST_JSON = "host.json"
REALTIME_END_GRACE_S = 5.0  # real time: how long an agent may run on after every plant of this host has ended


# On one host the mesh costs n(n - 1) Zenoh deliveries a tick, the hub 2n and one more process:
# even at 6 vessels (lockstep 2.24x mesh, 2.36x hub), ahead from 12 (0.72x against 1.23x; at 24,
# 0.276x against 0.573x: bench/RESULTS.md, "Lockstep real-time factor against n"). Below this the
# mesh stays: no process that every tick depends on.
HUB_FROM_VESSELS = 12


def state_exchange_for(
    choice: str, vessels: tuple[int, ...] | None, scn: Scenario, *, split: bool = False, hub_login_missing: bool = False
) -> str:
    """``--state-exchange``: ``auto`` (the default) is ``hub`` on a host that runs a share of a
    fleet split over hosts (``split``: ``join``; or ``up --vessels`` with fewer than all), else
    ``mesh``. Over several hosts the peer mesh carries every state to every agent across the links
    between them; a hub per host takes each state once per host (24 vessels over a 20 ms, 5 % loss
    WAN: 300 and 368 ticks under r_r with the mesh, none with the hub; README, One fleet over
    several hosts). ``hub_login_missing``: the vessels log in one by one (``--vessel-zenoh-config``)
    and no login names the hub (``--hub-zenoh-config``): on a router with access control a hub
    without its own login may not publish, and its agents would wait out their start barrier, so
    auto keeps the mesh. On one host, auto is ``hub`` from HUB_FROM_VESSELS vessels on it."""
    if choice != "auto":
        return choice
    share = split or (vessels is not None and set(vessels) != set(scn.vessel_ids))
    here = len(vessels) if vessels is not None else len(scn.vessel_ids)
    return "hub" if (share or here >= HUB_FROM_VESSELS) and not hub_login_missing else "mesh"


def parse_vessels(text: str, scn: Scenario) -> tuple[int, ...]:
    """``1-12``, ``3,5,7-9``: vessel ids of the scenario (``none``: no vessel, a supervisor's host
    that only supervises); ValueError names what is wrong."""
    if str(text).strip() == "none":
        return ()
    ids: list[int] = []
    for part in str(text).split(","):
        lo, sep, hi = part.strip().partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise ValueError(f"--vessels takes ids and ranges like 1-12,15, got {text!r}")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a:
            raise ValueError(f"--vessels {text}: the range {part} runs backwards")
        ids += range(a, b + 1)
    unknown = sorted(set(ids) - set(scn.vessel_ids))
    if unknown:
        raise ValueError(f"--vessels {text}: {unknown} are not vessels of {scn.path} (ids: {list(scn.vessel_ids)})")
    if len(set(ids)) != len(ids):
        raise ValueError(f"--vessels {text}: an id is given twice")
    return tuple(sorted(ids))


def join(scn: Scenario, out: Path, options: FleetOptions, fleet_key_file: Path, endpoints: list[str], *, overwrite: bool) -> int:
    """Start ``options.vessels`` of ``scn`` into the fleet at ``endpoints``; wait; stop; the exit code."""
    try:
        lock = claim(out, overwrite=overwrite)
    except RunFolderError as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    (out / "logs").mkdir(parents=True, exist_ok=True)
    scenario_file = out / "scenario.toml"
    scenario_file.write_bytes(Path(scn.path).read_bytes())
    shutil.copyfile(fleet_key_file, out / FLEET_KEY)
    (out / FLEET_KEY).chmod(0o600)
    launcher = Launcher(scn, out, options, scenario_file)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    started = time.time()
    code = EXIT_OK
    try:
        if options.zenoh_router:  # this host's own router, joined to the others': its processes are its clients
            endpoints = [launcher.start_router()]
        launcher.launch(endpoints)
        print(f"fleet-gcs join: vessels {list(options.vessels or ())} started, joining {', '.join(endpoints)}", file=sys.stderr, flush=True)
        agents, plants = launcher.of_role("agent"), launcher.of_role("plant")
        plants_done: float | None = None
        while not stop.is_set() and any(c.alive() for c in agents):
            stop.wait(0.2)
            # Real time with a fixed end: the plants end by the clock. An agent that fell so far
            # behind that it is still running well after its plant is stopped, as the
            # supervisor stops one past the run's end (a host must never outlive its run).
            if not options.lockstep and not options.endless and plants and not any(c.alive() for c in plants):
                plants_done = plants_done or time.monotonic()
                if time.monotonic() - plants_done > REALTIME_END_GRACE_S:
                    late = sorted(c.vessel_id for c in agents if c.alive())
                    print(f"fleet-gcs join: the run's time is over; vessels {late} are behind real time and are stopped", file=sys.stderr)
                    break
        if not stop.is_set() and not options.endless:  # an endless run's plants never end by themselves
            launcher.wait_for_exit()
    except (RuntimeError, TimeoutError, OSError) as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        code = EXIT_STARTUP
    finally:
        launcher.terminate()
    processes: list[dict[str, Any]] = []
    for c in launcher.children:
        processes.append(
            {"role": c.role, "vessel_id": c.vessel_id, "pid": c.proc.pid, "exit_code": c.proc.returncode, "report": c.report()}
        )
    if code == EXIT_OK and any(p["role"] == "agent" and p["exit_code"] != 0 for p in processes):
        code = EXIT_NOT_ACKED
    write_json(out / HOST_JSON, {"fleet": options.fleet, "vessels": list(options.vessels or ()), "endpoints": endpoints,
                                 "started": started, "ended": time.time(), "exit_code": code, "processes": processes})  # fmt: skip
    del lock
    return code


def cmd_join(args: Any) -> int:
    """The `fleet-gcs join` command line, checked, then :func:`join`."""
    from model.scenario import ScenarioError, load_scenario
    from protocols import zenoh_keys
    from protocols.mavlink import read_key_file

    from .engine import with_overrides

    try:
        scn = load_scenario(args.scenario)
        if args.seed is not None or args.duration is not None:
            scn = with_overrides(scn, seed=args.seed, duration_s=args.duration if args.duration else None)
        vessels = parse_vessels(args.vessels, scn)
        # A joined host always runs a share of the fleet (the supervisor's host holds the rest,
        # or supervises only): auto is the hub, even when it runs every vessel.
        exchange = state_exchange_for(
            args.state_exchange, vessels, scn, split=True, hub_login_missing=bool(args.vessel_zenoh_config and not args.hub_zenoh_config)
        )
        fleet = zenoh_keys.check_fleet(args.fleet)
        read_key_file(args.fleet_key_file)  # 64 hex digits, mode 0600: checked before anything starts
        if not args.connect and not args.zenoh_config and not args.router_connect and not args.vessel_zenoh_config:
            raise ValueError(
                "say where the fleet is: --connect ENDPOINT (the supervisor's), --zenoh-router --router-connect ENDPOINT "
                "(another host's router), or --zenoh-config / --vessel-zenoh-config FILE (logins on the fleet's router)"
            )
        if args.vessel_zenoh_config:
            for vid in vessels:
                path = args.vessel_zenoh_config.replace("{id}", str(vid))
                if not Path(path).is_file():
                    raise ValueError(f"--vessel-zenoh-config {args.vessel_zenoh_config}: no file {path} for vessel {vid}")
        if args.hub_zenoh_config:
            if exchange != "hub":
                raise ValueError("--hub-zenoh-config needs --state-exchange hub")
            if not Path(args.hub_zenoh_config).is_file():
                raise ValueError(f"--hub-zenoh-config {args.hub_zenoh_config}: no such file")
        if (args.router_connect or args.router_listen) and not args.zenoh_router:
            raise ValueError("--router-connect and --router-listen need --zenoh-router")
    except (ScenarioError, ValueError, OSError, zenoh_keys.KeyError_) as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    options = FleetOptions(
        lockstep=not args.realtime,
        fleet=fleet,
        connect=tuple(args.connect or ()),
        zenoh_config=args.zenoh_config,
        endless=args.duration == 0,
        vessels=vessels,
        ground_station=False,
        mavlink_out=(),
        mavlink_per_vessel="",
        state_exchange=exchange,
        hub_zenoh_config=args.hub_zenoh_config,
        vessel_zenoh_config=args.vessel_zenoh_config,
        zenoh_router=args.zenoh_router,
        router_listen=args.router_listen,
        router_connect=tuple(args.router_connect or ()),
    )
    code = join(scn, Path(args.out), options, Path(args.fleet_key_file), list(args.connect or ()), overwrite=args.overwrite)
    print(json.dumps({"host": HOST_JSON, "exit_code": code}) if args.json else f"fleet-gcs join: done (exit {code})")
    return code
