"""Timing protocol (docs/timing.md): warm-up steps, --repeat K, pooled statistics.

These tests check the bookkeeping, not speeds: no timed assertion is made.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpcbench import solvers
from mpcbench.cli import main
from mpcbench.controllers.constrained import ConstrainedMPC
from mpcbench.controllers.relaxed import RelaxedMPC
from mpcbench.formulations.alamir import AlamirSettings, alamir_condensed
from mpcbench.formulations.relaxed import reading_from_spec
from mpcbench.plants import get_plant
from mpcbench.scenario import Scenario
from mpcbench.simulate import simulate

pytestmark = pytest.mark.slow  # whole closed loops or studies: `-m "not slow"` skips them

STUDY = """
name = "timed"
plant = "tape_transport"

[[controllers]]
type = "relaxed"
N = 5
alpha = 3.7
reading = "bounded"

[[controllers]]
type = "alamir"
N = 5
q = [10.0, 100.0]
r = [1.0, 1.0]
solvers = ["quadprog", "osqp"]

[[scenarios]]
name = "s"
duration_s = 1.5
reference = [{ t = 0.0, w = [0.0, 0.0] }, { t = 0.2, w = [1.0, 0.05] }]
bounds = [
    { t = 0.0, ymin = [-1.0, -0.2], ymax = [4.0, 0.4], umin = [-1.0, -0.1], umax = [2.0, 0.6] },
]
"""


def _scenario() -> Scenario:
    plant = get_plant("tape_transport")
    bounds = {"ymin": [-1.0, -0.2], "ymax": [4.0, 0.4], "umin": [-1.0, -0.1], "umax": [2.0, 0.6]}
    return Scenario.from_changes(
        "s", plant, 1.5, [(0.0, [0.0, 0.0]), (0.2, [1.0, 0.05])], [(0.0, bounds)]
    )


@pytest.mark.parametrize("kind", ["relaxed", "osqp", "proxsuite", "hildreth"])
def test_warm_up_does_not_change_the_recorded_run(kind: str) -> None:
    # reset() must restore every piece of state (input history, warm-start data), or the
    # recorded run after the untimed warm-up would differ from a cold one.
    plant = get_plant("tape_transport")
    if kind != "relaxed" and kind not in solvers.installed():
        pytest.skip(f"{kind} is not installed")

    def controller() -> RelaxedMPC | ConstrainedMPC:
        if kind == "relaxed":
            return RelaxedMPC(plant, 5, 3.7, reading_from_spec("bounded"))
        formulation = alamir_condensed(plant, AlamirSettings.checked(plant, 5, [10, 100], [1, 1]))
        return ConstrainedMPC(plant, formulation, solvers.make_backend(kind))

    cold = simulate(plant, _scenario(), controller())
    warm = simulate(plant, _scenario(), controller(), warmup_steps=4)
    assert warm.warmup_steps == 4 and warm.steps == cold.steps
    # ADMM / proximal solvers start from another iterate after the warm-up, so they agree
    # to their tolerance only; the closed form and the dual method repeat exactly.
    tol = 1e-7 if kind in ("osqp", "proxsuite") else 1e-12
    assert np.max(np.abs(warm.u - cold.u)) <= tol


@pytest.fixture(scope="module")
def repeated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("timed")
    (tmp / "study.toml").write_text(STUDY)
    args = [str(tmp / "study.toml"), "--results-dir", str(tmp / "res"), "--quiet"]
    assert main([*args, "--repeat", "3", "--warmup", "2"]) == 0
    return tmp / "res" / "timed"


def test_repeat_pools_the_runs_and_reports_the_spread(repeated: Path) -> None:
    metrics = pd.read_csv(repeated / "metrics.csv")
    assert set(metrics["repeats"]) == {3}
    assert (metrics["step_us_median_min"] <= metrics["step_us_median"]).all()
    assert (metrics["step_us_median"] <= metrics["step_us_median_max"]).all()
    assert (metrics["step_us_p95"] <= metrics["step_us_p99"]).all()
    assert (metrics["step_us_p99"] <= metrics["step_us_max"]).all()
    # The closed loop is deterministic: every repeat applied the same inputs.
    assert (metrics["repeat_u_max_diff"] <= 1e-9).all()
    constrained = metrics[metrics["solver"] != "closed-form"]
    assert constrained["wrapper_us_median"].notna().all()
    manifest = json.loads((repeated / "manifest.json").read_text())
    assert manifest["timing"]["repeat"] == 3 and manifest["timing"]["warmup_steps"] == 2
    # The harness floor (an empty controller call) is in the manifest and under the table.
    floor = manifest["timing"]["harness_floor_us"]
    assert 0 < floor["min"] <= floor["max"] < 50
    summary = (repeated / "summary.md").read_text()
    assert "(3 runs)" in summary and "window p99 µs" in summary
    assert "Harness floor (an empty controller call" in summary


@pytest.mark.parametrize("flag", ["--repeat", "--warmup"])
def test_bad_timing_options_are_refused(
    tmp_path: Path, flag: str, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "study.toml").write_text(STUDY)
    args = [str(tmp_path / "study.toml"), "--results-dir", str(tmp_path), "--quiet"]
    assert main([*args, flag, "-1"]) == 2
    assert flag in capsys.readouterr().err
    assert not (tmp_path / "timed").exists()
