"""A study's tables, figures and manifest (the results contract of docs/results.md),
written all or nothing (mpcbench.output.atomic)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from mpcbench import solvers
from mpcbench.formatting import fmt, status_cell, strict_json
from mpcbench.output.atomic import write_atomically
from mpcbench.output.figures import trajectory_figure
from mpcbench.output.readings_report import readings_table
from mpcbench.paper import PAPER_CASES, PaperCase
from mpcbench.provenance import environment
from mpcbench.run import RunResult
from mpcbench.simulate import Trajectory
from mpcbench.studyfile import Study, Suite
from mpcbench.verdict import plant_verdict


def trajectory_frame(traj: Trajectory) -> pd.DataFrame:
    """One row per step: k, t, w<i>, y<i>, u<i>, x<i>, bounds, sn, step_us, status, q<i>, r<i>
    (relaxed law), and for constrained MPC iterations, primal_residual, dual_residual,
    complementarity, objective, update_us, solve_us (NaN where no solve was made)."""
    columns: dict[str, object] = {"k": np.arange(len(traj.t)), "t": traj.t}
    for prefix, data in (
        ("w", traj.w),
        ("y", traj.y),
        ("u", traj.u),
        ("x", traj.x),
        ("ymin", traj.ymin),
        ("ymax", traj.ymax),
        ("umin", traj.umin),
        ("umax", traj.umax),
    ):
        for i in range(data.shape[1]):
            columns[f"{prefix}{i + 1}"] = data[:, i]
    columns["sn"] = traj.sn
    columns["step_us"] = traj.step_ns / 1e3
    columns["verify_us"] = traj.verify_ns / 1e3
    columns["status"] = traj.status
    for prefix, data in (("q", traj.q), ("r", traj.r)):
        if data is not None:
            for i in range(data.shape[1]):
                columns[f"{prefix}{i + 1}"] = data[:, i]
    for key, values in traj.extras.items():  # QP solver diagnostics, per step
        columns[key] = values
    return pd.DataFrame(columns)


def write_results(study: Study, results: list[RunResult], out_dir: Path) -> Path:
    """Write one study's results to out_dir, all or nothing."""
    return write_suite_results(None, [(study, results)], out_dir)


def write_suite_results(
    suite: Suite | None, parts: list[tuple[Study, list[RunResult]]], out_dir: Path
) -> Path:
    """Write one or more studies' results into one folder (a suite such as bench_paper:
    metrics.csv has all rows, summary.md one section per study)."""
    return write_atomically(out_dir, lambda staging: _write_all(suite, parts, staging))


def _write_all(
    suite: Suite | None, parts: list[tuple[Study, list[RunResult]]], staging: Path
) -> None:
    (staging / "trajectories").mkdir()
    all_results = [r for _, results in parts for r in results]
    metrics_frame(all_results).to_csv(staging / "metrics.csv", index=False)
    for result in all_results:
        if result.trajectory is not None:
            t = result.trajectory
            name = f"{t.plant.name}__{result.scenario}__{result.controller.name}__{t.solver}.csv"
            # 10 significant digits: far below any tolerance compared, half the size.
            trajectory_frame(t).to_csv(
                staging / "trajectories" / name, index=False, float_format="%.10g"
            )
    figure_failures = _figures(all_results, staging / "figures")
    summaries = [summary_markdown(study, metrics_frame(results)) for study, results in parts]
    manifests = [manifest(study, results) for study, results in parts]
    if figure_failures:
        summaries[-1] += "\n**Figures that could not be drawn** (everything else is written):\n\n"
        summaries[-1] += "".join(f"- `{name}`: {error}\n" for name, error in figure_failures)
        for record in manifests:
            record["figure_failures"] = [list(f) for f in figure_failures]
    if suite is None:
        summary, record = summaries[0], manifests[0]
    else:
        summary = "\n".join(
            [f"# Suite `{suite.name}`", "", suite.description, ""]
            + ["#" + section for section in summaries]
        )
        record = {
            "suite": suite.name,
            "suite_file": str(suite.source),
            "suite_sha256": suite.sha256,
            "studies": manifests,
        }
    (staging / "summary.md").write_text(summary)
    text = json.dumps(strict_json(record), indent=2, allow_nan=False)
    (staging / "manifest.json").write_text(text + "\n")


def metrics_frame(results: list[RunResult]) -> pd.DataFrame:
    frame = pd.DataFrame([r.row for r in results])
    return frame.sort_values(
        ["plant", "scenario", "controller", "solver"], kind="stable"
    ).reset_index(drop=True)


def _figures(results: list[RunResult], folder: Path) -> list[tuple[str, str]]:
    """Draw the figures; one that cannot be drawn is recorded as (file name, error) and
    the others, and every table, are still written."""
    failures: list[tuple[str, str]] = []
    folder.mkdir()
    drawn: set[tuple[str, str, str]] = set()
    for result in results:
        if result.trajectory is not None:
            t = result.trajectory
            # Backends of one constrained controller agree (tests/test_constrained.py):
            # one figure per controller keeps results/ small; every trajectory CSV stays.
            key = (t.plant.name, result.scenario, result.controller.name)
            if result.controller.solver is not None and key in drawn:
                continue
            drawn.add(key)
            name = f"{t.plant.name}__{result.scenario}__{result.controller.name}__{t.solver}.png"
            try:
                trajectory_figure(t, folder / name)
            except Exception as exc:  # a figure is not worth the study's tables
                failures.append((name, f"{type(exc).__name__}: {exc}".splitlines()[0]))
                (folder / name).unlink(missing_ok=True)
    return failures


def summary_markdown(study: Study, metrics: pd.DataFrame) -> str:
    plant = study.plant
    paper = PAPER_CASES.get(study.paper) if study.paper else None
    lines = [f"# Study `{study.name}`", "", study.description, ""]
    lines += [
        f"Plant `{plant.name}` ({plant.description}), Ts = {plant.Ts} s. "
        "Tracking metrics are over all reference steps of a scenario (max over steps); "
        "settling is the 2 % band; S_N is computed outside the timed controller call.",
        "",
    ]
    verdict = plant_verdict(metrics, plant.nr)
    if verdict:
        lines += [f"## Verdict: {plant.name}", ""] + verdict
    if study.warnings:
        lines += ["**Warnings at load time:**", ""] + [f"- {w}" for w in study.warnings] + [""]
    for scenario, rows in metrics.groupby("scenario", sort=True):
        if study.summary == "readings" and paper is not None:
            lines += readings_table(str(scenario), rows, plant.nr, plant.nu, paper)
        lines += _tracking_table(str(scenario), rows, plant.nr, paper)
        lines += _timing_table(str(scenario), rows, paper)
    errors = metrics[metrics["status"] == "error"]
    if len(errors):
        lines += ["Runs that raised an error are listed with status `error`; see the run log.", ""]
    return "\n".join(lines).rstrip() + "\n"


def _tracking_table(
    scenario: str, rows: pd.DataFrame, nr: int, paper: PaperCase | None
) -> list[str]:
    header = ["controller", "solver", "status"]
    for i in range(1, nr + 1):
        header += [f"IAE y{i}", f"overshoot y{i} %", f"settling y{i} s"]
    header += [
        "max viol y",
        "max viol u",
        "viol steps y/u",
        "avoidable viol steps y",
        "plan breaks y/u",
        "active y/u",
        "S_N min",
        "S_N max",
        "ill-cond. steps",
        "failed / inaccurate / law-failed steps",
    ]
    lines = [
        f"### Tracking, constraints and stability: scenario `{scenario}`",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for _, row in rows.iterrows():
        cells = [row["controller"], row["solver"], status_cell(row)]
        incomplete = _incomplete_mark(row)
        for i in range(1, nr + 1):
            cells += [
                fmt(row.get(f"iae_y{i}")) + incomplete,
                fmt(row.get(f"overshoot_pct_y{i}")) + incomplete,
                fmt(row.get(f"settling_s_y{i}")) + incomplete,
            ]
        cells += [
            fmt(row.get("max_viol_y")),
            fmt(row.get("max_viol_u")),
            f"{fmt(row.get('viol_steps_y'))}/{fmt(row.get('viol_steps_u'))}",
            fmt(row.get("avoidable_viol_steps_y")),
            _pair(row, "plan_breaks_y_steps", "plan_breaks_u_steps"),
            _pair(row, "active_y_steps", "active_u_steps"),
            fmt(row.get("sn_min")),
            fmt(row.get("sn_max")),
            fmt(row.get("ill_conditioned_steps")),
            "/".join(
                fmt(row.get(k)) for k in ("failed_steps", "inaccurate_steps", "law_failed_steps")
            ),
        ]
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    if paper is not None:
        cells = ["**paper** (reported)", "MATLAB", "-"]
        for i in range(nr):
            cells += ["-", paper.overshoot_pct[i], fmt(paper.settling_s[i])]
        cells += ["-"] * 6 + [fmt(paper.sn_range[0]), fmt(paper.sn_range[1]), "-", "-"]
        lines.append("| " + " | ".join(cells) + " |")
        lines += [
            "",
            f"Paper row: {paper.title}; its scenario is not published exactly, so tracking "
            "figures compare shapes, not the same signals. S_N range read off the paper's figure.",
        ]
    lines += [
        "",
        "Violation steps count steps beyond 1e-6 x (1 + |bound|). 'avoidable': the applied "
        "input led to an output violation at the next step although the hard-constrained "
        "problem of that step was feasible. 'plan breaks': steps where the unconstrained plan "
        "of the controller's own cost would break an output/input bound over its horizon. "
        "'active': steps where constrained MPC's answer has an active output/input "
        "constraint (from its duals). Marked *incomplete* cells come from a run that "
        "stopped early (steps done / requested) and enter no ratio or verdict.",
    ]
    return lines + [""]


def _incomplete_mark(row: pd.Series) -> str:
    complete = row.get("complete")
    if complete is None or pd.isna(complete) or bool(complete):
        return ""
    return f" *incomplete {fmt(row.get('steps'))}/{fmt(row.get('steps_requested'))}*"


def _pair(row: pd.Series, first: str, second: str) -> str:
    return f"{fmt(row.get(first))}/{fmt(row.get(second))}"


def _spread_cell(row: pd.Series) -> str:
    repeats = row.get("repeats")
    if repeats is None or not isinstance(repeats, int | float) or math.isnan(repeats):
        return "-"
    low, high = fmt(row.get("step_us_median_min")), fmt(row.get("step_us_median_max"))
    return f"{low}-{high} ({int(repeats)} runs)"


TIMING_COLUMNS = (
    ("steps", "steps"),
    ("total s", "total_s"),
    ("computing u s", "compute_s"),
    ("share %", "compute_pct"),
    ("window median us", "step_us_median"),
    ("window p95 us", "step_us_p95"),
    ("window p99 us", "step_us_p99"),
    ("window max us", "step_us_max"),
    ("solve median us", "solve_us_median"),
    ("update median us", "update_us_median"),
    ("rest of window median us", "wrapper_us_median"),
    ("verify median us", "verify_us_median"),
    ("iterations max", "iterations_max"),
)


USER_PATHS = {"cvxpy-mpc": "the cvxpy user's path"}
"""Controller types whose rows the timing table labels (what a user of that tool writes)."""


def _controller_cell(row: pd.Series) -> str:
    label = USER_PATHS.get(str(row.get("controller_type", "")))
    return f"{row['controller']} ({label})" if label else str(row["controller"])


def _timing_table(scenario: str, rows: pd.DataFrame, paper: PaperCase | None) -> list[str]:
    header = ["controller", "solver", *(label for label, _ in TIMING_COLUMNS)]
    header.insert(10, "medians over repeats us")
    lines = [
        f"### Execution time (as the paper's Tables 2/3): scenario `{scenario}`",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for _, row in rows.iterrows():
        cells = [_controller_cell(row), row["solver"]]
        cells += [fmt(row.get(key)) for _, key in TIMING_COLUMNS]
        cells.insert(10, _spread_cell(row))
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    if paper is not None:
        for timing in paper.timings:
            cells = [
                f"**paper** {timing.controller}",
                "MATLAB 2019 (quadprog)" if "[" in timing.controller else "MATLAB 2019",
                str(timing.steps),
                fmt(timing.total_s),
                fmt(timing.compute_s),
                fmt(timing.compute_pct),
                fmt(timing.compute_s / timing.steps * 1e6),
            ]
            cells += ["-"] * (len(header) - len(cells))
            lines.append("| " + " | ".join(cells) + " |")
    floor = rows["floor_us_median"] if "floor_us_median" in rows else pd.Series(dtype=float)
    floor_text = (
        f"{fmt(float(floor.min()))}-{fmt(float(floor.max()))} us (median of 2000 calls, "
        "measured before each run)"
        if floor.notna().any()
        else "not measured"
    )
    lines += [
        "",
        f"Harness floor (an empty controller call, timed as every law is): {floor_text}.",
        "",
        "The timed window is the same for every law (docs/timing.md): from the measured "
        "state, reference and bounds to the applied input, including the law's own history "
        "update. 'solve' is the solver's own call inside it (a QP backend's solve; the "
        "closed form's linear algebra; the compiled path's C call), 'update' a QP backend's "
        "data update, 'rest of window' the window minus both (QP data, weights, input "
        "extraction). 'verify' is the benchmark's work after the clock, for every law: data "
        "and residual checks, fallback, constraint-activity checks, S_N, logging. Our total "
        "is the closed-loop wall time, verify included; the paper's total is its MATLAB "
        "script's. Paper rows are MATLAB 2019 figures, not runs of ours; their per-step "
        "median column is computing u / steps. Warm-up steps run untimed before each "
        "recorded run. S_N of constrained MPC is that of its unconstrained gain (Wang: on "
        "the augmented model).",
    ]
    return lines + [""]


def manifest(study: Study, results: list[RunResult]) -> dict[str, object]:
    plant = study.plant

    def matrix(m: np.ndarray | None) -> list[list[float]] | None:
        return None if m is None else np.asarray(m).tolist()

    return {
        "study": study.name,
        "study_file": str(study.source) if study.source else None,
        "study_sha256": study.sha256,
        **environment(),
        "qp_backends": {"installed": solvers.installed(), "missing": solvers.missing()},
        "timing": {
            "clock": "time.perf_counter_ns around the controller's compute (docs/timing.md)",
            "timed_window": "from the measured state, reference and bounds to the applied "
            "input, with the law's history update; checks, fallback, activity, S_N and "
            "logging after the clock (verify_us)",
            "harness_floor_us": _floor(results),
            "gc": "disabled in the loop",
            "warmup_steps": study.timing.warmup_steps,
            "warmup": "untimed closed-loop steps, then the controller is reset",
            "repeat": study.timing.repeat,
            "statistics": "per-step median/p95/p99/max pooled over the repeats; "
            "compute_s and total_s the median over the repeats",
            "S_N": "eigenvalues computed outside the timed call",
            "warm_start": "per run in runs[].parameters.solver",
        },
        "plant": {
            "name": plant.name,
            "Ts": plant.Ts,
            "A": matrix(plant.A),
            "B": matrix(plant.B),
            "C": matrix(plant.C),
            "Ac": matrix(plant.Ac),
            "Bc": matrix(plant.Bc),
            "Cc": matrix(plant.Cc),
            "parameters": plant.parameters,
            "states": list(plant.state_names),
            "inputs": list(plant.input_names),
            "outputs": list(plant.output_names),
        },
        "warnings": list(study.warnings),
        "runs": [
            {
                "scenario": r.scenario,
                "controller": r.controller.name,
                "solver": r.row.get("solver"),
                "parameters": r.parameters,
                "status": r.row.get("status"),
                "floor_us_median": r.row.get("floor_us_median"),
                "error": r.error or None,
                "message": r.trajectory.message if r.trajectory else None,
                "recorded_utc": r.recorded_utc,
                "from_run_store": r.from_store,
            }
            for r in results
        ],
    }


def _floor(results: list[RunResult]) -> dict[str, float]:
    """Range over the runs of the empty-controller call's median (measured before each)."""
    values = [float(r.row["floor_us_median"]) for r in results if "floor_us_median" in r.row]
    if not values:
        return {"min": math.nan, "max": math.nan}
    return {"min": min(values), "max": max(values), "calls_per_run": 2000}


CONSOLE_COLUMNS = (
    "plant",
    "scenario",
    "controller",
    "solver",
    "status",
    "iae_y1",
    "iae_y2",
    "max_viol_y",
    "max_viol_u",
    "step_us_median",
)


def console_table(frame: pd.DataFrame) -> str:
    """The few columns `run-study` prints when a study is done."""
    return frame[[c for c in CONSOLE_COLUMNS if c in frame]].to_string(index=False)
