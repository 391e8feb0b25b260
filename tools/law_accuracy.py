"""Replay every recorded step of the relaxed law against a high-precision reference.

    python tools/law_accuracy.py results/paper_jet [--study studies/paper_jet.toml]
                                                   [--stride 1] [--paths dense,riccati]

For each relaxed trajectory of a results folder (those with `log_q<i>` columns, written
with 17 significant digits), each step k rebuilds the law's per-step problem from the
record alone: x(k), the applied inputs before it (u0 of the scenario before k = 0), the
reference over the horizon from the study's scenario, and the recorded log-weights. It
then solves eq. 14 with tests/reference.py (mpmath, the normal equations at 60 digits
beyond the weights' spread) and recomputes the log-weights of eqs. 18-21 at 50 digits
from the recorded history. Printed per run: the steps checked, the `law-failed` steps
(no law answer to check), the worst error of the applied input against the reference's
(clipped when the reading saturates), relative to 1 + |u|, and the worst log-weight
error. A `double` run's errors are double precision's, not the law's. With `--paths`
the records come from closed loops run here on those numeric paths (a results folder
holds the trajectories of the paths its study ran).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from mpcbench.formulations.relaxed import reading_from_spec
from mpcbench.output.report import trajectory_frame
from mpcbench.simulate import simulate
from mpcbench.studyfile import load_study

ROOT = Path(__file__).resolve().parent.parent


def _reference_module():
    """tests/reference.py, which shares no code with mpcbench."""
    spec = importlib.util.spec_from_file_location("reference", ROOT / "tests" / "reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@dataclass
class Worst:
    checked: int = 0
    law_failed: int = 0
    u_error: float = 0.0
    u_step: int = -1
    weight_error: float = 0.0


def _study_path(results: Path, given: str | None) -> Path:
    if given:
        return Path(given)
    manifest = json.loads((results / "manifest.json").read_text())
    recorded = Path(manifest.get("study_file", ""))
    return recorded if recorded.is_file() else ROOT / "studies" / f"{manifest['study']}.toml"


def _columns(frame: pd.DataFrame, prefix: str) -> np.ndarray:
    names = [c for c in frame.columns if c[len(prefix) :].isdigit() and c.startswith(prefix)]
    return frame[sorted(names, key=lambda c: int(c[len(prefix) :]))].to_numpy(dtype=float)


def replay(frame: pd.DataFrame, study, spec, scenario, reference, stride: int) -> Worst:
    """The worst errors of one recorded run against the reference."""
    plant = study.plant
    settings = spec.settings
    reading = reading_from_spec(settings.get("reading", "paper-literal"))
    N, alpha = int(settings["N"]), float(settings["alpha"])
    x, u = _columns(frame, "x"), _columns(frame, "u")
    log_q, log_r = _columns(frame, "log_q"), _columns(frame, "log_r")
    bounds = [_columns(frame, name) for name in ("ymin", "ymax", "umin", "umax")]
    worst = Worst()
    for k in range(0, len(frame), stride):
        if frame["status"].iloc[k] == "law-failed" or not np.isfinite(u[k]).all():
            worst.law_failed += frame["status"].iloc[k] == "law-failed"
            continue
        applied = [scenario.u0 if j < 0 else u[j] for j in (k - 1, k - 2, k - 3)]
        y_prev = plant.C @ (scenario.x0 if k == 0 else x[k - 1])
        w_tilde = scenario.preview(k, N, reading.preview)
        step_bounds = [b[k] for b in bounds]
        expected_q, expected_r = reference.relaxed_log_weights(
            plant.C @ x[k], y_prev, *applied, w_tilde[0], *step_bounds, alpha, reading.as_dict()
        )
        for got, want in ((log_q[k], expected_q), (log_r[k], expected_r)):
            finite = np.isfinite(want)
            error = np.abs(got[finite] - np.asarray(want)[finite]) / (1 + np.abs(want)[finite])
            worst.weight_error = max(worst.weight_error, float(error.max(initial=0.0)))
        u_ref = np.asarray(
            reference_plan(reference, plant, N, x[k], applied[0], w_tilde, log_q[k], log_r[k])
        )
        if reading.saturate_input:
            u_ref = np.clip(u_ref, step_bounds[2], step_bounds[3])
        error = float(np.max(np.abs(u[k] - u_ref)) / (1 + np.max(np.abs(u_ref))))
        worst.checked += 1
        if error > worst.u_error:
            worst.u_error, worst.u_step = error, k
    return worst


_SOLVERS: dict[tuple[int, int], object] = {}


def reference_plan(reference, plant, N, x, u_prev, w_tilde, log_q, log_r) -> list[float]:
    key = (id(plant), N)
    if key not in _SOLVERS:
        _SOLVERS[key] = reference.RelaxedStepReference(plant.A, plant.B, plant.C, N)
    return _SOLVERS[key].plan(x, u_prev, w_tilde, log_q, log_r)[: plant.nu]


def _recorded(results: Path, study) -> list[tuple[str, str, str, pd.DataFrame]]:
    """(scenario, controller, path, frame) of every relaxed trajectory in a results folder."""
    folder = results / "trajectories"
    runs = []
    for path in sorted(folder.glob("*.csv")) if folder.is_dir() else []:
        _, scenario, controller, solver = path.stem.split("__")
        frame = pd.read_csv(path)
        if "log_q1" in frame:
            runs.append((scenario, controller, solver, frame))
    return runs


def _rerun(study, paths: list[str]) -> list[tuple[str, str, str, pd.DataFrame]]:
    """The same records from closed loops run here, each relaxed controller on each path."""
    runs = []
    for spec in (s for s in study.controllers if s.type == "relaxed"):
        for path in paths:
            law = replace(spec, settings={**spec.settings, "path": path})
            for scenario in study.scenarios:
                with np.errstate(all="ignore"):
                    traj = simulate(study.plant, scenario, law.build(study.plant))
                runs.append((scenario.name, spec.name, traj.solver, trajectory_frame(traj)))
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="a study's results folder")
    parser.add_argument("--study", help="its study file (default: from the manifest)")
    parser.add_argument("--stride", type=int, default=1, help="check every n-th step")
    parser.add_argument(
        "--paths",
        help="instead of the recorded trajectories, run each relaxed controller here on "
        "these numeric paths (comma-separated: dense,riccati,compiled) and check those",
    )
    args = parser.parse_args(argv)
    study = load_study(_study_path(args.results, args.study))
    reference = _reference_module()
    runs = _rerun(study, args.paths.split(",")) if args.paths else _recorded(args.results, study)
    if not runs:
        print(
            f"law_accuracy: no relaxed trajectory with log-weights in {args.results}",
            file=sys.stderr,
        )
        return 1
    print(
        f"{'scenario':<16} {'controller':<16} {'path':<22} {'arithmetic':<10} "
        f"{'checked':>7} {'law-failed':>10} {'worst u error':>13} {'at k':>5} {'log-w error':>11}"
    )
    for scenario_name, controller, solver, frame in runs:
        spec = next(s for s in study.controllers if s.name == controller and s.type == "relaxed")
        scenario = next(s for s in study.scenarios if s.name == scenario_name)
        arithmetic = reading_from_spec(spec.settings.get("reading", "paper-literal")).arithmetic
        worst = replay(frame, study, spec, scenario, reference, args.stride)
        print(
            f"{scenario_name:<16} {controller:<16} {solver:<22} {arithmetic:<10} "
            f"{worst.checked:>7} {worst.law_failed:>10} {worst.u_error:>13.2e} "
            f"{worst.u_step:>5} {worst.weight_error:>11.1e}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
