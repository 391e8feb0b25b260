"""Closed loop: S_N, the recorded weights, divergence handling, preview."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from reference import eq14_first_move
from test_formulation import make_plant

from mpcbench.controllers.relaxed import ConstantWeightMPC, RelaxedMPC
from mpcbench.formulations.relaxed import PAPER_LITERAL, READINGS
from mpcbench.judge import Judged, Policy
from mpcbench.metrics import run_metrics
from mpcbench.scenario import Bounds, Scenario
from mpcbench.simulate import simulate
from mpcbench.studyfile import load_study

STUDIES = Path(__file__).resolve().parent.parent / "studies"


def test_sn_equals_spectral_radius_of_the_closed_loop() -> None:
    # Source: K_N = Pi_1 H^-1 F1 (eq. 23) rebuilt in numpy from the recorded q(k), r(k).
    study = load_study(STUDIES / "paper_tape.toml")
    plant, scenario = study.plant, study.scenarios[0]
    traj = simulate(
        plant, scenario, Judged(RelaxedMPC(plant, 10, 3.7, READINGS["bounded"][0]), plant)
    )
    assert traj.run_status == "ok" and traj.steps == 120
    for k in range(0, traj.steps, 7):
        _, K_N = eq14_first_move(
            plant.A,
            plant.B,
            plant.C,
            10,
            traj.q[k],
            traj.r[k],
            traj.x[k],
            np.zeros(20),
            np.zeros(2),
        )
        sn = np.max(np.abs(np.linalg.eigvals(plant.A - plant.B @ K_N)))
        assert traj.sn[k] == pytest.approx(sn, rel=1e-6, abs=1e-12)


def test_recorded_inputs_are_eq14_with_the_recorded_weights() -> None:
    # The relaxed law is eq. 14 with its own weights; rebuild u(k) from q(k), r(k), x(k), u(k-1).
    study = load_study(STUDIES / "paper_jet.toml")
    plant, scenario = study.plant, study.scenarios[0]
    reading = replace(READINGS["exp-times-c"][0])
    traj = simulate(plant, scenario, Judged(RelaxedMPC(plant, 20, 4.5, reading), plant))
    for k in range(1, 60, 5):
        if traj.status[k] != "ok":
            continue
        w_tilde = np.tile(traj.w[k], 20)
        u, _ = eq14_first_move(
            plant.A, plant.B, plant.C, 20, traj.q[k], traj.r[k], traj.x[k], w_tilde, traj.u[k - 1]
        )
        np.testing.assert_allclose(traj.u[k], u, rtol=1e-6, atol=1e-9)


def one_state_plant():
    return make_plant(np.array([[0.9]]), np.array([[0.1]]), np.array([[1.0]]))


def _unreachable_scenario(plant):
    return Scenario.from_changes(
        "unreachable",
        plant,
        3.0,
        [(0.0, [1.0])],
        [(0.0, {"ymin": [-2.0], "ymax": [2.0], "umin": [-0.5], "umax": [0.5]})],
    )


def test_overflowing_weights_fall_back_by_default() -> None:
    # The reference needs u = 1 in steady state but u <= 0.5: clipped twice at umax, the
    # literal distance of u^ = 2 umax - umax to umax is 0 -> c = inf -> 'law-failed'.
    # Default policy: the previous input, clipped to the bounds, and the run goes on.
    plant = one_state_plant()
    scenario = _unreachable_scenario(plant)
    reading = replace(PAPER_LITERAL, q_form="exp-times-c", saturate_input=True)
    traj = simulate(plant, scenario, Judged(RelaxedMPC(plant, 5, 1.0, reading), plant))
    assert traj.run_status == "law-failed" and traj.complete
    failed = [k for k, s in enumerate(traj.status) if s == "law-failed"]
    assert failed and traj.steps == scenario.steps
    k = failed[0]
    np.testing.assert_array_equal(traj.u[k], np.clip(traj.u[k - 1], -0.5, 0.5))
    row = run_metrics(traj)
    assert row["status"] == "law-failed" and row["law_failed_steps"] == len(failed)
    assert row["complete"] and row["stop_step"] is None


def test_overflowing_weights_stop_the_run_under_the_stop_policy() -> None:
    plant = one_state_plant()
    scenario = _unreachable_scenario(plant)
    reading = replace(PAPER_LITERAL, q_form="exp-times-c", saturate_input=True)
    traj = simulate(
        plant,
        scenario,
        Judged(RelaxedMPC(plant, 5, 1.0, reading), plant, Policy(on_law_failure="stop")),
    )
    assert traj.run_status == "law-failed" and not traj.complete
    k = traj.stop_step
    assert k is not None and traj.steps == k < scenario.steps
    # The stopping step is logged: its state, no input.
    assert len(traj.t) == k + 1 and np.isnan(traj.u[k]).all() and np.isfinite(traj.x[k]).all()
    row = run_metrics(traj)
    assert row["status"] == "law-failed" and row["stop_step"] == k and not row["complete"]
    assert (row["steps"], row["steps_requested"]) == (k, scenario.steps)
    # Columns that do not apply to this law are NaN by definition; the rest are numbers.
    not_applicable = {"iterations_max", "primal_residual_max", "update_us_median"}
    not_applicable |= {"active_y_steps", "active_u_steps", "diverged_step"}
    numeric = [v for key, v in row.items() if isinstance(v, float) and key not in not_applicable]
    assert not any(np.isnan(v) for v in numeric)  # settling may be inf (not settled)


def test_preview_sees_the_next_reference_step() -> None:
    # With preview the law moves before a scheduled step; without it, it cannot.
    plant = one_state_plant()
    scenario = Scenario.from_changes(
        "step",
        plant,
        20.0,
        [(0.0, [0.0]), (10.0, [1.0])],  # Ts = 1 s
        [(0.0, {"ymin": [-5.0], "ymax": [5.0], "umin": [-5.0], "umax": [5.0]})],
    )
    blind = simulate(plant, scenario, Judged(ConstantWeightMPC(plant, 5, [10.0], [1.0]), plant))
    seeing = simulate(
        plant, scenario, Judged(ConstantWeightMPC(plant, 5, [10.0], [1.0], preview=True), plant)
    )
    before = slice(0, 10)
    assert np.all(blind.u[before] == 0.0)
    assert seeing.u[9, 0] > 0.0


def test_the_bounds_a_law_gets_stack_their_four_vectors() -> None:
    # The closed loop hands out views of one per-run schedule; bounds built by hand
    # stack their arrays at the first use. Either way `stacked` is [ymin|ymax|umin|umax].
    study = load_study(Path(__file__).resolve().parent.parent / "studies" / "paper_tape.toml")
    scenario = study.scenarios[1]
    for k in (0, scenario.steps // 2, scenario.steps - 1):
        bounds = scenario.bounds_at(k)
        expected = np.concatenate(
            (scenario.ymin[k], scenario.ymax[k], scenario.umin[k], scenario.umax[k])
        )
        assert np.array_equal(bounds.stacked, expected)
        assert np.shares_memory(bounds.stacked, scenario.stacked_bounds)
    by_hand = Bounds(np.array([-1.0]), np.array([2.0]), np.array([-3.0]), np.array([4.0]))
    assert by_hand.stacked.tolist() == [-1.0, 2.0, -3.0, 4.0]
