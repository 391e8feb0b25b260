"""Robustness audits, written as sweeps: the same-instant bounds, mismatch draws and
noise built as documented, costs relative to the baseline, and measurement noise that
reaches the controller only."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpcbench.cli import main
from mpcbench.controllers.relaxed import ConstantWeightMPC
from mpcbench.kinds import sweep
from mpcbench.plants import get_plant
from mpcbench.run import RunOptions
from mpcbench.scenario import Scenario
from mpcbench.simulate import simulate

pytestmark = pytest.mark.slow  # whole closed loops or studies: `-m "not slow"` skips them

STUDIES = Path(__file__).resolve().parent.parent / "studies"


def _scenario() -> Scenario:
    plant = get_plant("tape_transport")
    start = {"ymin": [-1.0, -0.2], "ymax": [4.0, 0.4], "umin": [-1.0, -0.1], "umax": [2.0, 0.6]}
    return Scenario.from_changes(
        "s",
        plant,
        2.0,
        [(0.0, [0.0, 0.0]), (0.5, [1.0, 0.05]), (1.5, [2.0, 0.05])],
        [(0.0, start), (0.7, {"ymax": [3.5, 0.4]}), (1.2, {"umax": [1.8, 0.6]})],
    )


def test_same_instant_moves_each_bound_change_to_the_nearest_reference_change() -> None:
    # Worked out by hand: reference changes at steps 5 and 15; the bound change at step 7
    # moves to 5 and the one at step 12 to 15 (|12 - 15| = 3 < |12 - 5| = 7).
    scenario = _scenario()
    moved = sweep.same_instant(scenario)
    assert np.all(moved.ymax[:5] == scenario.ymax[0]) and np.all(moved.ymax[5:] == [3.5, 0.4])
    assert np.all(moved.umax[:15] == scenario.umax[0]) and np.all(moved.umax[15:] == [1.8, 0.6])
    assert np.array_equal(moved.reference, scenario.reference)


def test_mismatch_scales_the_tape_parameters_within_the_size() -> None:
    plant = get_plant("tape_transport")
    first = sweep.mismatched_plant(plant, 0.2, 3)
    again = sweep.mismatched_plant(plant, 0.2, 3)
    assert np.array_equal(first.A, again.A)  # seeded
    ratios = np.array([first.parameters[k] / v for k, v in plant.parameters.items()])
    assert np.all((ratios >= 0.8) & (ratios <= 1.2)) and not np.allclose(ratios, 1.0)


def test_mismatch_scales_every_continuous_entry_of_a_matrix_plant() -> None:
    plant = get_plant("boeing747_lateral")
    first = sweep.mismatched_plant(plant, 0.2, 3)
    nonzero = plant.Ac != 0
    ratio = first.Ac[nonzero] / plant.Ac[nonzero]
    assert np.all((ratio >= 0.8) & (ratio <= 1.2)) and not np.allclose(ratio, 1.0)
    assert np.all(first.Ac[~nonzero] == 0)


def test_noise_reaches_the_controller_but_not_the_plant_log() -> None:
    plant = get_plant("tape_transport")
    scenario = _scenario()
    clean = simulate(plant, scenario, ConstantWeightMPC(plant, 10, [10, 100], [1, 1]))
    noisy = simulate(
        plant,
        scenario,
        ConstantWeightMPC(plant, 10, [10, 100], [1, 1]),
        noise_std=np.array([0.01, 0.5, 0.1]),
        noise_seed=4,
    )
    assert np.max(np.abs(noisy.u - clean.u)) > 1e-4  # the controller saw the noise
    # The log holds the true state: the model recursion holds row by row.
    np.testing.assert_allclose(
        noisy.x[1:], noisy.x[:-1] @ plant.A.T + noisy.u[:-1] @ plant.B.T, atol=1e-12
    )


def test_audit_rows_and_costs(tmp_path: Path) -> None:
    text = (STUDIES / "robustness_tape.toml").read_text()
    text = text.replace('study = "paper_tape.toml"', f'study = "{STUDIES / "paper_tape.toml"}"')
    text = text.replace("mismatch_draw = [0, 1, 2, 3, 4, 5, 6, 7]", "mismatch_draw = [0, 1]")
    text = text.replace("noise_seed = [0, 1, 2]", "noise_seed = [0]")
    (tmp_path / "r.toml").write_text(text)
    assert main([str(tmp_path / "r.toml"), "--results-dir", str(tmp_path), "--quiet"]) == 0
    runs = pd.read_csv(tmp_path / "robustness_tape" / "runs.csv")
    counts = runs.groupby("grid").size().to_dict()
    # nominal: 3 controllers; alpha: 4 relaxed runs; N: 2 x 3; noise: 3 levels x 1 seed
    # x 3; mismatch: 2 x 3; same-instant bounds: 3.
    assert counts == {0: 3, 1: 4, 2: 6, 3: 9, 4: 6, 5: 3}
    baseline = runs[runs["controller"] == "alamir"]
    # The baseline against itself, on the same case: at the same N in the *.N grid.
    assert np.allclose(baseline["relative_cost"], 1.0)
    table = pd.read_csv(tmp_path / "robustness_tape" / "tables" / "sweep.csv")
    row = table[(table["axes"] == "mismatch_draw = 0, 1") & (table["controller"] == "relaxed")]
    assert row["runs"].tolist() == [2]
    labels = set(table["axes"])
    assert "relaxed.alpha = 1.85, 2.77, 5.55, 7.4" in labels  # 2.775 is 2.77499...: 2.77
    assert "noise_std = 0.001, 0.01, 0.03 x noise_seed = 0" in labels
    assert "scenario.same_instant = true" in labels


def test_same_instant_axis_runs_the_moved_scenario(tmp_path: Path) -> None:
    # The grid's runs get the scenario with every bound change at a reference change,
    # the others the study's own.
    path = tmp_path / "s.toml"
    path.write_text(
        f'name = "s"\nkind = "sweep"\nstudy = "{STUDIES / "paper_tape.toml"}"\n'
        'controllers = ["alamir/quadprog"]\n[[grids]]\n"scenario.same_instant" = [true, false]\n'
    )
    spec = sweep.load(path, tomllib.loads(path.read_text()), "")
    items = sweep.items(spec, RunOptions())
    by_case = {dict(i.tags).get("scenario.same_instant"): i.scenario for i in items}
    moved = sweep.same_instant(spec.scenario)
    bounds = ("ymin", "ymax", "umin", "umax")
    # fig2 has bound changes away from its reference changes: some are moved
    assert any(not np.array_equal(getattr(moved, b), getattr(spec.scenario, b)) for b in bounds)
    for flag, scenario in ((True, moved), (False, spec.scenario), (None, spec.scenario)):
        assert scenario.name == by_case[flag].name
        for b in bounds:
            np.testing.assert_array_equal(getattr(by_case[flag], b), getattr(scenario, b))
