"""The fleet's Zenoh key space. Every key carries the fleet name, so two fleets share one machine
or network without crosstalk.

    usv/<fleet>/vessel/<id>/state       agent → swarm    the vessel's state at tick k (binary, STATE)
    usv/<fleet>/vessel/<id>/telemetry   agent → gcs      state, command and law internals at tick k
    usv/<fleet>/vessel/<id>/alive       liveliness token of the vessel's agent (presence, roster)
    usv/<fleet>/vessel/<id>/contact     plant → all      the hull's state at a low rate (STATE), as AIS
                                        would report it: a vessel whose agent is gone stays a contact
    usv/<fleet>/vessel/<id>/route       agent → gcs      the route its reference follows (ROUTE), on change
    usv/<fleet>/vessel/<id>/status      queryable: the agent's status (JSON)
    usv/<fleet>/vessel/<id>/orders      queryable: apply these ORDERS and answer an ack (JSON)
    usv/<fleet>/traffic/<id>/contact    traffic → all    a ship's report (CONTACT JSON), as AIS would give it
    usv/<fleet>/orders                  gcs → swarm      orders (JSON, versioned, sequence-numbered);
                                        also a queryable answering the current orders (latched)
    usv/<fleet>/hub/<hub>/states        hub → agents     every vessel's state at tick k (STATES), when
                                        the fleet runs with state hubs (``up --state-exchange hub``):
                                        one hub per host, named after its vessels (:func:`hub_name`),
                                        for that host's agents
    usv/<fleet>/hub/<hub>/alive         liveliness token of that state hub
    usv/<fleet>/gcs/alive               liveliness token of the ground station
    usv/<fleet>/gcs/ended               gcs → agents     the supervisor ended the run (RUN_END JSON): every
                                        host's agents stop, not only the supervisor's children
    usv/<fleet>/gcs/command             queryable of the supervisor: ground-station commands (JSON)
"""

from __future__ import annotations

import re
from collections.abc import Iterable

PREFIX = "usv"
_FLEET_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,62}$")


class KeyError_(ValueError):
    """An invalid fleet name or key."""


def check_fleet(fleet: str) -> str:
    """Fleet names are one key chunk of letters, digits, '_' and '-' (no '*', '$', '?', '#', '/')."""
    if not isinstance(fleet, str) or not _FLEET_RE.match(fleet):
        raise KeyError_(f"fleet name must be 1–63 letters, digits, '_' or '-' (starting with a letter or digit), got {fleet!r}")
    return fleet


def vessel(fleet: str, vessel_id: int | str, leaf: str) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/vessel/{vessel_id}/{leaf}"


def state(fleet: str, vessel_id: int | str = "*") -> str:
    return vessel(fleet, vessel_id, "state")


def telemetry(fleet: str, vessel_id: int | str = "*") -> str:
    return vessel(fleet, vessel_id, "telemetry")


def contact(fleet: str, vessel_id: int | str = "*") -> str:
    return vessel(fleet, vessel_id, "contact")


def route(fleet: str, vessel_id: int | str = "*") -> str:
    return vessel(fleet, vessel_id, "route")


def alive(fleet: str, vessel_id: int | str = "*") -> str:
    return vessel(fleet, vessel_id, "alive")


def status(fleet: str, vessel_id: int | str = "*") -> str:
    return vessel(fleet, vessel_id, "status")


def vessel_orders(fleet: str, vessel_id: int | str = "*") -> str:
    return vessel(fleet, vessel_id, "orders")


def traffic(fleet: str, contact_id: str = "*") -> str:
    """Where a ship that is not the swarm's is reported (``contact_id``: one key chunk)."""
    if contact_id != "*" and not _FLEET_RE.match(contact_id):
        raise KeyError_(f"a contact id in a key must be 1–63 letters, digits, '_' or '-', got {contact_id!r}")
    return f"{PREFIX}/{check_fleet(fleet)}/traffic/{contact_id}/contact"


def gcs_command(fleet: str) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/gcs/command"


def orders(fleet: str) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/orders"


def hub_name(vessel_ids: Iterable[int]) -> str:
    """The key chunk of the state hub that serves a host's agents: ``v`` and the lowest id of the
    vessels that host starts. Hosts start disjoint shares of a fleet, so no two hubs share a name,
    and every process of a host derives it from the share alone (no name to configure)."""
    ids = list(vessel_ids)
    if not ids:
        raise KeyError_("a state hub serves at least one vessel")
    return f"v{min(ids)}"


def check_hub(hub: str) -> str:
    if hub != "*" and not (isinstance(hub, str) and _FLEET_RE.match(hub)):
        raise KeyError_(f"a state hub's name must be one key chunk of letters, digits, '_' or '-', got {hub!r}")
    return hub


def hub_states(fleet: str, hub: str = "*") -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/hub/{check_hub(hub)}/states"


def hub_alive(fleet: str, hub: str = "*") -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/hub/{check_hub(hub)}/alive"


def gcs_alive(fleet: str) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/gcs/alive"


def gcs_ended(fleet: str) -> str:
    return f"{PREFIX}/{check_fleet(fleet)}/gcs/ended"


def vessel_id_of(key: str) -> int:
    """The vessel id in ``usv/<fleet>/vessel/<id>/<leaf>``; raises KeyError_ otherwise."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != PREFIX or parts[2] != "vessel" or not parts[3].isdigit():
        raise KeyError_(f"not a vessel key: {key!r}")
    vid = int(parts[3])
    if not 1 <= vid <= 250:
        raise KeyError_(f"vessel id out of range 1…250 in {key!r}")
    return vid
