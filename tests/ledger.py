"""The reliability ledger: what the bad-input and fault tests tried and saw, for
``tools/reliability.py`` (which renders docs/reliability.md from it). A no-op unless the
environment variable USV_RELIABILITY_LEDGER names a file; conftest.py writes it at the end."""

from __future__ import annotations

import json
import os
from collections import defaultdict
from pathlib import Path
from typing import Any

ENV = "USV_RELIABILITY_LEDGER"
inputs: dict[str, dict[str, Any]] = defaultdict(lambda: {"tried": 0, "rejected": 0, "state_changes": 0, "tests": []})
faults: list[dict[str, Any]] = []


def enabled() -> bool:
    return bool(os.environ.get(ENV))


def tally(input_class: str, test: str, *, rejected: bool, state_changed: bool = False) -> None:
    """One generated input of ``input_class`` was fed to the real decoder or consumer."""
    row = inputs[input_class]
    row["tried"] += 1
    row["rejected"] += int(rejected)
    row["state_changes"] += int(state_changed)
    if test not in row["tests"]:
        row["tests"].append(test)


def tally_many(input_class: str, test: str, *, tried: int, rejected: int, state_changes: int) -> None:
    """A batch of hostile inputs sent to a running fleet (counted by the fleet's own counters)."""
    row = inputs[input_class]
    row["tried"] += tried
    row["rejected"] += rejected
    row["state_changes"] += state_changes
    if test not in row["tests"]:
        row["tests"].append(test)


def fault(name: str, test: str, **fields: Any) -> None:
    """One injected fault and what the run did about it."""
    faults.append({"fault": name, "test": test, **fields})


def write(outcomes: dict[str, str]) -> None:
    path = os.environ.get(ENV)
    if not path:
        return
    doc = {"inputs": dict(inputs), "faults": faults, "outcomes": outcomes}
    Path(path).write_text(json.dumps(doc, indent=1, default=float) + "\n")
