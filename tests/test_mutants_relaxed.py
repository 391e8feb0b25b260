"""mpcbench/controllers/relaxed.py and relaxed_paths.py: the laws' checks, records and
law-failure policies, and the relaxed weights of eqs. 18-21 over several steps, against
the paper's formulas written out here in numpy, the minimiser of eq. 14 from
tests/reference.py, and values worked out by hand (docs/testing.md: the mutants these
kill)."""

from __future__ import annotations

import itertools
import logging
import math
import os
from dataclasses import replace
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest
from reference import eq13, eq14_first_move
from scipy.linalg.lapack import dposv
from test_formulation import make_plant

from mpcbench.controllers import relaxed as relaxed_module
from mpcbench.controllers.relaxed import ConstantWeightMPC, RelaxedMPC
from mpcbench.controllers.relaxed_paths import PATHS, SOLVER_NAMES
from mpcbench.errors import CompilerUnavailable, InputError
from mpcbench.fastpaths.compiled import CompiledPath
from mpcbench.fastpaths.dense import DensePath
from mpcbench.formulations.relaxed import PAPER_LITERAL, READINGS, Reading
from mpcbench.judge import Judged, Policy
from mpcbench.model import Plant
from mpcbench.scenario import Bounds
from mpcbench.tolerance import VIOLATION_RTOL
from mpcbench.toolchain import find_compiler

INF = np.inf
# x+ = 0.9 x + 0.5 u, y = x
ONE = make_plant(np.array([[0.9]]), np.array([[0.5]]), np.array([[1.0]]))
# Two states, the second unobserved (y = x1) but driving the first: x1+ = 0.5 x1 + x2.
HIDDEN = make_plant(np.array([[0.5, 1.0], [0.0, 0.5]]), np.array([[0.0], [1.0]]), np.eye(1, 2))
# Two inputs, two outputs, coupled and not symmetric.
TWO = make_plant(
    np.array([[0.9, 0.2], [-0.1, 0.8]]),
    np.array([[0.5, 0.1], [0.2, 0.4]]),
    np.array([[1.0, 0.3], [0.0, 1.0]]),
)
COMPILED_OK = True
try:
    find_compiler()
except CompilerUnavailable:
    COMPILED_OK = False
ALL_PATHS = [
    "dense",
    "riccati",
    pytest.param("compiled", marks=pytest.mark.skipif(not COMPILED_OK, reason="no C compiler")),
]


@pytest.fixture(scope="module")
def compiled_cache(tmp_path_factory: pytest.TempPathFactory):
    """The compiled path's libraries: $MPCBENCH_CACHE when set (mutmut sets it), else a
    temporary folder shared by this module's tests."""
    with pytest.MonkeyPatch.context() as patch:
        if not os.environ.get("MPCBENCH_CACHE"):
            patch.setenv("MPCBENCH_CACHE", str(tmp_path_factory.mktemp("compiled-cache")))
        yield


def box(ymax: float | list[float], umax: float | list[float], nr: int = 1, nu: int = 1) -> Bounds:
    """Symmetric bounds |y| <= ymax, |u| <= umax."""
    y = np.broadcast_to(np.asarray(ymax, dtype=float), (nr,)).copy()
    u = np.broadcast_to(np.asarray(umax, dtype=float), (nu,)).copy()
    return Bounds(-y, y, -u, u)


def bounds_of(ymin: list[float], ymax: list[float], umin: list[float], umax: list[float]) -> Bounds:
    return Bounds(*(np.array(v, dtype=float) for v in (ymin, ymax, umin, umax)))


def fake_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every reading of the clock 1000 ns after the last: a timed call takes 1000 ns."""
    ticks = itertools.count(10**9, 1000)
    monkeypatch.setattr(relaxed_module.time, "perf_counter_ns", lambda: next(ticks))


def assert_one_call_timed_then_cleared(path, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    """A compute between two clock readings 1000 ns apart is timed 1000 ns; reset clears it."""
    path.reset(np.array([0.6]), np.array([0.5]), 1.0)
    fake_clock(monkeypatch)
    path.compute(np.array([0.6]), HALF, box(1.0, 1.0))
    monkeypatch.undo()
    assert path.solve_ns == 1000
    path.reset(np.array([0.6]), np.array([0.5]), 1.0)
    assert path.solve_ns == 0


# --------------------------------------------------------------------------------------
# The weights of eqs. 18-21, written from the paper and the Reading's documentation
# --------------------------------------------------------------------------------------


def distance(v, vmin, vmax, reading: Reading) -> np.ndarray:
    """'literal': min(|v - vmax|, |v - vmin|); 'guarded': the signed distance to
    [vmin, vmax], floored at guard_eps."""
    if reading.distance == "literal":
        return np.minimum(np.abs(v - vmax), np.abs(v - vmin))
    return np.maximum(np.minimum(v - vmin, vmax - v), reading.guard_eps)


def paper_weights(reading: Reading, alpha: float, y, y_prev, u1, u2, u3, w, b: Bounds):
    """q, r of eqs. 18-21 at instant k from y(k), y(k-1), u(k-1), u(k-2), u(k-3) and
    w(k+1): y^ = 2 y - y_prev, u^ = 2 u1 - u2, du^ = u1 - u2; c = 1 / d(u^);
    sigma = alpha + |y^ - w| / d(y^); q = e^(sigma c) or e^sigma c; r = c + |du^ - du^p|
    with du^p = u2 - u3 or du^."""
    y_hat, u_hat, du_hat = 2 * y - y_prev, 2 * u1 - u2, u1 - u2
    du_p = u2 - u3 if reading.previous_increment == "previous-increment" else du_hat
    c = 1.0 / distance(u_hat, b.umin, b.umax, reading)
    sigma = alpha + np.abs(y_hat - w) / distance(y_hat, b.ymin, b.ymax, reading)
    c_out = c if reading.c_rule == "paired" else np.full(len(y), c.max())
    q = np.exp(sigma * c_out) if reading.q_form == "exp-product" else np.exp(sigma) * c_out
    return q, c + np.abs(du_hat - du_p)


def plan_breaks(plant: Plant, N: int, q, r, x, w_tilde, u_p, b: Bounds) -> tuple[bool, bool]:
    """Whether the whole unconstrained miniser of eq. 14 (tests/reference.py's eq. 13)
    breaks an output or input bound over the horizon, with outputs by simulation. The
    margin is checked to be clear of the tolerance, so the answer is not a rounding."""
    H, F1, F2, F3 = eq13(plant.A, plant.B, plant.C, N, q, r)
    u_tilde = -np.linalg.solve(H, F1 @ x + F2 @ w_tilde.reshape(-1) + F3 @ u_p)
    moves = u_tilde.reshape(N, plant.nu)
    state, outputs = np.asarray(x, dtype=float), []
    for u in moves:
        state = plant.A @ state + plant.B @ u
        outputs.append(plant.C @ state)
    flags = []
    for v, lo, hi in ((np.array(outputs), b.ymin, b.ymax), (moves, b.umin, b.umax)):
        excess = np.maximum(v - hi, lo - v) / (1.0 + np.abs(hi))
        assert np.all(np.abs(excess) > 100 * VIOLATION_RTOL), "too close to a bound"
        flags.append(bool((excess > 0).any()))
    return flags[0], flags[1]


# --------------------------------------------------------------------------------------
# ConstantWeightMPC
# --------------------------------------------------------------------------------------

W3 = np.array([[0.8], [1.1], [1.3]])  # a varying reference over N = 3


def test_constant_weight_law_without_reset_starts_at_rest() -> None:
    # Source: eq. 14 by tests/reference.py with u(k-1) = 0, the at-rest start.
    law = Judged(ConstantWeightMPC(ONE, 3, [4.0], [1.0]), ONE)
    x = np.array([0.2])
    u = law.compute(x, W3, box(5.0, 5.0))
    ref, K_N = eq14_first_move(ONE.A, ONE.B, ONE.C, 3, [4.0], [1.0], x, W3.ravel(), [0.0])
    np.testing.assert_allclose(u, ref, rtol=1e-12)
    result = law.finish(x, W3, box(5.0, 5.0))
    np.testing.assert_allclose(result.K_N, K_N, rtol=1e-12)


def test_constant_weight_law_finish_before_any_compute_is_the_resting_step() -> None:
    # Before any compute the law holds u = 0 and has timed nothing: solve_us = 0, and the
    # plan is the minimiser from u(k-1) = 0 (x = 0, w = 0.8..1.3 < |y| <= 5: no break;
    # |u| <= 0.01 is broken by the plan, which needs u > 0 to reach w > 0).
    law = Judged(ConstantWeightMPC(ONE, 3, [4.0], [1.0]), ONE)
    result = law.finish(np.zeros(1), W3, box(5.0, 0.01))
    assert result.diagnostics == {"solve_us": 0.0, "plan_breaks_y": 0.0, "plan_breaks_u": 1.0}
    np.testing.assert_array_equal(result.u, [0.0])


def test_constant_weight_law_refuses_a_complex_input() -> None:
    law = Judged(ConstantWeightMPC(ONE, 3, [4.0], [1.0]), ONE)
    with pytest.raises(TypeError):
        law.reset(np.zeros(1), [0.5 + 1j])


def test_constant_weight_law_leaves_non_finite_data_to_the_check_after_the_clock() -> None:
    # The timed window checks nothing: a NaN reference gives a NaN input, not an error.
    law = Judged(ConstantWeightMPC(ONE, 3, [4.0], [1.0]), ONE)
    law.reset(np.zeros(1), np.zeros(1))
    u = law.compute(np.array([0.2]), np.array([[0.8], [np.nan], [1.3]]), box(5.0, 5.0))
    assert np.isnan(u).all()


def test_constant_weight_law_records_on_a_fake_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    # compute is timed between two clock readings 1000 ns apart: solve_us = 1000 / 1e3.
    # x = 0.2, u(k-1) = 0.1, w = 0.8..1.3 with |y| <= 0.9: the plan (u ~ 0.5) overshoots
    # nothing in u (|u| <= 5) but its outputs pass 0.9.
    law = Judged(ConstantWeightMPC(ONE, 3, [4.0], [1.0], preview=True), ONE)
    law.reset(np.zeros(1), [0.1])
    x, bounds = np.array([0.2]), box(0.9, 5.0)
    fake_clock(monkeypatch)
    result = law.step(x, W3, bounds)
    monkeypatch.undo()
    y_break, u_break = plan_breaks(ONE, 3, [4.0], [1.0], x, W3, [0.1], bounds)
    assert (y_break, u_break) == (True, False)
    assert result.diagnostics == {"solve_us": 1.0, "plan_breaks_y": 1.0, "plan_breaks_u": 0.0}
    assert result.status == "ok" and result.message == "" and not result.stop
    np.testing.assert_array_equal(result.q, [4.0])
    np.testing.assert_array_equal(result.r, [1.0])
    u, K_N = eq14_first_move(ONE.A, ONE.B, ONE.C, 3, [4.0], [1.0], x, W3.ravel(), [0.1])
    np.testing.assert_allclose(result.u, u, rtol=1e-12)
    np.testing.assert_allclose(result.K_N, K_N, rtol=1e-12)
    assert law.law.parameters() == {
        "type": "unconstrained",
        "path": "dense",
        "N": 3,
        "q": [4.0],
        "r": [1.0],
        "preview": True,
    }


# --------------------------------------------------------------------------------------
# RelaxedMPC: settings
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("alpha", [0.0, -1.0, INF, np.nan])
def test_relaxed_alpha_must_be_a_positive_number(alpha: float) -> None:
    with pytest.raises(InputError) as raised:
        Judged(RelaxedMPC(ONE, 3, alpha, PAPER_LITERAL), ONE)
    assert str(raised.value) == f"controller.alpha: expected a positive number, got {alpha!r}"


def test_relaxed_path_and_policy_must_be_known() -> None:
    with pytest.raises(InputError) as raised:
        Judged(RelaxedMPC(ONE, 3, 1.0, PAPER_LITERAL, path="fast"), ONE)
    expected = "controller.path: expected one of ['dense', 'riccati', 'compiled'], got 'fast'"
    assert str(raised.value) == expected
    with pytest.raises(InputError) as raised:
        Judged(RelaxedMPC(ONE, 3, 1.0, PAPER_LITERAL), ONE, Policy(on_law_failure="retry"))
    expected = "controller.on_law_failure: expected one of ('fallback', 'stop'), got 'retry'"
    assert str(raised.value) == expected


@pytest.mark.parametrize("path", ["dense", "riccati"])
def test_relaxed_parameters_and_solver_name(path: str) -> None:
    reading = READINGS["bounded"][0]
    law = Judged(RelaxedMPC(ONE, 3, 2.5, reading, path=path), ONE, Policy(on_law_failure="stop"))
    assert (law.path, law.solver) == (path, SOLVER_NAMES[path])
    assert SOLVER_NAMES == {
        "dense": "closed-form",
        "riccati": "closed-form-riccati",
        "compiled": "closed-form-compiled",
    }
    assert law.parameters()["on_law_failure"] == "stop"  # the judge's, in the manifest
    assert law.law.parameters() == {
        "type": "relaxed",
        "N": 3,
        "alpha": 2.5,
        "reading": {
            "q_form": "exp-times-c",
            "distance": "guarded",
            "guard_eps": 1e-3,
            "previous_increment": "previous-increment",
            "c_rule": "paired",
            "saturate_input": True,
            "preview": False,
            "arithmetic": "exact",
        },
        "path": path,
    }


# --------------------------------------------------------------------------------------
# RelaxedMPC: steps against eqs. 14 and 18-21
# --------------------------------------------------------------------------------------

# Four steps of TWO: states, references w(k+1..k+3) with distinct rows, bounds.
STEPS = [
    (
        [0.3, -0.2],
        [[0.5, -0.4], [0.7, -0.3], [0.9, -0.1]],
        bounds_of([-1.0, -1.2], [1.2, 1.0], [-0.3, -0.4], [0.35, 0.3]),
    ),
    (
        [0.4, -0.1],
        [[0.6, -0.2], [1.6, 0.1], [0.4, 0.3]],
        bounds_of([-1.0, -1.2], [1.2, 1.0], [-2.0, -2.0], [2.0, 2.0]),
    ),
    (
        [0.1, 0.2],
        [[-0.3, 0.5], [-0.5, 0.6], [-0.2, 0.4]],
        bounds_of([-0.9, -1.1], [1.3, 0.45], [-1.5, -1.8], [1.9, 1.6]),
    ),
    (
        [-0.2, 0.3],
        [[0.0, 0.2], [0.3, 0.0], [0.1, -0.3]],
        bounds_of([-0.5, -0.6], [0.5, 0.45], [-3.0, -3.0], [3.0, 3.0]),
    ),
]
X0, U0 = np.array([0.25, -0.15]), np.array([0.05, -0.1])
CUSTOM = Reading(
    q_form="exp-times-c",
    distance="guarded",
    guard_eps=0.05,
    previous_increment="same-increment",
    c_rule="max",
    saturate_input=True,
)


@pytest.mark.parametrize("reading", [PAPER_LITERAL, CUSTOM], ids=["literal", "custom"])
@pytest.mark.parametrize("path", ALL_PATHS)
def test_relaxed_steps_are_eqs_14_and_18_to_21(
    path: str, reading: Reading, compiled_cache: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Per step: q, r from the history (y(-1) = C x0, u(-1..-3) = u0, then the applied
    # inputs) by eqs. 18-21 above; u and K_N the minimiser of eq. 14 for those weights
    # (clipped under saturation); the plan's bound crossings; solve_us on a fake clock.
    alpha = 1.3
    law = Judged(RelaxedMPC(TWO, 3, alpha, reading, path=path), TWO)
    law.reset(X0, U0)
    y_prev, inputs = TWO.C @ X0, [U0, U0, U0]  # u(k-1), u(k-2), u(k-3)
    seen_breaks = set()
    for k, (x, w, b) in enumerate(STEPS):
        x, w = np.array(x), np.array(w)
        y = TWO.C @ x
        q, r = paper_weights(reading, alpha, y, y_prev, *inputs, w[0], b)
        fake_clock(monkeypatch)
        result = law.step(x, w, b)
        monkeypatch.undo()
        label = f"{path} step {k}"
        np.testing.assert_allclose(result.q, q, rtol=1e-12, err_msg=label)
        np.testing.assert_allclose(result.r, r, rtol=1e-12, err_msg=label)
        u, K_N = eq14_first_move(TWO.A, TWO.B, TWO.C, 3, q, r, x, w.ravel(), inputs[0])
        if reading.saturate_input:
            u = np.clip(u, b.umin, b.umax)
        np.testing.assert_allclose(result.u, u, rtol=1e-9, atol=1e-12, err_msg=label)
        np.testing.assert_allclose(result.K_N, K_N, rtol=1e-9, atol=1e-12, err_msg=label)
        breaks = plan_breaks(TWO, 3, q, r, x, w, inputs[0], b)
        seen_breaks.add((k == 0, breaks))
        assert result.status == "ok" and result.message == "" and not result.stop
        assert result.diagnostics == {
            "solve_us": 1.0,
            "plan_breaks_y": float(breaks[0]),
            "plan_breaks_u": float(breaks[1]),
        }, label
        y_prev, inputs = y, [result.u, inputs[0], inputs[1]]
    assert (True, (False, True)) in seen_breaks  # step 0's plan breaks an input bound


# --------------------------------------------------------------------------------------
# RelaxedMPC: law failures
# --------------------------------------------------------------------------------------

# ONE from x0 = 1 = ymax with w = 0.5 and u0 = 0.5 in |u| <= 1 (the literal reading):
# y^ = 2 y - y(-1) = 1 lies on ymax, so d(y^) = 0 and sigma = inf: q = e^(inf c) = inf,
# while u^ = 2 u0 - u0 = 0.5 gives d(u^) = 0.5, c = 2 and r = c + |0 - 0| = 2 (finite).
AT_BOUND = np.array([1.0])
HALF = np.full((3, 1), 0.5)


@pytest.mark.parametrize("path", ALL_PATHS)
def test_non_finite_weights_fall_back_and_the_next_step_follows(
    path: str, compiled_cache: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    # 'fallback': the previous input u0 = 0.5, clipped to |u| <= 1, is applied, the step
    # is 'law-failed' with its weights and message, and it replaces u(0) in the history:
    # at k = 1 (x = 0.6, y(0) = 1) u(k-1) = u(k-2) = u(k-3) = 0.5, so eqs. 18-21 give
    # y^ = 0.2, sigma = 1 + 0.3 / 0.8, u^ = 0.5, c = 2: q = e^2.75, r = 2; u(1) is eq. 14
    # from u(k-1) = 0.5.
    law = Judged(RelaxedMPC(ONE, 3, 1.0, PAPER_LITERAL, path=path), ONE)
    law.reset(AT_BOUND, [0.5])
    bounds = box(1.0, 1.0)
    fake_clock(monkeypatch)
    with np.errstate(all="ignore"):
        failed = law.step(AT_BOUND, HALF, bounds)
    monkeypatch.undo()
    assert failed.status == "law-failed" and failed.message == "non-finite weights"
    assert not failed.stop and failed.K_N is None
    assert failed.diagnostics == {"solve_us": 1.0}
    np.testing.assert_array_equal(failed.u, [0.5])
    np.testing.assert_array_equal(failed.q, [INF])
    np.testing.assert_array_equal(failed.r, [2.0])

    x = np.array([0.6])
    result = law.step(x, HALF, bounds)
    assert result.status == "ok"
    np.testing.assert_allclose(result.q, [math.exp(2.75)], rtol=1e-12)
    np.testing.assert_allclose(result.r, [2.0], rtol=1e-12)
    u, K_N = eq14_first_move(ONE.A, ONE.B, ONE.C, 3, result.q, [2.0], x, HALF.ravel(), [0.5])
    np.testing.assert_allclose(result.u, u, rtol=1e-9)
    np.testing.assert_allclose(result.K_N, K_N, rtol=1e-9)
    breaks = plan_breaks(ONE, 3, result.q, [2.0], x, HALF, [0.5], bounds)
    assert result.diagnostics["plan_breaks_u"] == float(breaks[1])


@pytest.mark.parametrize("path", ["dense", "riccati"])
def test_non_finite_weights_stop_the_run_under_the_stop_policy(path: str) -> None:
    # 'stop': no input (NaN, one per input), the weights and the message recorded, stop.
    law = Judged(
        RelaxedMPC(ONE, 3, 1.0, PAPER_LITERAL, path=path), ONE, Policy(on_law_failure="stop")
    )
    law.reset(AT_BOUND, [0.5])
    with np.errstate(all="ignore"):
        result = law.step(AT_BOUND, HALF, box(1.0, 1.0))
    assert result.status == "law-failed" and result.message == "non-finite weights"
    assert result.stop is True and result.K_N is None and result.diagnostics == {}
    assert result.u.dtype == float and result.u.shape == (1,) and np.isnan(result.u).all()
    np.testing.assert_array_equal(result.q, [INF])
    np.testing.assert_array_equal(result.r, [2.0])


@pytest.mark.parametrize("path", [p for p in ALL_PATHS if p != "riccati"])
def test_finite_weights_with_a_non_finite_input_fall_back(path: str, compiled_cache: None) -> None:
    # HIDDEN at x = (0, 1e308): y = x1 = 0 (as at rest), so the weights are moderate
    # (q = e^(1 + 0.5) * 1, r = 1 for w = 0.5, |y|, |u| <= 1, u0 = 0), but the free
    # response C A x = 0.5 * 0 + 1e308 times the weights overflows: u is not finite. The
    # step is 'law-failed' with 'non-finite input' and the previous input 0 is applied.
    reading = READINGS["guarded"][0]
    # Double arithmetic: exact arithmetic solves such a step again by the stiff solver.
    law = Judged(
        RelaxedMPC(HIDDEN, 3, 1.0, replace(reading, arithmetic="double"), path=path), HIDDEN
    )
    law.reset(np.zeros(2), np.zeros(1))
    with np.errstate(all="ignore"):
        result = law.step(np.array([0.0, 1e308]), HALF, box(1.0, 1.0))
    assert result.status == "law-failed" and result.message == "non-finite input"
    np.testing.assert_array_equal(result.u, [0.0])
    np.testing.assert_allclose(result.q, [math.exp(1.5)], rtol=1e-12)
    np.testing.assert_allclose(result.r, [1.0], rtol=1e-12)


@pytest.mark.parametrize("path", [p for p in ALL_PATHS if p != "dense"])
def test_weights_near_overflow_keep_the_recursions_answer(path: str, compiled_cache: None) -> None:
    # x+ = 0.9 x + u from x0 = x = 0.5 = w, u0 = 1 = umax, guard_eps = 1e-300: y^ = w, so
    # sigma = alpha = 17.7; u^ = 1 sits on umax, d(u^) = 1e-300, c = 1e300: q = e^17.7 c
    # ~ 4.9e307, r = c. Both finite, but the dense H = 2 q (C Psi)'(C Psi) + ... overflows
    # (its (1, 1) entry is 2 q (1 + 0.81 + 0.6561)): no plan to check (NaN flags), while the
    # square-root recursion answers, and its u and K_N stand. Reference: eq. 14 for the
    # weights divided by c (a constant factor of J leaves its minimiser).
    plant = make_plant(np.array([[0.9]]), np.array([[1.0]]), np.array([[1.0]]))
    reading = Reading(
        q_form="exp-times-c", distance="guarded", guard_eps=1e-300, arithmetic="double"
    )
    law = Judged(RelaxedMPC(plant, 3, 17.7, reading, path=path), plant)
    law.reset(np.array([0.5]), np.array([1.0]))
    with np.errstate(all="ignore"):
        result = law.step(np.array([0.5]), HALF, box(1.0, 1.0))
    assert result.status == "ok"
    np.testing.assert_allclose(result.q, [math.exp(17.7) * 1e300], rtol=1e-12)
    np.testing.assert_allclose(result.r, [1e300], rtol=1e-12)
    assert result.q[0] > np.finfo(float).max / (2 * 2.4661)  # H overflows
    u, K_N = eq14_first_move(
        plant.A, plant.B, plant.C, 3, [math.exp(17.7)], [1.0], [0.5], HALF.ravel(), [1.0]
    )
    np.testing.assert_allclose(result.u, u, rtol=1e-9)
    np.testing.assert_allclose(result.K_N, K_N, rtol=1e-9)
    assert set(result.diagnostics) == {"solve_us", "plan_breaks_y", "plan_breaks_u"}
    assert np.isnan(result.diagnostics["plan_breaks_y"])
    assert np.isnan(result.diagnostics["plan_breaks_u"])


def test_relaxed_reset_reads_numbers_of_any_kind() -> None:
    # u0 as exact decimals is the same start as u0 as floats; reference: eq. 14 and the
    # weights of eqs. 18-21 from u(k-1..k-3) = 0.5.
    law = Judged(RelaxedMPC(ONE, 3, 1.0, PAPER_LITERAL), ONE)
    law.reset([Decimal("0.6")], [Decimal("0.5")])
    x, bounds = np.array([0.6]), box(1.0, 1.0)
    result = law.step(x, HALF, bounds)
    q, r = paper_weights(PAPER_LITERAL, 1.0, x, x, *[np.array([0.5])] * 3, 0.5, bounds)
    np.testing.assert_allclose(result.q, q, rtol=1e-12)
    u, _ = eq14_first_move(ONE.A, ONE.B, ONE.C, 3, q, r, x, HALF.ravel(), [0.5])
    np.testing.assert_allclose(result.u, u, rtol=1e-9)
    breaks = plan_breaks(ONE, 3, q, r, x, HALF, [0.5], bounds)
    assert result.diagnostics["plan_breaks_y"] == float(breaks[0])
    assert result.diagnostics["plan_breaks_u"] == float(breaks[1])


# --------------------------------------------------------------------------------------
# relaxed_paths: the paths behind RelaxedMPC
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["dense", "riccati"])
def test_a_numpy_path_times_only_its_computes(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    path = PATHS[name](ONE, 3, PAPER_LITERAL, DensePath(ONE, 3))
    assert (path.name, path.solver) == (name, SOLVER_NAMES[name])
    assert path.solve_ns == 0
    with pytest.raises(AssertionError) as raised:
        path.answer()
    assert str(raised.value) == "compute() first"
    assert_one_call_timed_then_cleared(path, monkeypatch)
    with pytest.raises(AssertionError):
        path.answer()


@pytest.mark.parametrize("name", ["dense", "riccati"])
def test_a_numpy_path_refuses_complex_history(name: str) -> None:
    path = PATHS[name](ONE, 3, PAPER_LITERAL, DensePath(ONE, 3))
    with pytest.raises(TypeError):
        path.reset([0.6 + 1j], [0.5], 1.0)
    with pytest.raises(TypeError):
        path.reset([0.6], [0.5 + 1j], 1.0)


@pytest.mark.parametrize("name", ["dense", "riccati"])
def test_a_numpy_path_reads_the_plants_C_as_floats(name: str) -> None:
    # Plant keeps its matrices as given (it only checks them): a C held as an object
    # array of Python floats gives the same step as the float C, by eqs. 18-21 and 14.
    plant = make_plant(ONE.A, ONE.B, np.array([[1.0]], dtype=object))
    path = PATHS[name](plant, 3, PAPER_LITERAL, DensePath(ONE, 3))
    x, bounds = np.array([0.6]), box(1.0, 1.0)
    path.reset(x, np.array([0.5]), 1.0)
    u = path.compute(x, HALF, bounds)
    q, r = paper_weights(PAPER_LITERAL, 1.0, x, x, *[np.array([0.5])] * 3, 0.5, bounds)
    np.testing.assert_allclose(path.answer().q, q, rtol=1e-12)
    reference, _ = eq14_first_move(ONE.A, ONE.B, ONE.C, 3, q, r, x, HALF.ravel(), [0.5])
    np.testing.assert_allclose(u, reference, rtol=1e-9)


@pytest.mark.parametrize("name", [p for p in ALL_PATHS if p != "dense"])
def test_a_recursive_path_answers_its_own_gain(name: str, compiled_cache: None) -> None:
    # The Riccati recursion (in numpy or in C) gives K_N with u, not left to the dense
    # gain after the clock: both are eq. 14's, for the weights eqs. 18-21 give at
    # x = y(-1) = 0.6, u0 = 0.5.
    path = PATHS[name](ONE, 3, PAPER_LITERAL, DensePath(ONE, 3))
    x, bounds = np.array([0.6]), box(1.0, 1.0)
    path.reset(x, np.array([0.5]), 1.0)
    path.compute(x, HALF, bounds)
    answer = path.answer()
    q, r = paper_weights(PAPER_LITERAL, 1.0, x, x, *[np.array([0.5])] * 3, 0.5, bounds)
    u, K_N = eq14_first_move(ONE.A, ONE.B, ONE.C, 3, q, r, x, HALF.ravel(), [0.5])
    assert answer.status == "ok" and answer.K_N is not None
    np.testing.assert_allclose(answer.K_N, K_N, rtol=1e-9)
    np.testing.assert_allclose(answer.u, u, rtol=1e-9)
    np.testing.assert_allclose(answer.q, q, rtol=1e-12)


@pytest.mark.skipif(not COMPILED_OK, reason="no C compiler")
def test_the_compiled_path_times_only_its_calls(
    compiled_cache: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A new path has timed nothing and answers its zeroed buffers (double arithmetic: zero
    # weights, not zero log-weights); a call is timed between two clock readings 1000 ns
    # apart; reset clears the time.
    double = replace(PAPER_LITERAL, arithmetic="double")
    path = PATHS["compiled"](ONE, 3, double, DensePath(ONE, 3))
    assert (path.name, path.solver) == ("compiled", SOLVER_NAMES["compiled"])
    assert path.solve_ns == 0
    answer = path.answer()
    assert answer.status == "ok"
    for value in (answer.u, answer.K_N, answer.q, answer.r):
        assert value is not None and not value.any()
    assert_one_call_timed_then_cleared(path, monkeypatch)


def test_without_a_compiler_the_compiled_path_is_the_dense_one(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # CC names no executable and the cache is empty: one warning, then the dense path.
    # (The package's logger only goes to caplog's handler here, whatever an earlier test
    # configured: run-study's logging does not propagate.)
    monkeypatch.setenv("CC", "/nonexistent/cc")
    monkeypatch.setenv("MPCBENCH_CACHE", str(tmp_path))
    monkeypatch.setattr(logging.getLogger("mpcbench"), "handlers", [caplog.handler])
    monkeypatch.setattr(logging.getLogger("mpcbench"), "propagate", False)
    with caplog.at_level(logging.WARNING, logger="mpcbench"):
        law = Judged(RelaxedMPC(ONE, 3, 1.0, PAPER_LITERAL, path="compiled"), ONE)
    assert (law.path, law.solver) == ("dense", "closed-form")
    assert [(r.name, r.levelname, r.getMessage()) for r in caplog.records] == [
        (
            "mpcbench",
            "WARNING",
            "relaxed law: compiled path unavailable (compiled fast path: "
            "CC='/nonexistent/cc' is not an executable); using the dense path",
        )
    ]
    x, bounds = np.array([0.6]), box(1.0, 1.0)
    law.reset(x, np.array([0.5]))
    result = law.step(x, HALF, bounds)
    q, r = paper_weights(PAPER_LITERAL, 1.0, x, x, *[np.array([0.5])] * 3, 0.5, bounds)
    u, _ = eq14_first_move(ONE.A, ONE.B, ONE.C, 3, q, r, x, HALF.ravel(), [0.5])
    np.testing.assert_allclose(result.u, u, rtol=1e-9)


# --------------------------------------------------------------------------------------
# An ill-conditioned step: weights spanning more than 1e16
# --------------------------------------------------------------------------------------

# One output, two inputs with equal effect: y+ = 0.5 x + u1 + u2, N = 1, c_rule 'max'.
WIDE = make_plant(np.array([[0.5]]), np.array([[1.0, 1.0]]), np.array([[1.0]]))
WIDE_READING = Reading(q_form="exp-times-c", distance="guarded", c_rule="max", saturate_input=True)
WIDE_ALPHA = 42.3
WIDE_BOUNDS = box(5.0, 1.0, nu=2)


def wide_minimiser(q: float, r: float, x: float, w: float, u_p: float):
    """u(k) and K_N of J = q (y+ - w)^2 + r |u - u_p|^2 for WIDE with u_p = (u_p, u_p), by
    hand: dJ/du_j = 2 q e + 2 r (u_j - u_p) = 0 with e = a x + u1 + u2 - w, so
    u_j = u_p - q e / r and e = (a x + 2 u_p - w) / (1 + 2 q / r); K_N = q a / (r + 2 q)."""
    e = (0.5 * x + 2 * u_p - w) / (1 + 2 * q / r)
    return np.full(2, u_p - q * e / r), np.full((2, 1), q * 0.5 / (r + 2 * q))


@pytest.mark.parametrize("path", ALL_PATHS)
def test_wide_weights_are_solved_and_flagged_ill_conditioned(
    path: str, compiled_cache: None
) -> None:
    # k = 0 from x0 = -2.6 at x = 0.2 with w = 3: y^ = 0.4 + 2.6 = 3 = w, so sigma = alpha;
    # u0 = 0 in |u| <= 1: c = 1, r = (1, 1), q = e^42.3 ~ 2.3e18. H = 2 (q b b' + R)
    # rounds to 2q [[1, 1], [1, 1]] (2 r is below half an ulp of 2q), which Cholesky
    # cannot factor (checked here on this LAPACK and, for the compiled path, in the C):
    # the minimiser u = 1.45 each comes by least squares, flagged, then clipped to 1.
    # k = 1 at x = 0.3, w = 0.4 (y^ = 0.6 - 0.2 = w again): the history holds the clipped
    # u(0) = (1, 1), so u^ = 2 lies past umax: d = guard_eps, c = 1000, q = 1000 e^42.3,
    # r = c + |du^ - du^p| = 1000 + |1 - 0| = 1001; the output needs u1 + u2 = 0.4 - 0.15.
    q = math.exp(WIDE_ALPHA)
    H = np.full((2, 2), 2 * q)
    assert np.array_equal(H + 2.0 * np.eye(2), H)  # R is lost in H
    if dposv(H, np.ones(2))[2] == 0:
        pytest.skip("this LAPACK factors the rounded H")
    x0, x, w = np.array([-2.6]), np.array([0.2]), np.array([[3.0]])
    if path == "compiled":
        raw = CompiledPath(WIDE, 1, WIDE_READING)
        raw.reset(x0, np.zeros(2), WIDE_ALPHA)
        raw.compute(x, w, *vars(WIDE_BOUNDS).values())
        if np.isfinite(raw.u).all():
            pytest.skip("this C factors the rounded stage matrix")
    law = Judged(RelaxedMPC(WIDE, 1, WIDE_ALPHA, WIDE_READING, path=path), WIDE)
    law.reset(x0, np.zeros(2))
    result = law.step(x, w, WIDE_BOUNDS)
    u, K_N = wide_minimiser(q, 1.0, 0.2, 3.0, 0.0)
    assert result.status == "ill-conditioned"
    np.testing.assert_allclose(result.q, [q], rtol=1e-12)
    np.testing.assert_array_equal(result.r, [1.0, 1.0])
    np.testing.assert_allclose(u, 1.45, rtol=1e-12)
    np.testing.assert_array_equal(result.u, [1.0, 1.0])
    np.testing.assert_allclose(result.K_N, K_N, rtol=1e-6)
    # the plan u = (1.45, 1.45) breaks |u| <= 1; its y = 0.1 + 2.9 = 3 is inside |y| <= 5
    assert result.diagnostics["plan_breaks_y"] == 0.0
    assert result.diagnostics["plan_breaks_u"] == 1.0

    result = law.step(np.array([0.3]), np.array([[0.4]]), WIDE_BOUNDS)
    y, y_prev, u1, u2 = np.array([0.3]), np.array([0.2]), np.ones(2), np.zeros(2)
    q1, r1 = paper_weights(WIDE_READING, WIDE_ALPHA, y, y_prev, u1, u2, u2, 0.4, WIDE_BOUNDS)
    np.testing.assert_allclose(result.q, q1, rtol=1e-12)
    np.testing.assert_allclose(q1, [1000 * q], rtol=1e-12)
    np.testing.assert_allclose(result.r, r1, rtol=1e-12)
    np.testing.assert_allclose(r1, [1001.0, 1001.0], rtol=1e-12)
    assert result.u.sum() == pytest.approx(0.25, rel=1e-6)
