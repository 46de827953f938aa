"""What a vessel agent says about itself: its counters, and the answer of its status queryable
(``usv/<fleet>/vessel/<id>/status``).

One :class:`AgentCounters` is shared by the agent's parts (vessel_agent/plant_link.py,
swarm_exchange.py, orders_latch.py and the tick in process.py), each counting what it sees; the
status answer and the agent's final report carry them all, in this field order.

The status answer also carries the two newest states the agent published: an agent whose state
hub went asks every agent's status queryable for them (vessel_agent/swarm_exchange.py), so a
lockstep tick whose states went out before its fallback to the mesh is not waited for in vain.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from protocols import payloads


@dataclass
class AgentCounters:
    ticks: int = 0
    mav_received: int = 0
    mav_malformed: int = 0
    mav_wrong_system: int = 0
    mav_sent: int = 0
    commands_resent: int = 0
    zenoh_sent: int = 0
    zenoh_received: int = 0
    zenoh_malformed: int = 0
    orders_applied: int = 0
    orders_rejected: int = 0
    stale_states: int = 0
    wait_timeouts: int = 0
    vessels_lost: int = 0
    plant_lost: int = 0
    plant_unreachable: int = 0  # "connection refused" on the plant link: its port is closed
    plant_restarts: int = 0  # ODOMETRY with a new reset counter: the plant restarted
    batches_received: int = 0  # STATES batches from the state hub
    hub_fallbacks: int = 0  # the state hub went: fell back to the peer mesh
    batches_resent: int = 0  # hub batches of a tick already received (the hub resent it: a tick stalled)
    states_resent: int = 0  # lockstep: own states sent again, a tick having stalled RESEND_AFTER_S
    ticks_skipped: int = 0  # real time: ticks with no state from the plant (dropped or overtaken); the filters coast over them
    contacts: int = 0  # hulls avoided at the last tick that are not the roster's (ships, vessels whose agent is gone)
    clipped_commands: int = 0


def status_doc(
    *,
    vessel_id: int,
    zid: str,
    started: float,
    mode: str,
    tick: int,
    state: np.ndarray | None,
    state_wall: float | None,
    orders_seq: int | None,
    recent: list[tuple[int, np.ndarray]],
    roster: list[int],
    counters: AgentCounters,
) -> payloads.VesselStatus:
    """The status queryable's answer (protocols.payloads.encode_status). ``state_wall``: the
    monotonic time ``state`` arrived (its age is reckoned now); ``recent``: the two newest states
    published (tick, state)."""
    return payloads.VesselStatus(
        vessel_id=vessel_id,
        zid=zid,
        started=started,
        mode=mode,
        tick=tick,
        state=None if state is None else tuple(float(c) for c in state),
        state_age_s=None if state_wall is None else time.monotonic() - state_wall,
        orders_seq=orders_seq,
        recent_states=tuple(payloads.StateMsg(vessel_id, t, 0, np.asarray(st, dtype=float)) for t, st in recent),
        roster=tuple(roster),
        counters=dataclasses.asdict(counters),
    )
