"""Drive the real MAVProxy against a MAVLink fleet, headless, as a ground-station user would; one JSON line.

Our tests run it to check the fleet's MAVLink GCS link with a real client rather than with our own
pymavlink code: several vehicles (system ids 1..N, component 1) arrive on one UDP port that MAVProxy
listens on, and in one MAVProxy session this script

1. starts ``mavproxy.py --master=udpin:127.0.0.1:PORT`` with no map or console, its logs, state and
   home directory in a temporary directory (so no ``~/.mavinit.scr`` or ``~/.mavproxy`` of the user
   takes part), and drives it by writing commands to its stdin and reading its output. MAVProxy's
   ``--non-interactive`` would stop it reading stdin, so it runs "interactive" with stdin a pipe;
   closing stdin is how a user's Ctrl-D quits it;
2. waits for ``Detected vehicle S:C on link 0`` of every vehicle 1..N and records the position
   MAVProxy shows for each (``vehicle S`` then ``status GLOBAL_POSITION_INT``);
3. selects ``--target``, runs ``wp load FILE`` and waits for ``Sent all K waypoints`` and the vehicle's
   ``Got MISSION_ACK: TYPE_MISSION: ACCEPTED``; then ``mode AUTO``, waits for the COMMAND_ACK and for
   the vehicle's HEARTBEAT to show AUTO, stays ``--dwell`` seconds, and does the same with ``mode HOLD``
   (with ``--readback`` it also downloads the mission again with ``wp list``);
4. with ``--passphrase``, runs ``signing key`` from a startup script (mode 0600, never on a command
   line, not echoed) before MAVProxy's main loop starts, so everything it sends is signed; and
   ``set allow_unsigned 0`` (unless ``--allow-unsigned``), for MAVProxy's default takes unsigned and
   wrongly signed frames alike, so only then does a fleet that does not sign right go undetected;
5. quits MAVProxy (stdin closed, then SIGTERM, then SIGKILL to its process group), never running past
   ``--timeout``, and prints one JSON line: ok, detected, positions ({sysid: [lat, lon]}), upload_ok,
   acks, modes_seen, fence_said (what MAVProxy's fence module said), mode_ack_s (seconds from each ``mode`` command to its final ACK), log_tail (its
   last 40 output lines, stderr merged), quit (what ended it) and, if
   something failed, error. Exit status 0 if ok.

    python tools/mavproxy_drive.py --port 14550 --vehicles 3 --mission m.waypoints --target 2 --timeout 60

Standard library only; MAVProxy runs as a subprocess (``--mavproxy``, else ``mavproxy.py`` on PATH).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

TAIL = 40
SHUTDOWN_S = 4.0  # of --timeout (at most a quarter), kept for MAVProxy to unload its modules and exit
POSITION_WAIT_S = 20.0  # for the first GLOBAL_POSITION_INT of a vehicle, once detected
STEP_S = 15.0  # for the answers to one command (a mission upload, a mode change)

DETECTED = re.compile(r"Detected vehicle (\d+):(\d+) on link (\d+)")
POSITION = re.compile(r"GLOBAL_POSITION_INT \{.*?\blat : (-?\d+), lon : (-?\d+)")
LOADED = re.compile(r"Loaded (\d+) waypoints from ")
LOAD_FAILED = re.compile(r"Unable to load |usage: wp load|no vehicle connected")
SENT_ALL = re.compile(r"Sent all (\d+) waypoints")
MISSION_ACK = re.compile(r"Got MISSION_ACK: TYPE_MISSION: (\S+)")
COMMAND_ACK = re.compile(r"Got COMMAND_ACK: (\S+): (\S+)")
ACK_LINE = re.compile(r"Got (?:COMMAND|MISSION)_ACK: .*")
MODE_ANNOUNCED = re.compile(r"\bMode (\S+)\s*$")
PROMPTS = re.compile(r"^((?:\S+> )+)")
MODE_NAME = re.compile(r"[A-Z][A-Z0-9_]*|Mode\(\w+\)")  # as pymavlink names a custom mode, or not
NO_MODE = re.compile(r"Unknown mode |No mode mapping available")
SAVED_LIST = re.compile(r"Saved (\d+) waypoints to ")
SIGNING_OK = re.compile(r"^(?:\S+> )*Setup signing key$")
SIGNING_FAILED = re.compile(r"You must be using MAVLink2 for signing|ERROR in command.*|usage: signing.*")


class MAVProxy:
    """A MAVProxy child process: its output lines (stderr merged), commands written to its stdin."""

    def __init__(self, argv: list[str], env: dict[str, str], cwd: str, echo: bool, secret: str | None) -> None:
        self.lines: list[str] = []
        self.modes: list[str] = []  # flight modes of the selected vehicle, as its prompt and "Mode X" show them
        self.cond = threading.Condition()
        self.echo = echo
        self.secret = secret
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=cwd,
            start_new_session=True,  # its own process group, so a kill reaches any helper it forks
        )
        self.reader = threading.Thread(target=self._read, name="mavproxy-stdout", daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for raw in iter(self.proc.stdout.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip("\r\n")
            if self.secret:
                line = line.replace(self.secret, "***")
            if self.echo:
                print(line, file=sys.stderr, flush=True)
            with self.cond:
                self._note_modes(line)
                self.lines.append(line)
                self.cond.notify_all()
        with self.cond:
            self.cond.notify_all()

    def _note_modes(self, line: str) -> None:
        seen = []
        prompts = PROMPTS.match(line)
        if prompts:
            seen += [p for p in re.findall(r"(\S+)> ", prompts.group(1)) if p != "MAV" and MODE_NAME.fullmatch(p)]
        announced = MODE_ANNOUNCED.search(line)
        if announced and MODE_NAME.fullmatch(announced.group(1)):
            seen.append(announced.group(1))
        for mode in seen:
            if not self.modes or self.modes[-1] != mode:
                self.modes.append(mode)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def send(self, command: str) -> int:
        """Write one command line; return the index of the first output line that can answer it."""
        with self.cond:
            mark = len(self.lines)
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write((command + "\n").encode())
            self.proc.stdin.flush()
        except BrokenPipeError:
            pass  # it has exited: the expect() that follows says so
        return mark

    def expect(self, patterns: list[re.Pattern[str]], since: int, deadline: float) -> tuple[int, re.Match[str], int] | None:
        """The first line from ``since`` on that one of ``patterns`` matches: (pattern index, match, line index)."""
        i = since
        with self.cond:
            while True:
                while i < len(self.lines):
                    for k, pat in enumerate(patterns):
                        found = pat.search(self.lines[i])
                        if found:
                            return k, found, i
                    i += 1
                left = deadline - time.monotonic()
                if left <= 0 or (not self.alive() and not self.reader.is_alive()):
                    return None
                self.cond.wait(min(left, 0.2))

    def wait_modes(self, mode: str, since_count: int, deadline: float) -> bool:
        """Whether the selected vehicle shows ``mode`` after the first ``since_count`` mode changes."""
        with self.cond:
            while mode not in self.modes[since_count:] and self.modes[-1:] != [mode]:
                left = deadline - time.monotonic()
                if left <= 0 or not self.alive():
                    return False
                self.cond.wait(min(left, 0.2))
            return True

    def snapshot(self) -> tuple[list[str], list[str]]:
        with self.cond:
            return list(self.lines), list(self.modes)

    def quit(self, hard_deadline: float) -> str:
        """Quit as a user does (end of input), then SIGTERM, then SIGKILL its process group: which one ended it."""
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        except OSError:
            pass
        how = "end of input"
        for sig, margin in ((None, 1.0), (signal.SIGTERM, 0.3), (signal.SIGKILL, 0.0)):
            if sig is not None:
                how = sig.name
                try:
                    os.killpg(self.proc.pid, sig)
                except ProcessLookupError:
                    break
            try:
                self.proc.wait(timeout=max(hard_deadline - margin - time.monotonic(), 0.3 if sig is None else 0.1))
                break
            except subprocess.TimeoutExpired:
                continue
        if self.proc.poll() is None:
            self.proc.wait(timeout=5)  # SIGKILLed above
        self.reader.join(timeout=2)
        return how


def check_passphrase(passphrase: str) -> str | None:
    """Why MAVProxy would not take ``passphrase`` as given (it hashes ASCII, parses the line with shlex), or None."""
    if not passphrase.strip():
        return "the signing passphrase is empty"
    if not passphrase.isascii() or not passphrase.isprintable():
        return "MAVProxy's signing key takes printable ASCII only (it encodes the passphrase as ASCII)"
    if '"' in passphrase or "${" in passphrase:
        return "a passphrase with '\"' or '${' does not reach MAVProxy's signing key unchanged"
    return None


def find_mavproxy(given: str | None) -> str | None:
    if given:
        return given if Path(given).is_file() else None
    return shutil.which("mavproxy.py")


def mavproxy_argv(mavproxy: str, port: int, state: Path, script: Path | None) -> list[str]:
    # An executable mavproxy.py runs with its own shebang's interpreter (its venv's); else with this one.
    argv = [mavproxy] if os.access(mavproxy, os.X_OK) else [sys.executable, mavproxy]
    argv += [f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={state}", "--aircraft=drive", "--logfile=mav.tlog"]
    if script is not None:
        # Signing needs MAVLink 2 from the start: 'signing key' runs before any packet has come in.
        argv += ["--mavversion=2.0", f"--cmd=script {script}"]
    return argv


def run(args: argparse.Namespace) -> dict:
    t0 = time.monotonic()
    hard_deadline = t0 + args.timeout
    deadline = hard_deadline - min(SHUTDOWN_S, args.timeout * 0.25)
    out: dict = {"ok": False, "detected": [], "positions": {}, "upload_ok": False, "acks": [], "modes_seen": [], "log_tail": [],
                 "mode_ack_s": {}}  # fmt: skip
    mission = Path(args.mission).resolve()
    if not mission.is_file():
        out["error"] = f"no mission file {mission}"
        return out
    if any(c.isspace() for c in str(mission)) or '"' in str(mission):
        out["error"] = f"MAVProxy's 'wp load' splits at blanks; mission path {mission} has one"
        return out
    if args.passphrase is not None:
        why = check_passphrase(args.passphrase)
        if why:
            out["error"] = why
            return out
    mavproxy = find_mavproxy(args.mavproxy)
    if mavproxy is None:
        out["error"] = f"MAVProxy not found ({args.mavproxy or 'mavproxy.py on PATH'})"
        return out

    state_ctx = tempfile.TemporaryDirectory(prefix="mavproxy-drive-") if args.state_dir is None else None
    state = Path(state_ctx.name if state_ctx else args.state_dir).resolve()
    state.mkdir(parents=True, exist_ok=True)
    script = None
    if args.passphrase is not None:
        script = state / "signing.scr"
        fd = os.open(script, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            # '@': run_script does not echo the line. Quoted: MAVProxy's shlex keeps blanks inside quotes.
            f.write(f'@signing key "{args.passphrase}"\n')
            if not args.allow_unsigned:
                # MAVProxy's default (allow_unsigned 1) takes unsigned and wrongly signed frames alike.
                f.write("@set allow_unsigned 0\n")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.update(HOME=str(state), PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    mp = None
    try:
        mp = MAVProxy(mavproxy_argv(mavproxy, args.port, state, script), env, str(state), args.verbose, args.passphrase)
        out["error"] = drive(mp, args, mission, deadline, out)
    except OSError as e:
        out["error"] = f"cannot run MAVProxy: {e}"
    finally:
        if mp is not None:
            if mp.alive():
                out["quit"] = mp.quit(hard_deadline)  # a forced quit is noted here, it fails nothing
            else:
                out["quit"] = f"exited by itself (status {mp.proc.returncode})"
                out["error"] = out.get("error") or "MAVProxy exited during the session"
            lines, modes = mp.snapshot()
            out["acks"] = [m.group(0) for m in (ACK_LINE.search(line) for line in lines) if m]
            out["modes_seen"] = modes
            out["log_tail"] = lines[-TAIL:]
            out["fence_said"] = [line for line in lines if "fence" in line.lower()]  # e.g. a false "fence breach"
        if script is not None and script.exists():
            script.unlink()
        if state_ctx is not None:
            state_ctx.cleanup()
    if not out.get("error"):
        out.pop("error", None)
        out["ok"] = True
    return out


def drive(mp: MAVProxy, args: argparse.Namespace, mission: Path, deadline: float, out: dict) -> str | None:
    """The session; the first thing that went wrong, or None. Fills ``out`` as it goes."""
    if args.passphrase is not None:
        got = mp.expect([SIGNING_OK, SIGNING_FAILED], 0, deadline)
        if got is None or got[0] != 0:
            return f"'signing key' failed: {got[1].group(0) if got else 'no answer'}"
    # 2. every vehicle 1..N detected
    want = set(range(1, args.vehicles + 1))
    seen: set[int] = set()
    i = 0
    while not want <= seen:
        got = mp.expect([DETECTED], i, deadline)
        if got is None:
            out["detected"] = sorted(seen)
            if not mp.alive():
                return f"MAVProxy exited (status {mp.proc.returncode}) before it detected every vehicle"
            return f"MAVProxy did not detect vehicles {sorted(want - seen)} in time"
        _, found, at = got
        seen.add(int(found.group(1)))
        out["detected"] = sorted(seen)
        i = at + 1
    if args.target not in seen:
        return f"target {args.target} not detected"

    # ... and the position MAVProxy shows for each: between two "Set vehicle S" lines, S's GLOBAL_POSITION_INT.
    for sysid in sorted(seen):
        selected = set_vehicle(sysid)
        # MAVProxy asks vehicles other than the first for streams (REQUEST_DATA_STREAM) only every 15 s.
        until = min(deadline, time.monotonic() + POSITION_WAIT_S)
        while sysid not in out["positions"]:
            mark = mp.send(f"vehicle {sysid};status GLOBAL_POSITION_INT;vehicle {sysid}")
            first = mp.expect([selected], mark, deadline)
            last = first and mp.expect([selected], first[2] + 1, deadline)
            if not last:
                return f"no answer to 'vehicle {sysid}' / 'status GLOBAL_POSITION_INT'"
            between = mp.snapshot()[0][first[2] + 1 : last[2]]
            pos = next((m for m in map(POSITION.search, between) if m), None)
            if pos:
                out["positions"][sysid] = [int(pos.group(1)) / 1e7, int(pos.group(2)) / 1e7]
            elif time.monotonic() + 0.5 > until:
                return f"MAVProxy shows no GLOBAL_POSITION_INT of vehicle {sysid}"
            else:
                time.sleep(0.5)

    # 3. the mission to the target
    mark = mp.send(f"vehicle {args.target}")
    if not mp.expect([set_vehicle(args.target)], mark, deadline):
        return f"no answer to 'vehicle {args.target}'"
    time.sleep(0.5)  # let the target's HEARTBEAT set the prompt, so mode changes below are its own
    step = min(deadline, time.monotonic() + STEP_S)
    mark = mp.send(f"wp load {mission}")
    got = mp.expect([LOADED, LOAD_FAILED], mark, step)
    if got is None or got[0] != 0:
        return f"'wp load {mission}' failed: {mp.snapshot()[0][got[2]] if got else 'no answer'}"
    count = int(got[1].group(1))
    sent = None
    while True:
        got = mp.expect([SENT_ALL, MISSION_ACK], got[2] + 1, step)
        if got is None:
            return f"mission upload not finished (sent all: {sent is not None})"
        if got[0] == 0:
            sent = int(got[1].group(1))
            continue
        result = got[1].group(1)
        break
    out["upload_ok"] = result == "ACCEPTED" and (sent == count or count == 0)
    if not out["upload_ok"]:
        return f"mission upload: {count} loaded, sent all {sent}, MISSION_ACK {result}"

    if args.readback:
        mark = mp.send("wp list")
        got = mp.expect([SAVED_LIST], mark, min(deadline, time.monotonic() + STEP_S))
        out["readback"] = int(got[1].group(1)) if got else None
        if out["readback"] != count:
            return f"'wp list' read back {out['readback']} of {count} items"

    for mode in ("AUTO", "HOLD"):
        err = set_mode(mp, mode, deadline, out["mode_ack_s"])
        if err:
            return err
        if mode == "AUTO":
            time.sleep(max(min(args.dwell, deadline - time.monotonic()), 0))
    return None


def set_vehicle(sysid: int) -> re.Pattern[str]:
    """What MAVProxy prints for ``vehicle SYSID``."""
    return re.compile(rf"Set vehicle {sysid} \(link \d+\)")


def set_mode(mp: MAVProxy, mode: str, deadline: float, took: dict | None = None) -> str | None:
    """``mode MODE``, its final COMMAND_ACK and the HEARTBEAT showing it; ``took[MODE]``: seconds from
    the command to its final ACK."""
    deadline = min(deadline, time.monotonic() + STEP_S)
    with mp.cond:
        before = len(mp.modes)
    t0 = time.monotonic()
    mark = mp.send(f"mode {mode}")
    got = mp.expect([COMMAND_ACK, NO_MODE], mark, deadline)
    while got is not None and got[0] == 0 and (got[1].group(1) != "DO_SET_MODE" or got[1].group(2) == "IN_PROGRESS"):
        # an ack of some other command, or word that the verdict is coming
        got = mp.expect([COMMAND_ACK, NO_MODE], got[2] + 1, deadline)
    if got is None:
        return f"no COMMAND_ACK for 'mode {mode}'"
    if took is not None:
        took[mode] = round(time.monotonic() - t0, 3)
    if got[0] == 1:
        return f"'mode {mode}': {mp.snapshot()[0][got[2]]}"
    if got[1].group(2) != "ACCEPTED":
        return f"'mode {mode}': DO_SET_MODE {got[1].group(2)}"
    if not mp.wait_modes(mode, before, deadline):
        return f"'mode {mode}' accepted but the vehicle's HEARTBEAT never showed {mode}"
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, required=True, help="UDP port MAVProxy listens on (udpin:127.0.0.1:PORT)")
    ap.add_argument("--vehicles", type=int, required=True, help="system ids 1..N must be detected")
    ap.add_argument("--mission", required=True, help="QGC WPL 110 file for 'wp load'")
    ap.add_argument("--target", type=int, required=True, help="system id that gets the mission and the mode changes")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds for the whole session, MAVProxy's exit included")
    ap.add_argument("--mavproxy", default=None, help="path of mavproxy.py (default: on PATH)")
    ap.add_argument("--passphrase", default=None, help="MAVLink 2 signing passphrase ('signing key'); all MAVProxy sends is signed")
    ap.add_argument(
        "--allow-unsigned", action="store_true", help="with --passphrase: keep MAVProxy's default of taking unsigned frames too"
    )
    ap.add_argument("--dwell", type=float, default=2.0, help="seconds in AUTO before 'mode HOLD'")
    ap.add_argument("--readback", action="store_true", help="also download the mission ('wp list') and check its length")
    ap.add_argument("--state-dir", default=None, help="keep MAVProxy's logs and state here (default: a temporary directory)")
    ap.add_argument("--verbose", action="store_true", help="copy MAVProxy's output to stderr as it comes")
    args = ap.parse_args()
    if args.vehicles < 1 or not 1 <= args.target <= 255 or args.timeout <= 0:
        ap.error("--vehicles must be >= 1, --target 1..255, --timeout > 0")
    out = run(args)
    out["positions"] = {str(k): v for k, v in out["positions"].items()}
    print(json.dumps(out), flush=True)
    return 0 if out["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
