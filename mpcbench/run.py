"""Run every (scenario, controller) of a study; a run that raises is recorded, not fatal."""

from __future__ import annotations

import sys
import traceback
from dataclasses import dataclass

import numpy as np

from mpcbench.activity import avoidable_violation_steps
from mpcbench.metrics import repeat_timing, run_metrics
from mpcbench.simulate import Trajectory, simulate, timing_floor_ns
from mpcbench.study import ControllerSpec, Study, Timing


@dataclass
class RunResult:
    scenario: str
    controller: ControllerSpec
    row: dict[str, object]
    trajectory: Trajectory | None
    parameters: dict[str, object]
    error: str = ""


def run_study(study: Study, log: bool = True, timing: Timing | None = None) -> list[RunResult]:
    """Every (scenario, controller) of the study, timed as `timing` (default: the study's)."""
    timing = timing or study.timing
    results = []
    for scenario in study.scenarios:
        for spec in study.controllers:
            if log:
                label = f"{spec.name} / {spec.solver}" if spec.solver else spec.name
                print(
                    f"  {study.name}: {scenario.name} / {label} ...",
                    end="",
                    flush=True,
                    file=sys.stderr,
                )
            results.append(_run_one(study, scenario.name, spec, timing))
            if log:
                print(f" {results[-1].row['status']}", file=sys.stderr)
    return results


def _run_one(study: Study, scenario_name: str, spec: ControllerSpec, timing: Timing) -> RunResult:
    """Record the run `timing.repeat` times, each with a fresh controller; the first
    trajectory is kept, timing pools all, and the row says whether the repeats applied
    the same inputs (repeat_u_max_diff). After the runs: the harness floor measured just
    before them (floor_us_median: an empty controller timed the same way) and the
    avoidable output violations (mpcbench.activity.avoidable_violation_steps)."""
    scenario = next(s for s in study.scenarios if s.name == scenario_name)
    try:
        runs = []
        floor = timing_floor_ns(study.plant, scenario)
        for _ in range(timing.repeat):
            controller = spec.build(study.plant)
            runs.append(simulate(study.plant, scenario, controller, None, timing.warmup_steps))
        trajectory = runs[0]
        row = _with_type(run_metrics(trajectory) | repeat_timing(runs), spec.type)
        row["repeat_u_max_diff"] = max(_input_difference(trajectory, t) for t in runs)
        row["floor_us_median"] = floor["median_ns"] / 1e3
        row["avoidable_viol_steps_y"] = avoidable_violation_steps(trajectory, controller.N)
        return RunResult(scenario.name, spec, row, trajectory, controller.parameters())
    except Exception as exc:  # a failing run is recorded and the study goes on
        message = f"{type(exc).__name__}: {exc}"
        print(f"\n    run failed: {message}\n{traceback.format_exc(limit=3)}", file=sys.stderr)
        row = {
            "plant": study.plant.name,
            "scenario": scenario.name,
            "controller": spec.name,
            "controller_type": spec.type,
            "solver": spec.solver or "closed-form",
            "status": "error",
            "steps": 0,
            "steps_requested": scenario.steps,
        }
        return RunResult(scenario.name, spec, row, None, dict(spec.settings), error=message)


def _input_difference(first: Trajectory, other: Trajectory) -> float:
    if first.u.shape != other.u.shape:
        return float("inf")
    return float(np.nanmax(np.abs(first.u - other.u), initial=0.0))


def _with_type(row: dict[str, object], controller_type: str) -> dict[str, object]:
    """The row with `controller_type` (the study file's `type`) right after `controller`."""
    out: dict[str, object] = {}
    for key, value in row.items():
        out[key] = value
        if key == "controller":
            out["controller_type"] = controller_type
    return out
