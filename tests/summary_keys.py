"""The keys of a summary.json that docs/summary-format.md does not name (issue 29): every key path
of the summary (``a.b`` inside an object, ``a[].b`` inside a list's objects), where the objects
keyed by vessel, ship, rule or counter name count as one key."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

DOC = Path(__file__).resolve().parents[1] / "docs" / "summary-format.md"
# Objects whose keys are ids or names, not fields: documented as one key.
OPEN = ("law_options", "link_faults", "swarm_faults", "min_contact_clearance_by_contact_m", "contact_violations_by_contact",
        "min_obstacle_clearance_by_obstacle_m", "obstacle_violations_by_obstacle",
        "final_states", "encounters[].rules", "processes[].counters", "processes[].report")  # fmt: skip


def key_paths(doc: dict[str, Any], prefix: str = "") -> set[str]:
    out: set[str] = set()
    for key, value in doc.items():
        path = prefix + key
        out.add(path)
        if path in OPEN:
            continue
        if isinstance(value, dict):
            out |= key_paths(value, path + ".")
        elif isinstance(value, list):
            for item in value:
                if isinstance(item, dict):
                    out |= key_paths(item, path + "[].")
    return out


def undocumented(summary: dict[str, Any]) -> list[str]:
    named = set(re.findall(r"`([\w\[\].]+)`", DOC.read_text()))
    return sorted(p for p in key_paths(summary) if p not in named)
