"""The verdict paragraph is computed from the metrics table (rules in docs/verdict.md).

Reference: small metrics tables written by hand, whose verdict follows from the rules.
"""

from __future__ import annotations

import pandas as pd
import pytest

from mpcbench.verdict import plant_verdict


def _row(controller: str, ctype: str, solver: str, scenario: str, **values: object) -> dict:
    row = {
        "controller": controller,
        "controller_type": ctype,
        "solver": solver,
        "scenario": scenario,
        "status": "ok",
        "complete": True,
        "steps": 100,
        "steps_requested": 100,
        "stop_step": None,
        "failed_steps": 0,
        "inaccurate_steps": 0,
        "iae_y1": 1.0,
        "viol_steps_y": 0,
        "viol_steps_u": 0,
        "avoidable_viol_steps_y": 0,
        "active_y_steps": 0,
        "step_us_median": 10.0,
    }
    return row | values


def _relaxed(scenario: str, **values: object) -> dict:
    return _row("relaxed", "relaxed", "closed-form", scenario, **values)


def _table(relaxed: list[dict], binding_active: int = 20) -> pd.DataFrame:
    # Constrained MPC: quadprog (30 us) and daqp (10 us, the fastest); in `binding` an
    # output constraint is active on `binding_active` (default 20) of 100 steps, in
    # `free` on none.
    rows = []
    for scenario, active in (("binding", binding_active), ("free", 0)):
        for solver, us in (("quadprog", 30.0), ("daqp", 10.0)):
            rows.append(
                _row("alamir", "alamir", solver, scenario, active_y_steps=active, step_us_median=us)
            )
    return pd.DataFrame(rows + relaxed)


def test_a_fast_accurate_law_within_bounds_is_confirmed_on_every_claim() -> None:
    # 0.1 us against daqp's 10 us: ratio 100 >= 50; IAE 1.05 <= 1.1 x; every run ok.
    relaxed = [_relaxed(s, iae_y1=1.05, step_us_median=0.1) for s in ("binding", "free")]
    text = "\n".join(plant_verdict(_table(relaxed), nr=1))
    assert "`alamir` on `daqp`, with a timed window of 10 µs" in text
    assert "in 1 of 2 scenarios" in text
    assert "respects the constraints without a QP: confirmed" in text
    assert "tracks as well as constrained MPC: confirmed: worst total IAE ratio 1.05" in text
    assert "about 100x faster: confirmed: speed ratio 100" in text


def test_violations_slowness_and_poor_tracking_refute_the_claims() -> None:
    # 20 us against 10 us: ratio 0.5; IAE 3 x on `binding`, where it also violates.
    relaxed = [
        _relaxed(
            "binding",
            status="violated",
            iae_y1=3.0,
            viol_steps_y=7,
            avoidable_viol_steps_y=5,
            step_us_median=20.0,
        ),
        _relaxed("free", step_us_median=20.0),
    ]
    text = "\n".join(plant_verdict(_table(relaxed), nr=1))
    assert "respects the constraints without a QP: refuted: 1 of 2 scenarios end `violated`" in text
    assert "(7 output and 0 input violation steps)" in text
    assert "5 where the hard-constrained problem was feasible" in text
    assert (
        "tracks as well as constrained MPC: refuted: worst total IAE ratio 3 on `binding`" in text
    )
    assert "about 100x faster: refuted: speed ratio 0.5" in text


def test_without_binding_constraints_the_constraint_claims_are_not_tested() -> None:
    rows = _table([_relaxed("free", step_us_median=0.1)])
    rows = rows[rows["scenario"] == "free"]
    text = "\n".join(plant_verdict(rows, nr=1))
    assert "respects the constraints without a QP: not tested" in text
    assert "tracks as well as constrained MPC: not tested" in text


def test_an_incomplete_run_enters_no_ratio() -> None:
    # The run stopped at step 14 of 100: its IAE is over 15 rows and must not count.
    relaxed = [
        _relaxed(
            "binding",
            status="diverged",
            complete=False,
            steps=14,
            stop_step=14,
            iae_y1=0.01,
        ),
        _relaxed("free"),
    ]
    text = "\n".join(plant_verdict(_table(relaxed), nr=1))
    assert "`binding` diverged at step 14 (14/100 steps)" in text
    assert "tracks as well as constrained MPC: refuted: no complete run on `binding`" in text
    assert "0.01" not in text


def test_a_law_that_failed_is_not_timed() -> None:
    # On `binding` the law failed (the fallback held the input: 1 us, the failure path);
    # on `free` it completed at 20 us. The speed is that of `free` alone: daqp's 10 us
    # over 20 us = 0.5, not 10 / median(1, 20) = 0.95.
    relaxed = [
        _relaxed("binding", status="law-failed", step_us_median=1.0),
        _relaxed("free", step_us_median=20.0),
    ]
    text = "\n".join(plant_verdict(_table(relaxed), nr=1))
    assert "timed window 20 µs over 1 of 2 scenarios" in text
    assert "about 100x faster: refuted: speed ratio 0.5 " in text
    failed = [_relaxed(s, status="law-failed", step_us_median=1.0) for s in ("binding", "free")]
    text = "\n".join(plant_verdict(_table(failed), nr=1))
    assert "about 100x faster: not tested (the law failed or stopped on every scenario)" in text


def test_without_constrained_mpc_nothing_is_said_to_have_failed() -> None:
    # A selection of relaxed runs only (run-study --only controller=relaxed).
    text = "\n".join(plant_verdict(pd.DataFrame([_relaxed("free")]), nr=1))
    assert "No constrained MPC ran, so nothing is compared with it." in text
    assert "completed without a failed step" not in text


def test_the_same_law_in_exact_and_double_arithmetic_is_compared_claim_by_claim() -> None:
    # One law (one law_key) in two arithmetics: exact tracks (IAE 1.05 <= 1.1) and keeps
    # the bounds; double violates on `binding` with IAE 3. Speed refuted in both (20 us
    # against daqp's 10 us). The labels name the arithmetic.
    same = {"law_key": "abc", "step_us_median": 20.0}
    exact = [_relaxed(s, arithmetic="exact", iae_y1=1.05, **same) for s in ("binding", "free")]
    double = [
        _row(
            "relaxed-double",
            "relaxed",
            "closed-form",
            "binding",
            arithmetic="double",
            status="violated",
            iae_y1=3.0,
            viol_steps_y=4,
            **same,
        ),
        _row("relaxed-double", "relaxed", "closed-form", "free", arithmetic="double", **same),
    ]
    text = "\n".join(plant_verdict(_table(exact + double), nr=1))
    assert "- `relaxed` (`closed-form`, exact arithmetic), tracks as well" in text
    assert "- `relaxed-double` (`closed-form`, double arithmetic), respects the" in text
    assert (
        "The same law in exact and in double arithmetic (`relaxed` (`closed-form`, exact "
        "arithmetic) against `relaxed-double` (`closed-form`, double arithmetic)): "
        "constraints confirmed in exact, refuted in double; tracking confirmed in exact, "
        "refuted in double; speed refuted in both." in text
    )
    # Another law_key: no comparison.
    other = [dict(row, law_key="xyz") for row in double]
    assert "The same law" not in "\n".join(plant_verdict(_table(exact + other), nr=1))


# Each threshold on both sides of its edge, with numbers worked out by hand (not from
# the constants in mpcbench.verdict), and the limit as printed. A test that only used
# values far from an edge (IAE ratio 1.05 or 3, share 20 % or 0 %, speed 100 or 0.5)
# would pass with any plausible other threshold.


@pytest.mark.parametrize(
    ("iae", "outcome"),
    [
        (1.10, "confirmed: worst total IAE ratio 1.1 "),
        (1.101, "refuted: worst total IAE ratio 1.1"),
    ],
)
def test_tracking_is_confirmed_up_to_a_ratio_of_1_1_inclusive(iae: float, outcome: str) -> None:
    # constrained MPC (alamir/quadprog, the reference) has IAE 1 on `binding`, where the
    # constraints matter: the ratio is the law's IAE itself. 1.10 is confirmed (<=),
    # 1.101 refuted; a margin of 1.05 or 1.15 would flip one of the two.
    relaxed = [_relaxed(s, iae_y1=iae) for s in ("binding", "free")]
    text = "\n".join(plant_verdict(_table(relaxed), nr=1))
    assert f"tracks as well as constrained MPC: {outcome}" in text
    assert "on `binding` (limit 1.1)." in text


@pytest.mark.parametrize(
    ("active", "mattered"), [(10, True), (9, False)], ids=["10-of-100", "9-of-100"]
)
def test_the_constraints_matter_from_10_percent_of_steps_inclusive(
    active: int, mattered: bool
) -> None:
    # An active output constraint on 10 of 100 steps of constrained MPC: 10 % >= 10 %, the
    # constraints matter and the claims are judged; on 9 of 100 they are not tested.
    relaxed = [_relaxed(s) for s in ("binding", "free")]
    text = "\n".join(plant_verdict(_table(relaxed, binding_active=active), nr=1))
    assert f"`binding` {active} %, `free` 0 %" in text
    assert "the constraints matter (at least 10%) in" in text
    if mattered:
        assert "in 1 of 2 scenarios" in text
        assert "respects the constraints without a QP: confirmed: status `ok` on all 1" in text
        assert "tracks as well as constrained MPC: confirmed: worst total IAE ratio 1 " in text
    else:
        assert "in 0 of 2 scenarios" in text
        assert "respects the constraints without a QP: not tested" in text
        assert "tracks as well as constrained MPC: not tested" in text


@pytest.mark.parametrize(
    ("window_us", "outcome"),
    [(0.2, "confirmed: speed ratio 50 "), (0.201, "refuted: speed ratio 49.8 ")],
)
def test_speed_is_confirmed_from_a_ratio_of_50_inclusive(window_us: float, outcome: str) -> None:
    # daqp's 10 us (the fastest constrained backend) over the law's window: 10 / 0.2 =
    # 50 exactly in double, half the paper's 100x and confirmed (>=); 10 / 0.201 = 49.75
    # (printed 49.8) refuted. Confirming only from 100x, or already from 10x, flips one of the two.
    relaxed = [_relaxed(s, step_us_median=window_us) for s in ("binding", "free")]
    text = "\n".join(plant_verdict(_table(relaxed), nr=1))
    assert f"computes controls about 100x faster: {outcome}" in text
    assert "(claim ~100, confirmed from 50)" in text
