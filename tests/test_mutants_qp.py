"""mpcbench/qp.py: the step-data check and the residuals, each case against a value worked
out by hand from the module's definitions (docs/testing.md: the mutants these kill)."""

from __future__ import annotations

import numpy as np
import pytest

from mpcbench.qp import (
    QPShape,
    QPStep,
    Solution,
    _residuals,
    check_solution,
    check_step_data,
)

INF = np.inf


def step(
    f: list[float], lower: list[float], upper: list[float], lb: list[float], ub: list[float]
) -> QPStep:
    return QPStep(*(np.array(v, dtype=float) for v in (f, lower, upper, lb, ub)))


SHAPE = QPShape(H=np.eye(2), A=np.ones((1, 2)))


# Each case: (f, lower, upper, lb, ub) and the answer the docstring's rules give. The
# checks run in order: f finite, no NaN bound, lower <= upper, no bound infinite on the
# wrong side (lower = +inf or upper = -inf); an equality (lower == upper) is data.
CASES = {
    "equality rows and a free box are data": (
        ([1, 2], [3], [3], [-INF, 0], [INF, 0]),
        "",
    ),
    "NaN in f alone": (([np.nan, 0], [0], [1], [0, 0], [1, 1]), "non-finite linear cost f"),
    "inf in f, bounds also wrong": (
        ([INF, 0], [1], [0], [0, 0], [1, 1]),
        "non-finite linear cost f",
    ),
    "NaN in a lower bound alone": (([0, 0], [np.nan], [1], [0, 0], [1, 1]), "NaN in the bounds"),
    "NaN in an upper box bound alone": (
        ([0, 0], [0], [1], [0, 0], [1, np.nan]),
        "NaN in the bounds",
    ),
    "lower above upper": (
        ([0, 0], [1], [0], [0, 0], [1, 1]),
        "a lower bound above its upper bound",
    ),
    "lower = upper = +inf": (
        ([0, 0], [0], [1], [INF, 0], [INF, 1]),
        "a bound infinite on the wrong side",
    ),
    "lower = upper = -inf": (
        ([0, 0], [-INF], [-INF], [0, 0], [1, 1]),
        "a bound infinite on the wrong side",
    ),
    "an equality beside a wrong-side inf": (
        ([0, 0], [2], [2], [INF, 0], [INF, 1]),
        "a bound infinite on the wrong side",
    ),
}


@pytest.mark.parametrize("case", CASES)
def test_check_step_data_names_the_first_broken_rule(case: str) -> None:
    data, expected = CASES[case]
    assert check_step_data(SHAPE, step(*data)) == expected


H2 = np.array([[2.0, 1.0], [1.0, 4.0]])
A2 = np.array([[1.0, 1.0], [1.0, -1.0]])
F2 = np.array([1.0, -2.0])
X2 = np.array([0.5, 1.0])  # A x = [1.5, -0.5], H x = [2, 4.5]
Y2 = np.array([0.25, 0.0])
Z2 = np.array([0.125, -0.03125])


Floats = list[float]


def residuals(
    H: np.ndarray,
    A: np.ndarray,
    f: np.ndarray,
    lb: Floats,
    ub: Floats,
    lower: Floats,
    upper: Floats,
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
) -> tuple[float, ...]:
    """_residuals on the stacked bounds [lb; lower], [ub; upper] (box first)."""
    lo, hi = (np.array(v, dtype=float) for v in (lb + lower, ub + upper))
    return _residuals(H, A, f, lo, hi, x, y, z)


def test_residuals_by_hand() -> None:
    # Bounds: box x0 in [0, 0.4], x1 free; rows 2 <= A0 x <= 3, -7 <= A1 x.
    # primal: row 0 is 2 - 1.5 = 0.5 below (the worst; box 0 is 0.1 above).
    # scale_p = 1 + 7 (largest finite bound, a row's lower one) = 8.
    # K'[y; z] = A'y + z = [0.25 + 0.125, 0.25 - 0.03125] = [0.375, 0.21875];
    # H x + f + K'[y; z] = [3.375, 2.71875]: dual 3.375; scale_d = 1 + max|.| of
    # H x, f, K'[y; z] = 1 + 4.5 = 5.5.
    # complementarity: row 0, y > 0, gap to upper 3 - 1.5 = 1.5: 0.375; box 1, z < 0,
    # lower bound missing, gap capped at scale_p: 0.03125 * 8 = 0.25; others 0: 0.375.
    # scale_c = (1 + max|y, z|) scale_p = 1.25 * 8 = 10.
    # objective 1/2 x'H x + f'x = 0.5 (0.5 * 2 + 1 * 4.5) + (0.5 - 2) = 1.25.
    got = residuals(H2, A2, F2, [0, -INF], [0.4, INF], [2, -7], [3, INF], X2, Y2, Z2)
    assert got == pytest.approx((0.5, 8.0, 3.375, 5.5, 0.375, 10.0, 1.25))


@pytest.mark.parametrize(
    ("bounds", "primal", "scale_p"),
    [
        # row 1 is -0.5 - (-9) = 8.5 above its upper bound -9, the largest bound: 1 + 9
        (([0, -INF], [1, INF], [1, -INF], [2, -9]), 8.5, 10.0),
        # box 0 is 0.75 - 0.5 = 0.25 below its lower bound; rows free; 1 + 1
        (([0.75, -INF], [1, INF], [-INF, -INF], [INF, INF]), 0.25, 2.0),
        # strictly inside every bound: no violation (not a negative one); 1 + 2
        (([0, -INF], [1, INF], [1, -1], [2, 0]), 0.0, 3.0),
    ],
)
def test_primal_residual_and_its_scale(bounds: tuple, primal: float, scale_p: float) -> None:
    got = residuals(H2, A2, F2, *bounds, X2, Y2, Z2)
    assert got[:2] == pytest.approx((primal, scale_p))


@pytest.mark.parametrize(
    ("H", "x", "f", "z", "scale_d"),
    [
        (np.eye(2), [0, 0], [0, 0], [0, 0], 1.0),  # nothing: 1 + 0
        (np.diag([10.0, 1.0]), [1, 1], [0, 0], [0, 0], 11.0),  # H x = [10, 1]
        (np.eye(2), [0, 0], [0, 6], [0, 0], 7.0),  # f
        (np.eye(2), [0, 0], [0, 0], [0, 5], 6.0),  # z (no rows)
    ],
)
def test_dual_scale_is_one_plus_the_largest_term(
    H: np.ndarray, x: Floats, f: Floats, z: Floats, scale_d: float
) -> None:
    x, f, z = (np.array(v, dtype=float) for v in (x, f, z))
    got = residuals(H, np.zeros((0, 2)), f, [-INF, -INF], [INF, INF], [], [], x, np.zeros(0), z)
    assert got[3] == scale_d


def one_box(H: list[Floats], f: Floats, lb: Floats, ub: Floats) -> tuple[QPShape, QPStep]:
    """A QP with no rows: its shape and step."""
    n = len(f)
    shape = QPShape(H=np.array(H, dtype=float), A=np.zeros((0, n)))
    return shape, step(f, [], [], lb, ub)


@pytest.mark.parametrize("x", [None, np.zeros(3), np.array([np.nan, 0.0])])
def test_a_missing_misshaped_or_non_finite_answer_fails_every_figure(x: np.ndarray | None) -> None:
    shape, data = one_box([[1, 0], [0, 1]], [0, 0], [-1, -1], [1, 1])
    check = check_solution(shape, data, Solution(True, x, np.zeros(0), np.zeros(2)))
    assert (check.primal, check.dual, check.complementarity, check.ok) == (INF, INF, INF, False)
    assert np.isnan(check.objective)


@pytest.mark.parametrize(("y", "z"), [(None, None), (np.zeros(2), None), (None, np.zeros(2))])
def test_without_both_duals_only_the_primal_check_decides(
    y: np.ndarray | None, z: np.ndarray | None
) -> None:
    # The strictly feasible point of test_primal_residual_and_its_scale, with 2 rows.
    shape = QPShape(H=H2, A=A2)
    data = step(F2, [1, -1], [2, 0], [0, -INF], [1, INF])
    check = check_solution(shape, data, Solution(True, X2, y, z))
    assert (check.primal, check.objective, check.ok) == (0.0, pytest.approx(1.25), True)
    assert np.isnan(check.dual) and np.isnan(check.complementarity)


# Each tolerance of check_solution on both sides of its edge, with the limits worked out
# by hand (not from the constants): a looser or tighter tolerance of any plausible size,
# < for <=, or a dropped test fails one side.


@pytest.mark.parametrize(("x", "ok"), [(1e-6, True), (1.01e-6, False)])
def test_the_primal_limit_is_1e_6_for_bounds_of_zero(x: float, ok: bool) -> None:
    # x above ub = 0, no duals (only the primal check decides); scale_p = 1 + 0 = 1, so
    # the limit is 1e-6: 1e-6 passes (<=), 1.01e-6 does not.
    shape, data = one_box([[1]], [0], [-INF], [0])
    assert check_solution(shape, data, Solution(True, np.array([x]))).ok is ok


def test_the_primal_tolerance_grows_with_the_bounds() -> None:
    # ub = 1: scale_p = 2, so 1.5e-6 above passes (limit 2e-6), 2.5e-6 does not.
    shape, data = one_box([[1]], [0], [-INF], [1])
    oks = [
        check_solution(shape, data, Solution(True, np.array([1 + d]))).ok for d in (1.5e-6, 2.5e-6)
    ]
    assert oks == [True, False]


@pytest.mark.parametrize(("e", "ok"), [(2e-5, True), (2.02e-5, False)])
def test_the_stationarity_limit_is_1e_5_times_the_dual_scale(e: float, ok: bool) -> None:
    # H = I, x = 0, f = [e, 1], z = [0, -1] (x2 = 0 on its lower bound 0): stationarity
    # residuals |e| and |1 - 1| = 0; scale_d = 1 + max(|H x|, |f|, |z|) = 1 + 1 = 2, so
    # the limit is 2e-5: e = 2e-5 passes, 2.02e-5 does not. Primal 0, complementarity 0
    # (z2 on a bound with gap 0), so stationarity alone decides.
    shape, data = one_box([[1, 0], [0, 1]], [e, 1], [-INF, 0], [INF, INF])
    solution = Solution(True, np.zeros(2), np.zeros(0), np.array([0.0, -1.0]))
    check = check_solution(shape, data, solution)
    assert (check.primal, check.dual, check.complementarity) == (0.0, e, 0.0)
    assert check.ok is ok


@pytest.mark.parametrize(("x", "ok"), [(-2e-6, True), (-2.02e-6, False)])
def test_the_complementarity_limit_is_1e_6_times_its_scale(x: float, ok: bool) -> None:
    # x below ub = 0 with z = 1 pushing on that bound: complementarity 1 * |x|;
    # scale_c = (1 + max |z|) (1 + max |bound|) = 2 * 1 = 2, so the limit is 2e-6:
    # x = -2e-6 passes, -2.02e-6 does not. f = -(x + z) makes H x + f + z = 0 (H = 1) up
    # to rounding, and x is inside its bound: complementarity alone decides.
    z = 1.0
    shape, data = one_box([[1]], [-(x + z)], [-INF], [0])
    check = check_solution(shape, data, Solution(True, np.array([x]), np.zeros(0), np.array([z])))
    assert check.primal == 0.0 and check.dual <= 1e-15
    assert (check.complementarity, check.ok) == (-x, ok)


def test_in_buffer_views_only_the_first_3n_plus_2m_entries() -> None:
    # n = 2, m = 1 in a longer buffer 0..9: f 0-1, lb 2-3, lower 4, ub 5-6, upper 7.
    data = QPStep.in_buffer(np.arange(10.0), 2, 1)
    lo, hi = data.stacked
    assert (lo.tolist(), hi.tolist()) == ([2.0, 3.0, 4.0], [5.0, 6.0, 7.0])
    assert (data.f.tolist(), data.lower.tolist(), data.upper.tolist()) == ([0, 1], [4], [7])
