"""Zenoh's own authentication (transport/auth/usrpwd) and access control (access_control) with the
shipped example configs of ``configs/zenoh/``, on loopback, with real Zenoh sessions (no mocks).

The router is a Python Zenoh session opened in router mode from ``configs/zenoh/router.json5`` in
its own OS process; the ground station and vessels are client sessions of this test process opened
from ``gcs.json5`` / ``vessel-<id>.json5``. Every config is the shipped file with only the router's
port and the credentials file's path substituted (and, where a test says so, the user and
password), written to a temporary folder.

What the installed Zenoh (1.10.2 when written) does, and what is asserted:
- a client with a wrong password, an unknown user or no credentials at all cannot open its
  session (``zenoh.open`` raises ``zenoh.ZError``: the router refuses the transport);
- a peer-mode session (the project's default session config, ``--connect`` to the router) opens,
  but never gets a transport to the router: nothing it puts arrives anywhere;
- the ACL drops a vessel user's put on the orders key and its query of the ground station's
  command queryable, and hides its queryable on the orders key, while its own state arrives; it
  drops the ground-station user's put on a vessel state key;
- with the same configs and only the router's ACL switched off, the same forged orders and
  command arrive and the fake orders queryable answers (so the negative assertions above are the
  ACL's doing, not a slow route);
- a whole fleet (``fleet-gcs up`` of Simulation 1 in lockstep: the supervisor as ``gcs``, each
  agent as its own ``vessel-<id>``) runs to completion through the router with the ACL on, and
  ``fleet-gcs status --run DIR`` reaches it while it runs.
"""

from __future__ import annotations

import collections
import json
import os
import re
import secrets
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from fleet_gcs.run_folder import run_is_up
from protocols import payloads, zenoh_keys
from protocols.zenoh_config import session_config

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs" / "zenoh"
FLEET = "default"  # the fleet name the shipped ACL is written for
SILENCE_S = 1.5  # how long a denied message is given to (not) arrive
ROUTE_TIMEOUT_S = 5.0  # how long an allowed message is given to arrive (declarations propagate)

GCS_PASSWORD = "EXAMPLE-ONLY-replace-me-gcs-password"
VESSEL_IDS = range(1, 7)  # users vessel-1 … vessel-6, client configs vessel-1.json5 … vessel-6.json5
_PASSWORDS = dict(line.split(":", 1) for line in (CONFIGS / "credentials.txt").read_text().split())
STARTUP_TIMEOUT_S = 15.0

# The router logs every decision of its ACL to router.log (Zenoh's access-control interceptor, at
# trace level): "<zid> on <subject> is (un)authorized to <message> on <key>", or "Using cached
# result: <zid> is (un)authorized to …" for a key whose decisions it has cached. See `acl_decisions`.
ACL_LOG = "error,zenoh::net::routing::interceptor::access_control=trace"
ACL_CACHE_SIZE = 9  # decisions Zenoh 1.10 precomputes per key and direction (one per message type)
_ROUTER_MAIN = """
import os, sys, zenoh
ready = os.fdopen(os.dup(1), "w")  # the pipe to the test, for the ready line only
os.dup2(2, 1)  # Zenoh logs to stdout: into router.log with stderr
zenoh.init_log_from_env_or("error")
session = zenoh.open(zenoh.Config.from_file(sys.argv[1]))
print("ready", session.zid(), file=ready, flush=True)
sys.stdin.read()  # runs until the test closes our stdin
session.close()
"""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _substitute(text: str, old: str, new: str) -> str:
    assert old in text, f"the shipped config no longer contains {old!r}: update this test"
    return text.replace(old, new)


class Router:
    """The shipped router config in its own OS process, on a free loopback port."""

    def __init__(self, folder: Path, *, acl: bool = True) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        cred = folder / "credentials.txt"
        cred.write_text((CONFIGS / "credentials.txt").read_text())
        cred.chmod(0o600)
        base = (CONFIGS / "router.json5").read_text()
        base = _substitute(base, '"configs/zenoh/credentials.txt"', json.dumps(str(cred)))
        if not acl:
            base = _substitute(base, "    enabled: true,", "    enabled: false,")
        for _attempt in range(5):  # a free port can be taken between probe and bind: retry
            self.port = _free_port()
            path = folder / "router.json5"
            path.write_text(_substitute(base, "tcp/0.0.0.0:7447", f"tcp/127.0.0.1:{self.port}"))
            self.log = folder / "router.log"
            with open(self.log, "wb") as log:
                self.proc = subprocess.Popen(
                    [sys.executable, "-c", _ROUTER_MAIN, str(path)],
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    stderr=log,
                    text=True,
                    env=dict(os.environ, RUST_LOG=ACL_LOG),
                )
            assert self.proc.stdout is not None
            ready, _, _ = select.select([self.proc.stdout], [], [], STARTUP_TIMEOUT_S)
            if ready and self.proc.stdout.readline().startswith("ready"):
                return
            self.close()
        raise RuntimeError(f"router did not start: {self.log.read_text()[-2000:]}")

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def client_config(self, base: str, *, user: str | None = None, password: str | None = None) -> zenoh.Config:
        """The shipped client config ``base`` pointed at this router, optionally as another user."""
        return zenoh.Config.from_file(str(self.client_file(base, user=user, password=password)))

    def client_file(self, base: str, *, user: str | None = None, password: str | None = None, name: str | None = None) -> Path:
        """The shipped client config ``base`` (``gcs.json5``, ``vessel-<id>.json5``) pointed at this
        router, optionally as another user, written to this router's folder (as ``name``)."""
        own_user = base.removesuffix(".json5")  # every shipped client file is named after its user
        text = _substitute((CONFIGS / base).read_text(), "tcp/127.0.0.1:7447", self.endpoint)
        if user is not None:
            text = _substitute(text, json.dumps(own_user), json.dumps(user))
        if password is not None:
            text = _substitute(text, json.dumps(_PASSWORDS[own_user]), json.dumps(password))
        path = self.folder / (name or f"{base}.{secrets.token_hex(4)}.json5")
        path.write_text(text)
        path.chmod(0o600)
        return path

    def close(self) -> None:
        if self.proc.poll() is None:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()  # the process this test started, by its handle
                self.proc.wait(timeout=5)


_ACL_DECISION = re.compile(
    r"(?:Using cached result: )?(?P<zid>[0-9a-f]+)(?: on \S+)? is (?P<verdict>authorized|unauthorized) "
    r"to (?P<message>.+ \((?:ingress|egress)\)) on (?P<key>\S+)$"
)


def acl_decisions(log: str) -> list[dict[str, str]]:
    """Every message the router's ACL decided on, from its trace log, as dicts of the sender's or
    receiver's ``user`` (from the session's zid), ``verdict`` ("authorized"/"unauthorized"),
    ``message`` ("Put (ingress)", …), ``key`` and the ``line``. When the router first sees a key
    expression it precomputes and caches its verdict for every message type on it ("ACL
    (ingress|egress): caching permissions for `KEY` ...", then one verdict line per type on the
    same thread): those verdicts are about no message (a vessel's state key is denied for
    queryables, say, though none is declared) and are left out."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", log)
    users = dict(re.findall(r"([0-9a-f]{16,32}) on \S*Username\(([^)]*)\)", text))  # zid → authenticated user
    out: list[dict[str, str]] = []
    precomputing: dict[str, int] = {}  # thread → verdict lines of a cache computation still to come
    for line in text.splitlines():
        if "interceptor::access_control" not in line:
            continue
        thread = m.group(1) if (m := re.search(r"ThreadId\((\d+)\)", line)) else ""
        if "caching permissions for" in line:
            precomputing[thread] = ACL_CACHE_SIZE
            continue
        body = line.split("access_control: ", 1)[-1]
        if "authorization error" in body:
            out.append({"user": "?", "verdict": "unauthorized", "message": "?", "key": "?", "line": line})
            continue
        if not (d := _ACL_DECISION.match(body)):
            continue
        if not body.startswith("Using cached result") and precomputing.get(thread, 0) > 0:
            precomputing[thread] -= 1
            continue
        out.append({"user": users.get(d["zid"], d["zid"]), "verdict": d["verdict"], "message": d["message"], "key": d["key"], "line": line})
    return out


def acl_drops(log: str) -> list[str]:
    """The log lines of the messages the router's ACL dropped."""
    return [d["line"] for d in acl_decisions(log) if d["verdict"] == "unauthorized"]


class Inbox:
    """Every sample a subscriber receives, as (key, payload)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes()))

    def has(self, key: str, payload: bytes) -> bool:
        with self.lock:
            return (key, payload) in self.samples

    def payloads_on(self, key: str) -> list[bytes]:
        with self.lock:
            return [p for k, p in self.samples if k == key]

    def all_payloads(self) -> list[bytes]:
        with self.lock:
            return [p for _k, p in self.samples]


def _deliver(session: zenoh.Session, key: str, payload: bytes, *inboxes: Inbox) -> None:
    """Put until every inbox has it (the subscribers' declarations reach the router
    asynchronously), or fail."""
    deadline = time.monotonic() + ROUTE_TIMEOUT_S
    while time.monotonic() < deadline:
        session.put(key, payload)
        time.sleep(0.05)
        if all(i.has(key, payload) for i in inboxes):
            return
    missing = [n for n, i in enumerate(inboxes) if not i.has(key, payload)]
    raise AssertionError(f"allowed put on {key} did not reach subscriber(s) {missing} within {ROUTE_TIMEOUT_S} s")


def _replies(session: zenoh.Session, key: str, *, payload: bytes | None = None, timeout: float = 1.0) -> list[bytes]:
    """Every reply, from every matching queryable (no consolidation: two replies on one key are
    both kept)."""
    replies = session.get(key, payload=payload, timeout=timeout, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE)
    return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Router]:
    r = Router(tmp_path_factory.mktemp("zenoh-acl"))
    try:
        yield r
    finally:
        r.close()


@pytest.fixture
def sessions() -> Iterator[list[zenoh.Session]]:
    """Sessions opened by a test, closed after it."""
    opened: list[zenoh.Session] = []
    yield opened
    for s in opened:
        s.close()


def _open(opened: list[zenoh.Session], conf: zenoh.Config) -> zenoh.Session:
    s = zenoh.open(conf)
    opened.append(s)
    return s


# ----------------------------------------------------------------------------- the files


def test_shipped_configs_load_in_the_installed_zenoh_and_agree() -> None:
    """Zenoh's config is strict (an unknown key or message name is an error): the shipped files
    load, every client's user and password is in the router's dictionary and ACL, and there is one
    client file per user, named after it (``vessel-{id}.json5`` is what ``fleet-gcs up
    --vessel-zenoh-config`` expands)."""
    router = zenoh.Config.from_file(str(CONFIGS / "router.json5"))
    assert json.loads(router.get_json("mode")) == "router"
    assert json.loads(router.get_json("access_control/enabled")) is True
    assert json.loads(router.get_json("access_control/default_permission")) == "deny"
    dictionary = dict(line.split(":", 1) for line in (CONFIGS / "credentials.txt").read_text().split())
    acl_users = {u for s in json.loads(router.get_json("access_control/subjects")) for u in s["usernames"]}
    clients = ["gcs.json5", "hub.json5", *(f"vessel-{i}.json5" for i in VESSEL_IDS)]
    assert sorted(p.name for p in CONFIGS.glob("*.json5") if p.name != "router.json5") == sorted(clients)
    for name in clients:
        conf = zenoh.Config.from_file(str(CONFIGS / name))
        assert json.loads(conf.get_json("mode")) == "client"
        assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
        user = json.loads(conf.get_json("transport/auth/usrpwd/user"))
        assert user == name.removesuffix(".json5")
        assert dictionary[user] == json.loads(conf.get_json("transport/auth/usrpwd/password"))
        assert user in acl_users
    assert set(dictionary) == acl_users == {"gcs", "hub", *(f"vessel-{i}" for i in VESSEL_IDS)}
    assert all("EXAMPLE" in pw for pw in dictionary.values())


# ----------------------------------------------------------------------------- (a) authorised


def test_authorised_gcs_orders_reach_authorised_vessel(router: Router, sessions: list[zenoh.Session]) -> None:
    gcs = _open(sessions, router.client_config("gcs.json5"))
    vessel = _open(sessions, router.client_config("vessel-1.json5"))
    assert list(gcs.info.routers_zid()) and list(vessel.info.routers_zid())
    inbox = Inbox()
    sub = vessel.declare_subscriber(zenoh_keys.orders(FLEET), inbox)
    # Both layers: the payload is also sealed with a fleet key, as the stack does.
    key = secrets.token_bytes(32)
    sealed = payloads.seal(key, b'{"seq": 1}')
    _deliver(gcs, zenoh_keys.orders(FLEET), sealed, inbox)
    assert payloads.unseal(key, inbox.payloads_on(zenoh_keys.orders(FLEET))[0]) == b'{"seq": 1}'
    sub.undeclare()


def test_fleet_protocol_roles_allowed(router: Router, sessions: list[zenoh.Session]) -> None:
    """What the stack does on the wire is allowed for the right role: vessel state between vessels,
    telemetry to the gcs, liveliness tokens both ways, the latched orders queryable, vessel status
    queries, and a second ground-station session (the `fleet-gcs goto` CLI) reaching the command
    queryable."""
    f = FLEET
    gcs = _open(sessions, router.client_config("gcs.json5"))
    cli = _open(sessions, router.client_config("gcs.json5"))
    v1 = _open(sessions, router.client_config("vessel-1.json5"))
    v2 = _open(sessions, router.client_config("vessel-2.json5"))
    states, telemetry = Inbox(), Inbox()
    decl = [
        v2.declare_subscriber(zenoh_keys.state(f), states),
        gcs.declare_subscriber(zenoh_keys.telemetry(f), telemetry),
        gcs.declare_queryable(zenoh_keys.orders(f), lambda q: q.reply(zenoh_keys.orders(f), b"latched")),
        gcs.declare_queryable(zenoh_keys.gcs_command(f), lambda q: q.reply(zenoh_keys.gcs_command(f), b"command-ok")),
        v1.declare_queryable(zenoh_keys.status(f, 1), lambda q: q.reply(zenoh_keys.status(f, 1), b"status-1")),
        v1.liveliness().declare_token(zenoh_keys.alive(f, 1)),
        gcs.liveliness().declare_token(zenoh_keys.gcs_alive(f)),
    ]
    _deliver(v1, zenoh_keys.state(f, 1), b"state-1", states)
    _deliver(v1, zenoh_keys.telemetry(f, 1), b"telemetry-1", telemetry)
    deadline = time.monotonic() + ROUTE_TIMEOUT_S
    while time.monotonic() < deadline:
        roster = {str(r.ok.key_expr) for r in gcs.liveliness().get(zenoh_keys.alive(f), timeout=0.5) if r.ok}
        seen_by_v2 = {str(r.ok.key_expr) for r in v2.liveliness().get(zenoh_keys.gcs_alive(f), timeout=0.5) if r.ok}
        if zenoh_keys.alive(f, 1) in roster and zenoh_keys.gcs_alive(f) in seen_by_v2:
            break
    else:
        raise AssertionError("liveliness tokens not seen across the router")
    assert _replies(v2, zenoh_keys.orders(f)) == [b"latched"]
    assert _replies(gcs, zenoh_keys.status(f)) == [b"status-1"]
    assert _replies(cli, zenoh_keys.gcs_command(f), payload=b"goto") == [b"command-ok"]
    for d in decl:
        d.undeclare()


# ----------------------------------------------------------------------------- (b) unauthorised


@pytest.mark.parametrize(
    ("user", "password", "strip_credentials"),
    [("vessel-1", "wrong-password", False), ("mallory", "EXAMPLE-ONLY-replace-me-vessel-1-password", False), (None, None, True)],
    ids=["wrong-password", "unknown-user", "no-credentials"],
)
def test_unauthorised_client_cannot_open(
    router: Router, sessions: list[zenoh.Session], user: str | None, password: str | None, strip_credentials: bool
) -> None:
    """In client mode (the shipped configs) the router refuses the transport and ``zenoh.open``
    raises; the same config with the right credentials opens (control)."""
    conf = router.client_config("vessel-1.json5", user=user, password=password)
    if strip_credentials:
        conf.insert_json5("transport/auth/usrpwd", "{}")
        assert json.loads(conf.get_json("transport/auth/usrpwd/user")) is None
    t0 = time.monotonic()
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        _open(sessions, conf)
    assert time.monotonic() - t0 < 5.0
    good = _open(sessions, router.client_config("vessel-1.json5"))
    assert list(good.info.routers_zid())


def test_unauthorised_peer_opens_but_delivers_nothing(router: Router, sessions: list[zenoh.Session]) -> None:
    """A peer-mode session (what a process gets from ``--connect ROUTER`` without a config file,
    and the same with a wrong password) opens, but the router never accepts its transport: none of
    its puts arrives at an authorised subscriber of the whole fleet, while the gcs's do."""
    gcs = _open(sessions, router.client_config("gcs.json5"))
    vessel = _open(sessions, router.client_config("vessel-1.json5"))
    inbox = Inbox()
    sub = vessel.declare_subscriber(f"usv/{FLEET}/**", inbox)
    _deliver(gcs, zenoh_keys.orders(FLEET), b"genuine-1", inbox)  # the route is live

    no_creds = _open(sessions, session_config(connect=[router.endpoint]))
    wrong_pw = session_config(connect=[router.endpoint])
    wrong_pw.insert_json5("transport/auth/usrpwd/user", '"gcs"')
    wrong_pw.insert_json5("transport/auth/usrpwd/password", '"not-the-password"')
    wrong = _open(sessions, wrong_pw)
    for rogue in (no_creds, wrong):
        assert list(rogue.info.routers_zid()) == [] and list(rogue.info.peers_zid()) == []
    end = time.monotonic() + SILENCE_S
    while time.monotonic() < end:
        for n, rogue in enumerate((no_creds, wrong)):
            rogue.put(zenoh_keys.orders(FLEET), b"rogue-orders-%d" % n)
            rogue.put(zenoh_keys.state(FLEET, 3), b"rogue-state-%d" % n)
        time.sleep(0.05)
    _deliver(gcs, zenoh_keys.orders(FLEET), b"genuine-2", inbox)  # still live after the attempts
    assert not [p for p in inbox.all_payloads() if p.startswith(b"rogue")]
    for rogue in (no_creds, wrong):
        assert list(rogue.info.routers_zid()) == []
    # Control: the same peer-mode config with the right password is let in and delivers.
    right_pw = session_config(connect=[router.endpoint])
    right_pw.insert_json5("transport/auth/usrpwd/user", '"gcs"')
    right_pw.insert_json5("transport/auth/usrpwd/password", json.dumps(GCS_PASSWORD))
    authorised_peer = _open(sessions, right_pw)
    assert list(authorised_peer.info.routers_zid())
    _deliver(authorised_peer, zenoh_keys.orders(FLEET), b"genuine-from-peer", inbox)
    sub.undeclare()


# ----------------------------------------------------------------------------- (c) ACL


def _forgery_round(router: Router, sessions: list[zenoh.Session]) -> tuple[Inbox, Inbox]:
    """An authorised vessel-1 puts forged orders and a forged command between two genuine puts of
    its own state, and the ground station puts a vessel state (which only vessels may publish: so
    `fleet-gcs up` cannot hand its gcs credentials to its agents); the ground station and vessel-2
    subscribe to the whole fleet."""
    gcs = _open(sessions, router.client_config("gcs.json5"))
    v1 = _open(sessions, router.client_config("vessel-1.json5"))
    v2 = _open(sessions, router.client_config("vessel-2.json5"))
    at_v2, at_gcs = Inbox(), Inbox()
    decl = [v2.declare_subscriber(f"usv/{FLEET}/**", at_v2), gcs.declare_subscriber(f"usv/{FLEET}/**", at_gcs)]
    _deliver(gcs, zenoh_keys.orders(FLEET), b"genuine-orders", at_v2)  # orders route to v2 is live
    _deliver(v1, zenoh_keys.state(FLEET, 1), b"state-tick-1", at_v2, at_gcs)  # v1's routes are live
    for _ in range(5):
        v1.put(zenoh_keys.orders(FLEET), b"forged-orders")
        v1.put(zenoh_keys.gcs_command(FLEET), b"forged-command")
        gcs.put(zenoh_keys.state(FLEET, 2), b"gcs-as-vessel-state")
    # Sent after the forgeries on the same session and link: arriving, it proves they were sent.
    _deliver(v1, zenoh_keys.state(FLEET, 1), b"state-tick-2", at_v2, at_gcs)
    time.sleep(SILENCE_S)
    for d in decl:
        d.undeclare()
    return at_v2, at_gcs


def test_acl_denies_vessel_orders_but_passes_its_state(router: Router, sessions: list[zenoh.Session]) -> None:
    at_v2, at_gcs = _forgery_round(router, sessions)
    for inbox in (at_v2, at_gcs):
        assert inbox.has(zenoh_keys.state(FLEET, 1), b"state-tick-2")
        assert b"forged-orders" not in inbox.all_payloads()
        assert b"forged-command" not in inbox.all_payloads()
    assert b"gcs-as-vessel-state" not in at_v2.all_payloads()
    assert at_v2.payloads_on(zenoh_keys.orders(FLEET)) and set(at_v2.payloads_on(zenoh_keys.orders(FLEET))) == {b"genuine-orders"}


def _query_round(router: Router, sessions: list[zenoh.Session]) -> tuple[list[bytes], list[bytes], list[bytes]]:
    """The ground station serves the command and latched-orders queryables, vessel-1 declares its
    own (fake) orders queryable; once a second gcs session (the CLI) reaches the command queryable,
    vessel-1 queries it. Returns (vessel-1's command replies, the payloads the command queryable
    was asked with, the CLI's orders replies)."""
    f = FLEET
    gcs = _open(sessions, router.client_config("gcs.json5"))
    cli = _open(sessions, router.client_config("gcs.json5"))
    v1 = _open(sessions, router.client_config("vessel-1.json5"))
    asked: list[bytes] = []

    def on_command(q: zenoh.Query) -> None:
        asked.append(q.payload.to_bytes() if q.payload is not None else b"")
        q.reply(zenoh_keys.gcs_command(f), b"command-ok")

    decl = [
        gcs.declare_queryable(zenoh_keys.gcs_command(f), on_command),
        gcs.declare_queryable(zenoh_keys.orders(f), lambda q: q.reply(zenoh_keys.orders(f), b"latched-genuine")),
        v1.declare_queryable(zenoh_keys.orders(f), lambda q: q.reply(zenoh_keys.orders(f), b"latched-FAKE")),
    ]
    deadline = time.monotonic() + ROUTE_TIMEOUT_S
    while _replies(cli, zenoh_keys.gcs_command(f), payload=b"genuine", timeout=0.5) != [b"command-ok"]:
        assert time.monotonic() < deadline, "the command queryable is not reachable by the gcs user"
    # vessel-1's fake queryable must have reached the router too before the CLI asks for orders
    # (with the ACL off it answers within this window; with it on it never does).
    orders_replies: list[bytes] = []
    window = time.monotonic() + SILENCE_S
    while time.monotonic() < window and len(orders_replies) < 2:
        orders_replies = sorted(_replies(cli, zenoh_keys.orders(f), timeout=0.5))
    from_vessel = _replies(v1, zenoh_keys.gcs_command(f), payload=b"from-vessel", timeout=SILENCE_S)
    for d in decl:
        d.undeclare()
    return from_vessel, list(asked), orders_replies


def test_acl_denies_vessel_command_query_and_fake_orders_queryable(router: Router, sessions: list[zenoh.Session]) -> None:
    """A vessel user's query of the command queryable never reaches it, and its own queryable on
    the orders key is never asked: only the ground station's latched orders answer."""
    from_vessel, asked, orders_replies = _query_round(router, sessions)
    assert from_vessel == []
    assert b"genuine" in asked and b"from-vessel" not in asked
    assert orders_replies == [b"latched-genuine"]


def test_without_acl_the_same_forgeries_arrive(tmp_path: Path, sessions: list[zenoh.Session]) -> None:
    """Control: the same router config with access_control disabled (authentication still on)
    delivers vessel-1's forged orders and command, so the denials above are the ACL's."""
    open_router = Router(tmp_path / "no-acl", acl=False)
    try:
        at_v2, at_gcs = _forgery_round(open_router, sessions)
        for inbox in (at_v2, at_gcs):
            assert b"forged-orders" in inbox.payloads_on(zenoh_keys.orders(FLEET))
            assert b"forged-command" in inbox.payloads_on(zenoh_keys.gcs_command(FLEET))
        assert b"gcs-as-vessel-state" in at_v2.payloads_on(zenoh_keys.state(FLEET, 2))
        from_vessel, asked, orders_replies = _query_round(open_router, sessions)
        assert from_vessel == [b"command-ok"] and b"from-vessel" in asked
        assert orders_replies == [b"latched-FAKE", b"latched-genuine"]
    finally:
        for s in sessions:
            s.close()
        sessions.clear()
        open_router.close()


# ----------------------------------------------------------------------------- (d) a whole fleet

UP_TIMEOUT_S = 120.0  # generous: the run itself takes ~15 s on 2 cores


def _kill_leftovers(out: Path) -> list[int]:
    """SIGKILL every process of the run (``out/run.json``) still running; returns their pids. A
    pid counts as the run's only if its command line names the run folder (not a recycled pid)."""
    try:
        procs = json.loads((out / "run.json").read_text())["processes"]
    except (OSError, ValueError, KeyError):
        return []
    killed = []
    for p in procs:
        try:
            cmdline = Path(f"/proc/{p['pid']}/cmdline").read_bytes()
            state = Path(f"/proc/{p['pid']}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue  # gone
        if str(out).encode() in cmdline and state != "Z":
            try:
                os.kill(p["pid"], signal.SIGKILL)
                killed.append(p["pid"])
            except ProcessLookupError:
                pass
    return killed


@pytest.mark.parametrize("exchange", ["mesh", pytest.param("hub", marks=pytest.mark.slow)])  # the hub through it: slow tier
def test_a_whole_fleet_runs_through_the_authenticated_router(tmp_path: Path, exchange: str) -> None:
    """`fleet-gcs up` of Simulation 1 (six vessels, lockstep, 6 s) through the shipped router
    config with authentication and the ACL on: the supervisor logs in as `gcs`
    (``--zenoh-config``), each agent as its own `vessel-<id>` (``--vessel-zenoh-config
    vessel-{id}.json5``), every session in client mode, so every state, order, acknowledgement,
    status, telemetry sample and liveliness token of the run passed the router and its ACL.

    Asserted: the run completes safely with every vessel; every agent heard its neighbours and
    applied the orders; `fleet-gcs status --run DIR` (the gcs user, found from run.json) reaches
    the ground station while it runs; and the router's own ACL log shows that only the seven fleet
    users had sessions, that each vessel's 301 states and 301 telemetry samples were put by its
    own user on its own keys, and that the ACL dropped nothing of the fleet (control: it does log
    the drop of a vessel user's forged orders put afterwards). With ``--state-exchange hub`` the
    state hub logs in as `hub` (``--hub-zenoh-config hub.json5``) and puts its 301 batches."""
    router = Router(tmp_path / "router")
    out = tmp_path / "run"
    gcs_file = router.client_file("gcs.json5", name="gcs.json5")
    for i in VESSEL_IDS:
        router.client_file(f"vessel-{i}.json5", name=f"vessel-{i}.json5")
    fleet_gcs = [sys.executable, "-m", "fleet_gcs.cli"]
    hub_args = (
        []
        if exchange == "mesh"
        else ["--state-exchange", "hub", "--hub-zenoh-config", str(router.client_file("hub.json5", name="hub.json5"))]
    )
    # A command line, option beside value: the formatter would put one token per line.
    up = subprocess.Popen(
        [*fleet_gcs, "up", str(ROOT / "scenarios" / "paper_sim1.toml"), "--lockstep", "--duration", "6", "--out", str(out),
         "--quiet", "--zenoh-config", str(gcs_file), "--vessel-zenoh-config", str(router.folder / "vessel-{id}.json5"), *hub_args],
        cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    ok = False
    try:
        deadline = time.monotonic() + UP_TIMEOUT_S
        while not run_is_up(out):  # every agent and plant is up
            assert up.poll() is None, f"fleet-gcs up exited with {up.returncode} before run.json: {up.communicate()[1][-3000:]}"
            assert time.monotonic() < deadline, "run.json never appeared"
            time.sleep(0.05)
        logins = {}  # vessel id → the --zenoh-config its agent was started with
        for p in json.loads((out / "run.json").read_text())["processes"]:
            if p["role"] == "agent":
                argv = Path(f"/proc/{p['pid']}/cmdline").read_bytes().decode().split("\0")
                logins[p["vessel_id"]] = argv[argv.index("--zenoh-config") + 1]
        # A command line, option beside value: the formatter would put one token per line.
        status = subprocess.run([*fleet_gcs, "status", "--run", str(out), "--json", "--timeout", "10"], cwd=ROOT,
                                stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=30)  # fmt: skip
        _stdout, stderr = up.communicate(timeout=max(1.0, deadline - time.monotonic()))
        ok = True
        fleet_log = router.log.read_text(errors="replace")
        # Control: a vessel user's forged orders, after the run: the router's log does show a drop.
        with zenoh.open(router.client_config("vessel-1.json5")) as rogue:
            control = time.monotonic() + ROUTE_TIMEOUT_S
            while not acl_drops(router.log.read_text(errors="replace")[len(fleet_log) :]) and time.monotonic() < control:
                rogue.put(zenoh_keys.orders(FLEET), b"forged-orders")
                time.sleep(0.1)
        control_drops = acl_drops(router.log.read_text(errors="replace")[len(fleet_log) :])
    finally:
        if not ok:  # stop the supervisor (it stops its children), then whatever it left behind
            if up.poll() is None:
                up.terminate()
                try:
                    up.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    up.kill()
                    up.wait()
            _kill_leftovers(out)
        router.close()
    assert up.returncode == 0, stderr[-3000:]
    assert _kill_leftovers(out) == [], "a process of the run outlived fleet-gcs up"

    # The run.
    run = json.loads((out / "run.json").read_text())
    assert run["zenoh"]["config_file"] == str(gcs_file) and run["zenoh"]["endpoints"] == []
    assert logins == {i: str(router.folder / f"vessel-{i}.json5") for i in VESSEL_IDS}  # one login per vessel
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "complete"
    assert summary["lost_vessels"] == [] and summary["vessels_left_fleet"] == []
    assert summary["pair_violations"] == 0
    telemetry = summary["telemetry"]  # every tick of every vessel: via the router, or (if dropped on the way) from the tlogs
    assert telemetry["received"] > 0 and telemetry["received"] + telemetry["states_backfilled_from_tlogs"] == 6 * 301
    agents = [p for p in summary["processes"] if p["role"] == "agent"]
    assert sorted(p["vessel_id"] for p in agents) == list(VESSEL_IDS)
    for p in agents:
        c = p["counters"]
        assert p["exit_code"] == 0 and c is not None, p
        assert c["ticks"] == 301 and c["zenoh_received"] > 0 and c["orders_applied"] >= 1, (p["vessel_id"], c)
        assert c["zenoh_malformed"] == 0 and c["orders_rejected"] == 0 and c["vessels_lost"] == 0, (p["vessel_id"], c)
        assert c["hub_fallbacks"] == 0 and c["batches_received"] == (301 if exchange == "hub" else 0), (p["vessel_id"], c)
        assert c["ticks_skipped"] == 0, (p["vessel_id"], c)  # lockstep: every tick has its state
    if exchange == "hub":
        # The hub left after every vessel (its token going could overtake its last batch, and an
        # agent would fall back to the mesh at the last tick: seen once in CI before the hub lingered).
        hub = next(p for p in summary["processes"] if p["role"] == "hub")
        assert hub["exit_code"] == 0 and hub["report"]["counters"]["vessels_left"] == len(VESSEL_IDS), hub

    # The status command during the run.
    assert status.returncode == 0, status.stderr[-2000:]
    (out / "status.json").write_text(status.stdout)  # for a look after the test
    reply = json.loads(status.stdout)
    assert reply["ok"] and reply["cmd"] == "status" and reply["fleet"] == FLEET
    assert [v["id"] for v in reply["vessels"]] == list(VESSEL_IDS)

    # The router's view: who sent what, and what its ACL dropped.
    decisions = acl_decisions(fleet_log)
    drops = [d["line"] for d in decisions if d["verdict"] == "unauthorized"]
    assert drops == [], f"the ACL dropped messages of the fleet: {drops[:10]}"
    hub_user = {"hub"} if exchange == "hub" else set()
    assert {d["user"] for d in decisions} == {"gcs", *hub_user, *(f"vessel-{i}" for i in VESSEL_IDS)}
    if exchange == "hub":
        hub_puts = collections.Counter(d["key"] for d in decisions if d["user"] == "hub" and d["message"] == "Put (ingress)")
        assert hub_puts == {zenoh_keys.hub_states(FLEET, zenoh_keys.hub_name(VESSEL_IDS)): 301}, hub_puts
    for i in VESSEL_IDS:
        puts = collections.Counter(d["key"] for d in decisions if d["user"] == f"vessel-{i}" and d["message"] == "Put (ingress)")
        # The agent's state every tick, its telemetry 5 ticks at a time (the last tick alone: 300 / 5
        # + 1), its plant's contact report every 5th tick (300 / 5), under the vessel's own login.
        assert puts == {zenoh_keys.state(FLEET, i): 301, zenoh_keys.telemetry(FLEET, i): 61, zenoh_keys.contact(FLEET, i): 60}, (i, puts)
    # The orders, and at the end the run's end (every host's agents stop on it).
    gcs_puts = {d["key"] for d in decisions if d["user"] == "gcs" and d["message"] == "Put (ingress)"}
    assert gcs_puts == {zenoh_keys.orders(FLEET), zenoh_keys.gcs_ended(FLEET)}, gcs_puts
    assert control_drops, "the router's log shows no drop of the forged orders: is Zenoh's ACL log format still the same?"
    assert all("Put (ingress)" in d and d.endswith(zenoh_keys.orders(FLEET)) for d in control_drops), control_drops[:3]
