"""Shared test plumbing: the reliability ledger (see ledger.py) and the Hypothesis profiles.

Profiles (``HYPOTHESIS_PROFILE``): ``default``, 500 generated inputs per property, what `make test`
runs; ``reliability``, 10 000 per property, what `make reliability` runs to write
docs/reliability.md. Neither keeps a database of past examples, so a run never depends
on what an earlier run found.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

import ledger

_COMMON = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)
settings.register_profile("default", max_examples=500, **_COMMON)
settings.register_profile("reliability", max_examples=10_000, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

_outcomes: dict[str, str] = {}


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.when == "call" or (report.when == "setup" and report.outcome != "passed"):
        _outcomes[report.nodeid] = report.outcome


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if ledger.enabled():
        ledger.write(_outcomes)
