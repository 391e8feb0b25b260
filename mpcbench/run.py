"""Run every (scenario, controller) of a study; a run that raises is recorded, not fatal."""

from __future__ import annotations

import sys
import traceback
from dataclasses import dataclass

from mpcbench.metrics import run_metrics
from mpcbench.simulate import Trajectory, simulate
from mpcbench.study import ControllerSpec, Study


@dataclass
class RunResult:
    scenario: str
    controller: ControllerSpec
    row: dict[str, object]
    trajectory: Trajectory | None
    parameters: dict[str, object]
    error: str = ""


def run_study(study: Study, log: bool = True) -> list[RunResult]:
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
            results.append(_run_one(study, scenario.name, spec))
            if log:
                print(f" {results[-1].row['status']}", file=sys.stderr)
    return results


def _run_one(study: Study, scenario_name: str, spec: ControllerSpec) -> RunResult:
    scenario = next(s for s in study.scenarios if s.name == scenario_name)
    try:
        controller = spec.build(study.plant)
        trajectory = simulate(study.plant, scenario, controller)
        row = run_metrics(trajectory)
        return RunResult(scenario.name, spec, row, trajectory, controller.parameters())
    except Exception as exc:  # a failing run is recorded and the study goes on
        message = f"{type(exc).__name__}: {exc}"
        print(f"\n    run failed: {message}\n{traceback.format_exc(limit=3)}", file=sys.stderr)
        row = {
            "plant": study.plant.name,
            "scenario": scenario.name,
            "controller": spec.name,
            "solver": spec.solver or "closed-form",
            "status": "error",
            "steps": 0,
            "steps_requested": scenario.steps,
        }
        return RunResult(scenario.name, spec, row, None, dict(spec.settings), error=message)
