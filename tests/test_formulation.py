"""The CasADi formulation against eq. 13 in numpy, and the relaxed weights on hand-worked points."""

from __future__ import annotations

import math
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest
from reference import eq13, random_plant

from mpcbench.errors import InputError
from mpcbench.formulations.qp import export_qp, parameter_symbols
from mpcbench.formulations.relaxed import (
    PAPER_LITERAL,
    READINGS,
    Reading,
    cost_function,
    qp_terms,
    reading_from_spec,
    weights_function,
)
from mpcbench.model import Plant


def make_plant(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> Plant:
    n, nu, nr = A.shape[0], B.shape[1], C.shape[0]
    return Plant(
        name="random",
        A=A,
        B=B,
        C=C,
        Ts=1.0,
        state_names=tuple(f"x{i}" for i in range(n)),
        state_units=("-",) * n,
        input_names=tuple(f"u{i}" for i in range(nu)),
        input_units=("-",) * nu,
        output_names=tuple(f"y{i}" for i in range(nr)),
        output_units=("-",) * nr,
    )


CASES = [(2, 1, 1, 1), (3, 2, 2, 10), (4, 2, 2, 20), (5, 3, 2, 6), (3, 1, 3, 4), (2, 2, 1, 8)]


@pytest.mark.parametrize(("n", "nu", "nr", "N"), CASES)
def test_qp_terms_equal_eq13(n: int, nu: int, nr: int, N: int) -> None:
    # Source: eq. 13 (the paper's section 2), evaluated by tests/reference.py in numpy.
    rng = np.random.default_rng(100 * n + 10 * nu + N)
    A, B, C = random_plant(rng, n, nu, nr)
    q, r = rng.uniform(0.1, 50.0, nr), rng.uniform(0.1, 5.0, nu)
    H, F1, F2, F3 = (np.asarray(M) for M in qp_terms(make_plant(A, B, C), N)(q, r))
    for ours, ref in zip((H, F1, F2, F3), eq13(A, B, C, N, q, r), strict=True):
        assert ours.shape == ref.shape
        np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)))


def test_cost_is_the_quadratic_form_of_eq13() -> None:
    # J(u~) - J(0) = 1/2 u~'H u~ + (F1 x + F2 w~ + F3 u_p)'u~ for a random point.
    rng = np.random.default_rng(7)
    A, B, C = random_plant(rng, 3, 2, 2)
    N = 5
    q, r = rng.uniform(0.5, 3, 2), rng.uniform(0.5, 3, 2)
    U, x, W, up = (
        rng.standard_normal(10),
        rng.standard_normal(3),
        rng.standard_normal(10),
        rng.standard_normal(2),
    )
    J = cost_function(make_plant(A, B, C), N)
    H, F1, F2, F3 = eq13(A, B, C, N, q, r)
    delta = float(J(U, x, W, up, q, r)) - float(J(np.zeros(10), x, W, up, q, r))
    assert delta == pytest.approx(0.5 * U @ H @ U + (F1 @ x + F2 @ W + F3 @ up) @ U, rel=1e-10)


# Hand-worked point (the paper's eqs. 18-21, causal indexing), alpha = 2:
#   y(k) = 0.5, y(k-1) = 0.3   -> y^ = 0.7; w = 1.0; y in [-1, 1]
#   distance(y^) = min(|0.7 - 1|, |0.7 + 1|) = 0.3 -> sigma = 2 + 0.3/0.3 = 3
#   u(k-1) = 0.4, u(k-2) = 0.2, u(k-3) = 0.1 -> u^ = 0.6, du^ = 0.2, du^p = 0.1
#   distance(u^) = min(|0.6 - 1|, |0.6 + 1|) = 0.4 -> c = 2.5
INTERIOR = dict(y=0.5, y_prev=0.3, u1=0.4, u2=0.2, u3=0.1, w=1.0)


def weights(reading: Reading, y, y_prev, u1, u2, u3, w, alpha=2.0, nu: int = 1):
    f = weights_function(1, nu, reading)
    q, r = f(y, y_prev, u1, u2, u3, w, -1.0, 1.0, -np.ones(nu), np.ones(nu), alpha)
    return np.asarray(q).ravel(), np.asarray(r).ravel()


def test_weights_literal_interior_point() -> None:
    q, r = weights(PAPER_LITERAL, **INTERIOR)
    assert q[0] == pytest.approx(math.exp(3 * 2.5), rel=1e-12)  # q = e^(sigma c)
    assert r[0] == pytest.approx(2.5 + abs(0.2 - 0.1), rel=1e-12)  # r = c + |du^ - du^p|


def test_weights_exp_times_c_and_same_increment() -> None:
    reading = replace(PAPER_LITERAL, q_form="exp-times-c", previous_increment="same-increment")
    q, r = weights(reading, **INTERIOR)
    assert q[0] == pytest.approx(math.exp(3) * 2.5, rel=1e-12)  # q = e^sigma * c
    assert r[0] == pytest.approx(2.5, rel=1e-12)  # du^p = du^: the increment term vanishes


def test_guarded_equals_literal_inside_the_bounds() -> None:
    guarded = replace(PAPER_LITERAL, distance="guarded")
    np.testing.assert_allclose(
        weights(guarded, **INTERIOR), weights(PAPER_LITERAL, **INTERIOR), rtol=1e-12
    )


def test_weights_on_a_bound() -> None:
    # y(k) = 0.6, y(k-1) = 0.2 -> y^ = 1.0, exactly on ymax; w = 0.5 so |y^ - w| = 0.5.
    point = dict(INTERIOR, y=0.6, y_prev=0.2, w=0.5)
    q, _ = weights(replace(PAPER_LITERAL, q_form="exp-times-c"), **point)
    assert math.isinf(q[0])  # literal distance 0: 0.5 / 0 -> sigma = inf
    eps = 1e-3
    guarded = replace(PAPER_LITERAL, q_form="exp-times-c", distance="guarded", guard_eps=eps)
    q, _ = weights(guarded, **point)
    assert q[0] == pytest.approx(math.exp(2 + 0.5 / eps) * 2.5, rel=1e-9)  # distance floored at eps


def test_weights_outside_a_bound() -> None:
    # y(k) = 1.0, y(k-1) = 0.5 -> y^ = 1.5, 0.5 above ymax; w = 0.5 so |y^ - w| = 1.0.
    point = dict(INTERIOR, y=1.0, y_prev=0.5, w=0.5)
    literal = replace(PAPER_LITERAL, q_form="exp-times-c")
    q, _ = weights(literal, **point)
    # literal distance grows again outside: min(|1.5 - 1|, |1.5 + 1|) = 0.5 -> sigma = 2 + 2 = 4
    assert q[0] == pytest.approx(math.exp(4) * 2.5, rel=1e-12)
    q, _ = weights(replace(literal, distance="guarded", guard_eps=0.01), **point)
    # guarded: signed distance -0.5, floored at 0.01 -> sigma = 2 + 1/0.01 = 102
    assert q[0] == pytest.approx(math.exp(102) * 2.5, rel=1e-9)


def test_max_rule_for_more_inputs_than_outputs() -> None:
    # nr = 1, nu = 2: c of input 1 = 2.5 (as above); input 2 at u^ = 0.9 -> c = 1/0.1 = 10.
    f = weights_function(1, 2, replace(PAPER_LITERAL, q_form="exp-times-c", c_rule="max"))
    q, r = f(0.5, 0.3, [0.4, 0.5], [0.2, 0.1], [0.1, 0.1], 1.0, -1.0, 1.0, [-1, -1], [1, 1], 2.0)
    assert float(q) == pytest.approx(math.exp(3) * 10, rel=1e-12)
    np.testing.assert_allclose(np.asarray(r).ravel(), [2.6, 10 + abs(0.4 - 0.0)], rtol=1e-12)


def test_paired_rule_needs_square_plant() -> None:
    with pytest.raises(InputError, match="c_rule"):
        weights_function(1, 2, PAPER_LITERAL)


def test_named_readings_and_overrides() -> None:
    assert READINGS["paper-literal"][0] == Reading()
    bounded = READINGS["bounded"][0]
    assert (bounded.q_form, bounded.distance, bounded.saturate_input) == (
        "exp-times-c",
        "guarded",
        True,
    )
    custom = reading_from_spec({"base": "bounded", "preview": True})
    assert custom == replace(bounded, preview=True)
    with pytest.raises(InputError, match="reading.q_form"):
        Reading(q_form="exp")
    with pytest.raises(InputError, match="unknown fields"):
        reading_from_spec({"bogus": 1})


@pytest.mark.parametrize("depends", ["Hessian", "constraint matrix"])
def test_export_qp_refuses_data_that_depend_on_the_parameters(depends: str) -> None:
    """A cost p_x z'z has the Hessian 2 p_x I, a row u_prev z_1 the gradient u_prev: not a
    constant-weight QP. export_qp names the formulation and the matrix instead of failing
    later inside CasADi."""
    plant = make_plant(np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]))
    p = parameter_symbols(plant, 2)
    z = ca.SX.sym("z", 2)
    J = p["x"][0] * ca.sumsqr(z) if depends == "Hessian" else ca.sumsqr(z)
    g = p["u_prev"][0] * z[0] if depends == "constraint matrix" else z[0]
    box = (-ca.inf * ca.SX.ones(2), ca.inf * ca.SX.ones(2))
    with pytest.raises(InputError, match=f"formulation toy: the {depends} depends"):
        export_qp("toy", z, p, J, g, (ca.SX(-1.0), ca.SX(1.0)), box)
