"""Robustness audit plumbing: variants built as documented, costs relative to the
baseline, and measurement noise that reaches the controller only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from mpcbench.cli import main
from mpcbench.controllers.relaxed import ConstantWeightMPC
from mpcbench.kinds import robustness
from mpcbench.plants import get_plant
from mpcbench.scenario import Scenario
from mpcbench.simulate import simulate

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
    moved = robustness.same_instant(scenario)
    assert np.all(moved.ymax[:5] == scenario.ymax[0]) and np.all(moved.ymax[5:] == [3.5, 0.4])
    assert np.all(moved.umax[:15] == scenario.umax[0]) and np.all(moved.umax[15:] == [1.8, 0.6])
    assert np.array_equal(moved.reference, scenario.reference)


def test_mismatch_scales_the_tape_parameters_within_the_size() -> None:
    plant = get_plant("tape_transport")
    first = robustness.mismatched_plant(plant, 0.2, 3)
    again = robustness.mismatched_plant(plant, 0.2, 3)
    assert np.array_equal(first.A, again.A)  # seeded
    ratios = np.array([first.parameters[k] / v for k, v in plant.parameters.items()])
    assert np.all((ratios >= 0.8) & (ratios <= 1.2)) and not np.allclose(ratios, 1.0)


def test_mismatch_scales_every_continuous_entry_of_a_matrix_plant() -> None:
    plant = get_plant("boeing747_lateral")
    first = robustness.mismatched_plant(plant, 0.2, 3)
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
    text = text.replace("draws = 8", "draws = 2").replace("seeds = 3", "seeds = 1")
    (tmp_path / "r.toml").write_text(text)
    assert main([str(tmp_path / "r.toml"), "--results-dir", str(tmp_path), "--quiet"]) == 0
    runs = pd.read_csv(tmp_path / "robustness_tape" / "runs.csv")
    counts = runs.groupby("sweep").size().to_dict()
    # alpha: 4 relaxed runs; N: 2 x 3; noise: 3 x 3; mismatch: 2 x 3; the rest 3 each.
    assert counts == {
        "alpha": 4,
        "N": 6,
        "noise": 9,
        "mismatch": 6,
        "nominal": 3,
        "same_instant": 3,
    }
    baseline = runs[runs["controller"] == "alamir"]
    assert np.allclose(baseline["relative_cost"], 1.0)  # the baseline against itself
    summary = (tmp_path / "robustness_tape" / "summary.md").read_text()
    assert "| mismatch | 0.2 | relaxed | 2 |" in summary
