"""Readings of the relaxed weights (the paper's section 3) on points worked out by hand, and the
readings audit study.

Hand computations, nr = nu = 1, ymin = 0, ymax = 2, umin = -1, umax = 1, alpha = 1,
history u(k-1) = 0.2, u(k-2) = 0.1, u(k-3) = 0.1, so (eq. 18, causal reading)
u^ = 2 * 0.2 - 0.1 = 0.3, du^ = 0.1, du^p = 0.0, and c = 1 / min(0.7, 1.3) = 1 / 0.7.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpcbench.controllers.relaxed import RelaxedMPC
from mpcbench.formulations.relaxed import READINGS, reading_from_spec, weights_function
from mpcbench.output.report import write_results
from mpcbench.plants import get_plant
from mpcbench.run import run_study
from mpcbench.scenario import Scenario
from mpcbench.simulate import simulate
from mpcbench.studyfile import load_study

STUDIES = Path(__file__).resolve().parent.parent / "studies"
U_HISTORY = (0.2, 0.1, 0.1)
C_INSIDE = 1.0 / 0.7


def weights(
    reading: str, y: float, y_prev: float, w: float, u: tuple[float, ...] = U_HISTORY
) -> tuple[float, float]:
    function = weights_function(1, 1, READINGS[reading][0])
    q, r = function(y, y_prev, *u, w, 0.0, 2.0, -1.0, 1.0, 1.0)
    return float(q), float(r)


def test_inside_the_bounds() -> None:
    # y^ = 2 * 0.5 - 0.5 = 0.5, w = 1: sigma = 1 + 0.5 / min(1.5, 0.5) = 2.
    sigma = 2.0
    q, r = weights("paper-literal", 0.5, 0.5, 1.0)
    assert q == pytest.approx(math.exp(sigma * C_INSIDE))
    assert r == pytest.approx(C_INSIDE + 0.1)  # r = c + |du^ - du^p|
    q, r = weights("exp-times-c", 0.5, 0.5, 1.0)
    assert q == pytest.approx(math.exp(sigma) * C_INSIDE)
    for name in ("guarded", "bounded"):  # inside the interval guarded = literal distances
        assert weights(name, 0.5, 0.5, 1.0) == pytest.approx(weights("exp-times-c", 0.5, 0.5, 1.0))
    q, r = weights("bounded-same-increment", 0.5, 0.5, 1.0)
    assert r == pytest.approx(C_INSIDE)  # du^p = du^: the second term vanishes


def test_on_an_output_bound() -> None:
    # y^ = 2 = ymax, w = 1.99: the literal distance is 0, so sigma = inf and q = inf;
    # guarded: distance floored at 1e-3, sigma = 1 + 0.01 / 1e-3 = 11.
    q, _ = weights("paper-literal", 2.0, 2.0, 1.99)
    assert q == math.inf
    q, _ = weights("guarded", 2.0, 2.0, 1.99)
    assert q == pytest.approx(math.exp(11.0) * C_INSIDE)


def test_outside_an_output_bound() -> None:
    # y^ = 2 * 2.4 - 2.3 = 2.5 > ymax: the literal distance grows again, min(0.5, 2.5)
    # = 0.5, sigma = 1 + 0.5 / 0.5 = 2; guarded: signed distance -0.5 floored at 1e-3,
    # sigma = 1 + 0.5 / 1e-3 = 501.
    q, _ = weights("exp-times-c", 2.4, 2.3, 2.0)
    assert q == pytest.approx(math.exp(2.0) * C_INSIDE)
    q, _ = weights("guarded", 2.4, 2.3, 2.0)
    assert q == pytest.approx(math.exp(501.0) * C_INSIDE, rel=1e-9)


def test_on_an_input_bound() -> None:
    # u^ = 2 * 0.6 - 0.2 = 1.0 = umax: literal c = 1 / 0 = inf; guarded c = 1 / 1e-3.
    history = (0.6, 0.2, 0.2)
    _, r = weights("exp-times-c", 0.5, 0.5, 1.0, history)
    assert r == math.inf
    q, r = weights("guarded", 0.5, 0.5, 1.0, history)
    assert r == pytest.approx(1e3 + 0.4)  # c + |du^ - du^p| = 1000 + |0.4 - 0|
    assert q == pytest.approx(math.exp(2.0) * 1e3)


@pytest.fixture(scope="module")
def jet_readings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    study = load_study(STUDIES / "readings_jet.toml")
    keep = {"paper-literal", "literal-saturated", "bounded", "alamir"}
    # literal-saturated's weights overflow on the 747; with the 'stop' policy (the
    # default holds the last input and goes on) its run ends there: incomplete.
    controllers = tuple(
        replace(c, settings={**c.settings, "on_law_failure": "stop"})
        if c.name == "literal-saturated"
        else c
        for c in study.controllers
        if c.name in keep
    )
    # The paper scenario only (paper_jet.toml has more): one metrics row per controller.
    study = replace(study, controllers=controllers, scenarios=study.scenarios[:1])
    out = tmp_path_factory.mktemp("readings") / "readings_jet"
    return write_results(study, run_study(study, log=False), out)


@pytest.mark.slow
def test_the_table_reports_each_run_as_its_metrics_say(jet_readings: Path) -> None:
    metrics = pd.read_csv(jet_readings / "metrics.csv").set_index("controller")
    summary = (jet_readings / "summary.md").read_text()
    # The 747 literal reading leaves its bounds far behind: 'violated', never 'ok'.
    assert metrics.loc["paper-literal", "status"] == "violated"
    assert metrics.loc["literal-saturated", "status"] == "law-failed"
    for name in ("paper-literal", "literal-saturated", "bounded"):
        row = metrics.loc[name]
        line = next(x for x in summary.splitlines() if x.startswith(f"| {name} | "))
        if not pd.isna(row["stop_step"]):
            assert f"law-failed at step {int(row['stop_step'])}" in line
        elif row["status"] == "law-failed":
            assert line.startswith(
                f"| {name} | law-failed on {int(row['law_failed_steps'])} steps |"
            )
        else:
            assert line.startswith(f"| {name} | {row['status']} |")
    assert "Criteria:" in summary and "Tracking versus constrained MPC" in summary


@pytest.mark.slow
def test_logged_weights_lie_inside_the_reported_ranges_and_recompute(jet_readings: Path) -> None:
    metrics = pd.read_csv(jet_readings / "metrics.csv").set_index("controller")
    path = jet_readings / "trajectories" / "boeing747_lateral__fig5__bounded__closed-form.csv"
    frame = pd.read_csv(path)
    for column in ("q1", "q2", "r1", "r2"):
        assert frame[column].min() >= metrics.loc["bounded", f"{column}_min"] * (1 - 1e-9)
        assert frame[column].max() <= metrics.loc["bounded", f"{column}_max"] * (1 + 1e-9)
    # Recompute step 10's weights from the logged signals (eq. 18 causal reading).
    function = weights_function(2, 2, READINGS["bounded"][0])
    k = 10
    y, y_prev = frame.loc[k, ["y1", "y2"]], frame.loc[k - 1, ["y1", "y2"]]
    u = [frame.loc[k - j, ["u1", "u2"]].to_numpy(float) for j in (1, 2, 3)]
    bounds = [
        frame.loc[k, [f"{b}1", f"{b}2"]].to_numpy(float) for b in ("ymin", "ymax", "umin", "umax")
    ]
    q, r = function(
        y.to_numpy(float),
        y_prev.to_numpy(float),
        *u,
        frame.loc[k, ["w1", "w2"]].to_numpy(float),
        *bounds,
        4.5,
    )
    np.testing.assert_allclose(q.full().ravel(), frame.loc[k, ["q1", "q2"]], rtol=1e-8)
    np.testing.assert_allclose(r.full().ravel(), frame.loc[k, ["r1", "r2"]], rtol=1e-8)


@pytest.mark.slow
def test_the_readings_tables_are_written_as_csv(jet_readings: Path) -> None:
    metrics = pd.read_csv(jet_readings / "metrics.csv").set_index("controller")
    audit = pd.read_csv(jet_readings / "tables" / "readings__fig5.csv").set_index("reading")
    readings = ["bounded", "literal-saturated", "paper-literal"]
    assert sorted(audit.index) == sorted([*readings, "paper (reported)"])
    summary = (jet_readings / "summary.md").read_text()
    for name in readings:
        assert audit.loc[name, "status"] == metrics.loc[name, "status"]
        assert audit.loc[name, "max_viol_y"] == metrics.loc[name, "max_viol_y"]
        # The CSV's verdict is the sentence's: a reading reproduces, or its reasons.
        listed = f"`{name}` (" in summary.split("Readings that do not:")[-1]
        assert bool(audit.loc[name, "reproduces"]) != listed
    versus = pd.read_csv(jet_readings / "tables" / "readings_vs_constrained__fig5.csv")
    row = versus.set_index("reading").loc["bounded"]
    ref = metrics.loc["alamir"]
    assert row["iae_ratio_y1"] == pytest.approx(metrics.loc["bounded", "iae_y1"] / ref["iae_y1"])


@pytest.mark.slow
def test_incomplete_readings_show_no_iae_ratio(jet_readings: Path) -> None:
    metrics = pd.read_csv(jet_readings / "metrics.csv").set_index("controller")
    summary = (jet_readings / "summary.md").read_text()
    versus = summary.split("Tracking versus constrained MPC")[1]
    assert not metrics.loc["literal-saturated", "complete"], "the stop policy ends the run"
    for name, row in metrics.iterrows():
        if not row["complete"]:
            line = next(x for x in versus.splitlines() if x.startswith(f"| {name} | "))
            step = int(row["stop_step"])
            assert line.count(f"{row['status']} at step {step} |") == 2  # one per output


def test_max_c_rule_for_two_inputs() -> None:
    # nr = nu = 2, both outputs inside, alpha = 1. Inputs: u^ = (0.3, 0.9) from the
    # histories (0.2, 0.1, 0.1) and (0.5, 0.1, 0.1): c = (1 / 0.7, 1 / 0.1). 'paired'
    # gives output p the c of input p; 'max' gives every output max(c) = 10 (the rule
    # for nr != nu). Output 1: y^ = 0.5, w = 1, bounds [0, 2] -> sigma = 2; output 2 the same.
    bounded = READINGS["bounded"][0]
    paired = weights_function(2, 2, bounded)
    max_c = weights_function(2, 2, READINGS["bounded-max-c"][0])
    args = (
        [0.5, 0.5],
        [0.5, 0.5],
        [0.2, 0.5],
        [0.1, 0.1],
        [0.1, 0.1],
        [1.0, 1.0],
        [0.0, 0.0],
        [2.0, 2.0],
        [-1.0, -1.0],
        [1.0, 1.0],
        1.0,
    )
    q_paired = paired(*args)[0].full().ravel()
    q_max = max_c(*args)[0].full().ravel()
    np.testing.assert_allclose(q_paired, math.exp(2.0) * np.array([1 / 0.7, 1 / 0.1]), rtol=1e-9)
    np.testing.assert_allclose(q_max, math.exp(2.0) * np.array([10.0, 10.0]), rtol=1e-9)


@pytest.mark.parametrize("path", ["dense", "riccati", "compiled"])
def test_a_saturating_reading_applies_inputs_within_their_bounds(path: str) -> None:
    """With `saturate_input` (reading 'bounded') every applied input lies in [umin, umax]
    and some sit on a bound; the same reading without clipping asks for more."""
    plant = get_plant("tape_transport")
    bounds = {"ymin": [-5.0, -1.0], "ymax": [5.0, 1.0], "umin": [-0.2, -0.05], "umax": [0.2, 0.05]}
    scenario = Scenario.from_changes(
        "saturate", plant, 2.0, [(0.0, [0.0, 0.0]), (0.2, [2.0, 0.1])], [(0.0, bounds)]
    )
    unclipped = {"base": "bounded", "saturate_input": False}
    for spec, clipped in (("bounded", True), (unclipped, False)):
        law = RelaxedMPC(plant, 10, 3.7, reading_from_spec(spec), path=path)
        traj = simulate(plant, scenario, law)
        u, lo, hi = traj.u, traj.umin, traj.umax
        inside = (u >= lo - 1e-12) & (u <= hi + 1e-12)
        if clipped:
            assert np.isfinite(u).all() and inside.all()
            assert np.isclose(np.abs(u), hi).any()
        else:
            assert not inside.all()
