"""`fleet-gcs`: the ground-control supervisor's command line.

Exit codes: 0 success, 1 the run completed but failed a safety check (pair, obstacle or contact
violation), 2 bad input (arguments or scenario file: nothing ran).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from model.scenario import ScenarioError, load_scenario
from protocols.child import STATE_EXCHANGES, HelpDefaults

from . import package_version
from .exit_codes import EXIT_BAD_INPUT, EXIT_OK, EXIT_UNSAFE
from .run_folder import RunFolderError, json_safe, lock_holder, open_command, write_outputs


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _passages(passages: list[dict[str, Any]]) -> str:
    if not passages:
        return "none"
    total = sum(p["duration_s"] for p in passages)
    return f"{len(passages)}, {total:.1f} s in all, narrowest {min(p['narrowest_m'] for p in passages):.1f} m"


def summary_table(summary: dict[str, Any]) -> str:
    """The scorecard as a plain-text table (what `make demo` prints)."""
    rows = [
        ("engine", summary["engine"]),
        ("scenario", summary["scenario"]),
        ("law preset", summary.get("law_preset")),
        ("seed", summary["seed"]),
        ("vessels", summary["vessels"]),
        ("sim time [s]", _fmt(summary["sim_time_s"], 2)),
        ("wall time [s]", _fmt(summary["wall_time_s"], 2)),
        ("real-time factor", _fmt(summary["real_time_factor"], 1)),
        ("min pair distance [m]", _fmt(summary["min_pair_distance_m"])),
        ("pair violations [ticks]", summary["pair_violations"]),
        ("settled pair distance [m]", _fmt(summary.get("pair_distance_settled_m"))),
        ("min obstacle clearance [m]", _fmt(summary["min_obstacle_clearance_m"])),
        ("obstacle violations [ticks]", summary["obstacle_violations"]),
        ("min contact clearance [m]", _fmt(summary.get("min_contact_clearance_m"))),
        ("contact violations [ticks]", summary.get("contact_violations", 0)),
        ("centroid error RMS [m]", _fmt(summary["centroid_error_rms_m"])),
        ("stalled [s]", _fmt(summary.get("stalled_s"), 2)),
        ("narrow passages", _passages(summary.get("passages", []))),
        ("waypoints reached", f"{summary.get('waypoints_reached', '-')} of {len(summary['waypoints'])}"),
    ]
    for k, w in enumerate(summary["waypoints"]):  # why each one missed was (issue 31)
        if w.get("missed_because"):
            closest = "" if w.get("closest_m") is None else f", closest {w['closest_m']:.2f} m at {w['closest_at_s']:.1f} s"
            rows.append((f"  waypoint {k + 1} missed", f"{', '.join(w['missed_because'])}{closest}"))
    plaus = summary.get("plausibility")
    if plaus:

        def limit(value: float | None, scale: float) -> str:
            return "no limit" if value is None else f"limit {value / scale:.4g}"

        rows += [
            ("peak |τ_u| [kN]", f"{_fmt(plaus['tau_u_peak_n'] / 1e3, 1)} ({limit(plaus['tau_u_limit_n'], 1e3)})"),
            ("peak |τ_r| [MN·m]", f"{_fmt(plaus['tau_r_peak_nm'] / 1e6, 3)} ({limit(plaus['tau_r_limit_nm'], 1e6)})"),
            ("peak |u| [m/s]", _fmt(plaus["u_peak_ms"], 2)),
            ("peak |r| [rad/s]", _fmt(plaus["r_peak_rads"], 3)),
            (
                "τ_u / τ_r saturated [% of ticks]",
                f"{100 * plaus['tau_u_saturated_share']:.1f} / {100 * plaus['tau_r_saturated_share']:.1f}",
            ),
        ]
    width = max(len(k) for k, _ in rows)
    lines = [f"{k:<{width}}  {v}" for k, v in rows]
    lines.append("")
    lines.append(
        f"{'t [s]':>7} {'target x':>9} {'target y':>9} {'σ_d':>5} {'centroid err [m]':>17} {'σ − σ_d':>9} "
        f"{'settle [s]':>10} {'reached [s]':>11} {'delay [s]':>9}"
    )
    for wp in summary["waypoints"]:
        tx, ty, sd = wp["target"]
        lines.append(
            f"{wp['time_s']:>7.1f} {tx:>9.1f} {ty:>9.1f} {sd:>5.1f} {wp['centroid_error_m']:>17.3f} "
            f"{wp['sigma_error']:>9.3f} {_fmt(wp['settling_time_s'], 2):>10} {_fmt(wp.get('reached_at_s'), 2):>11} "
            f"{_fmt(wp.get('arrival_delay_s'), 2):>9}"
        )
    encounters = summary.get("encounters") or []
    if encounters:
        lines.append("")
        lines.append(f"{'contact':<16} {'class':<18} {'assigned':<18} {'CPA [m]':>8} {'tier':<10} {'began [s]':>9}  rules")
        for e in encounters:
            began = (e.get("alteration") or {}).get("began_before_cpa_s")
            failed = [name for name, ok in (e.get("rules") or {}).items() if not ok]
            verdict = "-" if e.get("compliant") is None else ("complied" if e["compliant"] else "failed: " + ", ".join(failed))
            lines.append(
                f"{e['contact']:<16.16} {e.get('class') or '-':<18} {e.get('assigned') or '-':<18} {_fmt(e.get('cpa_m'), 2):>8} "
                f"{e['tier']:<10} {_fmt(began, 1):>9}  {verdict}"
            )
    return "\n".join(lines)


def assigned_classes(events: list[dict[str, Any]]) -> dict[str, str]:
    """The class the rules of the road first gave each contact (its first "enter" event)."""
    out: dict[str, str] = {}
    for e in events:
        if e["event"] == "enter" and e["contact"] not in out:
            out[e["contact"]] = e["detail"]
    return out


def parse_viewer(words: list[str] | None) -> tuple[str, str | None]:
    """``--viewer none|spawn|serve|connect URL`` → (mode, url)."""
    from .telemetry import VIEWER_MODES

    if not words:
        return "none", None
    mode, rest = words[0], words[1:]
    if mode not in VIEWER_MODES:
        raise ValueError(f"--viewer must be one of {', '.join(VIEWER_MODES)}, got {mode!r}")
    if mode == "connect":
        if len(rest) != 1 or not rest[0].startswith(("rerun://", "rerun+http://", "rerun+https://")):
            raise ValueError("--viewer connect takes one URL, e.g. rerun+http://127.0.0.1:9876/proxy")
        return mode, rest[0]
    if rest:
        raise ValueError(f"--viewer {mode} takes no URL, got {' '.join(rest)!r}")
    if mode == "spawn":
        from .telemetry import spawn_problem

        problem = spawn_problem()
        if problem:
            raise ValueError(f"--viewer spawn: {problem}")
    return mode, None


def _warn(scn: Any, quiet: bool) -> None:
    """Orders the swarm can carry out only late (model.feasibility), on stderr."""
    if not quiet:
        for warning in scn.warnings:
            print(f"fleet-gcs: warning: {warning}", file=sys.stderr)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .engine import with_overrides

    try:
        scn = with_overrides(load_scenario(args.scenario), seed=args.seed, duration_s=args.duration, **_faults(args))
    except (ScenarioError, ValueError) as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    _warn(scn, args.quiet)
    out_dir = Path(args.out)
    show = sys.stderr.isatty() and not args.quiet
    try:
        viewer, url = parse_viewer(args.viewer)
    except ValueError as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from .run_folder import claim

    try:
        lock = claim(out_dir, overwrite=args.overwrite)  # as `up` does: a used folder only with --overwrite
    except RunFolderError as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return _simulate_into(args, scn, out_dir, viewer, url, show)
    finally:
        os.close(lock)


def _simulate_into(args: argparse.Namespace, scn: Any, out_dir: Path, viewer: Any, url: Any, show: bool) -> int:
    from .engine import simulate
    from .summary import summarize
    from .telemetry import RerunTelemetry

    tele = RerunTelemetry(scn, out_dir / "telemetry.rrd", engine="inprocess", seed=scn.seed, viewer=viewer, url=url)
    if tele.viewer_uri and not args.quiet:
        print(f"Rerun viewer: rerun --connect {tele.viewer_uri}", file=sys.stderr)

    def progress(t: float, wall: float) -> None:
        rtf = t / wall if wall > 0 else 0.0
        print(
            f"\r  sim {t:7.2f} / {scn.duration_s:.2f} s   {rtf:6.1f}× real time   vessels {len(scn.vessels)}",
            end="",
            file=sys.stderr,
            flush=True,
        )

    events: list[dict[str, Any]] = []

    def on_rules(vid: int | None, event: tuple[float, str, str, str]) -> None:
        events.append({"t": event[0], "contact": event[1], "event": event[2], "detail": event[3]})

    traj, wall = simulate(
        scn, progress=progress if show else None, on_ticks=tele.send_ticks, on_route=tele.send_route, on_rules=on_rules
    )  # rows = ticks
    tele.close()
    if show:
        print(file=sys.stderr)
    summary = summarize(
        scn, traj, engine="inprocess", seed=scn.seed, wall_time_s=wall, assigned=assigned_classes(events), extra={"rules_events": events}
    )
    write_outputs(out_dir, summary, traj, scn.vessel_ids)
    if args.json:
        print(json.dumps(summary, indent=2))
    elif not args.quiet:
        print(summary_table(summary))
        print(
            f"\nwrote {out_dir / 'summary.json'}, {out_dir / 'trajectory.npz'} and {out_dir / 'telemetry.rrd'}"
            f"{f' in {len(tele.paths)} parts' if len(tele.paths) > 1 else ''} (open it with: {open_command(tele.paths)})"
        )
    unsafe = summary["pair_violations"] > 0 or summary["obstacle_violations"] > 0 or summary["contact_violations"] > 0
    return EXIT_UNSAFE if unsafe else EXIT_OK


def _cmd_up(args: argparse.Namespace) -> int:
    # A folder another supervisor holds is refused before anything heavy loads (Rerun, Zenoh and
    # the law take seconds of CPU on a machine the running fleet keeps busy). Read-only: the
    # claim below is what decides, under its lock.
    holder = lock_holder(Path(args.out)) if args.out not in ("", ".") else None
    if holder is not None:
        print(f"fleet-gcs: error: {RunFolderError.held(Path(args.out), holder)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from protocols.procinfo import RtPriorityError, check_rt_priority
    from protocols.zenoh_config import check_endpoint
    from protocols.zenoh_keys import KeyError_, check_fleet

    from .engine import with_overrides
    from .launcher import FleetOptions
    from .up import FleetRun, run_fleet

    try:
        endless = args.duration == 0
        if endless and not args.realtime:
            raise ValueError("--duration 0 (no fixed end) needs --realtime")
        link_fault = None
        if not args.realtime and args.link_delay is not None:
            raise ValueError("--link-delay S is a real-time relay: it needs --realtime (in lockstep: --link-delay-ticks K)")
        if args.realtime and (args.link_loss is not None or args.link_delay is not None):
            loss, delay = args.link_loss or 0.0, args.link_delay or 0.0
            if not 0.0 <= loss < 1.0:
                raise ValueError(f"--link-loss must be a probability in [0, 1), got {loss}")
            if not (0.0 <= delay <= 5.0):
                raise ValueError(f"--link-delay must be in [0, 5] s, got {delay}")
            link_fault = (loss, delay)
        if args.restart_plants < 0:
            raise ValueError(f"--restart-plants must be >= 0, got {args.restart_plants}")
        if args.restart_plants and not args.realtime:
            raise ValueError("--restart-plants needs --realtime (in lockstep the swarm's sim time moves on without a lost vessel)")
        scn = with_overrides(
            load_scenario(args.scenario),
            seed=args.seed,
            duration_s=None if endless else args.duration,
            **_faults(args, lockstep=not args.realtime),
        )
        check_fleet(args.fleet)
        for ep in args.connect or []:
            check_endpoint(ep)
        if args.zenoh_config and not Path(args.zenoh_config).is_file():
            raise ValueError(f"--zenoh-config {args.zenoh_config}: no such file")
        if args.vessel_zenoh_config:
            if not args.zenoh_config:
                raise ValueError("--vessel-zenoh-config needs --zenoh-config (the ground station's own)")
            for vid in scn.vessel_ids:
                path = args.vessel_zenoh_config.replace("{id}", str(vid))
                if not Path(path).is_file():
                    raise ValueError(f"--vessel-zenoh-config {args.vessel_zenoh_config}: no file {path} for vessel {vid}")
        from .join import parse_vessels, state_exchange_for

        vessels = parse_vessels(args.vessels, scn) if args.vessels is not None else None
        exchange = state_exchange_for(
            args.state_exchange, vessels, scn, hub_login_missing=bool(args.vessel_zenoh_config and not args.hub_zenoh_config)
        )
        if args.hub_zenoh_config:
            if exchange != "hub":
                why = " (auto chose the mesh: this host runs the whole fleet)" if args.state_exchange == "auto" else ""
                raise ValueError(f"--hub-zenoh-config needs --state-exchange hub{why}")
            if not Path(args.hub_zenoh_config).is_file():
                raise ValueError(f"--hub-zenoh-config {args.hub_zenoh_config}: no such file")
        if args.rt_priority is not None:
            if not args.realtime:
                raise ValueError("--rt-priority needs --realtime (lockstep has no deadline to keep)")
            check_rt_priority(args.rt_priority)
        if not (args.wait_bound >= 0 and math.isfinite(args.wait_bound)):
            raise ValueError(f"--wait-bound must be >= 0 (0: no bound), got {args.wait_bound}")
        viewer, url = parse_viewer(args.viewer)
        mavlink_out = _mavlink_links(args)
        ais_out = tuple(_udp_endpoint(e, "--ais-out") for e in args.ais_out)
        ais_in = _udp_endpoint(args.ais_in, "--ais-in") if args.ais_in else None
        if ais_out and not scn.contacts:
            raise ValueError("--ais-out sends the scenario's scripted ships, and it has none ([[contacts]])")
        if args.router_listen and not args.zenoh_router:
            raise ValueError("--router-listen needs --zenoh-router")
    except (ScenarioError, ValueError, KeyError_, RtPriorityError) as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    options = FleetOptions(
        lockstep=not args.realtime,
        fleet=args.fleet,
        connect=args.connect,
        zenoh_config=args.zenoh_config,
        wait_bound_s=args.wait_bound,
        endless=endless,
        restart_plants=args.restart_plants,
        vessel_zenoh_config=args.vessel_zenoh_config,
        link_fault=link_fault,
        zenoh_router=args.zenoh_router,
        state_exchange=exchange,
        hub_zenoh_config=args.hub_zenoh_config,
        rt_priority=args.rt_priority,
        mavlink_out=mavlink_out,
        mavlink_per_vessel=args.mavlink_per_vessel if args.mavlink_per_vessel is None or args.mavlink_per_vessel != "none" else "",
        mavlink_passphrase_file=args.mavlink_passphrase_file,
        mavlink_per_vessel_commands=args.mavlink_per_vessel_commands,
        ais_out=ais_out,
        ais_in=ais_in,
        transport_floor=args.transport_floor,
        vessels=vessels,
        router_listen=args.router_listen,
    )
    run = FleetRun(scn, Path(args.out), options, progress=sys.stderr.isatty() and not args.quiet, viewer=viewer, viewer_url=url)
    _warn(scn, args.quiet)
    try:
        run.claim_folder(overwrite=args.overwrite)
    except RunFolderError as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    summary, code = run_fleet(run)
    if args.json:
        print(json.dumps(json_safe(summary), indent=2))
    elif not args.quiet:
        print(summary_table(summary))
        if summary.get("lost_vessels"):
            print("\nlost vessels: " + ", ".join(f"{v['id']} (after t = {v['last_time_s']:.2f} s)" for v in summary["lost_vessels"]))
        print(
            f"\noutcome: {summary.get('outcome')}; wrote {args.out}/summary.json, trajectory.npz, telemetry.rrd, run.json, logs/, vessel-<id>.tlog"
        )
    return code


def _cmd_attach(args: argparse.Namespace) -> int:
    from .attach import AttachError, attach, attach_report
    from .up import run_fleet

    try:
        viewer, url = parse_viewer(args.viewer)
        run = attach(Path(args.run), progress=sys.stderr.isatty() and not args.quiet, viewer=viewer, viewer_url=url)
    except (AttachError, ScenarioError, ValueError) as exc:
        print(f"fleet-gcs: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if not args.quiet:
        took = attach_report(run)
        if took["finished"]:
            print(f"fleet {took['fleet']!r} finished its run unsupervised: scoring it from its record and tlogs", file=sys.stderr)
        else:
            print(
                f"attached to fleet {took['fleet']!r}: {took['processes_alive']}/{took['processes']} processes alive, "
                f"orders seq {took['orders_seq']} in force; recording to {run.rrd_path}",
                file=sys.stderr,
            )
    summary, code = run_fleet(run)
    if args.json:
        print(json.dumps(json_safe(summary), indent=2))
    elif not args.quiet:
        print(summary_table(summary))
        wrote = ", ".join(["summary.json", "trajectory.npz", *summary.get("recordings", [])[-1:]])
        print(f"\noutcome: {summary.get('outcome')}; wrote {args.run}/{wrote}")
    return code


def _cmd_report(args: argparse.Namespace) -> int:
    path = Path(args.run) / "summary.json"
    try:
        summary = json.loads(path.read_text())
        text = summary_table(summary)
    except FileNotFoundError:
        print(f"fleet-gcs: error: {path}: no such file", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        print(f"fleet-gcs: error: {path}: not a summary.json written by fleet-gcs ({exc})", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(json.dumps(summary, indent=2) if args.json else text)
    return EXIT_OK


def _client_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", default=None, help="run folder of `fleet-gcs up` (fleet and endpoints from its run.json)")
    p.add_argument("--fleet", default=None, help="fleet name (default: from --run, else 'default')")
    p.add_argument("--connect", action="append", default=None, help="Zenoh endpoint of the fleet (repeatable)")
    p.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 configuration file")
    p.add_argument("--fleet-key-file", default=None, help="the fleet's key (default: DIR/fleet.key of --run)")
    p.add_argument("--timeout", type=float, default=15.0, help="how long to wait for the ground station's answer [s]")
    p.add_argument("--json", action="store_true", help="print the reply as JSON")


def _cmd_client(args: argparse.Namespace) -> int:
    from protocols import commands as P

    from . import commands as C

    def command() -> P.Command:
        name = args.gcs_cmd
        if name == "goto":
            sigma = None if args.sigma is None else C._num(args.sigma, "--sigma", positive=True)
            return C.build(P.Goto, C._num(args.x, "X"), C._num(args.y, "Y"), sigma)
        if name == "waypoints":
            vals = [C._num(v, "X Y") for v in args.coords]
            if len(vals) % 2:
                raise C.CommandInputError(f"waypoints takes X Y pairs, got {len(vals)} numbers")
            pts = tuple(zip(vals[0::2], vals[1::2]))
            holds = (C._num(args.hold, "--hold"),) * len(pts) if args.hold else ()
            speed = None if args.speed is None else C._num(args.speed, "--speed", positive=True)
            sigma = None if args.sigma is None else C._num(args.sigma, "--sigma", positive=True)
            return C.build(P.Waypoints, pts, holds, speed, sigma)
        if name == "sigma":
            return C.build(P.SetSigma, C._num(args.sigma, "S", positive=True))
        if name == "track":
            return C.load_track(args.file)
        if name == "obstacle_add_circle":
            oid = args.id if args.id is not None else f"circle-{int(time.time() * 1000) % 100000}"  # --id "" is refused, not renamed
            return C.build(P.AddObstacle, C.circle_obstacle(oid, args.x, args.y, args.R_o, args.r_o, args.radius))
        if name == "obstacle_add_polygon":
            return P.AddObstacle(C.load_polygon(args.file))
        if name == "obstacle_remove":
            return C.build(P.RemoveObstacle, args.id)
        if name == "contact_add":
            return P.AddContact(C.straight_ship(args))
        if name == "contact_remove":
            return C.build(P.RemoveContact, args.id)
        return C.build(P.BY_NAME[name])

    if not (0 < args.timeout <= 3600):
        print(f"fleet-gcs: error: --timeout must be > 0 and at most 3600 s, got {args.timeout}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return C.run_client(args, command)


def _udp_endpoint(text: str, option: str) -> str:
    """A UDP ``HOST:PORT`` (``udp:`` in front allowed) for ``option``, checked: ValueError naming it."""
    from protocols.child import parse_endpoint as udp

    try:
        host, port = udp(text.removeprefix("udp:"))
    except ValueError as exc:
        raise ValueError(f"{option}: {exc}") from None
    return f"{host}:{port}"


def _mavlink_links(args: argparse.Namespace) -> tuple[str, ...] | None:
    """--mavlink-out (None: the mode's default; "none": no GCS link) and the other GCS-link options, checked."""
    from protocols.mavlink_gcs import parse_endpoint, passphrase_key

    out = None
    if args.mavlink_out is not None:
        out = () if args.mavlink_out == ["none"] else tuple(str(parse_endpoint(e)) for e in args.mavlink_out)
    if args.mavlink_per_vessel not in (None, "none"):
        ep = parse_endpoint(args.mavlink_per_vessel)
        if ep.kind != "udpout":
            raise ValueError(f"--mavlink-per-vessel takes udpout:HOST:BASE_PORT, got {args.mavlink_per_vessel!r}")
    if args.mavlink_passphrase_file:
        path = Path(args.mavlink_passphrase_file)
        if not path.is_file():
            raise ValueError(f"--mavlink-passphrase-file {path}: no such file")
        if path.stat().st_mode & 0o077:
            raise ValueError(f"--mavlink-passphrase-file {path}: must not be readable by group or others (chmod 600)")
        lines = path.read_text().splitlines()
        passphrase_key(lines[0] if lines else "")
    return out


def _cmd_join(args: argparse.Namespace) -> int:
    from .join import cmd_join

    return cmd_join(args)


def _cmd_record(args: argparse.Namespace) -> int:
    from .record import record

    return record(args)


def _by_id(sub: Any, noun: str, remove_help: str, list_help: str) -> None:
    """``<noun> remove ID`` and ``<noun> list``: client commands ``<noun>_remove``, ``<noun>_list``."""
    rm = sub.add_parser("remove", help=remove_help)
    rm.add_argument("id", metavar="ID")
    _client_options(rm)
    rm.set_defaults(func=_cmd_client, gcs_cmd=f"{noun}_remove")
    ls = sub.add_parser("list", help=list_help)
    _client_options(ls)
    ls.set_defaults(func=_cmd_client, gcs_cmd=f"{noun}_list")


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpDefaults)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # argparse exits 2 already; keep its message short
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def _fault_options(p: argparse.ArgumentParser, *, relay: bool) -> None:
    """Seeded link faults counted in control ticks (model/links.py): `simulate` and `up --lockstep`
    give the same run. In real time `up` takes --link-loss for its relay instead."""
    p.add_argument(
        "--link-delay-ticks",
        type=int,
        default=None,
        metavar="K",
        help="each command reaches its plant K control ticks after the agent computed it (seeded)",
    )
    p.add_argument(
        "--link-loss",
        type=float,
        default=None,
        metavar="P",
        help="each command is lost with probability P, the plant holding the last one (seeded)"
        + ("; in real time: the relay drops each agent-plant datagram with probability P" if relay else ""),
    )
    p.add_argument(
        "--swarm-delay-ticks",
        type=int,
        default=None,
        metavar="K",
        help="each agent knows its neighbours' states of K control ticks ago, dead-reckoned (seeded)",
    )
    p.add_argument(
        "--swarm-loss",
        type=float,
        default=None,
        metavar="P",
        help="each neighbour state is lost to an agent with probability P (it uses the one before; seeded)",
    )


def _faults(args: argparse.Namespace, *, lockstep: bool = True) -> dict[str, Any]:
    """The with_overrides() keywords of the fault options (real time: --link-loss is the relay's)."""
    out: dict[str, Any] = {"swarm_delay_ticks": args.swarm_delay_ticks, "swarm_loss": args.swarm_loss}
    if lockstep:
        out.update(link_delay_ticks=args.link_delay_ticks, link_loss=args.link_loss)
    elif args.link_delay_ticks is not None:
        raise ValueError("--link-delay-ticks counts control ticks: it needs --lockstep (in real time: --link-delay S, a relay)")
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fleet-gcs", description="Ground-control supervisor for a USV swarm SITL.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="run a scenario in one process (the reference engine)")
    sim.add_argument("scenario", help="scenario TOML file (see scenarios/)")
    sim.add_argument("--out", required=True, help="output folder for summary.json, trajectory.npz and telemetry.rrd")
    sim.add_argument("--overwrite", action="store_true", help="clear a --out folder that holds another run")
    sim.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    sim.add_argument("--duration", type=float, default=None, help="override the scenario's duration [s]")
    _fault_options(sim, relay=False)
    sim.add_argument(
        "--viewer",
        nargs="+",
        metavar="MODE",
        default=None,
        help="live Rerun viewing besides DIR/telemetry.rrd: none (default), spawn, serve, connect URL",
    )
    sim.add_argument("--json", action="store_true", help="print the summary as JSON instead of a table")
    sim.add_argument("--quiet", action="store_true", help="print nothing on success")
    sim.set_defaults(func=_cmd_simulate)

    up = sub.add_parser("up", help="launch the fleet as separate plant and agent processes (MAVLink + Zenoh)")
    up.add_argument("scenario", help="scenario TOML file (see scenarios/)")
    up.add_argument("--out", required=True, help="run folder: run.json, summary.json, trajectory.npz, logs/, *.tlog")
    up.add_argument(
        "--overwrite",
        action="store_true",
        help="clear a --out folder that holds another (finished) run; a live run's folder is always refused",
    )
    mode = up.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", default=True, help="deterministic, as fast as possible (default)")
    mode.add_argument("--realtime", action="store_true", help="on the wall clock")
    up.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    up.add_argument(
        "--duration",
        type=float,
        default=None,
        help="override the scenario's duration [s]; 0 with --realtime: no fixed end, until `fleet-gcs down`",
    )
    up.add_argument("--fleet", default="default", help="fleet name: part of every Zenoh key")
    zg = up.add_mutually_exclusive_group()
    zg.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 config for every process (join an existing network)")
    zg.add_argument("--connect", action="append", default=None, help="Zenoh endpoint to join, e.g. tcp/10.0.0.5:7447 (repeatable)")
    up.add_argument(
        "--wait-bound",
        type=float,
        default=0.0,
        help="lockstep: wall-clock guard on an agent's wait for a live but hung vessel [s]; "
        "default 0: none (sim time stands still; a dead vessel leaves at once)",
    )
    up.add_argument(
        "--vessel-zenoh-config",
        default=None,
        metavar="TEMPLATE",
        help="each agent's own Zenoh config, {id} = its vessel id (e.g. vessel-{id}.json5: one login per "
        "vessel on a router with access control); default: the --zenoh-config file",
    )
    zg.add_argument(
        "--zenoh-router", action="store_true", help="start a Zenoh router for the fleet; every process is its client (no peer mesh)"
    )
    up.add_argument(
        "--router-listen",
        default=None,
        metavar="ENDPOINT",
        help="with --zenoh-router: where it listens (tcp/ADDR:PORT, for other hosts' routers to join; default loopback)",
    )
    up.add_argument(
        "--vessels",
        default=None,
        metavar="IDS",
        help="start only these vessels here (1-12,15): the others join from other hosts with `fleet-gcs join`",
    )
    up.add_argument(
        "--transport-floor", action="store_true", help=argparse.SUPPRESS
    )  # benchmarks: no-op law and hull (bench/bench_floor.py)
    ml = up.add_argument_group("MAVLink ground stations (the GCS link: every vessel as a MAVLink vehicle)")
    ml.add_argument(
        "--mavlink-out",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="udpout:HOST:PORT, udpin:HOST:PORT or tcpin:HOST:PORT carrying every vessel (repeatable); "
        "default in real time udpout:127.0.0.1:14550 (QGroundControl's port), none in lockstep; 'none': no GCS link",
    )
    ml.add_argument(
        "--mavlink-per-vessel",
        default=None,
        metavar="udpout:HOST:BASE",
        help="vessel i (0-based) alone on BASE + i, as PX4 SITL for MAVSDK; default in real time udpout:127.0.0.1:14540; 'none': off",
    )
    ml.add_argument(
        "--mavlink-passphrase-file",
        default=None,
        metavar="FILE",
        help="sign the GCS link with SHA-256 of this file's first line, as MAVProxy's `signing key PASSPHRASE` (mode 600); "
        "the per-vessel ports stay unsigned (MAVSDK cannot sign) and then only report, unless --mavlink-per-vessel-commands",
    )
    ais = up.add_argument_group("AIS (the traffic as AIS NMEA 0183 over UDP: receivers, recordings, chart plotters)")
    ais.add_argument(
        "--ais-out",
        action="append",
        default=[],
        metavar="HOST:PORT",
        help="send the scripted ships' AIS reports as !AIVDM sentences to this UDP address (repeatable; OpenCPN's "
        "network input, say 127.0.0.1:10110)",
    )
    ais.add_argument(
        "--ais-in",
        default=None,
        metavar="HOST:PORT",
        help="take AIS NMEA on this UDP address and put every ship heard on the fleet as a contact (a receiver, "
        "a recording replayed with tools/ais_replay.py); port 0: any free one (run.json names it)",
    )
    ml.add_argument(
        "--mavlink-per-vessel-commands",
        action="store_true",
        help="with --mavlink-passphrase-file: take commands on the unsigned per-vessel ports too (anyone who can send "
        "to them can then steer the swarm)",
    )
    up.add_argument(
        "--state-exchange",
        choices=("auto", *STATE_EXCHANGES),
        default="auto",
        help="mesh: every agent receives every vessel's state (n(n-1) deliveries a tick); "
        "hub: a state hub process on each host with vessels sends that host's agents one batch a tick "
        "(2n deliveries on one host; the agents fall back to the mesh if their hub dies); "
        "auto (default): hub with --vessels fewer than all (a fleet over several hosts) or 12 vessels or more on this host, else mesh",
    )
    up.add_argument(
        "--hub-zenoh-config",
        default=None,
        metavar="FILE",
        help="the state hub's own Zenoh config (its login on a router with access control, e.g. "
        "configs/zenoh/hub.json5); default: the --zenoh-config file",
    )
    _fault_options(up, relay=True)
    up.add_argument(
        "--link-delay",
        type=float,
        default=None,
        metavar="S",
        help="real time: a bad radio, a relay per agent-plant link that delays each datagram uniformly "
        "in [0, S] seconds (may reorder) and drops it with --link-loss",
    )
    up.add_argument(
        "--restart-plants",
        type=int,
        default=0,
        metavar="N",
        help="real time: restart a plant that dies mid-run, from its tlog, up to N times each (default 0)",
    )
    up.add_argument(
        "--rt-priority",
        type=int,
        default=None,
        metavar="P",
        help="real time: run every plant, relay (P + 1), agent and the hub (P) SCHED_FIFO at this "
        "priority, 1..98; needs root, CAP_SYS_NICE or an rtprio limit (default: normal scheduling)",
    )
    up.add_argument(
        "--viewer",
        nargs="+",
        metavar="MODE",
        default=None,
        help="live Rerun viewing besides DIR/telemetry.rrd: none (default), spawn, serve, connect URL",
    )
    up.add_argument("--json", action="store_true", help="print the summary as JSON instead of a table")
    up.add_argument("--quiet", action="store_true", help="print nothing")
    up.set_defaults(func=_cmd_up)

    def client(name: str, help_: str, cmd: str | None = None) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
        _client_options(p)
        p.set_defaults(func=_cmd_client, gcs_cmd=cmd or name)
        return p

    client("status", "table of the fleet's vessels: alive, position, speed, heading, age of the last state, mode")
    g = client("goto", "send the swarm's centroid to X Y (and optionally a new σ_d)")
    g.add_argument("x", type=float, metavar="X")
    g.add_argument("y", type=float, metavar="Y")
    g.add_argument("--sigma", type=float, default=None, help="new σ_d [m²]")
    wp = client("waypoints", "a mission: visit X1 Y1, X2 Y2, … in turn (each waypoint once the one before could be reached)")
    wp.add_argument("coords", nargs="+", type=float, metavar="X Y")
    wp.add_argument("--speed", type=float, default=None, help="the pace the waypoints are timed for [m/s] (default: a share of v_max)")
    wp.add_argument("--hold", type=float, default=0.0, help="time held at each waypoint [s]")
    wp.add_argument("--sigma", type=float, default=None, help="new σ_d [m²]")
    sg = client("sigma", "set the desired distance variance σ_d [m²]")
    sg.add_argument("sigma", type=float, metavar="S")
    tr = client("track", "follow a moving target: a TOML polyline ([[points]] t, x, y; t in s from now)")
    tr.add_argument("file", metavar="FILE")
    client("hold", "hold station at the swarm's current centroid")
    client("resume", "resume the orders that were in force before `hold`")
    client("down", "stop the fleet: every process ends")
    ob = sub.add_parser("obstacle", help="add, remove or list obstacles")
    obs = ob.add_subparsers(dest="obstacle_cmd", required=True, parser_class=_Parser)
    add = obs.add_parser("add", help="add an obstacle")
    adds = add.add_subparsers(dest="shape", required=True, parser_class=_Parser)
    circ = adds.add_parser("circle", help="a round obstacle: X Y R_o r_o (distances from its outline)")
    for name in ("x", "y", "R_o", "r_o"):
        circ.add_argument(name, type=float, metavar=name.upper() if len(name) == 1 else name)
    circ.add_argument("--radius", type=float, default=0.0, help="outline radius [m] (0: a point obstacle, as Eq. 9)")
    circ.add_argument("--id", default=None, help="obstacle id")
    _client_options(circ)
    circ.set_defaults(func=_cmd_client, gcs_cmd="obstacle_add_circle")
    poly = adds.add_parser("polygon", help="a polygon from a TOML file (id, points, R_o, r_o)")
    poly.add_argument("file", metavar="FILE")
    _client_options(poly)
    poly.set_defaults(func=_cmd_client, gcs_cmd="obstacle_add_polygon")
    _by_id(obs, "obstacle", "remove an obstacle by id", "list the obstacles in force")
    co = sub.add_parser("contact", help="add, remove or list contacts (ships that are not the swarm's, lost vessels' hulls)")
    cos = co.add_subparsers(dest="contact_cmd", required=True, parser_class=_Parser)
    cadd = cos.add_parser("add", help="a ship from now on, at X Y on a straight course: every vessel avoids it")
    cadd.add_argument("id", metavar="ID", help="its id (not vessel-<n>, not an obstacle's or another contact's)")
    cadd.add_argument("x", type=float, metavar="X")
    cadd.add_argument("y", type=float, metavar="Y")
    cadd.add_argument("--course", type=float, default=0.0, help="course [° from x (north) towards y (east)], default 0")
    cadd.add_argument("--speed", type=float, default=0.0, help="speed [m/s], default 0 (a ship at anchor)")
    cadd.add_argument("--length", type=float, default=20.0, help="hull length [m], default 20")
    cadd.add_argument("--beam", type=float, default=5.0, help="hull beam [m], default 5")
    cadd.add_argument("--r-o", type=float, default=None, dest="r_o", help="distance every vessel keeps from its hull [m] (default: r_r)")
    cadd.add_argument("--R-o", type=float, default=None, dest="R_o", help="where its repulsion starts [m] (default: R_r)")
    _client_options(cadd)
    cadd.set_defaults(func=_cmd_client, gcs_cmd="contact_add")
    _by_id(
        cos,
        "contact",
        "remove a ship, or clear a lost vessel's hull (vessel-<id>) once its plant is gone",
        "the contacts now: scripted ships and lost vessels' hulls, with the age of each report",
    )
    jn = sub.add_parser(
        "join",
        help="start a share of a fleet's vessels on this host (the fleet's supervisor runs `up --vessels` elsewhere)",
        description="Start the agents and plants of --vessels here, joined to the fleet at --connect; "
        "this host supervises and stops only what it started (its logs and tlogs in --out).",
    )
    jn.add_argument("scenario", metavar="SCENARIO", help="the same scenario file as the supervisor's")
    jn.add_argument("--vessels", required=True, metavar="IDS", help="the vessel ids this host runs (13-24)")
    jn.add_argument("--out", required=True, metavar="DIR", help="this host's run folder (logs, tlogs, host.json)")
    jn.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="the fleet's Zenoh endpoint (repeatable)")
    jn.add_argument("--zenoh-config", default=None, help="Zenoh JSON5 configuration (a login on a router with access control)")
    jn.add_argument(
        "--vessel-zenoh-config", default=None, metavar="TEMPLATE", help="each agent's own Zenoh config, {id} = its vessel id (its login)"
    )
    jn.add_argument("--fleet", default="default", help="fleet name (the supervisor's)")
    jn.add_argument("--fleet-key-file", required=True, help="the fleet's key (the supervisor's DIR/fleet.key, copied here, mode 600)")
    jn.add_argument("--seed", type=int, default=None, help="the supervisor's --seed, if it gave one")
    jn.add_argument("--duration", type=float, default=None, help="the supervisor's --duration, if it gave one (0: no fixed end)")
    jn.add_argument("--realtime", action="store_true", help="the fleet runs in real time (default: lockstep)")
    jn.add_argument(
        "--state-exchange",
        choices=("auto", *STATE_EXCHANGES),
        default="auto",
        help="this host's agents: hub (auto, the default: a state hub of this host's own) or mesh",
    )
    jn.add_argument("--hub-zenoh-config", default=None, metavar="FILE", help="this host's state hub's Zenoh config (its login)")
    jn.add_argument(
        "--zenoh-router", action="store_true", help="a router of this host's own, joined to --router-connect; its processes are its clients"
    )
    jn.add_argument("--router-listen", default=None, metavar="ENDPOINT", help="where this host's router listens (default: loopback)")
    jn.add_argument("--router-connect", action="append", default=None, metavar="ENDPOINT", help="another host's router (repeatable)")
    jn.add_argument("--overwrite", action="store_true", help="clear DIR if it holds an earlier run")
    jn.add_argument("--json", action="store_true", help="print the result as JSON")
    jn.set_defaults(func=_cmd_join)
    rec = sub.add_parser("record", help="attach a Rerun recorder to a running fleet")
    rec.add_argument("out", metavar="OUT.rrd")
    _client_options(rec)
    rec.add_argument("--duration", type=float, default=None, help="stop after this many wall seconds (default: Ctrl-C)")
    rec.set_defaults(func=_cmd_record)

    att = sub.add_parser(
        "attach",
        help="take over a running fleet whose supervisor died (kill -9, crash)",
        description="A new supervisor for the fleet of a run folder: the same orders, keys and "
        "endpoints; records to DIR/telemetry.attach-N.rrd and writes the run's summary at its end.",
    )
    att.add_argument("run", metavar="DIR", help="the run folder of the fleet (fleet-gcs up --out DIR)")
    att.add_argument("--viewer", nargs="+", metavar="MODE", default=None, help="live Rerun viewing, as for up")
    att.add_argument("--json", action="store_true", help="print the summary as JSON instead of a table")
    att.add_argument("--quiet", action="store_true", help="print nothing")
    att.set_defaults(func=_cmd_attach)

    rep = sub.add_parser("report", help="print a run's summary.json as a table")
    rep.add_argument("run", help="run folder holding summary.json")
    rep.add_argument("--json", action="store_true", help="print the summary as JSON")
    rep.set_defaults(func=_cmd_report)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        from protocols.procinfo import profiled

        with profiled(f"fleet-gcs-{args.command}"):
            code = int(args.func(args))
            sys.stdout.flush()  # here, where a reader that has gone is caught below
    except KeyboardInterrupt:  # Ctrl-C before a command installed its own handler (e.g. while importing)
        print("fleet-gcs: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output has gone (`fleet-gcs status | head -3`): quiet, as a Unix tool
        # ends on SIGPIPE, and stdout pointed at /dev/null so the interpreter's exit flush cannot fail.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    telemetry = sys.modules.get("fleet_gcs.telemetry")
    if telemetry is not None and telemetry.stuck_sinks():
        # A Rerun file sink that cannot finish (a full disk) would hold the interpreter's exit
        # for ever (rerun-sdk disconnects it with no timeout): everything else is written.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
