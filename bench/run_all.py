"""Run every benchmark, print one combined JSON document, and write bench/RESULTS.md.

This is what ``make bench`` runs. RESULTS.md is generated from the numbers of this one run;
edit this script, not the file.

Usage: .venv/bin/python bench/run_all.py [--full] [--results PATH] [--scale-budget S] [--render-from JSON]
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib.metadata
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import _util

_util.ensure_project_importable()

import bench_contacts  # noqa: E402
import bench_control_step  # noqa: E402
import bench_engine  # noqa: E402
import bench_floor  # noqa: E402
import bench_lockstep  # noqa: E402
import bench_scale  # noqa: E402
import bench_scoring  # noqa: E402
import numpy as np  # noqa: E402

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
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "--no-optional-locks", "-C", str(_util.REPO_ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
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
    head = "**Batched step (in-process engine), per vessel:** "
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
        [
            str(r["n"]),
            _f(r["dense"]["single"]["min_us"]),
            _f(r["culled"]["single"]["min_us"]),
            _f(r["single_culled_over_dense"]),
            _f(pv(r, "dense")),
            _f(pv(r, "culled")),
            _f(r["batched_culled_over_dense"]),
        ]
        for r in cs["results"]
    ]
    header = [
        "n",
        "single dense min µs",
        "single culled min µs",
        "single culled ÷ dense",
        "batched/vessel dense min µs",
        "batched/vessel culled min µs",
        "batched culled ÷ dense",
    ]
    out = ["Dense against culled pair potential:", ""] + _table(header, rows) + [""]
    if any(pv(r, "dense") is None for r in cs["results"]):
        out += [f"Dense batched steps are not run above n = {cs['setup']['dense_batched_max_n']} (O(n²) time and memory).", ""]
    return out


def _profile_table(prof: dict[str, Any]) -> list[str]:
    return _table(
        ["function", "calls / step", "cumulative µs / step", "own µs / step", "share of control_step"],
        [
            [
                f"`{r['function']}`",
                _f(r["calls_per_step"]),
                _f(r["cumulative_us_per_step"]),
                _f(r["own_us_per_step"]),
                f"{100 * r['share_of_control_step']:.0f} %",
            ]
            for r in prof["top_by_cumulative"]
        ],
    )


def realistic_section(cs: dict[str, Any]) -> list[str]:
    """ "Realistic vs default law per control step", from bench_control_step's ``realistic`` block
    (nothing when the run had none)."""
    rz = cs.get("realistic")
    if not rz:
        return []
    su = rz["setup"]
    label = {"safe_distances": "safe distances", "sigma_d_at_t0": "σ_d at t = 0"}
    same = [label.get(k, k) for k, v in su["same_as_default_scenario"].items() if v]
    differ = [label.get(k, k) for k, v in su["same_as_default_scenario"].items() if not v]
    gains = ", ".join(f"{k} {v[0]:g} → {v[1]:g}" for k, v in su["gains_differing"].items())
    lines = [
        "### Realistic vs default law per control step",
        "",
        f"One vessel's step (`own = [n // 2]`, what an agent process runs) of the `{su['law_preset']}` preset "
        f"(`vessel_agent/law/realistic.py`), configured from `{su['scenario']}` (actuator limits |τ_u| ≤ "
        f"{_f(su['limits']['tau_u_max'] / 1e3)} kN, |τ_r| ≤ {_f(su['limits']['tau_r_max'] / 1e6)} MN·m; gains {gains or 'as the default'}; "
        f"{su['obstacles']} obstacles), on the same swarms, X_h, Ẋ_h = 0 and own vessel as the default law's single step above, "
        "with the route heading as `heading_hint`. Both are timed in the same interleaved rounds of this run "
        f'(`pair_search = "auto"`). Same as `{cs["setup"]["scenario"]}`: {", ".join(same)}'
        + (f"; different: {', '.join(differ)}" if differ else "")
        + f". Safety reach {_f(su['safety_reach_m'])} m, cruise speed {_f(su['cruise_speed_ms'])} m/s.",
        "",
    ]
    lines += _table(
        [
            "n",
            "default median µs",
            "default min µs",
            "realistic median µs",
            "realistic min µs",
            "realistic ÷ default (min)",
            "realistic ÷ default (median)",
            "realistic ×(n₀)",
            "vessels within reach",
        ],
        [
            [
                str(r["n"]),
                _f(r["default"]["median_us"]),
                _f(r["default"]["min_us"]),
                _f(r["realistic"]["median_us"]),
                _f(r["realistic"]["min_us"]),
                _f(r["ratio_min"]),
                _f(r["ratio_median"]),
                _f(r["realistic_ratio_vs_n0"]),
                str(r["safety_load"]["vessels_within_reach"]),
            ]
            for r in rz["results"]
        ],
    )
    rows = rz["results"]
    lines += [""]
    if len(rows) > 1 and rz.get("exponent_realistic_endpoints_min") is not None:
        e = rz["exponent_realistic_endpoints_min"]
        lines += [
            f"From n = {rows[0]['n']} to n = {rows[-1]['n']} the realistic step {_trend(e)}, "
            f"×{_f(rows[-1]['realistic_ratio_vs_n0'])} (the default law's: ×{_f(rows[-1]['default']['min_us'] / rows[0]['default']['min_us'])}); "
            f"it costs ×{_f(min(r['ratio_min'] for r in rows))}–×{_f(max(r['ratio_min'] for r in rows))} the default law's step. "
            "Its safety layer loops over the own vessel's neighbours within its reach (the last column: half-planes "
            "of an exact 2-D QP) and the obstacles within look-ahead, after a screen of the whole roster.",
            "",
        ]
    for prof in rz.get("profiles") or []:
        lines += [
            f"Profile of the realistic step at n = {prof['n']} (cProfile, {prof['calls']} calls; "
            f"{_f(prof['control_step_us_per_call_under_profiler'])} µs per call under the profiler), "
            f"top {len(prof['top_by_cumulative'])} functions below control_step by cumulative time:",
            "",
        ]
        lines += _profile_table(prof)
        lines += [""]
    return lines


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
        '(the in-process engine) divided by n. The first table is the law as it runs (`pair_search = "auto"`: '
        f"the dense pair sum for n ≤ {cs['setup']['dense_max_n']}, culled to the vessels within R_r above); "
        "the second compares the two pair paths at every n.",
        "",
    ]
    header = [
        "n",
        "pair path",
        "single median µs",
        "single min µs",
        "single ×(n₀)",
        "batched call min µs",
        "batched/vessel median µs",
        "batched/vessel min µs",
        "batched/vessel ×(n₀)",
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
        exp_rows.append([label, f"{e['n_range'][0]}→{e['n_range'][1]}", _e(e["endpoints_min"]), _e(e["endpoints_median"]), segs])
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
                [
                    f"`{r['function']}`",
                    _f(r["calls_per_step"]),
                    _f(r["cumulative_us_per_step"]),
                    _f(r["own_us_per_step"]),
                    f"{100 * r['share_of_control_step']:.0f} %",
                ]
                for r in prof["top_by_cumulative"]
            ],
        )
        lines += [""]
    lines += realistic_section(cs)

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
            if "swarm_setup" in en
            else ""
        ),
        "",
    ]
    lines += _table(
        [
            "scenario",
            "vessels",
            "obstacles",
            "sim time s",
            "ticks",
            "RK4 steps / tick",
            "wall min s",
            "wall median s",
            "RTF (best)",
            "RTF (median)",
            "wall µs / tick (best)",
            "wall µs / tick / vessel",
            "pairs < r_r",
        ],
        [
            [
                r["scenario"],
                str(r["vessels"]),
                str(r["obstacles"]),
                _f(r["sim_time_s"]),
                str(r["control_ticks"]),
                str(r["rk4_steps_per_tick"]),
                _f(r["wall_min_s"]),
                _f(r["wall_median_s"]),
                _f(r["rtf_best"]),
                _f(r["rtf_median"]),
                _f(r["wall_per_tick_us_best"]),
                _f(r.get("wall_per_tick_per_vessel_us_best")),
                str(r.get("pair_violations", "–")),
            ]
            for r in en["results"]
        ],
    )
    twins = en.get("realistic_speed_vs_paper_law") or {}
    if twins:
        lines += [
            "",
            "The realistic law's speed as a share of the paper law's on the same scenario (`NAME@default` is "
            "NAME with the paper's law; best walls of this run; issue 30 asks for ≥ 0.8): "
            + ", ".join(f"{name} {_f(r)}" for name, r in twins.items())
            + ".",
        ]
    lines += [""]
    ls = doc.get("lockstep")
    if ls:
        pc = ls["pieces_us"]
        agent_pieces = (
            pc["law_one_vessel_us"]
            + pc["mavlink_odometry_parse_us"]
            + pc["mavlink_command_pack_us"]
            + pc["payload_state_encode_decode_us"] * (1 + pc["payload_states_decoded_per_agent_tick"])
            + pc["payload_telemetry_encode_us"]
        )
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
                [
                    "lockstep, whole command (process start-up included)",
                    _f(ls["sim_time_s"]),
                    _f(ls["lockstep_total_wall_s"]),
                    _f(ls["lockstep_rtf_total"]),
                ],
                [
                    "lockstep, stepping (first to last telemetry)",
                    _f(ls["sim_time_s"]),
                    _f(ls["lockstep_stepping_wall_s"]),
                    _f(ls["lockstep_rtf_stepping"]),
                ],
                ["in-process engine", _f(ls["sim_time_s"]), _f(ls["inprocess_wall_s"]), _f(ls["inprocess_rtf"])],
            ],
        )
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
                [
                    "vessel-agent",
                    _f(cpt.get("agent", 0.0)),
                    _f(agent_pieces),
                    f"law {_f(pc['law_one_vessel_us'])}, MAVLink {_f(pc['mavlink_odometry_parse_us'] + pc['mavlink_command_pack_us'])}, "
                    f"payloads {_f(pc['payload_state_encode_decode_us'] * (1 + pc['payload_states_decoded_per_agent_tick']) + pc['payload_telemetry_encode_us'])}",
                ],
                [
                    "sitl-plant",
                    _f(cpt.get("plant", 0.0)),
                    _f(plant_pieces),
                    f"RK4 {_f(pc['plant_period_us'])}, MAVLink {_f(pc['mavlink_odometry_pack_us'] + pc['mavlink_command_parse_us'])}",
                ],
            ],
        )
        lines += [
            "",
            "The gap between the two columns is the cost of being 2N processes on 2 cores: Python start-up "
            "(counted in the CPU column), Zenoh's receive and transmit threads, a channel hand-off and a thread "
            "wake-up per received sample, UDP system calls, and cache-cold wake-ups of 13 processes sharing 2 cores. "
            f"While stepping, {_f(ls['cpu_cores_busy_while_stepping'] or 0.0)} cores' worth of CPU was used "
            "(start-up included), i.e. the run is CPU-bound.",
            "",
        ]
    sc = doc.get("scale")
    if sc:
        lines += render_scale(sc, ls, int(m.get("usable_cpus") or m.get("logical_cpus") or 1))
    if doc.get("floor"):
        lines += bench_floor.render(doc["floor"])
    if doc.get("contacts"):
        lines += bench_contacts.render(doc["contacts"])
    if doc.get("scoring"):
        lines += bench_scoring.render(doc["scoring"])
    lines += [
        "### Measured apart",
        "",
        "The memory of a run with no fixed end (`bench/endless_memory.py`, minutes of real time per commit) is in "
        "[`ENDLESS.md`](ENDLESS.md), with the commands that produced it.",
        "",
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Scale (bench_scale.py): issue 6's fleets of 6…50 vessels

TARGET_LOCKSTEP = ((6, 20.0), (50, 1.0))  # (vessels, minimum stepping real-time factor)
TARGET_REALTIME = ((24, 5.0, True), (6, 2.0, False))  # (vessels, maximum p99 jitter ms, no missed deadline)


def _mib(kib: float | None) -> str:
    return "–" if kib is None else _f(kib / 1024)


def _pick(rows: list[dict[str, Any]], n: int, zenoh: str = "peer mesh", sched: str = "normal") -> dict[str, Any] | None:
    return next((r for r in rows if r["vessels"] == n and r.get("zenoh", "peer mesh") == zenoh and r.get("sched", "normal") == sched), None)


def _exchange(r: dict[str, Any]) -> str:
    """A run's state exchange and scheduling, for a table cell."""
    name = {"hub": "state hub", "router": "router"}.get(r.get("zenoh", "peer mesh"), "peer mesh")
    sched = r.get("sched", "normal")
    return name + (f", SCHED_FIFO {sched.split(':', 1)[1]}" if sched.startswith("fifo") else "")


def _verdict(ok: bool) -> str:
    return "**met**" if ok else "**missed**"


def _fit(xs: list[float], ys: list[float]) -> tuple[float, float] | None:
    """Least-squares slope and intercept (None with fewer than two distinct x)."""
    if len(set(xs)) < 2:
        return None
    slope, icpt = np.polyfit(np.array(xs, dtype=float), np.array(ys, dtype=float), 1)
    return float(slope), float(icpt)


def _role(r: dict[str, Any], role: str, key: str = "cpu_us_per_tick") -> float | None:
    v = r["roles"].get(role)
    return None if v is None else v.get(key)


def _rate(r: dict[str, Any]) -> float:
    return r["control_ticks"] / r["sim_time_s"]


def _cpu_cap(r: dict[str, Any], cores: int) -> float | None:
    """The real-time factor the measured CPU per tick allows on ``cores`` cores."""
    c = r.get("fleet_cpu_us_per_tick")
    return cores / (c * 1e-6 * _rate(r)) if c else None


def _pieces_cap(p: dict[str, float], rate: float, cores: int) -> float:
    return cores / (p["fleet_us_per_tick"] * 1e-6 * rate)


def _why_lockstep(sc: dict[str, Any], r: dict[str, Any], target: float, cores: int) -> str:
    n, rate = r["vessels"], _rate(r)
    p = sc["pieces_us"].get(str(n))
    cap = _cpu_cap(r, cores) or math.nan
    need_ms = cores / (target * rate) * 1e3
    agent, plant, sup = _role(r, "agent"), _role(r, "plant"), _role(r, "supervisor")
    busy = r["cores_busy"] or math.nan
    wall_tick_ms = 1e3 / (r["rtf_stepping"] * rate)
    s = f"**{n} vessels, lockstep ≥ {target:g}× (measured {_f(r['rtf_stepping'])}×, {_f(wall_tick_ms)} ms of wall time per tick).** "
    if busy >= 0.85 * cores:
        s += f"The run is CPU-bound: while stepping its {r['processes']} processes kept {_f(busy)} of {cores} cores busy. "
    else:
        s += (
            f"While stepping its {r['processes']} processes kept {_f(busy)} of {cores} cores busy: each tick is a chain "
            "(plant → agent over UDP, agent → every other agent over Zenoh, wait for all n states, law, command back), "
            "so part of every tick's wall time is spent waiting on the slowest link of the chain rather than computing. "
        )
    s += (
        f"Together they used {_f((r['fleet_cpu_us_per_tick'] or math.nan) / 1e3)} ms "
        f"of CPU per control tick ({_f(agent)} µs per agent, {_f(plant)} µs per plant, {_f(sup)} µs for the supervisor), "
        f"which caps the real-time factor on {cores} cores at {_f(cap)}× (the measured {_f(r['rtf_stepping'])}× is "
        f"{100 * r['rtf_stepping'] / cap:.0f} % of that cap). {target:g}× at {rate:g} Hz leaves {_f(need_ms)} ms of CPU per "
        f"tick for the whole fleet, {_f(need_ms * 1e3 / n)} µs per vessel for its agent and plant together. "
    )
    if p:
        pcap = _pieces_cap(p, rate, cores)
        s += (
            f"The pieces alone (measured in one process in this run: the law {_f(p['law_one_vessel_us'])} µs, "
            f"RK4 {_f(p['plant_period_us'])} µs, MAVLink and payload encoding, {n - 1} states decoded per agent tick) are "
            f"{_f(p['agent_us_per_tick'])} µs per agent and {_f(p['plant_us_per_tick'])} µs per plant per tick, "
            f"{_f(p['fleet_us_per_tick'] / 1e3)} ms per tick for the fleet with the supervisor's telemetry decoding: a cap of "
            f"{_f(pcap)}× with no messaging overhead at all. The rest, {_f((agent or 0) - p['agent_us_per_tick'])} µs per agent "
            f"tick and {_f((plant or 0) - p['plant_us_per_tick'])} µs per plant tick, is the transport: Zenoh's I/O threads "
            f"and a channel hand-off and wake-up for each of the {n - 1} neighbour states and the telemetry put, UDP system calls, and the "
            f"wake-ups of {r['processes']} processes on {cores} cores. "
        )
        if pcap < target:
            s += (
                f"Even without that overhead the pieces alone would allow only {_f(pcap)}× on {cores} cores, below "
                f"{target:g}×: the target needs fewer processes doing more vessels each (the in-process engine does "
                f"{_f(r['inprocess_rtf'])}× on the same scenario), a cheaper law, or more cores."
            )
        else:
            s += (
                f"So it is the per-process messaging overhead, not the control law, that misses the target: the pieces "
                f"would allow {_f(pcap)}×."
            )
    return s


def _why_realtime(
    r: dict[str, Any], p99_max: float, cores: int, lock: dict[str, Any] | None = None, normal: dict[str, Any] | None = None
) -> str:
    """``r``: the closest run; ``normal``: the same state exchange on the normal scheduler."""
    n = r["vessels"]
    j = r["period_jitter_ms"] or {}
    agent, plant = _role(r, "agent") or 0.0, _role(r, "plant") or 0.0
    burst_ms = n * (agent + plant) / cores / 1e3
    period_ms = 1e3 / _rate(r)
    busy = r["cores_busy"]
    s = (
        f"**Real time, {n} vessels (closest: {_exchange(r)}, p99 {_f(j.get('p99'))} ms against ≤ {p99_max:g} ms, "
        f"{j.get('missed_deadlines')} missed deadlines).** Every plant ticks at the same instant (one common start), so each control period's work arrives "
        f"as one burst: {n} agents × {_f(agent)} µs and {n} plants × {_f(plant)} µs of CPU per period (measured "
        f"while stepping) take at least {_f(burst_ms)} ms of wall time on {cores} cores, and the agent that the scheduler "
        f"runs last in a period sends its command up to that much late. "
    )
    if busy is not None and busy >= 0.85 * cores:
        s += (
            f"The fleet kept {_f(busy)} of {cores} cores busy for the whole run: it is saturated, so work carries over "
            f"from one {_f(period_ms)} ms period into the next and periods go by without a command (the missed "
            f"deadlines). "
        )
    else:
        s += f"The fleet used {_f(busy)} of {cores} cores on average; the burst, not the average load, sets the tail. "
    if r.get("sched", "normal").startswith("fifo") and normal is not None and normal.get("period_jitter_ms"):
        nj = normal["period_jitter_ms"]
        s += (
            f"Under SCHED_FIFO an agent, once woken, runs its tick to the end, so the order within a burst changes less "
            f"from one period to the next than under the normal scheduler's time slices (same exchange, normal "
            f"scheduler: p99 {_f(nj.get('p99'))} ms, {nj.get('missed_deadlines')} missed). "
        )
    demand = lock["fleet_cpu_us_per_tick"] * 1e-6 * _rate(lock) if lock and lock.get("fleet_cpu_us_per_tick") else None
    if demand is not None and demand > cores:
        s += (
            f"The lockstep run with the same {n} vessels, which does every tick, needed "
            f"{_f(lock['fleet_cpu_us_per_tick'] / 1e3)} ms of CPU per tick: {_f(demand)} cores' worth at "
            f"{_f(_rate(lock))} Hz, against {cores} cores here: more than the machine has, so real time cannot be "
            "kept at all. "
        )
    s += (
        f"A p99 of {p99_max:g} ms needs that burst below about {p99_max:g} ms, i.e. at most "
        f"{_f(p99_max * 1e3 * cores / n)} µs of CPU per vessel and tick (agent and plant) on {cores} cores, "
        "or fewer processes competing for each core."
    )
    return s


def render_scale(sc: dict[str, Any], ls: dict[str, Any] | None, cores: int) -> list[str]:
    st = sc["setup"]
    lock, rt, fan, mem = sc["lockstep"], sc["realtime"], sc["fanout"], sc["memory"]
    durs = ", ".join(f"{d:g} s for n = {n}" for n, d in st["sim_duration_s"].items())
    imp = sc["import_cpu_s"]
    lines = [
        "## Scale: fleets of 6 to 50 vessels (`bench/bench_scale.py`)",
        "",
        "Each row below is one `fleet-gcs up` run in this bench (2n + 1 processes: a plant and an agent per vessel and "
        "the supervisor; with `--zenoh-router` one more). n = 6 is `scenarios/paper_sim2.toml` (3 obstacles); every "
        f"other n is a scenario file written by the bench: {st['generated']}. Sim time per lockstep run: {durs}; "
        f"real-time runs {st['realtime_duration_s']:g} s. CPU comes from each process's report "
        "and from /proc while the run goes (below); the supervisor is a thin wrapper that runs `fleet-gcs up` "
        "in-process, so its own CPU and peak RSS are measured without its children's. Start-up CPU of one process, "
        f"measured alone (Python and its imports): agent {_f(imp.get('agent'))} s, plant {_f(imp.get('plant'))} s, "
        f"supervisor {_f(imp.get('supervisor'))} s, router {_f(imp.get('router'))} s: a "
        f"{_f(max((r['sim_time_s'] for r in lock), default=0))} s run pays it once per process, which is why the stepping "
        "numbers below are sampled while stepping. "
        f"`bench_scale.py` took {_f(sc['wall_s'])} s.",
        "",
    ]
    if sc.get("skipped"):
        lines += ["Skipped to stay within the time budget: " + "; ".join(sc["skipped"]) + ".", ""]

    # Targets
    trows = []
    for n, target in TARGET_LOCKSTEP:
        r = _pick(lock, n)
        if r is None:
            trows.append([f"{n} vessels, lockstep ≥ {target:g}× real time", "not run", "–"])
            continue
        extra = ""
        best = r["rtf_stepping"] or 0.0
        for kind in ("hub", "router"):
            rr = _pick(lock, n, kind)
            if rr is not None:
                extra += f"; {'state hub' if kind == 'hub' else 'router'} {_f(rr['rtf_stepping'])}×"
                best = max(best, rr["rtf_stepping"] or 0.0)
        if n == 6 and ls:
            extra += f"; 60 s run above {_f(ls['lockstep_rtf_stepping'])}×"
        trows.append(
            [
                f"{n} vessels, lockstep ≥ {target:g}× real time (stepping)",
                f"peer mesh {_f(r['rtf_stepping'])}× ({_f(r['sim_time_s'])} s sim{extra})",
                _verdict(best >= target),
            ]
        )
    for n, p99, nomiss in TARGET_REALTIME:
        got, ok = [], False
        for r in rt:
            if r["vessels"] != n or not r.get("period_jitter_ms"):
                continue
            j = r["period_jitter_ms"]
            ok = ok or (j["p99"] <= p99 and (not nomiss or j["missed_deadlines"] == 0) and not r["lost_vessels"])
            got.append(
                f"{_exchange(r)}: p99 {_f(j['p99'])} ms, {j['missed_deadlines']} missed"
                + (f", {r['lost_vessels']} lost" if r["lost_vessels"] else "")
            )
        if not got:
            trows.append([f"real time, {n} vessels: p99 jitter ≤ {p99:g} ms", "not run", "–"])
            continue
        trows.append(
            [
                f"real time, {n} vessels: p99 jitter ≤ {p99:g} ms" + (" and no missed deadline" if nomiss else ""),
                "; ".join(got),
                _verdict(ok),
            ]
        )
    lines += ["### Issue 6 targets", ""] + _table(["target", "measured", "verdict"], trows) + [""]

    # (c) lockstep RTF
    lines += [
        "### Lockstep real-time factor against n",
        "",
        "RTF stepping = sim time / wall time from the first to the last telemetry (summary.json); RTF total = sim time / "
        "the whole command's wall time, process start-up and shutdown included. The in-process engine ran the same "
        "scenario in this bench right after each fleet.",
        "",
    ]
    lines += _table(
        [
            "n",
            "Zenoh",
            "processes",
            "sim s",
            "total wall s",
            "RTF total",
            "stepping wall s",
            "RTF stepping",
            "in-process RTF",
            "in-process ÷ stepping",
            "outcome",
            "pairs < r_r",
        ],
        [
            [
                str(r["vessels"]),
                r["zenoh"],
                str(r["processes"]),
                _f(r["sim_time_s"]),
                _f(r["total_wall_s"]),
                _f(r["rtf_total"]),
                _f(r["stepping_wall_s"]),
                _f(r["rtf_stepping"]),
                _f(r["inprocess_rtf"]),
                _f(r["inprocess_over_lockstep_stepping"]),
                f"{r['outcome']} ({r['exit_code']})",
                str(r["pair_violations"]),
            ]
            for r in lock
        ],
    )
    lines += [
        "",
        "Where the time goes, while stepping: each process's CPU time read from /proc every "
        f"{st['sample_period_s']:g} s, over the samples within the stepping wall time (summary.json) before the last "
        "sample at which every agent was alive (agents exit at the end of the run); ticks in that window = its wall "
        "time × RTF stepping × the control rate. Per control tick and process by role; "
        f"cores busy = that CPU ÷ the window's wall time; the real-time factor that CPU allows on {cores} cores; an "
        "agent's CPU per tick over its whole life from its report (start-up included); and the same per-tick cost for "
        "the pieces alone (`bench_lockstep.pieces` on each scenario, in one process) with the RTF they would allow.",
        "",
    ]
    rows = []
    for r in lock:
        p = sc["pieces_us"].get(str(r["vessels"]))
        rows.append(
            [
                str(r["vessels"]),
                r["zenoh"],
                _f(_role(r, "agent")),
                _f(_role(r, "plant")),
                _f(_role(r, "supervisor")),
                _f(_role(r, "router") if "router" in r["roles"] else _role(r, "hub")),
                _f((r["fleet_cpu_us_per_tick"] or math.nan) / 1e3),
                _f(r["cores_busy"]),
                _f(_cpu_cap(r, cores)),
                _f(_role(r, "agent", "cpu_us_per_tick_whole_run")),
                _f(p["agent_us_per_tick"]) if p else "–",
                _f(p["plant_us_per_tick"]) if p else "–",
                _f(_pieces_cap(p, _rate(r), cores)) if p else "–",
            ]
        )
    lines += _table(
        [
            "n",
            "Zenoh",
            "agent µs / tick",
            "plant µs / tick",
            "supervisor µs / tick",
            "router or hub µs / tick",
            "fleet CPU ms / tick",
            "cores busy",
            "RTF cap from CPU",
            "agent µs / tick, whole life",
            "agent pieces µs",
            "plant pieces µs",
            "RTF cap from pieces",
        ],
        rows,
    )
    peer = [r for r in lock if r["zenoh"] == "peer mesh"]
    xs, ys = [], []
    for r in peer:
        p = sc["pieces_us"].get(str(r["vessels"]))
        a = _role(r, "agent")
        if p and a is not None:
            xs.append(r["vessels"] - 1)
            ys.append(a - p["law_one_vessel_us"])
    fit = _fit(xs, ys)
    lines += [""]
    if fit:
        dec = statistics.median(p["payload_state_encode_decode_us"] for p in sc["pieces_us"].values())
        lines += [
            f"An agent's CPU per tick beyond its law (measured − law alone) grows by {_f(fit[0])} µs per neighbour state "
            f"it receives (least-squares over the peer-mesh runs, n − 1 = {', '.join(map(str, xs))}; intercept "
            f"{_f(fit[1])} µs), {_f(fit[0] / dec)}× the {_f(dec)} µs to encode and decode one state payload alone: what a "
            "received state costs is its delivery (Zenoh's I/O thread, the channel hand-off to the control loop and its "
            "wake-up) and more processes sharing the cores, not the decoding. Every agent needs every state (the centroid and σ are "
            "global), so the fleet handles n(n − 1) state deliveries per tick and the per-tick CPU grows as n².",
            "",
        ]

    # Peer mesh vs router vs state hub
    lines += ["### Peer mesh, state hub, router", ""]
    rrows = []
    for r in lock:
        s_ = r["vessels"] + 1 + int(r["zenoh"] == "hub")
        design = s_ * (s_ - 1) // 2 if r["zenoh"] in ("peer mesh", "hub") else s_
        rrows.append(
            [
                str(r["vessels"]),
                r["zenoh"],
                str(s_),
                str(design),
                f"{r['tcp_links_max']} ({r['tcp_process_pairs_max']})",
                _f(r["rtf_stepping"]),
                _f(_role(r, "router")),
            ]
        )
    lines += _table(
        ["n", "Zenoh", "sessions", "links by design", "TCP connections measured (process pairs)", "RTF stepping", "router CPU µs / tick"],
        rrows,
    )
    hub_cmp = []
    for n in sorted({r["vessels"] for r in lock if r["zenoh"] == "hub"}):
        a, b = _pick(lock, n), _pick(lock, n, "hub")
        if a and b and a["rtf_stepping"] and b["rtf_stepping"]:
            hub_cmp.append(
                f"n = {n}: {_f(b['rtf_stepping'])}× against {_f(a['rtf_stepping'])}× (hub ÷ mesh "
                f"{_f(b['rtf_stepping'] / a['rtf_stepping'])}; agent {_f(_role(b, 'agent'))} against "
                f"{_f(_role(a, 'agent'))} µs of CPU per tick)"
            )
    cmp_ = []
    for n in sorted({r["vessels"] for r in lock if r["zenoh"] == "router"}):
        a, b = _pick(lock, n), _pick(lock, n, "router")
        if a and b and a["rtf_stepping"] and b["rtf_stepping"]:
            cmp_.append(
                f"n = {n}: router {_f(b['rtf_stepping'])}× against peer mesh {_f(a['rtf_stepping'])}× "
                f"(router ÷ peer {_f(b['rtf_stepping'] / a['rtf_stepping'])})"
            )
    lines += [
        "",
        "The default peer mesh connects every Zenoh session (n agents and the supervisor) to every other one by gossip: "
        "(n + 1)·n/2 links, which the TCP connections counted between the fleet's processes (sampled from /proc every "
        f"{st['link_sample_period_s']:g} s) confirm; `--zenoh-router` makes every session a client of one router: n + 1 links. "
        + ("Measured: " + "; ".join(cmp_) + ". " if cmp_ else "")
        + "The trade-off: through the router every state takes one more hop (agent → router → agent) and the router "
        "process must forward all of them, it is a single point of failure for the whole fleet, and it is one more "
        "process on the same cores; the mesh costs O(n²) links (connections, keep-alives, per-link buffers) but no extra "
        "hop. State messages per tick are n(n − 1) deliveries either way, because every agent needs every vessel's "
        "state for the global centroid and σ: the router changes how they travel, not how many there are.",
        "",
        "The state hub (`up --state-exchange hub`, services/hub.py) changes how many: each agent's state goes to the "
        "hub alone, and the hub publishes one STATES batch per tick with every vessel's state, so the fleet handles 2n "
        "deliveries per tick instead of n(n − 1), and an agent one instead of n − 1. The batch carries the same float64 "
        "values, so a lockstep run gives the same trajectory bit for bit (tests/test_sitl_fleet.py). "
        + ("Measured, lockstep RTF stepping with the hub against the peer mesh: " + "; ".join(hub_cmp) + ". " if hub_cmp else "")
        + "The trade-off against pure peer-to-peer: one more process and one more hop per tick (agent → hub → agents), "
        "and the hub's own cost grows with n (it receives n states a tick); it is a single point of failure by design "
        "removable: when its liveliness token goes, every agent falls back to the peer mesh by itself and takes the "
        "states it missed from the other agents' status queryables (kill -9 of the hub mid-run: the run completes, "
        "bit-identical, in the same test). What it does not change: each batch still carries all n states (n² bytes "
        "a tick in all), which is cheap next to a delivery; an aggregate of the centroid and σ plus the neighbours "
        "within R_r would carry O(1) per agent, at the price of the law's inputs no longer being the raw states.",
        "",
    ]

    # (d) real time
    lines += [
        "### Real time: control-period jitter",
        "",
        f"`fleet-gcs up --realtime --duration {st['realtime_duration_s']:g}`: each agent's jitter is |interval between its "
        "successive commands − the control period|; p50 is the median of the agents' p50, p99 and max the worst agent's, "
        "missed deadlines (a gap of ≥ 1.5 periods) summed over agents (summary.json `period_jitter_ms`). CPU per control "
        "period and cores busy sampled from /proc over the stepping as above. Lost: vessels whose agent did not reach the "
        "last tick (summary.json `lost_vessels`; `up` then exits 3). SCHED_FIFO: `up --rt-priority 10`, every plant at "
        "priority 11, every agent and the hub at 10, the supervisor normal.",
        "",
    ]
    lines += _table(
        [
            "n",
            "state exchange, scheduling",
            "processes",
            "p50 ms",
            "p99 ms",
            "max ms",
            "missed deadlines",
            "stale states used",
            "agent µs / tick",
            "plant µs / tick",
            "cores busy",
            "lost",
            "pair violations",
            "outcome",
        ],
        [
            [
                str(r["vessels"]),
                _exchange(r),
                str(r["processes"]),
                _f((r["period_jitter_ms"] or {}).get("p50")),
                _f((r["period_jitter_ms"] or {}).get("p99")),
                _f((r["period_jitter_ms"] or {}).get("max")),
                str((r["period_jitter_ms"] or {}).get("missed_deadlines")),
                str(r["stale_states_used"]),
                _f(_role(r, "agent")),
                _f(_role(r, "plant")),
                _f(r["cores_busy"]),
                str(r["lost_vessels"]),
                str(r.get("pair_violations", "–")),
                f"{r['outcome']} ({r['exit_code']})",
            ]
            for r in rt
        ],
    )
    lines += [""]
    for r in rt:
        if r["lost_vessels"]:
            lines += [
                f"With n = {r['vessels']} ({_exchange(r)}), {r['lost_vessels']} vessels were counted lost (exit code {r['exit_code']}) although "
                "no process failed: an agent that cannot keep up takes only its plant's newest state (periods in between "
                "are skipped: the missed deadlines) and falls behind the plant's wall clock; when the plants' "
                f"{st['realtime_duration_s']:g} s end and their ports close, those agents have not reached the last tick. "
                f"The supervisor's telemetry fell behind too: its stepping wall time (first to last telemetry) was "
                f"{_f(r['stepping_wall_s'])} s for a {_f(r['sim_time_s'])} s run.",
                "",
            ]

    # (d2) fan-out
    if fan:
        lines += [
            "### Order fan-out latency",
            "",
            f"A real-time fleet with no fixed end (`up --realtime --duration 0`); one Zenoh session opened as the CLI's "
            f"`send` does (run.json endpoints, fleet.key), {st['fanout_commands']} `sigma` commands one after another "
            "(alternating σ_d and σ_d + 0.5 m², a fresh nonce each), each timed from the query to the supervisor's reply, "
            "which it sends after every vessel has acknowledged; then `fleet-gcs down`. Session opening is not included. "
            "For comparison, on the same session: `obstacle_list` (answered by the supervisor alone) and `status` (the "
            "supervisor queries every vessel, writes nothing), and one append + fsync of an orders line measured alone "
            "(the supervisor persists every order before sending it).",
            "",
        ]
        lines += _table(
            [
                "n",
                "commands",
                "p50 ms",
                "p99 ms",
                "max ms",
                "vessels acknowledged",
                "not ok",
                "supervisor only p50 ms",
                "status p50 ms",
                "fsync ms",
            ],
            [
                [
                    str(f["vessels"]),
                    str(f["commands"]),
                    _f(f["latency_ms"]["p50"]),
                    _f(f["latency_ms"]["p99"]),
                    _f(f["latency_ms"]["max"]),
                    f"{f['acknowledged_min']}–{f['acknowledged_max']} of {f['vessels']}"
                    if f["acknowledged_min"] != f["acknowledged_max"]
                    else f"{f['acknowledged_min']} of {f['vessels']}",
                    str(len(f["failures"])),
                    _f(f["supervisor_only_latency_ms"]["p50"]),
                    _f(f["status_latency_ms"]["p50"]),
                    _f(f["fsync_append_ms"]),
                ]
                for f in fan
            ],
        )
        lines += [""]
        f0 = min(fan, key=lambda f: f["vessels"])
        for f in fan:
            lat_, loc, sta = f["latency_ms"], f["supervisor_only_latency_ms"], f["status_latency_ms"]
            if lat_["p50"] is None or loc["p50"] is None or sta["p50"] is None:
                continue
            fs = (
                f"n = {f['vessels']}: median {_f(lat_['p50'])} ms per order; on the same session the supervisor alone answered "
                f"in {_f(loc['p50'])} ms (`obstacle_list`), asking every vessel without writing anything took {_f(sta['p50'])} ms "
                f"(`status`), and the orders' fsync takes {_f(f['fsync_append_ms'])} ms"
            )
            if loc["p50"] + sta["p50"] < lat_["p50"]:
                fs += (
                    ", so most of an order's time is the orders round itself: every agent decoding, applying and "
                    "acknowledging it in a Zenoh callback while its control loop competes for the same interpreter"
                )
            same = _pick(rt, f["vessels"]) or _pick(lock, f["vessels"])
            rate_f = _rate(same) if same else 50.0
            if f is not f0 and f0["supervisor_only_latency_ms"]["p50"]:
                fs += (
                    f". With {f['vessels']} vessels even a command that involves no vessel takes "
                    f"{_f(loc['p50'] / f0['supervisor_only_latency_ms']['p50'])}× as long as with {f0['vessels']}: the "
                    f"supervisor receives {f['vessels']} × {_f(rate_f)} telemetry samples a second, each decoded by its monitor "
                    "loop, on cores the fleet keeps saturated, so a command waits behind that backlog"
                )
            if f["failures"]:
                fs += (
                    f". {len(f['failures'])} of {f['commands']} orders were not acknowledged by every vessel within the "
                    "supervisor's 3 s acknowledgement window (`ACK_TIMEOUT_S`; the order is still published to all)"
                )
            if f.get("lost_vessels"):
                fs += f"; at `down`, {f['lost_vessels']} vessels had fallen more than 2 s behind and were counted lost"
            if f.get("stopped_early_after_s"):
                fs += f"; the commands were stopped after {f['stopped_early_after_s']:g} s"
            lines += [fs + ".", ""]

    # (e) memory
    if mem:
        lines += [
            "### Memory",
            "",
            "Peak RSS per process (VmHWM, read from /proc every "
            f"{st['sample_period_s']:g} s while the lockstep run went; the supervisor's from /proc/self/status at its end), MiB. "
            "The router is from the `--zenoh-router` run with the same n. The last column is what the processes' own "
            "reports say (`max_rss_kib`): VmHWM from /proc/self/status since commit d172afd, so it should agree with "
            "the sampled peak; before, it was `ru_maxrss`, which Linux carries across exec from the parent's "
            "high-water mark (every child then reported at least the supervisor's RSS at the moment it was spawned).",
            "",
        ]
        mrows = []
        for m_ in mem:
            for role in ("agent", "plant", "supervisor"):
                v = m_["roles"].get(role)
                if v:
                    pk, rp = v["peak_rss_kib"] or {}, v["report_max_rss_kib"] or {}
                    mrows.append(
                        [
                            str(m_["vessels"]),
                            role,
                            str(v["count"]),
                            _mib(pk.get("max")),
                            _mib(pk.get("mean")),
                            _mib(pk.get("sum")),
                            _mib(rp.get("max")),
                        ]
                    )
            rt_ = m_.get("router_in_router_run")
            if rt_:
                pk, rp = rt_["peak_rss_kib"] or {}, rt_["report_max_rss_kib"] or {}
                mrows.append(
                    [
                        str(m_["vessels"]),
                        "router (router run)",
                        str(rt_["count"]),
                        _mib(pk.get("max")),
                        _mib(pk.get("mean")),
                        _mib(pk.get("sum")),
                        _mib(rp.get("max")),
                    ]
                )
            mrows.append(
                [
                    str(m_["vessels"]),
                    "**total (peer mesh)**",
                    str(sum(v["count"] for v in m_["roles"].values())),
                    "",
                    "",
                    f"**{_mib(m_['total_peak_rss_kib'])}**",
                    "",
                ]
            )
        lines += _table(
            [
                "n",
                "role",
                "processes",
                "peak RSS MiB (largest)",
                "peak RSS MiB (mean)",
                "peak RSS MiB (sum)",
                "report max_rss MiB (largest)",
            ],
            mrows,
        )
        lines += [""]

    # Why
    why = []
    for n, target in TARGET_LOCKSTEP:
        r = _pick(lock, n)
        best = max((x["rtf_stepping"] or 0.0 for x in lock if x["vessels"] == n), default=0.0)
        if r is not None and best < target:  # the analysis is of the peer mesh (the default)
            why.append(_why_lockstep(sc, r, target, cores))
    for n, p99, nomiss in TARGET_REALTIME:
        # The analysis is of the configuration that came closest (lowest p99).
        tried = [x for x in rt if x["vessels"] == n and x.get("period_jitter_ms")]
        r = min(tried, key=lambda x: x["period_jitter_ms"]["p99"]) if tried else None
        met = any(
            x.get("period_jitter_ms")
            and x["period_jitter_ms"]["p99"] <= p99
            and not x["lost_vessels"]
            and not (nomiss and x["period_jitter_ms"]["missed_deadlines"])
            for x in rt
            if x["vessels"] == n
        )
        if r is not None and r.get("period_jitter_ms") and not met:
            j = r["period_jitter_ms"]
            if j["p99"] > p99 or (nomiss and j["missed_deadlines"]):
                why.append(_why_realtime(r, p99, cores, _pick(lock, n), _pick(rt, n, r.get("zenoh", "peer mesh"))))
    if why:
        lines += ["### Why the missed targets are missed", ""]
        for w in why:
            lines += [w, ""]
    return lines


# ----------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="more sizes (up to n = 4000) in the control-step benchmark")
    ap.add_argument("--results", default=str(Path(__file__).resolve().parent / "RESULTS.md"), help="Markdown output path")
    ap.add_argument(
        "--scale-budget",
        type=float,
        default=bench_scale.BUDGET_S,
        help="seconds for bench_scale.py; its optional runs are skipped past it (default %(default)g)",
    )
    ap.add_argument(
        "--render-from",
        metavar="JSON",
        default=None,
        help="only write the Markdown, from the JSON a previous run printed (no benchmark is run)",
    )
    args = ap.parse_args(argv)

    out = Path(args.results)
    if args.render_from:
        doc = json.loads(Path(args.render_from).read_text())
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(render_markdown(doc), encoding="utf-8")
        tmp.replace(out)
        print(f"[bench] wrote {out} from {args.render_from}", file=sys.stderr)
        return 0

    t0 = time.perf_counter()
    sizes = bench_control_step.FULL_SIZES if args.full else bench_control_step.SIZES
    print(f"[bench] control step, n = {', '.join(map(str, sizes))} ...", file=sys.stderr, flush=True)
    cs = bench_control_step.run(sizes)
    print("[bench] engine ...", file=sys.stderr, flush=True)
    en = bench_engine.run()
    print("[bench] multi-process lockstep (fleet-gcs up, 12 processes) ...", file=sys.stderr, flush=True)
    ls = bench_lockstep.run()
    print(
        "[bench] scale: fleet-gcs up with 6, 12, 24, 50 vessels (lockstep: mesh, hub, router; real time, fan-out) ...",
        file=sys.stderr,
        flush=True,
    )
    sc = bench_scale.run(args.scale_budget)
    print("[bench] transport floor: up --lockstep --transport-floor against the stack, n = 6, 12, 24, 50 ...", file=sys.stderr, flush=True)
    fl = bench_floor.run()
    print("[bench] contacts in the control step ...", file=sys.stderr, flush=True)
    ct = bench_contacts.run()
    print("[bench] scoring a run: orders 1-1000, a polygon of 10-1999 vertices ...", file=sys.stderr, flush=True)
    scoring = bench_scoring.run()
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
        "scale": sc,
        "floor": fl,
        "contacts": ct,
        "scoring": scoring,
    }
    json.dump(doc, sys.stdout, indent=2)
    print()

    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(render_markdown(doc), encoding="utf-8")
    tmp.replace(out)
    print(f"[bench] wrote {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
