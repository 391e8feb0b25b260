"""mpcbench/formulations: the settings' checks and records, the names a formulation
reports, and the paper's cost J at a point worked out by hand (docs/testing.md: the
mutants these kill)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from test_formulation import make_plant

from mpcbench.errors import InputError
from mpcbench.formulations.alamir import AlamirSettings, alamir_condensed
from mpcbench.formulations.alamir_sparse import alamir_sparse, sparse_layout
from mpcbench.formulations.qp import AffineStep, StepData, export_qp, parameter_symbols
from mpcbench.formulations.relaxed import (
    READINGS,
    Reading,
    cost_function,
    qp_terms,
    reading_from_spec,
    weights_function,
)
from mpcbench.formulations.wang import WangSettings, wang_delta_u

PLANT = make_plant(np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]))  # x+ = 0.5 x + u


@pytest.mark.parametrize("Nc", [0, 4, True, 2.0])
def test_wang_control_horizon_must_be_an_integer_in_1_to_N(Nc: object) -> None:
    with pytest.raises(InputError) as raised:
        WangSettings.checked(PLANT, 3, [1], [1], Nc=Nc)  # type: ignore[arg-type]
    assert str(raised.value) == f"controller.Nc: expected an integer 1 <= Nc <= N = 3, got {Nc!r}"


@pytest.mark.parametrize(
    ("bounds", "message"),
    [
        ({"dumin": [0.5]}, "controller.dumin <= 0 <= controller.dumax expected"),
        ({"dumax": [-0.5]}, "controller.dumin <= 0 <= controller.dumax expected"),
        ({"dumin": [-1, -1]}, "controller.dumin: expected 1 numbers, got 2"),
        ({"dumax": [1, 1]}, "controller.dumax: expected 1 numbers, got 2"),
    ],
)
def test_wang_increment_bounds_must_hold_zero(bounds: dict[str, object], message: str) -> None:
    with pytest.raises(InputError) as raised:
        WangSettings.checked(PLANT, 3, [1], [1], **bounds)  # type: ignore[arg-type]
    assert str(raised.value) == message


def test_wang_records_its_settings_and_plan_layout() -> None:
    # Zero increment bounds are allowed (0 is in [0, 0]). With Nc = 2 and nu = 1 the plan
    # holds two increments, at offsets 0 and 1.
    settings = WangSettings.checked(PLANT, 3, [2], [5], Nc=2, dumin=[0], dumax=[0])
    assert settings.as_dict() == {
        "N": 3,
        "Nc": 2,
        "q": [2.0],
        "r": [5.0],
        "dumin": [0.0],
        "dumax": [0.0],
    }
    formulation = wang_delta_u(PLANT, settings)
    assert (formulation.name, formulation.input_offsets) == ("wang", (0, 1))
    assert formulation.settings == {"formulation": "wang", **settings.as_dict()}


@pytest.mark.parametrize("soft", [False, True])
def test_alamir_records_its_name_and_settings(soft: bool) -> None:
    settings = AlamirSettings.checked(PLANT, 2, [3], [4], soft_outputs=soft)
    expected = {
        "N": 2,
        "q": [3.0],
        "r": [4.0],
        "soft_outputs": soft,
        "slack_l1": 1e4,
        "slack_l2": 1e5,
    }
    assert settings.as_dict() == expected
    suffix = "-soft" if soft else ""
    assert alamir_condensed(PLANT, settings).name == f"alamir{suffix}"
    sparse = alamir_sparse(PLANT, settings)
    assert sparse.settings == {"formulation": f"alamir-sparse{suffix}", **expected}


@pytest.mark.parametrize("N", [0, 2.0])
def test_sparse_layout_needs_a_positive_integer_horizon(N: object) -> None:
    with pytest.raises(InputError) as raised:
        sparse_layout(PLANT, N, False)  # type: ignore[arg-type]
    assert str(raised.value) == f"alamir-sparse: horizon N must be a positive integer, got {N!r}"


def test_sparse_layout_of_one_step() -> None:
    # N = 1: z = [u0; x1] (no slack), one move block at offset 0.
    assert sparse_layout(PLANT, 1, False).u == (0,)


def test_guard_eps_must_be_positive() -> None:
    with pytest.raises(InputError) as raised:
        Reading(guard_eps=0.0)
    assert str(raised.value) == "reading.guard_eps: expected a positive number, got 0.0"


def test_cost_by_hand_and_the_functions_interface() -> None:
    # N = 1, x = 2, u = 1: x(k+1) = 0.5 * 2 + 1 = 2, error 2 - w = 1.5, move u - u_p = 0.75;
    # J = q 1.5^2 + r 0.75^2 = 3 * 2.25 + 5 * 0.5625 = 9.5625. At zero, J = 0.
    J = cost_function(PLANT, 1)
    assert J.name_in() == ["u_tilde", "x", "w_tilde", "u_p", "q", "r"]
    assert J.name_out() == ["J"]
    assert float(J(u_tilde=1, x=2, w_tilde=0.5, u_p=0.25, q=3, r=5)["J"]) == 9.5625
    assert float(J(0, 0, 0, 0, 1, 1)) == 0.0
    terms = qp_terms(PLANT, 1)
    assert (terms.name_in(), terms.name_out()) == (["q", "r"], ["H", "F1", "F2", "F3"])


@pytest.mark.parametrize(
    ("soft", "refused"),
    [
        ({"slack_l1": -1.0}, True),
        ({"slack_l2": 0.0}, True),
        ({"slack_l1": 0.0, "slack_l2": 0.5}, False),
        ({"slack_l1": 0.5}, False),
    ],
)
def test_alamir_slack_weights(soft: dict[str, float], refused: bool) -> None:
    # slack_l1 >= 0 and slack_l2 > 0 (the docstring's rule): 0 and 0.5 are allowed.
    if not refused:
        assert AlamirSettings.checked(PLANT, 2, [1], [1], **soft).as_dict()["N"] == 2
        return
    with pytest.raises(InputError) as raised:
        AlamirSettings.checked(PLANT, 2, [1], [1], **soft)
    assert str(raised.value) == "controller.slack_l1 >= 0 and controller.slack_l2 > 0 expected"


@pytest.mark.parametrize(
    ("soft", "message"),
    [
        ({"slack_l2": float("nan")}, "controller.slack_l2: expected a finite number, got nan"),
        ({"slack_l1": float("inf")}, "controller.slack_l1: expected a finite number, got inf"),
        ({"slack_l1": "1e4"}, "controller.slack_l1: expected a finite number, got '1e4'"),
        ({"slack_l2": True}, "controller.slack_l2: expected a finite number, got True"),
        ({"soft_outputs": "yes"}, "controller.soft_outputs: expected true or false, got 'yes'"),
    ],
)
def test_alamir_soft_settings_are_checked_before_use(soft: dict[str, object], message: str) -> None:
    # a NaN or infinite slack weight would put NaN or inf into H; text would raise a
    # TypeError at the comparison
    with pytest.raises(InputError) as raised:
        AlamirSettings.checked(PLANT, 2, [1], [1], **soft)
    assert str(raised.value) == message
    assert AlamirSettings.checked(PLANT, 2, [1], [1], slack_l1=3, slack_l2=2).slack_l1 == 3


def test_alamir_condensed_plan_layout_and_settings() -> None:
    # N = 2, nu = 1: z = [u(k); u(k+1)], the moves at offsets 0 and 1.
    settings = AlamirSettings.checked(PLANT, 2, [3], [4])
    formulation = alamir_condensed(PLANT, settings)
    assert formulation.input_offsets == (0, 1)
    assert formulation.settings == {"formulation": "alamir", **settings.as_dict()}


def unbounded_qp(J_of: object, n: int = 2) -> tuple:
    """export_qp of min J(z, p) with no rows, z free; p = parameter_symbols(PLANT, 1)."""
    z = ca.SX.sym("z", n)
    p = parameter_symbols(PLANT, 1)
    inf = ca.DM.inf(n)
    empty = ca.SX(0, 1)
    return export_qp("t-qp", z, p, J_of(z, p), ca.SX(0, 1), (empty, empty), (-inf, inf))


def test_a_qp_without_rows_has_an_empty_constraint_matrix() -> None:
    # J = z0^2 + 2 z1^2 + x z0: H = diag(2, 4), f = [x, 0]; no rows: A is 0 x 2.
    shape, function = unbounded_qp(lambda z, p: z[0] ** 2 + 2 * z[1] ** 2 + p["x"][0] * z[0])
    assert shape.A.shape == (0, 2)
    assert shape.H.tolist() == [[2.0, 0.0], [0.0, 4.0]]
    out = function(3.0, 0, 0, 0, 0, 0, 0, 0)  # x = 3
    assert [np.array(v).size for v in out[1:3]] == [0, 0]  # lower, upper
    assert np.array(out[0]).ravel().tolist() == [3.0, 0.0]


def test_a_cost_that_is_not_quadratic_is_refused() -> None:
    with pytest.raises(InputError) as raised:
        unbounded_qp(lambda z, p: z[0] ** 4 + z[1] ** 2)
    assert str(raised.value) == "formulation t-qp: the problem is not a QP in z"


def step_function(outputs: dict[str, object]) -> ca.Function:
    """A Function of one parameter p with the given outputs (expressions in p)."""
    p = ca.SX.sym("p")
    exprs = [ca.SX(v(p)) if callable(v) else ca.SX(v) for v in outputs.values()]
    return ca.Function("bad", [p], exprs, ["p"], list(outputs))


@pytest.mark.parametrize(
    ("outputs", "message"),
    [
        ({"f": 1, "lower": 0, "upper": 1, "ub": 1, "lb": 0}, "bad: expected outputs"),
        ({"f": np.nan, "lower": 0, "upper": 1, "lb": 0, "ub": 1}, "bad: NaN in the step data"),
        (
            {"f": lambda p: p * p, "lower": 0, "upper": 1, "lb": 0, "ub": 1},
            "bad: the step data are not affine in the parameters",
        ),
    ],
)
def test_affine_step_refuses_what_is_not_a_step_map(outputs: dict, message: str) -> None:
    with pytest.raises(InputError) as raised:
        AffineStep.of(step_function(outputs))
    assert str(raised.value).startswith(message)


def test_step_data_builds_its_own_affine_map() -> None:
    # f = 2 p + 1, lower = -p, upper = 3, lb = -1, ub = p: at p = 2, [5, -2, 3, -1, 2].
    function = step_function(
        {"f": lambda p: 2 * p + 1, "lower": lambda p: -p, "upper": 3, "lb": -1, "ub": lambda p: p}
    )
    data = StepData(function)(np.array([2.0]))
    got = [getattr(data, k).tolist() for k in ("f", "lower", "upper", "lb", "ub")]
    assert got == [[5.0], [-2.0], [3.0], [-1.0], [2.0]]


def test_reading_spec_messages() -> None:
    with pytest.raises(InputError) as raised:
        reading_from_spec("nope")
    assert str(raised.value) == (
        f"reading: unknown reading 'nope'; expected one of {list(READINGS)}"
    )
    with pytest.raises(InputError) as raised:
        reading_from_spec(3)  # type: ignore[arg-type]
    assert str(raised.value) == "reading: expected a reading name or a table, got 3"


def test_weights_by_hand_two_inputs_paired_and_asymmetric_bounds() -> None:
    # Literal reading, exp-product, paired. At rest: y = y_prev = (1, 0), u = (1, 2)
    # for k-1, k-2, k-3, so y^ = y, u^ = u, du^ = du^p = 0.
    # u bounds [0.5, 10] and [-10, 3]: c = 1 / min(|u^ - umax|, |u^ - umin|)
    #   = 1 / min(9, 0.5), 1 / min(1, 12) = (2, 1).
    # y bounds [0.75, 2] and [-1, 4]: d = min(1, 0.25) = 0.25, min(4, 1) = 1;
    # w = (2, 0.5): sigma = alpha + |y^ - w| / d = 1 + 1 / 0.25, 1 + 0.5 / 1 = (5, 1.5).
    # q = e^(sigma c) paired = (e^10, e^1.5); r = c + |du^ - du^p| = (2, 1).
    f = weights_function(2, 2, Reading())
    assert f.name_in() == [
        "y", "y_prev", "u_km1", "u_km2", "u_km3", "w", "ymin", "ymax", "umin", "umax", "alpha"
    ]  # fmt: skip
    assert f.name_out() == ["q", "r"]
    y, u = [1.0, 0.0], [1.0, 2.0]
    q, r = f(y, y, u, u, u, [2.0, 0.5], [0.75, -1], [2, 4], [0.5, -10], [10, 3], 1.0)
    assert np.array(q).ravel() == pytest.approx([np.exp(10.0), np.exp(1.5)])
    assert np.array(r).ravel() == pytest.approx([2.0, 1.0])
