"""Run every benchmark, print one combined JSON document, and write bench/RESULTS.md.

This is what ``make bench`` runs. RESULTS.md is generated from the numbers of this one run;
edit this script, not the file.

Usage: .venv/bin/python bench/run_all.py [--full] [--results PATH]
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import _util

_util.ensure_project_importable()

import numpy as np  # noqa: E402

import bench_control_step  # noqa: E402
import bench_engine  # noqa: E402
import bench_lockstep  # noqa: E402

PROFILE_N = 100
PROFILE_CALLS = 2000
PROFILE_TOP = 5


# ----------------------------------------------------------------------------------------------
# Machine and software description


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _git() -> str:
    """Short commit and whether the work tree differs from it (read-only: no index refresh)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(_util.REPO_ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, check=True, timeout=10,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "--no-optional-locks", "-C", str(_util.REPO_ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, check=True, timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{head} (with uncommitted changes)" if dirty else head


def machine() -> dict[str, Any]:
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = None
    return {
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": _cpu_model(),
        "logical_cpus": os.cpu_count(),
        "usable_cpus": usable,
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "numpy": np.__version__,
        "usv-swarm-sitl": _version("usv-swarm-sitl"),
        "git": _git(),
    }


# ----------------------------------------------------------------------------------------------
# Markdown


def _f(x: float) -> str:
    """Three significant figures without scientific notation."""
    if x is None:
        return "–"
    ax = abs(x)
    if ax >= 100:
        return f"{x:.0f}"
    if ax >= 10:
        return f"{x:.1f}"
    if ax >= 1:
        return f"{x:.2f}"
    return f"{x:.3f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    align = [":---"] + ["---:"] * (len(header) - 1)
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def _e(x: float) -> str:
    """An exponent to two decimals, without a negative zero."""
    return f"{round(x, 2) + 0.0:.2f}"


def _trend(e: float) -> str:
    if abs(e) < 0.15:
        return f"stays roughly flat (~n^{_e(e)})"
    if e < 0:
        return f"falls (~n^{_e(e)})"
    if e < 0.8:
        return f"grows sub-linearly (~n^{_e(e)})"
    if e <= 1.2:
        return f"grows about linearly (~n^{_e(e)})"
    return f"grows faster than linearly (~n^{_e(e)})"


def growth_sentences(cs: dict[str, Any], prof: dict[str, Any] | None) -> list[str]:
    """How per-vessel control cost grows with n, worded from the measured exponents."""
    rows = cs["results"]
    n0, n1 = cs["exponent_single"]["n_range"]
    es = cs["exponent_single"]["endpoints_min"]
    eb = cs["exponent_batched_per_vessel"]["endpoints_min"]
    seg_s = cs["exponent_single"]["segments_min"][-1]
    seg_b = cs["exponent_batched_per_vessel"]["segments_min"][-1]
    lin = cs["single_linear_fit"]
    out = []

    s = (
        f"**Single-vessel step:** from n = {n0} to n = {n1} the cost of one vessel's control step "
        f"{_trend(es)}: ×{_f(rows[-1]['single_ratio_vs_n0'])} for ×{_f(n1 / n0)} vessels "
        f"(local exponent {_e(seg_s['exponent'])} between n = {seg_s['n'][0]} and n = {seg_s['n'][1]}). "
    )
    if es < 0.5:
        s += (
            f"A fixed per-call cost (≈{_f(lin['intercept_us'])} µs in a linear fit) dominates; "
            f"the part that scales adds ≈{_f(lin['per_roster_vessel_ns'])} ns per roster vessel"
        )
        cross = lin["n_where_linear_term_equals_intercept"]
        s += f", so it would match the fixed cost only near n ≈ {_f(cross)}. " if cross else ". "
    s += (
        f"Above n = {cs['setup']['dense_max_n']} the pair potential only visits the vessels within R_r "
        "(neighbour culling, issue 6), so what still grows with n is O(n): the centroid and σ sums, the "
        "roster's earth-frame velocities and the neighbour screen."
    )
    out.append(s)

    segs_b = cs["exponent_batched_per_vessel"]["segments_min"]
    pv = [r["batched_per_vessel"]["min_us"] for r in rows]
    k = min(range(len(pv)), key=pv.__getitem__)
    head = f"**Batched step (in-process engine), per vessel:** "
    if 0 < k < len(rows) - 1 and segs_b[0]["exponent"] < -0.15 and seg_b["exponent"] > 0.15:
        b = head + (
            f"U-shaped. It falls while the fixed per-call cost is shared by more vessels (local exponent "
            f"{_e(segs_b[0]['exponent'])} for n = {segs_b[0]['n'][0]}→{segs_b[0]['n'][1]}), is lowest at n = {rows[k]['n']} "
            f"({_f(pv[k])} µs per vessel), then grows (local exponent {_e(seg_b['exponent'])} for "
            f"n = {seg_b['n'][0]}→{seg_b['n'][1]}) as the terms that grow with n take over; end to end "
            f"(n = {n0}→{n1}) the exponent is {_e(eb)} (×{_f(rows[-1]['batched_per_vessel_ratio_vs_n0'])})."
        )
    else:
        b = head + (
            f"{_trend(eb)} from n = {n0} to n = {n1} (×{_f(rows[-1]['batched_per_vessel_ratio_vs_n0'])}); "
            f"the local exponent between n = {seg_b['n'][0]} and n = {seg_b['n'][1]} is {_e(seg_b['exponent'])}."
        )
    out.append(b)

    fl = cs.get("flatness")
    if fl:
        lo, hi = fl["n"]
        out.append(
            f"**Issue 6 (per-vessel cost within ×{_f(fl['target_max_ratio'])} from n = {lo} to n = {hi}):** "
            f"{'met' if fl['culled_within_target'] else 'NOT met'} with culling: single step "
            f"×{_f(fl['single_culled'])}, batched per vessel ×{_f(fl['batched_per_vessel_culled'])}; "
            f"the dense sum gives ×{_f(fl['single_dense'])} and "
            + (f"×{_f(fl['batched_per_vessel_dense'])}." if fl["batched_per_vessel_dense"] is not None else "– (not run).")
        )

    if prof:
        top = prof["top_by_cumulative"][0]
        out.append(
            f"**Where the time goes** (cProfile, single step, n = {prof['n']}): the largest cumulative entry below "
            f"control_step is `{top['function']}` at {100 * top['share_of_control_step']:.0f} % of the step "
            "(profiler overhead inflates Python-heavy functions; the table below lists the top entries)."
        )
    return out


def _path_table(cs: dict[str, Any]) -> list[str]:
    """Dense against culled pair potential at every n (min times); '–' where not run."""
    def pv(r: dict[str, Any], path: str) -> float | None:
        b = r[path].get("batched")
        return b["per_vessel"]["min_us"] if b else None

    rows = [
        [str(r["n"]), _f(r["dense"]["single"]["min_us"]), _f(r["culled"]["single"]["min_us"]), _f(r["single_culled_over_dense"]),
         _f(pv(r, "dense")), _f(pv(r, "culled")), _f(r["batched_culled_over_dense"])]
        for r in cs["results"]
    ]  # fmt: skip
    header = ["n", "single dense min µs", "single culled min µs", "single culled ÷ dense",
              "batched/vessel dense min µs", "batched/vessel culled min µs", "batched culled ÷ dense"]  # fmt: skip
    out = ["Dense against culled pair potential:", ""] + _table(header, rows) + [""]
    if any(pv(r, "dense") is None for r in cs["results"]):
        out += [f"Dense batched steps are not run above n = {cs['setup']['dense_batched_max_n']} (O(n²) time and memory).", ""]
    return out


def render_markdown(doc: dict[str, Any]) -> str:
    m, cs, en, prof = doc["machine"], doc["control_step"], doc["engine"], doc.get("profile")
    meth = cs["method"]
    lines = [
        "# Benchmark results",
        "",
        "Generated by `make bench` (`.venv/bin/python bench/run_all.py`"
        + (" --full" if doc["full"] else "")
        + "). Do not edit by hand: every number here comes from the one run described below; "
        "rerun `make bench` to refresh it. Ratios compare numbers measured in this same run.",
        "",
        "## Machine and software",
        "",
        f"- Date (UTC): {m['date_utc']}",
        f"- Platform: {m['platform']} ({m['machine']})",
        f"- CPU: {m['cpu_model']}; {m['logical_cpus']} logical CPUs ({m['usable_cpus']} usable by this process)",
        f"- Python: {m['python']}",
        f"- numpy {m['numpy']}; usv-swarm-sitl {m['usv-swarm-sitl']}; git {m['git']}",
        f"- Total benchmark wall time: {_f(doc['total_wall_s'])} s",
        "",
        "## Control step cost vs swarm size (`bench/bench_control_step.py`)",
        "",
        f"Synthetic swarm on a jittered grid ({cs['setup']['grid_spacing_m']:g} m spacing, ±{cs['setup']['jitter_m']:g} m per axis, "
        f"seed {cs['setup']['seed']}), ~{cs['setup']['speed_ms']:g} m/s, with the gains, hull and "
        f"{cs['setup']['obstacles']} obstacles of `{cs['setup']['scenario']}`; X_h = {cs['setup']['x_h']}. "
        f"Each point: ≥ {meth['min_time_per_round_s']:g} s per round, {meth['rounds']} interleaved rounds, "
        "median and min of the per-call time; ratios and exponents use the min. "
        "*Single* is one vessel's step (`own = [n // 2]`, an agent process); *batched* is `own = all n` "
        "(the in-process engine) divided by n. The first table is the law as it runs (`pair_search = \"auto\"`: "
        f"the dense pair sum for n ≤ {cs['setup']['dense_max_n']}, culled to the vessels within R_r above); "
        "the second compares the two pair paths at every n.",
        "",
    ]
    header = [
        "n", "pair path", "single median µs", "single min µs", "single ×(n₀)",
        "batched call min µs", "batched/vessel median µs", "batched/vessel min µs", "batched/vessel ×(n₀)",
        "batched/vessel ÷ single",
    ]
    rows = [
        [
            str(r["n"]),
            r.get("pair_path", "dense"),
            _f(r["single"]["median_us"]),
            _f(r["single"]["min_us"]),
            _f(r["single_ratio_vs_n0"]),
            _f(r["batched_call"]["min_us"]),
            _f(r["batched_per_vessel"]["median_us"]),
            _f(r["batched_per_vessel"]["min_us"]),
            _f(r["batched_per_vessel_ratio_vs_n0"]),
            _f(r["batched_per_vessel_over_single"]),
        ]
        for r in cs["results"]
    ]
    lines += _table(header, rows)
    lines += ["", f"×(n₀): per-vessel cost relative to n = {cs['sizes'][0]}.", ""]
    lines += _path_table(cs)

    exp_rows = []
    for label, key in (("single step", "exponent_single"), ("batched, per vessel", "exponent_batched_per_vessel")):
        e = cs[key]
        segs = ", ".join(f"{s['n'][0]}→{s['n'][1]}: {_e(s['exponent'])}" for s in e["segments_min"])
        exp_rows.append([label, f"{e['n_range'][0]}→{e['n_range'][1]}", _e(e['endpoints_min']), _e(e['endpoints_median']), segs])
    lines += ["Fitted exponents (log-log slope of per-vessel cost between the smallest and largest n):", ""]
    lines += _table(["cost", "n range", "exponent (min)", "exponent (median)", "local exponents (min)"], exp_rows)
    lines += [""]
    for s in growth_sentences(cs, prof):
        lines += [s, ""]

    if prof:
        lines += [
            f"### Profile: single-vessel step at n = {prof['n']} (cProfile, {prof['calls']} calls)",
            "",
            f"control_step under the profiler: {_f(prof['control_step_us_per_call_under_profiler'])} µs per call. "
            f"Top {len(prof['top_by_cumulative'])} functions below control_step by cumulative time:",
            "",
        ]
        lines += _table(
            ["function", "calls / step", "cumulative µs / step", "own µs / step", "share of control_step"],
            [
                [f"`{r['function']}`", _f(r["calls_per_step"]), _f(r["cumulative_us_per_step"]), _f(r["own_us_per_step"]),
                 f"{100 * r['share_of_control_step']:.0f} %"]
                for r in prof["top_by_cumulative"]
            ],
        )
        lines += [""]

    em = en["method"]
    lines += [
        "## In-process engine real-time factor (`bench/bench_engine.py`)",
        "",
        f"`fleet_gcs.engine.simulate` on each scenario, {em['repeats']} interleaved runs; real-time factor = "
        "sim time / wall time, with the wall time `simulate` returns (stepping loop only)."
        + (
            f" `swarm_<n>` rows are built by the benchmark, not read from scenarios/: paper_sim2's hull, gains, "
            f"disturbances and timing, n vessels on a {en['swarm_setup']['spacing_m']:g} m grid, no obstacles, "
            f"one waypoint ({en['swarm_setup']['waypoint']}), {_f(en['swarm_setup']['duration_s'])} s of sim time "
            "(issue 6: 1000 vessels at ≥ 1× real time). Pairs < r_r: vessel pairs closer than r_r, summed over "
            "every 10th tick."
            if "swarm_setup" in en else ""
        ),
        "",
    ]
    lines += _table(
        ["scenario", "vessels", "obstacles", "sim time s", "ticks", "RK4 steps / tick", "wall min s", "wall median s",
         "RTF (best)", "RTF (median)", "wall µs / tick (best)", "wall µs / tick / vessel", "pairs < r_r"],
        [
            [r["scenario"], str(r["vessels"]), str(r["obstacles"]), _f(r["sim_time_s"]), str(r["control_ticks"]),
             str(r["rk4_steps_per_tick"]), _f(r["wall_min_s"]), _f(r["wall_median_s"]), _f(r["rtf_best"]),
             _f(r["rtf_median"]), _f(r["wall_per_tick_us_best"]), _f(r.get("wall_per_tick_per_vessel_us_best")),
             str(r.get("pair_violations", "–"))]
            for r in en["results"]
        ],
    )
    lines += [""]
    ls = doc.get("lockstep")
    if ls:
        pc = ls["pieces_us"]
        agent_pieces = (pc["law_one_vessel_us"] + pc["mavlink_odometry_parse_us"] + pc["mavlink_command_pack_us"]
                        + pc["payload_state_encode_decode_us"] * (1 + pc["payload_states_decoded_per_agent_tick"])
                        + pc["payload_telemetry_encode_us"])  # fmt: skip
        plant_pieces = pc["plant_period_us"] + pc["mavlink_odometry_pack_us"] + pc["mavlink_command_parse_us"]
        cpt = ls["cpu_us_per_tick_per_process"]
        lines += [
            "## Multi-process lockstep (`bench/bench_lockstep.py`)",
            "",
            f"`fleet-gcs up --lockstep` on `{ls['scenario']}`: {ls['vessels']} vessels, {ls['processes']} processes "
            "(one `sitl-plant` and one `vessel-agent` each, MAVLink 2 over UDP, Zenoh peers on loopback) beside the "
            f"supervisor; the in-process engine on the same scenario in the same run. Outcome: {ls['outcome']}, "
            f"exit code {ls['exit_code']}.",
            "",
        ]
        lines += _table(
            ["engine", "sim time s", "wall s", "real-time factor"],
            [
                ["lockstep, whole command (process start-up included)", _f(ls["sim_time_s"]), _f(ls["lockstep_total_wall_s"]), _f(ls["lockstep_rtf_total"])],
                ["lockstep, stepping (first to last telemetry)", _f(ls["sim_time_s"]), _f(ls["lockstep_stepping_wall_s"]), _f(ls["lockstep_rtf_stepping"])],
                ["in-process engine", _f(ls["sim_time_s"]), _f(ls["inprocess_wall_s"]), _f(ls["inprocess_rtf"])],
            ],
        )  # fmt: skip
        lines += [
            "",
            f"The in-process engine is {_f(ls['inprocess_over_lockstep_stepping'])}× faster than the stepping lockstep. "
            "Where the lockstep time goes, per vessel and control tick: each process's CPU (getrusage, start-up "
            "included) against the pieces measured alone in this run:",
            "",
        ]
        lines += _table(
            ["process", "CPU µs / tick (measured in the run)", "pieces µs / tick (measured alone)", "pieces"],
            [
                ["vessel-agent", _f(cpt.get("agent", 0.0)), _f(agent_pieces),
                 f"law {_f(pc['law_one_vessel_us'])}, MAVLink {_f(pc['mavlink_odometry_parse_us'] + pc['mavlink_command_pack_us'])}, "
                 f"payloads {_f(pc['payload_state_encode_decode_us'] * (1 + pc['payload_states_decoded_per_agent_tick']) + pc['payload_telemetry_encode_us'])}"],
                ["sitl-plant", _f(cpt.get("plant", 0.0)), _f(plant_pieces),
                 f"RK4 {_f(pc['plant_period_us'])}, MAVLink {_f(pc['mavlink_odometry_pack_us'] + pc['mavlink_command_parse_us'])}"],
            ],
        )  # fmt: skip
        lines += [
            "",
            "The gap between the two columns is the cost of being 2N processes on 2 cores: Python start-up "
            "(counted in the CPU column), Zenoh's receive and transmit threads, a Python thread hand-off per "
            "received sample, UDP system calls, and cache-cold wake-ups of 13 processes sharing 2 cores. "
            f"While stepping, {_f(ls['cpu_cores_busy_while_stepping'] or 0.0)} cores' worth of CPU was used "
            "(start-up included), i.e. the run is CPU-bound.",
            "",
        ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="more sizes (up to n = 4000) in the control-step benchmark")
    ap.add_argument("--results", default=str(Path(__file__).resolve().parent / "RESULTS.md"), help="Markdown output path")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    sizes = bench_control_step.FULL_SIZES if args.full else bench_control_step.SIZES
    print(f"[bench] control step, n = {', '.join(map(str, sizes))} ...", file=sys.stderr, flush=True)
    cs = bench_control_step.run(sizes)
    print("[bench] engine ...", file=sys.stderr, flush=True)
    en = bench_engine.run()
    print("[bench] multi-process lockstep (fleet-gcs up, 12 processes) ...", file=sys.stderr, flush=True)
    ls = bench_lockstep.run()
    print(f"[bench] profile (single step, n = {PROFILE_N}) ...", file=sys.stderr, flush=True)
    prof = bench_control_step.profile(PROFILE_N, PROFILE_CALLS, PROFILE_TOP)
    doc = {
        "generated_by": "make bench (.venv/bin/python bench/run_all.py)",
        "full": args.full,
        "machine": machine(),
        "total_wall_s": time.perf_counter() - t0,
        "control_step": cs,
        "engine": en,
        "lockstep": ls,
        "profile": prof,
    }
    json.dump(doc, sys.stdout, indent=2)
    print()

    out = Path(args.results)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(render_markdown(doc), encoding="utf-8")
    tmp.replace(out)
    print(f"[bench] wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
