"""Replay a recorded AIS NMEA file over UDP, onto a fleet's AIS input (`fleet-gcs up --ais-in`).

    python tools/ais_replay.py FILE --to HOST:PORT [--interval S] [--speed X] [--loop]

Each line of FILE is one NMEA sentence (``!AIVDM,...``), optionally after a UNIX time in seconds
and a space (``1735048800.25 !AIVDM,...``, what ``--record`` writes): with times, the lines go out
as far apart as they were recorded (divided by ``--speed``); without, ``--interval`` seconds apart.
Lines that are blank or start with ``#`` are skipped. Each sentence goes in a datagram of its own,
as AIS receivers send them. ``--record FILE --listen HOST:PORT`` writes what arrives (with times)
instead: ``fleet-gcs up --ais-out`` to it records a run's traffic.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from pathlib import Path


def _endpoint(text: str) -> tuple[str, int]:
    host, sep, port = text.removeprefix("udp:").rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def parse(lines: list[str]) -> list[tuple[float | None, str]]:
    """(time or None, sentence) for each NMEA line."""
    out: list[tuple[float | None, str]] = []
    for n, raw in enumerate(lines, 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        stamp, _, rest = line.partition(" ")
        if rest and not stamp.startswith(("!", "$", "\\")):
            try:
                out.append((float(stamp), rest.strip()))
                continue
            except ValueError:
                raise ValueError(f"line {n}: expected 'TIME SENTENCE' or a sentence, got {line[:60]!r}") from None
        out.append((None, line))
    return out


def replay(items: list[tuple[float | None, str]], target: tuple[str, int], *, interval: float, speed: float) -> int:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    start = time.monotonic()
    t0 = next((t for t, _ in items if t is not None), None)
    last = start
    for t, sentence in items:
        due = start + (t - t0) / speed if t is not None and t0 is not None else last + interval
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        last = max(due, time.monotonic()) if t is None else last
        sock.sendto((sentence + "\r\n").encode("ascii", errors="replace"), target)
        sent += 1
    sock.close()
    return sent


def record(listen: tuple[str, int], path: Path, seconds: float) -> int:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(listen)
    sock.settimeout(0.2)
    end = time.monotonic() + seconds if seconds > 0 else None
    n = 0
    with path.open("w", encoding="ascii", errors="replace") as f:
        while end is None or time.monotonic() < end:
            try:
                data, _ = sock.recvfrom(65535)
            except socket.timeout:
                continue
            for line in data.decode("ascii", errors="replace").splitlines():
                if line.strip():
                    f.write(f"{time.time():.3f} {line.strip()}\n")
                    n += 1
            f.flush()
    return n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("--to", default=None, metavar="HOST:PORT")
    ap.add_argument("--interval", type=float, default=0.1, help="seconds between lines that carry no time")
    ap.add_argument("--speed", type=float, default=1.0, help="replay this many times faster than recorded")
    ap.add_argument("--loop", action="store_true", help="start again at the end, until interrupted")
    ap.add_argument("--record", action="store_true", help="write what arrives on --listen to FILE instead")
    ap.add_argument("--listen", default=None, metavar="HOST:PORT")
    ap.add_argument("--seconds", type=float, default=0.0, help="with --record: stop after this long (0: on Ctrl-C)")
    args = ap.parse_args()
    try:
        if args.record:
            if not args.listen:
                raise ValueError("--record needs --listen HOST:PORT")
            print(f"recorded {record(_endpoint(args.listen), Path(args.file), args.seconds)} sentences to {args.file}")
            return 0
        if not args.to:
            raise ValueError("--to HOST:PORT is required")
        if not (args.interval >= 0.0 and args.speed > 0.0):
            raise ValueError("--interval must be >= 0 and --speed > 0")
        target = _endpoint(args.to)
        items = parse(Path(args.file).read_text(encoding="ascii", errors="replace").splitlines())
    except (OSError, ValueError) as exc:
        print(f"ais_replay: error: {exc}", file=sys.stderr)
        return 2
    try:
        while True:
            n = replay(items, target, interval=args.interval, speed=args.speed)
            if not args.loop:
                break
    except KeyboardInterrupt:
        return 0
    print(f"sent {n} sentences to {args.to}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
