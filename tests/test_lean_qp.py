"""The lean per-step QP data (an exact affine map) against the CasADi Function it comes from.

Source: the step Function that `export_qp` builds from each formulation's CasADi
expressions, evaluated through its CasADi buffer (`StepData(function, lean=False)`, the
path every step used before) is the reference; the lean map must reproduce its outputs,
and closed loops run on lean data must apply the same inputs as loops run on it.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest
from test_constrained import _output_bound_scenario

from mpcbench import solvers
from mpcbench.controllers.constrained import ConstrainedMPC
from mpcbench.formulations.alamir import AlamirSettings, alamir_condensed
from mpcbench.formulations.alamir_sparse import alamir_sparse
from mpcbench.formulations.qp import PARAMETERS, QPFormulation, StepData
from mpcbench.formulations.wang import WangSettings, wang_delta_u
from mpcbench.model import Plant
from mpcbench.plants import BUNDLED, get_plant
from mpcbench.qp import QPStep, check_solution, check_step_data
from mpcbench.simulate import simulate

PLANTS = list(BUNDLED)
KINDS = ["alamir", "alamir-soft", "alamir-sparse", "wang", "wang-du"]
FIELDS = ("f", "lower", "upper", "lb", "ub")
# Lean data against the CasADi Function, relative to 1 + |value| (the brief asks 1e-12).
DATA_TOL = 1e-12
# Closed-loop inputs, lean data against CasADi-Function data (max abs over the run).
LOOP_TOL = 1e-9


def _formulation(kind: str, plant: Plant, N: int = 10) -> QPFormulation:
    q, r = [10.0] * plant.nr, [1.0] * plant.nu
    if kind == "wang":
        return wang_delta_u(plant, WangSettings.checked(plant, N, q, r))
    if kind == "wang-du":
        du = np.linspace(0.2, 0.5, plant.nu)
        return wang_delta_u(plant, WangSettings.checked(plant, N, q, r, dumin=-du, dumax=du))
    if kind == "alamir-sparse":
        return alamir_sparse(plant, AlamirSettings.checked(plant, N, q, r))
    soft = {"soft_outputs": kind == "alamir-soft"}
    return alamir_condensed(plant, AlamirSettings.checked(plant, N, q, r, **soft))


def _random_params(
    formulation: QPFormulation, rng: np.random.Generator, scale: float, bounds: float = 1.0
) -> list[np.ndarray]:
    sizes = {k: formulation.step_function.nnz_in(k) for k in PARAMETERS}
    p = {k: scale * rng.standard_normal(sizes[k]) for k in ("x", "x_prev", "u_prev", "w")}
    for lo, hi in (("ymin", "ymax"), ("umin", "umax")):
        p[lo] = -scale * bounds * rng.uniform(0.1, 2.0, sizes[lo])
        p[hi] = scale * bounds * rng.uniform(0.1, 2.0, sizes[hi])
    return [p[k] for k in PARAMETERS]


def _assert_same_data(lean: QPStep, ref: QPStep, tol: float = DATA_TOL) -> None:
    for name in FIELDS:
        a, b = getattr(lean, name), getattr(ref, name)
        assert a.shape == b.shape, name
        finite = np.isfinite(b)
        # inf (and NaN) exactly where CasADi has them, with the same sign
        np.testing.assert_array_equal(a[~finite], b[~finite], err_msg=name)
        err = np.abs(a[finite] - b[finite]) / (1.0 + np.abs(b[finite]))
        assert err.size == 0 or err.max() <= tol, (name, float(err.max()))


@functools.cache
def _built(kind: str, plant_name: str) -> QPFormulation:
    return _formulation(kind, get_plant(plant_name))


@pytest.mark.parametrize("plant_name", PLANTS)
@pytest.mark.parametrize("kind", KINDS)
def test_lean_data_equal_the_casadi_function(kind: str, plant_name: str) -> None:
    formulation = _built(kind, plant_name)
    lean, ref = formulation.step_data(), formulation.step_data(lean=False)
    assert lean.lean and not ref.lean
    rng = np.random.default_rng(10 * KINDS.index(kind) + PLANTS.index(plant_name))
    has_inf = False
    for scale in (1.0, 1.0, 10.0, 1e3, 1e-3):
        params = _random_params(formulation, rng, scale)
        step = lean(*params)
        _assert_same_data(step, ref(*params))
        has_inf |= any(not np.all(np.isfinite(getattr(step, k))) for k in FIELDS)
    # a slack's upper bound, a missing increment bound, the sparse QP's free states
    expect_inf = kind in ("alamir-soft", "wang", "alamir-sparse")
    assert has_inf == expect_inf


@pytest.mark.parametrize("kind", KINDS)
def test_non_finite_parameters_give_the_functions_values(kind: str) -> None:
    # inf bounds (what reset uses without bounds) and NaN data: `exact` gives the
    # Function's values; the lean map gives data that check_step_data rejects.
    formulation = _built(kind, "tape_transport")
    lean, ref = formulation.step_data(), formulation.step_data(lean=False)
    rng = np.random.default_rng(5)
    params = _random_params(formulation, rng, 1.0)
    for index, value in ((4, -np.inf), (5, np.inf), (6, -np.inf), (3, np.nan)):
        bad = [p.copy() for p in params]
        bad[index][0] = value
        _assert_same_data(lean.exact(*bad), ref(*bad))
        with np.errstate(invalid="ignore"):
            assert check_step_data(formulation.shape, lean(*bad)) != ""
        _assert_same_data(lean(*params), ref(*params))  # and back to the affine map


def test_lean_step_is_one_reused_buffer_of_views() -> None:
    formulation = _built("alamir", "boeing747_lateral")
    lean, ref = formulation.step_data(), formulation.step_data(lean=False)
    rng = np.random.default_rng(2)
    first = lean(*_random_params(formulation, rng, 1.0))
    params = _random_params(formulation, rng, 0.1, bounds=100.0)  # a feasible QP
    second = lean(*params)
    assert second is first  # valid until the next call: the caller uses it before that
    base = first.f.base
    assert base is not None
    for array in (*(getattr(first, k) for k in FIELDS), *first.stacked):
        assert array.base is base and array.flags.c_contiguous
    lo, hi = first.stacked
    expected = ref(*params)
    np.testing.assert_array_equal(lo, np.concatenate((first.lb, first.lower)))
    np.testing.assert_array_equal(hi, np.concatenate((first.ub, first.upper)))
    # the views and the concatenating QPStep give the same checks
    copy = QPStep(*(getattr(first, k).copy() for k in FIELDS))
    assert check_step_data(formulation.shape, first) == check_step_data(formulation.shape, copy)
    backend = solvers.make_backend("quadprog")
    backend.setup(formulation.shape, first)
    answer = backend.solve(first)
    a, b = (check_solution(formulation.shape, s, answer) for s in (first, copy))
    assert a == b and a.ok
    _assert_same_data(first, expected)


def test_replace_on_a_lean_step_does_not_keep_the_old_stacked_views() -> None:
    formulation = _built("alamir", "tape_transport")
    step = formulation.step_data()(*_random_params(formulation, np.random.default_rng(3), 1.0))
    moved = replace(step, lower=step.lower - 1.0)
    np.testing.assert_array_equal(moved.stacked[0][formulation.shape.n :], step.lower - 1.0)


def test_daqp_solutions_survive_the_next_solve() -> None:
    formulation = _built("alamir", "tape_transport")
    data = formulation.step_data()
    rng = np.random.default_rng(4)
    backend = solvers.make_backend("daqp")
    backend.setup(formulation.shape, data(*_random_params(formulation, rng, 1.0)))
    first = backend.solve(data(*_random_params(formulation, rng, 1.0)))
    kept = (first.x.copy(), first.y.copy(), first.z.copy())
    backend.solve(data(*_random_params(formulation, rng, 1.0)))
    for array, copy in zip((first.x, first.y, first.z), kept, strict=True):
        np.testing.assert_array_equal(array, copy)


def _recording(formulation: QPFormulation, lean: bool) -> tuple[QPFormulation, list[StepData]]:
    """The same formulation whose controllers get lean or CasADi-Function data, and the
    StepData objects it handed out."""
    made: list[StepData] = []

    def step_data() -> StepData:
        made.append(formulation.step_data(lean=lean))
        return made[-1]

    copy = replace(formulation)
    copy.step_data = step_data  # type: ignore[method-assign]
    return copy, made


@pytest.mark.parametrize("kind", ["alamir", "alamir-soft", "wang", "wang-du"])
@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_closed_loops_on_lean_data_equal_the_function_data_loops(kind: str, solver: str) -> None:
    pytest.importorskip(solver)
    plant = get_plant("tape_transport")
    scenario = _output_bound_scenario(plant)
    formulation = _formulation(kind, plant)
    runs = {}
    for label, lean in (("lean", True), ("function", False)):
        form, made = _recording(formulation, lean)
        runs[label] = simulate(
            plant, scenario, ConstrainedMPC(plant, form, solvers.make_backend(solver))
        )
        assert [d.lean for d in made] == [lean]
    lean, ref = runs["lean"], runs["function"]
    assert set(ref.status) == {"ok"} and set(lean.status) == {"ok"}
    assert np.allclose(ref.y[12:, 0], 1.2, atol=1e-6), "the output bound should bind"
    assert np.max(np.abs(lean.u - ref.u)) <= LOOP_TOL
