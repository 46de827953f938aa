"""Several "hosts" on this machine: Linux network namespaces on one bridge (issue 17's tests).

``Hosts(["s", "a", "b"])`` creates one namespace per host, each with its loopback up and one veth
into a bridge that lives in the first host's namespace, all on one /24 of 10.0.0.0/8 chosen from
this process's id. Every address lives only inside those namespaces: nothing of the machine's own
network changes. ``hosts.popen("a", [...])`` runs a command inside host a (``ip netns exec``);
``hosts.addr("s")`` is host s's address on the bridge. ``close()`` (or leaving the ``with``)
kills what was started and deletes the namespaces (the veths and the bridge go with them).
Needs root and iproute2; :func:`unavailable` says why not, in one line, or None.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from typing import Any


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=20)


def unavailable() -> str | None:
    """Why namespaces cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "not root: network namespaces need CAP_SYS_ADMIN"
    # What Hosts does, once, in a namespace of its own: a bridge and a veth pair into it.
    probe = f"usvprobe{os.getpid() % 100000}"
    steps = [("netns", "add", probe), ("-n", probe, "link", "add", "pbr0", "type", "bridge"),
             ("-n", probe, "link", "add", "pv0", "type", "veth", "peer", "name", "pv1"),
             ("-n", probe, "link", "set", "pv1", "master", "pbr0")]  # fmt: skip
    try:
        for step in steps:
            try:
                _ip(*step)
            except (subprocess.CalledProcessError, OSError) as exc:
                return f"`ip {' '.join(step)}` failed: {(getattr(exc, 'stderr', '') or str(exc)).strip()}"
    finally:
        subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class Hosts:
    def __init__(self, names: list[str]) -> None:
        tag = os.getpid() % 100000
        self.names = list(names)
        self.ns = {h: f"usv{tag}{h}" for h in names}
        self.subnet = f"10.{100 + tag % 100}.{tag % 250}"
        self.addrs = {h: f"{self.subnet}.{i + 1}" for i, h in enumerate(names)}
        self.procs: list[subprocess.Popen] = []
        hub = self.ns[names[0]]
        try:
            for h in names:
                _ip("netns", "add", self.ns[h])
                _ip("-n", self.ns[h], "link", "set", "lo", "up")
            _ip("-n", hub, "link", "add", "br0", "type", "bridge")
            _ip("-n", hub, "link", "set", "br0", "up")
            for i, h in enumerate(names):
                inside, outside = f"v{tag}{i}h", f"v{tag}{i}b"
                _ip("link", "add", inside, "type", "veth", "peer", "name", outside)
                _ip("link", "set", inside, "netns", self.ns[h])
                _ip("link", "set", outside, "netns", hub)
                _ip("-n", hub, "link", "set", outside, "master", "br0")
                _ip("-n", hub, "link", "set", outside, "up")
                _ip("-n", self.ns[h], "addr", "add", f"{self.addrs[h]}/24", "dev", inside)
                _ip("-n", self.ns[h], "link", "set", inside, "up")
        except BaseException:
            self.close()
            raise

    def addr(self, host: str) -> str:
        return self.addrs[host]

    def popen(self, host: str, cmd: list[str], **kw: Any) -> subprocess.Popen:
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns[host], *cmd], **kw)
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        for h in self.names:
            # Anything still running in a namespace (a child of a killed supervisor) goes first.
            pids = subprocess.run(["ip", "netns", "pids", self.ns[h]], capture_output=True, text=True).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            subprocess.run(["ip", "netns", "del", self.ns[h]], capture_output=True)

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
