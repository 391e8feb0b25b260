"""The one violation tolerance (mpcbench/tolerance.py) at its edge, on both sides.

Reference: the rule of the module's docstring, v outside [lo, hi] by more than
1e-6 (1 + |bound|), with the numbers worked out by hand below.
"""

from __future__ import annotations

import numpy as np
import pytest

from mpcbench.tolerance import violated, violation_amount


@pytest.mark.parametrize(
    ("v", "lo", "hi", "broken"),
    [
        # Bounds of 0: the tolerance is 1e-6 (1 + 0). Exactly 1e-6 outside is not a
        # violation (the rule is "by more than"), 1.01e-6 is.
        (1e-6, -1.0, 0.0, False),
        (1.01e-6, -1.0, 0.0, True),
        (-1e-6, 0.0, 1.0, False),
        (-1.01e-6, 0.0, 1.0, True),
        # Bounds of magnitude 3: the tolerance is 4e-6 on either side.
        (3.0 + 3e-6, -1.0, 3.0, False),
        (3.0 + 5e-6, -1.0, 3.0, True),
        (-3.0 - 3e-6, -3.0, 1.0, False),
        (-3.0 - 5e-6, -3.0, 1.0, True),
    ],
)
def test_a_signal_breaks_its_bounds_by_more_than_1e_6_times_1_plus_the_bound(
    v: float, lo: float, hi: float, broken: bool
) -> None:
    assert violated(np.array([v]), np.array([lo]), np.array([hi])).tolist() == [broken]


def test_the_amount_outside_is_the_distance_to_the_nearer_bound() -> None:
    amount = violation_amount(np.array([2.5, -1.5, 0.0, np.nan]), np.full(4, -1.0), np.full(4, 2.0))
    assert amount[:3].tolist() == [0.5, 0.5, 0.0] and np.isnan(amount[3])
    # Lists and integers are read as floats.
    assert violation_amount([3], [0], [2]).tolist() == [1.0]
    assert violated([3], [0], [2]).tolist() == [True]
