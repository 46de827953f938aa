"""Shared test plumbing: the reliability ledger (see ledger.py)."""

from __future__ import annotations

import pytest

import ledger

_outcomes: dict[str, str] = {}


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.when == "call" or (report.when == "setup" and report.outcome != "passed"):
        _outcomes[report.nodeid] = report.outcome


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if ledger.enabled():
        ledger.write(_outcomes)
