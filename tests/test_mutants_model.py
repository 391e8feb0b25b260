"""mpcbench/model.py: the horizon, vector, weight and continuous-model checks at their
edges and with their messages, against the rules their docstrings state (docs/testing.md:
the mutants these kill)."""

from __future__ import annotations

import numpy as np
import pytest

from mpcbench.errors import InputError
from mpcbench.model import (
    MAX_HORIZON,
    Plant,
    as_matrix,
    as_vector,
    check_horizon,
    diagonal_weights,
    prediction_matrices,
)


@pytest.mark.parametrize("N", [1, MAX_HORIZON])
def test_the_edges_of_the_horizon_range_are_accepted(N: int) -> None:
    assert check_horizon(N) == N


@pytest.mark.parametrize("N", [0, -3, True, 2.0, "5"])
def test_a_non_positive_or_non_integer_horizon_is_refused_with_its_place(N: object) -> None:
    with pytest.raises(InputError, match=r"^controller\.N: expected a positive integer horizon"):
        check_horizon(N)


def test_a_horizon_above_the_maximum_names_the_maximum() -> None:
    with pytest.raises(InputError) as raised:
        check_horizon(MAX_HORIZON + 1, "scan.N")
    assert str(raised.value) == (
        f"scan.N: horizon {MAX_HORIZON + 1} is above the supported maximum {MAX_HORIZON} "
        "(mpcbench.model.MAX_HORIZON)"
    )


NAMES = {f"{k}_{s}": ("a",) for k in ("state", "input", "output") for s in ("names", "units")}


def plant_1x1() -> Plant:
    """x+ = 0.5 x + u, y = x."""
    one = np.array([[1.0]])
    return Plant(name="p", A=0.5 * one, B=one, C=one, Ts=1.0, **NAMES)  # type: ignore[arg-type]


def test_as_vector_gives_floats() -> None:
    v = as_vector([1, 2], "v", 2)
    assert (v.shape, v.dtype) == ((2,), np.float64)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (["a"], "v: expected 1 numbers, got ['a']"),
        ([[1]], "v: expected 1 numbers, got [[1]]"),  # nested: refused, not flattened
        (1.0, "v: expected 1 numbers, got 1.0"),  # a number where a list is expected
        (["1.0"], "v: expected 1 numbers, got ['1.0']"),  # a string, not converted
        ([True], "v: expected 1 numbers, got [True]"),
        ([1, 2], "v: expected 1 numbers, got 2"),
        ([np.inf], "v: contains NaN or inf"),
    ],
)
def test_as_vector_messages_name_the_field(value: object, message: str) -> None:
    with pytest.raises(InputError) as raised:
        as_vector(value, "v", 1)
    assert str(raised.value) == message


def test_weights_q_zero_is_allowed_r_zero_is_not() -> None:
    q, r = diagonal_weights(plant_1x1(), [0], [2])
    assert (q.tolist(), r.tolist()) == ([0.0], [2.0])
    for q, r in (([-1], [1]), ([1], [0]), ([1], [-1])):
        with pytest.raises(InputError) as raised:
            diagonal_weights(plant_1x1(), q, r)
        assert str(raised.value) == "controller.q, controller.r: expected q >= 0 and r > 0"


@pytest.mark.parametrize(
    ("q", "r", "message"),
    [
        ([1, 1], [1], "controller.q: expected 1 numbers, got 2"),
        ([1], [1, 1], "controller.r: expected 1 numbers, got 2"),
    ],
)
def test_weights_messages_name_q_and_r(q: list[int], r: list[int], message: str) -> None:
    with pytest.raises(InputError) as raised:
        diagonal_weights(plant_1x1(), q, r)
    assert str(raised.value) == message


@pytest.mark.parametrize(
    ("Ac", "Bc", "Cc", "message"),
    [
        ("x", [[1]], [[1]], "plant p: Ac: expected a numeric matrix, got 'x'"),
        ([[0, 1, 0], [0, 0, 1]], [[0], [1]], [[1, 0]], "plant p: Ac: expected shape (2, 2)"),
        ([[0]], [[1], [1]], [[1]], "plant p: Bc: expected shape (1, 'any')"),
        ([[0]], [[1]], [[1, 1]], "plant p: Cc: expected shape ('any', 1)"),
    ],
)
def test_from_continuous_checks_each_matrix_by_name(
    Ac: object, Bc: object, Cc: object, message: str
) -> None:
    with pytest.raises(InputError) as raised:
        Plant.from_continuous("p", Ac, Bc, Cc, 1.0, **NAMES)  # type: ignore[arg-type]
    assert str(raised.value).startswith(message)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ([1.0, 2.0], "M: expected a 2-D matrix, got 1-D data"),
        ([[np.nan]], "M: contains NaN or inf"),
    ],
)
def test_as_matrix_messages_name_the_field(value: object, message: str) -> None:
    with pytest.raises(InputError) as raised:
        as_matrix(value, "M", (None, None))
    assert str(raised.value) == message


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"A": np.ones((1, 2))}, "plant p: A: expected shape (1, 1), got (1, 2)"),
        ({"B": np.ones((2, 1))}, "plant p: B: expected shape (1, 'any'), got (2, 1)"),
        ({"C": np.ones((1, 2))}, "plant p: C: expected shape ('any', 1), got (1, 2)"),
        ({"Ts": -1.0}, "plant p: Ts must be a positive number, got -1.0"),
        ({"Ts": 0.0}, "plant p: Ts must be a positive number, got 0.0"),
        ({"Ts": np.inf}, "plant p: Ts must be a positive number, got inf"),
        (
            {"input_names": ("a", "b")},
            "plant p: expected 1 input names and units, got 2 names and 1 units",
        ),
    ],
)
def test_plant_checks_each_field_by_name(change: dict[str, object], message: str) -> None:
    one = np.array([[1.0]])
    fields = {"name": "p", "A": one, "B": one, "C": one, "Ts": 1.0, **NAMES, **change}
    with pytest.raises(InputError) as raised:
        Plant(**fields)  # type: ignore[arg-type]
    assert str(raised.value) == message


@pytest.mark.parametrize("N", [0, 2.0])
def test_prediction_horizon_must_be_a_positive_integer(N: object) -> None:
    with pytest.raises(InputError) as raised:
        prediction_matrices(plant_1x1(), N)  # type: ignore[arg-type]
    assert str(raised.value) == f"horizon N: expected a positive integer, got {N!r}"


def test_prediction_records_its_horizon() -> None:
    # x+ = 0.5 x + u: Phi = [0.5; 0.25; 0.125], Psi lower-triangular Toeplitz of 1, 0.5, 0.25.
    pr = prediction_matrices(plant_1x1(), 3)
    assert pr.N == 3
    assert pr.Phi.ravel().tolist() == [0.5, 0.25, 0.125]
    assert pr.Psi.tolist() == [[1, 0, 0], [0.5, 1, 0], [0.25, 0.5, 1]]


@pytest.mark.parametrize(
    ("bounds", "message"),
    [
        (
            {"zmin": (1.0,)},
            "plant p: default_bounds: unknown fields ['zmin']; "
            "expected some of ['ymin', 'ymax', 'umin', 'umax']",
        ),
        ({"ymin": (1.0, 2.0)}, "plant p: default_bounds.ymin: expected 1 numbers, got 2"),
    ],
)
def test_plant_default_bounds_are_checked_by_name(bounds: dict, message: str) -> None:
    one = np.array([[1.0]])
    with pytest.raises(InputError) as raised:
        Plant(name="p", A=one, B=one, C=one, Ts=1.0, default_bounds=bounds, **NAMES)  # type: ignore[arg-type]
    assert str(raised.value) == message
