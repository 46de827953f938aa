"""The README is a user's guide: short, without dates or commit hashes (history lives in
CHANGELOG.md and the commit messages), and every file it links to exists. The Makefile carries
no dates or hashes either."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b")
HASH = re.compile(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}\b")  # hex with letters and digits


def test_the_readme_is_short_and_undated() -> None:
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    for name in ("README.md", "Makefile"):
        body = (ROOT / name).read_text()
        assert not DATE.findall(body), f"{name} carries dates: {DATE.findall(body)}"
        assert not HASH.findall(body), f"{name} carries commit hashes: {HASH.findall(body)}"


def test_every_file_the_readme_links_to_exists() -> None:
    text = (ROOT / "README.md").read_text()
    links = re.findall(r"\]\(([^)#\s]+)\)", text)
    assert len(links) >= 10
    missing = [link for link in links if not link.startswith("http") and not (ROOT / link).exists()]
    assert not missing, missing
    for doc in re.findall(r"`((?:docs|scenarios|configs|bench|tools|tests)/[\w./-]+\.(?:md|toml|py))`", text):
        assert (ROOT / doc).exists(), doc


def test_the_readmes_commands_are_make_targets() -> None:
    make = (ROOT / "Makefile").read_text()
    for target in re.findall(r"^make ([\w-]+)", (ROOT / "README.md").read_text(), flags=re.M) + ["demo", "check", "test"]:
        assert re.search(rf"^{re.escape(target)}:", make, flags=re.M), target


def test_every_key_of_a_simulate_summary_is_documented(tmp_path: Path) -> None:
    """docs/summary-format.md names every key of summary.json (a ship, an encounter with its rules,
    a waypoint and rules events in it); the version fields say what wrote it."""
    import hashlib
    import json

    from fleet_gcs.cli import main
    from summary_keys import undocumented

    scenario = ROOT / "scenarios" / "traffic_crossing.toml"
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "o"), "--quiet", "--duration", "12"]) == 0
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["encounters"] and summary["rules_events"] and summary["waypoints"]
    assert not undocumented(summary), undocumented(summary)
    assert summary["schema_version"] == 1 and summary["package_version"] not in ("", None)
    assert summary["scenario_sha256"] == hashlib.sha256(scenario.read_bytes()).hexdigest()
