"""A TCP forwarder that behaves like a long, lossy link between two hosts (issue 17's tests).

The kernel here has no netem, so the delay and loss between "hosts" (network namespaces) are
added in user space, on the Zenoh router-to-router TCP connection:

- **Delay.** Every chunk read from one side is written to the other ``--delay`` seconds later.
- **Loss.** With probability ``--loss`` a chunk is held an extra ``--rto`` (200 ms: Linux's minimum
  retransmission timeout). That is what a lost segment costs an application on TCP: it arrives
  late, not never.
- **Order.** Everything behind a held chunk waits for it: the stream keeps its order, with the
  head-of-line blocking that real loss brings.

Seeded (``--seed``), both directions. On SIGTERM or SIGINT it prints ``REPORT {json}``: chunks and
bytes per direction, and how many were held.

    python tools/wan_proxy.py --listen 10.1.2.1:7448 --to 10.1.2.1:7447 --delay 0.02 --loss 0.05
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import signal
import sys
from typing import Any


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, args: Any, rng: random.Random, stats: dict[str, int]) -> None:
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[tuple[float, bytes | None]] = asyncio.Queue()

    async def sender() -> None:
        while True:
            due, data = await queue.get()
            if data is None:
                break
            wait = due - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()
        writer.close()

    task = asyncio.create_task(sender())
    last = 0.0
    try:
        while data := await reader.read(65536):
            due = loop.time() + args.delay
            if rng.random() < args.loss:
                due += args.rto
                stats["held"] += 1
            last = due = max(due, last)
            stats["chunks"] += 1
            stats["bytes"] += len(data)
            queue.put_nowait((due, data))
    except (ConnectionError, OSError):
        pass
    queue.put_nowait((0.0, None))
    try:
        await task
    except (ConnectionError, OSError):
        pass


async def _serve(args: argparse.Namespace) -> dict[str, Any]:
    rng = random.Random(args.seed)
    stats = {d: {"chunks": 0, "bytes": 0, "held": 0} for d in ("forward", "back")}
    host, port = args.to.rsplit(":", 1)

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_r, up_w = await asyncio.open_connection(host, int(port))
        except OSError:
            writer.close()
            return
        await asyncio.gather(_pipe(reader, up_w, args, rng, stats["forward"]), _pipe(up_r, writer, args, rng, stats["back"]))

    lhost, lport = args.listen.rsplit(":", 1)
    server = await asyncio.start_server(handle, lhost, int(lport))
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        asyncio.get_running_loop().add_signal_handler(sig, stop.set)
    print(f"wan_proxy: {args.listen} -> {args.to}, delay {args.delay} s, loss {args.loss}", file=sys.stderr, flush=True)
    async with server:
        await stop.wait()
    return {"role": "wan_proxy", "listen": args.listen, "to": args.to, "delay_s": args.delay, "loss": args.loss, **stats}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", required=True, help="HOST:PORT to accept on")
    ap.add_argument("--to", required=True, help="HOST:PORT to forward to")
    ap.add_argument("--delay", type=float, default=0.02, help="one-way delay [s]")
    ap.add_argument("--loss", type=float, default=0.0, help="probability a chunk is lost (held --rto longer)")
    ap.add_argument("--rto", type=float, default=0.2, help="what a loss costs [s]")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    if not (0.0 <= args.delay <= 10.0 and 0.0 <= args.loss < 1.0 and 0.0 <= args.rto <= 10.0):
        print("wan_proxy: error: --delay and --rto must be in [0, 10] s and --loss in [0, 1)", file=sys.stderr)
        return 2
    rep = asyncio.run(_serve(args))
    print("REPORT " + json.dumps(rep), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
