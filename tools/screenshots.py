"""Screenshots of the review as the real Rerun viewer draws it: `make screenshots`.

Runs `fleet-gcs simulate` on each scenario below, checks that every view of the recording's
blueprint matches logged entities (``fleet_gcs.review.empty_views``), then opens the recording
in the native Rerun viewer of the installed rerun-sdk (headless, software Vulkan: Mesa's
lavapipe, no GPU and no X server needed), moves the time cursor and lets the viewer save its own
1600 × 1000 screenshot of the default layout. A view the viewer reports a problem with fails
the run. Installs Debian's ``mesa-vulkan-drivers`` first if the machine has no Vulkan driver.

    python tools/screenshots.py --out docs/screenshots
    python tools/screenshots.py --run DIR --at 600 3600 --out SHOTS   # a run's own recording, all its parts

With ``--run`` it shoots the recording of a run folder that exists (every part of a long run:
telemetry.rrd, telemetry.2.rrd, ...) and fails unless the viewer opens them as one recording.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# (scenario, times [s]): the paper's figure times (Fig. 5: 35 s and 80 s; Fig. 11: 20, 40, 60 s)
SHOTS = (
    ("paper_sim1", (35.0, 80.0)),
    ("paper_sim2", (20.0, 40.0, 60.0)),
    ("realistic_sim2", (90.0, 180.0)),
    ("traffic_crossing", (24.0, 30.0)),
    ("u_bay", (40.0, 75.0)),
)
WINDOW = "1600x1000"


def ensure_vulkan() -> None:
    """Software Vulkan for the headless viewer: Debian's lavapipe, installed if missing."""
    if glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json"):
        return
    apt = ["apt-get", "install", "-y", "-q", "mesa-vulkan-drivers"]
    if os.geteuid() != 0:
        apt = ["sudo", "-n", *apt]
    print("installing mesa-vulkan-drivers (software Vulkan for the headless viewer)", file=sys.stderr)
    subprocess.run(apt, check=True, env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"})


def simulate(scenario: str, out: Path) -> Path:
    gcs = Path(sys.executable).with_name("fleet-gcs")
    # A command line, option beside value: the formatter would put one token per line.
    subprocess.run([str(gcs), "simulate", str(ROOT / "scenarios" / f"{scenario}.toml"), "--out", str(out), "--quiet", "--overwrite"],
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    return out / "telemetry.rrd"


def shoot(rrd: Path | list[Path], times: tuple[float, ...], out: Path, stem: str, port: int, settle_s: float) -> list[str]:
    """Screenshots of ``rrd`` (a file, or the files of one recording) at ``times``; returns the
    problems the viewer reported."""
    import rerun as rr

    os.environ.setdefault("WGPU_BACKEND", "vulkan")
    os.environ["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
    viewer = rr.Viewer.spawn(headless=True, port=port, hide_welcome_screen=True, extra_args=["--window-size", WINDOW])
    problems: list[str] = []
    files = [rrd] if isinstance(rrd, Path) else rrd
    try:
        viewer.open([str(f) for f in files])
        recordings = viewer.get_state().recordings
        if len(recordings) != 1:
            problems.append(f"{stem}: {len(files)} files opened as {len(recordings)} recordings, not one")
        for t in times:
            viewer.set_time("sim_time", duration=t, play_state="paused")
            time.sleep(settle_s)  # chunks load on demand, and the start-up notices fade
            path = out / f"{stem}_t{t:03.0f}s.png"
            viewer.save_screenshot(str(path))
            print(f"wrote {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")
        for view in viewer.get_state().views:
            if view.reports:
                problems.append(f"{stem}: view {view.name!r}: {view.reports}")
    finally:
        viewer.quit()
    return problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "screenshots"))
    ap.add_argument("--only", help="one scenario of the list")
    ap.add_argument("--settle", type=float, default=8.0, help="seconds the viewer gets before each screenshot")
    ap.add_argument("--run", help="a run folder: shoot its own recording (every part) instead of the scenarios above")
    ap.add_argument("--at", type=float, nargs="+", default=[10.0], help="with --run: sim times [s] of the screenshots")
    args = ap.parse_args()
    from fleet_gcs.review import empty_views
    from fleet_gcs.run_folder import recording_files

    ensure_vulkan()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    problems: list[str] = []
    if args.run:
        files = recording_files(Path(args.run) / "telemetry.rrd")
        if not files:
            print(f"screenshots: no telemetry.rrd in {args.run}", file=sys.stderr)
            return 2
        problems += [p for f in files for p in empty_views(f)]
        problems += shoot(files, tuple(args.at), out, Path(args.run).name, 9889, args.settle)
        print(json.dumps({"files": [f.name for f in files], "problems": problems}, indent=1, ensure_ascii=False))
        return 1 if problems else 0
    with tempfile.TemporaryDirectory(prefix="usv-shots-") as tmp:
        for k, (scenario, times) in enumerate(SHOTS):
            if args.only and scenario != args.only:
                continue
            rrd = simulate(scenario, Path(tmp) / scenario)
            problems += [f"{scenario}: {p}" for p in empty_views(rrd)]
            problems += shoot(rrd, times, out, scenario, 9890 + k, args.settle)
            shutil.rmtree(Path(tmp) / scenario, ignore_errors=True)
    print(json.dumps({"problems": problems}, indent=1, ensure_ascii=False))
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
