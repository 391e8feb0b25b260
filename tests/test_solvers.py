"""Every QP backend against an independent, KKT-verified reference.

The reference is quadprog with `factorized=False` called directly (an exact active-set
method), built here from the raw data without the backend code, and its KKT conditions
(stationarity, primal feasibility, complementarity, dual signs) are checked to 1e-9
before anything is compared with it. Matching duals as well as x validates each
backend's sign mapping to `H x + f + A' y + z = 0`.
"""

from __future__ import annotations

import numpy as np
import pytest

from mpcbench.errors import InputError, SolverNotFound
from mpcbench.qp import PRIMAL_TOL, QPShape, QPStep, Solution, check_solution
from mpcbench.solvers import REGISTRY, is_installed, make_backend

BACKENDS = [name for name, info in REGISTRY.items() if not info.needs_stages]
"""Every registered backend that takes a plain QP (HPIPM needs a multi-stage one and is
tested on the sparse formulation in test_casadi_conic.py)."""

# Largest accepted |x - x_ref| and |dual - dual_ref|, relative to 1 + |ref|_inf.
TOLERANCE = {
    "quadprog": 1e-7,
    "daqp": 1e-7,
    "daqp-compiled": 1e-7,
    "proxsuite": 1e-6,
    "qpalm": 1e-6,
    "osqp": 1e-5,
    "cvxpy-osqp": 1e-5,
    "cvxpy-clarabel": 1e-5,
    "qpoases": 1e-6,
    "piqp": 1e-6,
    "hildreth": 1e-5,
}
KKT_TOL = 1e-9


def _params(names: list[str]) -> list[object]:
    return [
        pytest.param(
            name,
            marks=pytest.mark.skipif(
                not is_installed(name), reason=f"package for backend {name!r} not installed"
            ),
        )
        for name in names
    ]


def make_qp(n: int, m: int, seed: int, inf_frac: float = 0.2) -> tuple[QPShape, QPStep]:
    """A condensed-MPC-like strictly convex QP, feasible at x0, with some bounds active."""
    rng = np.random.default_rng(seed)
    G = rng.standard_normal((n, n)) / np.sqrt(n)
    H = G.T @ G + np.eye(n)
    A = rng.standard_normal((m, n))
    return QPShape(H, A), random_step(QPShape(H, A), rng, inf_frac)


def random_step(shape: QPShape, rng: np.random.Generator, inf_frac: float = 0.2) -> QPStep:
    n, m = shape.n, shape.m
    x0 = 0.5 * rng.standard_normal(n)
    f = -shape.H @ (x0 + 2.0 * rng.standard_normal(n))  # unconstrained optimum far from x0
    Ax0 = shape.A @ x0
    lower, upper = Ax0 - rng.uniform(0.05, 1.0, m), Ax0 + rng.uniform(0.05, 1.0, m)
    lb, ub = x0 - rng.uniform(0.05, 1.0, n), x0 + rng.uniform(0.05, 1.0, n)
    for v, inf in ((lower, -np.inf), (upper, np.inf), (lb, -np.inf), (ub, np.inf)):
        v[rng.random(v.size) < inf_frac] = inf
    return QPStep(f, lower, upper, lb, ub)


def reference(shape: QPShape, step: QPStep) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """quadprog (factorized=False) on C' x >= b from the finite sides; KKT-checked."""
    quadprog = pytest.importorskip("quadprog", reason="the reference solution needs quadprog")
    n, m = shape.n, shape.m
    C = np.hstack([shape.A.T, -shape.A.T, np.eye(n), -np.eye(n)])
    b = np.concatenate([step.lower, -step.upper, step.lb, -step.ub])
    keep = np.isfinite(b)
    if keep.any():
        x, _, _, _, lam, _ = quadprog.solve_qp(shape.H, -step.f, C[:, keep], b[keep], 0)
    else:
        x = np.linalg.solve(shape.H, -step.f)
        lam = np.zeros(0)
    full = np.zeros(b.size)
    full[keep] = lam
    y = full[m : 2 * m] - full[:m]
    z = full[2 * m + n :] - full[2 * m : 2 * m + n]
    assert_kkt(shape, step, x, y, z)
    return x, y, z


def assert_kkt(shape: QPShape, step: QPStep, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> None:
    scale = 1.0 + np.max(np.abs(step.f))
    stationarity = shape.H @ x + step.f + shape.A.T @ y + z
    assert np.max(np.abs(stationarity), initial=0.0) <= KKT_TOL * scale
    for v, lo, hi, dual in ((shape.A @ x, step.lower, step.upper, y), (x, step.lb, step.ub, z)):
        assert np.all(v >= lo - KKT_TOL * (1 + np.abs(lo)))
        assert np.all(v <= hi + KKT_TOL * (1 + np.abs(hi)))
        # a positive dual only at the upper side, a negative one only at the lower side
        assert np.all(dual[np.isinf(hi)] <= KKT_TOL * scale)
        assert np.all(dual[np.isinf(lo)] >= -KKT_TOL * scale)
        up_gap = np.where(np.isfinite(hi), hi - v, 0.0)
        lo_gap = np.where(np.isfinite(lo), v - lo, 0.0)
        assert np.all(np.abs(np.maximum(dual, 0) * up_gap) <= KKT_TOL * scale)
        assert np.all(np.abs(np.minimum(dual, 0) * lo_gap) <= KKT_TOL * scale)


def assert_matches(name: str, shape: QPShape, step: QPStep, solution) -> None:
    x_ref, y_ref, z_ref = reference(shape, step)
    tol = TOLERANCE[name]
    assert solution.found, f"{name}: {solution.status}"
    assert np.max(np.abs(solution.x - x_ref)) <= tol * (1 + np.max(np.abs(x_ref)))
    check = check_solution(shape, step, solution)
    assert check.ok, f"{name}: {check}"
    assert check.dual <= 1e-6 * (1 + np.max(np.abs(step.f)))
    duals = np.concatenate([solution.y, solution.z])
    duals_ref = np.concatenate([y_ref, z_ref])
    assert np.max(np.abs(duals - duals_ref)) <= 10 * tol * (1 + np.max(np.abs(duals_ref)))


CASES = [
    pytest.param(20, 20, 0, 0.2, id="n20-m20"),
    pytest.param(40, 40, 1, 0.2, id="n40-m40"),
    pytest.param(12, 0, 2, 0.2, id="n12-m0"),
    pytest.param(6, 0, 3, 1.0, id="n6-unconstrained"),
    pytest.param(15, 30, 4, 0.0, id="n15-m30-all-finite"),
]


@pytest.mark.parametrize("name", _params(BACKENDS))
@pytest.mark.parametrize(("n", "m", "seed", "inf_frac"), CASES)
def test_single_qp_matches_reference(name, n, m, seed, inf_frac):
    shape, step = make_qp(n, m, seed, inf_frac)
    backend = make_backend(name, warm_start=True)
    backend.setup(shape, step)
    solution = backend.solve(step)
    assert_matches(name, shape, step, solution)
    assert solution.iterations >= 0 and solution.solve_s > 0 and solution.update_s >= 0
    assert isinstance(solution.status, str) and solution.status


@pytest.mark.parametrize("warm_start", [True, False], ids=["warm", "cold"])
@pytest.mark.parametrize("name", _params(BACKENDS))
def test_sequence_of_steps_matches_reference(name, warm_start):
    shape, first = make_qp(20, 20, 10)
    rng = np.random.default_rng(11)
    steps = [first]
    for _ in range(4):  # same infinite pattern, new f and bounds: the update path
        new = random_step(shape, rng, inf_frac=0.0)
        lower, upper, lb, ub = (
            np.where(np.isinf(old), old, value)
            for old, value in zip(
                (first.lower, first.upper, first.lb, first.ub),
                (new.lower, new.upper, new.lb, new.ub),
                strict=True,
            )
        )
        steps.append(QPStep(new.f, lower, upper, lb, ub))
    steps.append(random_step(shape, rng, inf_frac=0.4))  # new pattern (cvxpy rebuilds)
    backend = make_backend(name, warm_start=warm_start)
    backend.setup(shape, first)
    for step in steps[1:]:
        assert_matches(name, shape, step, backend.solve(step))
    if name.startswith("cvxpy"):
        assert backend.solve(steps[-1]).extras["rebuilds"] == 1
    assert backend.settings()["warm_start"] in (warm_start, "unsupported (every solve is cold)")


@pytest.mark.parametrize("name", _params(BACKENDS))
def test_infeasible_qp_is_reported_not_raised(name):
    n = 5
    rng = np.random.default_rng(7)
    H = np.eye(n) + 0.1 * np.ones((n, n))
    a = rng.standard_normal(n)
    A = np.vstack([a, a])  # a'x >= 1 and a'x <= 0
    shape = QPShape(H, A)
    inf = np.full(n, np.inf)
    step = QPStep(
        rng.standard_normal(n), np.array([1.0, -np.inf]), np.array([np.inf, 0.0]), -inf, inf
    )
    backend = make_backend(name, warm_start=True, options=_fast_options(name))
    backend.setup(shape, step)
    solution = backend.solve(step)
    assert not solution.found or not check_solution(shape, step, solution).ok
    assert isinstance(solution.status, str) and solution.status


def _fast_options(name: str) -> dict[str, object]:
    return {"osqp": {"max_iter": 20000}, "cvxpy-osqp": {"max_iter": 20000}}.get(name, {})


@pytest.mark.parametrize("name", _params(BACKENDS))
def test_settings_are_a_manifest(name):
    backend = make_backend(name, warm_start=False)
    settings = backend.settings()
    assert settings["version"] and "warm_start" in settings
    assert backend.name == name


@pytest.mark.parametrize("name", _params(BACKENDS))
def test_unknown_option_is_an_input_error(name):
    with pytest.raises(InputError, match="not_an_option"):
        make_backend(name, options={"not_an_option": 1})


def test_unknown_backend_is_solver_not_found():
    with pytest.raises(SolverNotFound):
        make_backend("nope")


def test_check_solution_refuses_a_point_just_outside_the_primal_tolerance() -> None:
    """Hand-made: minimise 1/2 x^2 - x subject to x <= 0.5 (bound 0.5, scale 1 + 0.5).
    The answer x = 0.5 with multiplier z = 0.5 passes; a point 2e-6 beyond the bound
    (relative 1.3e-6 > PRIMAL_TOL = 1e-6) fails, one 1e-7 beyond passes."""
    shape = QPShape(np.eye(1), np.zeros((0, 1)))
    step = QPStep(np.array([-1.0]), np.zeros(0), np.zeros(0), np.array([-np.inf]), np.array([0.5]))
    exact = Solution(True, np.array([0.5]), y=np.zeros(0), z=np.array([0.5]))
    assert check_solution(shape, step, exact).ok
    for excess, ok in ((2e-6, False), (1e-7, True)):
        x = np.array([0.5 + excess])
        answer = Solution(True, x, y=np.zeros(0), z=np.array([1.0 - x[0]]))
        check = check_solution(shape, step, answer)
        assert check.primal == pytest.approx(excess) and check.ok is ok
        assert (excess <= PRIMAL_TOL * 1.5) is ok


def test_quadprog_prefactorised_call_gives_the_unfactorised_answer() -> None:
    """The backend factorises H = R' R once at setup and passes R^{-1} with
    factorized=True at every solve; quadprog's own unfactorised call on H (which
    factorises it itself) gives the same x and multipliers to 1e-12."""
    quadprog = pytest.importorskip("quadprog")
    shape, step = make_qp(12, 10, 21)
    backend = make_backend("quadprog", warm_start=False)
    backend.setup(shape, step)
    solution = backend.solve(step)
    n = shape.n
    C = np.hstack([shape.A.T, -shape.A.T, np.eye(n), -np.eye(n)])
    b = np.concatenate([step.lower, -step.upper, step.lb, -step.ub])
    keep = np.isfinite(b)
    x, _, _, _, lam, _ = quadprog.solve_qp(shape.H, -step.f, C[:, keep], b[keep], 0, False)
    assert np.count_nonzero(lam) >= 2  # constraints are active: not just H^{-1} f
    assert solution.found and backend.settings()["factorized"] is True
    assert np.max(np.abs(solution.x - x)) <= 1e-12 * (1 + np.max(np.abs(x)))
    full = np.zeros(b.size)
    full[keep] = lam
    m = shape.m
    y = full[m : 2 * m] - full[:m]
    z = full[2 * m + n :] - full[2 * m : 2 * m + n]
    duals = np.concatenate([solution.y, solution.z])
    assert np.max(np.abs(duals - np.concatenate([y, z]))) <= 1e-12 * (1 + np.max(np.abs(full)))
