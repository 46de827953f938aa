"""A vessel agent's MAVLink link to its plant: one UDP socket.

The plant's address is learnt from its first valid ODOMETRY, and the socket is then connected to
it: from then on only that address is heard, and a dead plant's closed port comes back as
"connection refused" at once. In lockstep that, not a wall clock, is how the agent knows its
plant is gone (it probes with a HEARTBEAT after each second of silence). In real time three
seconds without a plant state also count as lost. What the agent does then (leave the roster,
hold, follow a restarted plant) is the tick's business: vessel_agent/process.py.
"""

from __future__ import annotations

import logging
import select
import socket
import time

import numpy as np

from protocols import mavlink as pm

from .status import AgentCounters

log = logging.getLogger("vessel-agent")

PROBE_AFTER_S = 1.0  # lockstep: a HEARTBEAT probe after this much silence from the plant
PLANT_TIMEOUT_S = 3.0  # real time: wall seconds without any plant datagram: the plant is lost


class PlantLink:
    """The socket, the plant's address, the MAVLink encoder/decoder (``mav``: sequence numbers and
    signing state) and the verdict on the plant: refused, or (real time) silent too long."""

    def __init__(
        self,
        sock: socket.socket,
        *,
        vessel_id: int,
        lockstep: bool,
        key: bytes | None = None,
        counters: AgentCounters | None = None,
        timeout_s: float = PLANT_TIMEOUT_S,
    ) -> None:
        self.sock = sock
        self.vessel_id = vessel_id
        self.lockstep = lockstep
        self.counters = counters if counters is not None else AgentCounters()
        self.mav = pm.new_link(vessel_id, pm.AGENT_COMPONENT, key=key)
        self.addr: tuple[str, int] | None = None  # the plant's, once it has sent a valid state
        self.timeout_s = timeout_s
        self.refused = False  # the plant's port was closed since its last datagram
        self.last_heard = self.last_probe = time.monotonic()

    def receive(self, timeout: float) -> pm.StateReport | None:
        """One datagram from the plant: the newest valid ODOMETRY in it, or None."""
        readable, _, _ = select.select([self.sock], [], [], timeout)
        if not readable:
            return None
        try:
            data, addr = self.sock.recvfrom(65535)
        except ConnectionRefusedError:
            self._refused()
            return None
        except OSError:
            return None
        self.counters.mav_received += 1
        got = pm.read_datagram(self.mav, data, self.vessel_id, "ODOMETRY", pm.decode_odometry)
        self.counters.mav_malformed += got.malformed
        self.counters.mav_wrong_system += got.wrong_system
        for why in got.errors:
            log.warning("dropped plant state: %s", why)
        if not got.messages:
            return None
        if addr != self.addr:
            # Connected from now on: only this address is heard, and a closed port is reported.
            self.sock.connect(addr)
            self.addr = addr
        self.refused = False
        return got.messages[-1]

    def encode_command(self, time_usec: int, tau: np.ndarray) -> tuple[bytes, bool]:
        """(τ_u, τ_r) stamped ``time_usec`` as HIL_ACTUATOR_CONTROLS; returns (bytes, clipped)."""
        return pm.actuator_controls(self.mav, time_usec, tau, lockstep=self.lockstep)

    def send(self, data: bytes) -> None:
        """To the plant, once its address is known (before: nothing is sent)."""
        if self.addr is None:
            return
        try:
            self.sock.send(data)
            self.counters.mav_sent += 1
        except ConnectionRefusedError:
            self._refused()
        except OSError:
            pass

    def _refused(self) -> None:
        if not self.refused:
            log.warning("plant link: connection refused (the plant's port is closed)")
        self.refused = True
        self.counters.plant_unreachable += 1

    # ------------------------------------------------------------------ lost detection

    def reset_silence(self) -> None:
        """Silence from the plant counts from now (after a state: from the end of the agent's own work)."""
        self.last_heard = self.last_probe = time.monotonic()

    def probe_if_silent(self, now: float) -> None:
        """Lockstep: a HEARTBEAT after each second of silence, so a closed port says "refused"
        (no wall-clock verdict in lockstep)."""
        if self.lockstep and self.addr is not None and now - self.last_probe > PROBE_AFTER_S:
            self.last_probe = now
            self.send(pm.heartbeat(self.mav))

    def lost_reason(self, now: float) -> str | None:
        """Why the plant counts as gone at ``now`` (monotonic), or None while it does not."""
        silent = (not self.lockstep) and now - self.last_heard > self.timeout_s
        if not (self.refused or silent):
            return None
        return "its port is closed" if self.refused else f"no state for {self.timeout_s:g} s"
