"""daqp-compiled: DAQP's C solver and the QP data map in one native call per step.

References: the formulation's own step Function (CasADi, evaluated exactly) for the
data map; the Python package's `daqp.Model` (the `daqp` backend, the same DAQP version
and settings) and quadprog (an exact active-set method) for the answers; the issue's
agreement bound is 1e-6 in u against alamir/quadprog over whole closed loops. The
plain-QP checks against a KKT-verified reference are in test_solvers.py (every
registered backend).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest

from mpcbench import solvers
from mpcbench.controllers.constrained import CompiledConstrainedMPC
from mpcbench.controllers.types import ControllerSpec
from mpcbench.errors import InputError, SolverNotFound
from mpcbench.formulations.qp import PARAMETERS
from mpcbench.metrics import run_metrics
from mpcbench.plants import get_plant
from mpcbench.qp import QPShape, QPStep
from mpcbench.scenario import Bounds
from mpcbench.simulate import simulate
from mpcbench.studyfile import load_study, study_from_dict

pytestmark = pytest.mark.skipif(
    not solvers.is_installed("daqp-compiled"), reason="daqp-compiled needs a C compiler"
)
STUDIES = Path(__file__).resolve().parent.parent / "studies"
PAPER = {"tape": "paper_tape.toml", "jet": "paper_jet.toml"}
AGREEMENT = 1e-6
"""Largest |u - u_quadprog| over a closed loop (the issue's bound for the compiled path)."""


def _spec(case: str, kind: str, solver: str, **settings: object) -> ControllerSpec:
    study = load_study(STUDIES / PAPER[case])
    table = next(c for c in study.controllers if c.type == kind)
    keep = {k: table.settings[k] for k in ("N", "q", "r", "Nc") if k in table.settings}
    return ControllerSpec(kind, kind, {**keep, **settings}, solver=solver)


@cache
def _run(case: str, scenario_name: str, kind: str, solver: str, warm: bool = True):  # type: ignore[no-untyped-def]
    study = load_study(STUDIES / PAPER[case])
    scenario = next(s for s in study.scenarios if s.name == scenario_name)
    controller = _spec(case, kind, solver, warm_start=warm).build(study.plant)
    return simulate(study.plant, scenario, controller)


EVERY_SCENARIO = [
    (case, s.name) for case, file in PAPER.items() for s in load_study(STUDIES / file).scenarios
]


def test_the_compiled_tier_builds_the_whole_step_law() -> None:
    judged = _spec("tape", "alamir", "daqp-compiled").build(get_plant("tape_transport"))
    assert isinstance(judged.law, CompiledConstrainedMPC) and judged.tier == "compiled"
    plain = _spec("tape", "alamir", "daqp").build(get_plant("tape_transport"))
    assert plain.tier == "interpreted"


@pytest.mark.parametrize(("case", "scenario_name"), EVERY_SCENARIO)
@pytest.mark.parametrize("kind", ["alamir", "wang"])
def test_closed_loop_equals_quadprog_and_python_daqp(
    case: str, scenario_name: str, kind: str
) -> None:
    pytest.importorskip("quadprog")
    compiled = _run(case, scenario_name, kind, "daqp-compiled")
    exact = _run(case, scenario_name, kind, "quadprog")
    row = run_metrics(compiled)
    assert row["complete"] and row["failed_steps"] == 0 and row["inaccurate_steps"] == 0
    assert row["status"] == run_metrics(exact)["status"]
    assert np.max(np.abs(compiled.u - exact.u)) <= AGREEMENT
    if solvers.is_installed("daqp"):  # the same solver from Python: the same answers, but
        # for the data map's summation order (CSR in C, numpy's BLAS product in Python):
        # data that differ in the last bits, which the closed loop carries (<= 1e-11 here)
        python = _run(case, scenario_name, kind, "daqp")
        assert np.max(np.abs(compiled.u - python.u)) <= 1e-9


def test_cold_start_gives_the_warm_answers() -> None:
    warm = _run("jet", "fig5", "alamir", "daqp-compiled")
    cold = _run("jet", "fig5", "alamir", "daqp-compiled", warm=False)
    assert np.max(np.abs(warm.u - cold.u)) <= 1e-10


def _law(kind: str = "alamir"):  # type: ignore[no-untyped-def]
    plant = get_plant("tape_transport")
    return plant, _spec("tape", kind, "daqp-compiled").build(plant).law


BOUNDS = Bounds(np.array([-1.0, -0.2]), np.array([4.0, 0.03]), -np.ones(2), np.array([2.0, 0.6]))


@pytest.mark.parametrize("kind", ["alamir", "wang"])
def test_the_native_data_map_is_the_formulations_step_function(kind: str) -> None:
    # After each native step the library's QP data are those the CasADi step Function
    # gives for the same parameters, history included (x(k-1), u(k-1)), also after the
    # judge replaced the input (use_input).
    plant, law = _law(kind)
    rng = np.random.default_rng(3)
    x_prev, u_prev = np.zeros(plant.n), np.zeros(plant.nu)
    law.reset(x_prev, u_prev)
    exact = law.formulation.step_data(lean=False)
    for k in range(6):
        x = rng.standard_normal(plant.n)
        w = rng.standard_normal((law.N, plant.nr))
        u = law.compute(x, w, BOUNDS).copy()
        answer = law.answer(x, w, BOUNDS)
        reference = exact(x, x_prev, u_prev, w.reshape(-1), *BOUNDS_ARRAYS)
        for name in QPStep.BUFFER_ORDER:
            got, want = getattr(answer.qp.data, name), getattr(reference, name)
            assert np.allclose(got, want, rtol=1e-13, atol=1e-13), (k, name)
        assert np.array_equal(answer.u, u)
        x_prev, u_prev = x, u
        if k == 2:  # a fallback: the next step's u(k-1) is the applied input
            u_prev = np.array([0.25, -0.05])
            law.use_input(u_prev.copy())


BOUNDS_ARRAYS = (BOUNDS.ymin, BOUNDS.ymax, BOUNDS.umin, BOUNDS.umax)


def test_infinite_bounds_stay_infinite_in_the_map() -> None:
    # The CSR map skips the zero coefficients, so a missing bound is +-inf in the data
    # (a dense product would give inf * 0 = NaN) and DAQP sees its 1e30.
    plant, law = _law()
    law.reset(np.zeros(plant.n), np.zeros(plant.nu))
    inf_y, inf_u = np.full(plant.nr, np.inf), np.full(plant.nu, np.inf)
    open_bounds = Bounds(-inf_y, inf_y, -inf_u, inf_u)
    w = np.ones((law.N, plant.nr))
    law.compute(np.zeros(plant.n), w, open_bounds)
    data = law.answer(np.zeros(plant.n), w, open_bounds).qp.data
    assert np.all(np.isposinf(data.upper)) and np.all(np.isneginf(data.lb))
    assert np.all(np.isfinite(data.f))


def test_crossing_bounds_are_answered_without_a_solve() -> None:
    plant, law = _law()
    law.reset(np.zeros(plant.n), np.zeros(plant.nu))
    crossing = Bounds(np.array([1.0, 0.5]), np.array([0.0, 0.4]), -np.ones(2), np.ones(2))
    w = np.zeros((law.N, plant.nr))
    u = law.compute(np.zeros(plant.n), w, crossing)
    solution = law.answer(np.zeros(plant.n), w, crossing).qp.solution
    assert not solution.found and solution.x.size and np.all(np.isnan(solution.x))
    assert np.all(np.isnan(u))


def test_a_failed_setup_is_reported_and_nothing_runs() -> None:
    backend = solvers.make_backend("daqp-compiled")
    H = -np.eye(3)  # not positive definite: DAQP refuses it at setup
    A = np.ones((1, 3))
    inf = np.full(3, np.inf)
    step = QPStep(np.ones(3), np.array([-1.0]), np.array([1.0]), -inf, inf)
    backend.setup(QPShape(H, A), step)
    solution = backend.solve(step)
    assert not solution.found and solution.status.startswith("setup -")
    M = np.zeros((3 * 3 + 2, 4))
    backend.bind(M, {"x": 1, "x_prev": 1, "u_prev": 1}, 0, False)
    backend.native_step(backend.handle)  # a NULL workspace: returns at once
    assert np.all(np.isnan(backend.u))


def test_bind_refuses_a_map_that_does_not_fit_the_blocks() -> None:
    plant, law = _law()
    law.reset(np.zeros(plant.n), np.zeros(plant.nu))
    sizes = {name: int(law.formulation.step_function.nnz_in(name)) for name in PARAMETERS}
    with pytest.raises(InputError, match="daqp-compiled"):
        law.backend.bind(law.formulation.affine.M[:, 1:], sizes, 0, False)


def test_settings_are_daqps_and_unknown_options_are_refused() -> None:
    backend = solvers.make_backend("daqp-compiled")
    settings = backend.settings()
    assert settings["primal_tol"] == 1e-9 and settings["version"] == "0.11.0"
    if solvers.is_installed("daqp"):
        python = solvers.make_backend("daqp").settings()
        assert {k: settings[k] for k in python if k in backend.options} == {
            k: python[k] for k in backend.options
        }
    with pytest.raises(InputError, match="daqp-compiled"):
        solvers.make_backend("daqp-compiled", options={"tolerance": 1.0})


def test_without_a_compiler_it_is_skipped_with_the_reason(monkeypatch) -> None:
    monkeypatch.setenv("CC", "/no/such/compiler")
    assert "daqp-compiled" in solvers.missing()
    with pytest.raises(SolverNotFound, match="needs a C compiler"):
        solvers.make_backend("daqp-compiled")
    data = {
        "name": "s",
        "plant": "tape_transport",
        "controllers": [
            {"type": "alamir", "N": 5, "q": [1.0, 1.0], "r": [1.0, 1.0], "solvers": "installed"}
        ],
        "scenarios": [
            {
                "name": "s",
                "duration_s": 0.5,
                "reference": [{"t": 0.0, "w": [1.0, 0.05]}],
                "bounds": [
                    {"t": 0, "ymin": [-1, -1], "ymax": [4, 1], "umin": [-1, -1], "umax": [2, 1]}
                ],
            }
        ],
    }
    study = study_from_dict(data)
    assert "daqp-compiled" not in [c.solver for c in study.controllers]
    assert any("daqp-compiled skipped" in w and "set CC" in w for w in study.warnings)
