"""The readings audit's "reproduces the paper" rule (mpcbench/output/readings_report.py)
on both sides of each edge. Reference: a paper case and a metrics row written by hand."""

from __future__ import annotations

from dataclasses import replace

import pandas as pd
import pytest

from mpcbench.output.readings_report import REPRODUCES, verdict
from mpcbench.paper import PAPER_CASES

# S_N within [0.25, 0.75] in the paper's figure; weight axes q up to 1000, r up to 10.
PAPER = replace(
    PAPER_CASES["tape"], sn_range=(0.25, 0.75), q_axis_max=(1000.0,), r_axis_max=(10.0,)
)


def _row(**values: object) -> pd.Series:
    row = {"status": "ok", "viol_steps_y": 0, "viol_steps_u": 0, "max_viol_y": 0.0}
    row |= {"max_viol_u": 0.0, "sn_min": 0.3, "sn_max": 0.7, "q1_max": 500.0, "r1_max": 5.0}
    return pd.Series(row | values)


def test_a_row_inside_every_limit_reproduces() -> None:
    assert verdict(_row(), PAPER, 1, 1) == []
    assert "S_N stays within 0.05 of the paper's figure range" in REPRODUCES
    assert "every weight stays below 10 times the paper's figure axis" in REPRODUCES


@pytest.mark.parametrize(
    ("field", "value", "reproduces"),
    [
        # S_N may leave the figure's range by 0.05: [0.2, 0.8].
        ("sn_min", 0.201, True),
        ("sn_min", 0.199, False),
        ("sn_max", 0.799, True),
        ("sn_max", 0.801, False),
        # A weight may reach 10 times its axis: q up to 1e4, r up to 100.
        ("q1_max", 9990.0, True),
        ("q1_max", 10010.0, False),
        ("r1_max", 100.0, True),
        ("r1_max", 100.1, False),
    ],
)
def test_the_margins_are_0_05_on_s_n_and_10x_on_the_weight_axes(
    field: str, value: float, reproduces: bool
) -> None:
    # A margin of 0.02 or 0.1 on S_N, or a factor of 5 or 20 on the axes, flips a case.
    reasons = verdict(_row(**{field: value}), PAPER, 1, 1)
    assert (reasons == []) is reproduces, reasons


@pytest.mark.parametrize(
    ("values", "reason"),
    [
        ({"status": "diverged"}, "diverged"),
        ({"viol_steps_y": 1, "max_viol_y": 0.5}, "leaves its bounds (y by 0.5, u by 0)"),
        ({"q1_max": float("inf")}, "q1 up to inf (axis 1000)"),
    ],
)
def test_a_status_a_violation_or_an_infinite_weight_does_not_reproduce(
    values: dict[str, object], reason: str
) -> None:
    reasons = verdict(_row(**values), PAPER, 1, 1)
    assert any(reason in r for r in reasons), reasons
