"""cvxpy as a backend: one parametrised (DPP) problem, OSQP or Clarabel behind it.

Choices: the problem is built once with Parameters for f and for the finite bounds, and
compiled at setup (`get_problem_data`), so a step costs cvxpy's parameter-to-data map
plus the solver call, which is what a cvxpy user pays per MPC step. Only finite bounds
get a constraint (an inf in a Parameter is not allowed, and a dropped side is no
constraint), so a step whose finiteness pattern differs from the built one rebuilds and
recompiles the problem; `extras["rebuilds"]` counts those. Duals: cvxpy's are >= 0 for
each `lhs <= rhs`; `A x <= upper` adds +dual to y, `lower <= A x` adds -dual, and the box
likewise to z. Tolerances are tightened from cvxpy's defaults so the answers compare with
the direct backends. Warm start: cvxpy-osqp then updates its cached OSQP object and
warm-starts it from the last (x, y); without it cvxpy sets OSQP up afresh every solve.
Clarabel (interior point) has no warm start, so the flag changes nothing there.
"""

from __future__ import annotations

import importlib.metadata
from collections.abc import Callable

import cvxpy as cp
import numpy as np

from mpcbench.qp import QPShape, QPStep, Solution
from mpcbench.solvers.base import Stopwatch, merge_options

DETERMINISTIC = True  # bit-identical run to run (tests/test_determinism.py)

SOLVERS: dict[str, tuple[str, dict[str, object]]] = {
    "cvxpy-osqp": (
        "OSQP",
        {
            "eps_abs": 1e-9,
            "eps_rel": 1e-9,
            "max_iter": 100000,
            "polishing": False,
            "adaptive_rho": 1,
            "adaptive_rho_interval": 25,
        },
    ),
    "cvxpy-clarabel": (
        "CLARABEL",
        # tol_feas = 1e-10 made Clarabel fail (SolverError) on 2 of the 250 Wang steps of
        # the 747 study; 1e-9 solves all. Clarabel stops when gap_abs < tol_gap_abs OR
        # gap_rel < tol_gap_rel: at 1e-9 / 1e-9 the relative test let it stop with an
        # active tension row 1.6e-5 from quadprog in u (tape, tension_ceiling); at
        # 1e-10 / 1e-12 every paper-study row agrees to 9e-8, one more iteration or so.
        {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-12, "tol_feas": 1e-9, "max_iter": 200},
    ),
}

# (name of the bound in QPStep, row or box, sign of its dual in our convention)
SIDES = (("lower", "row", -1.0), ("upper", "row", 1.0), ("lb", "box", -1.0), ("ub", "box", 1.0))


class CvxpyBackend:
    def __init__(self, name: str, warm_start: bool, options: dict[str, object]) -> None:
        self.name = name
        self.warm_start = warm_start
        self._solver, defaults = SOLVERS[name]
        self.options = merge_options(name, options, defaults)
        self._shape: QPShape | None = None
        self._pattern: tuple[bytes, ...] = ()
        self._problem: cp.Problem | None = None
        self._f: cp.Parameter | None = None
        self._sides: list[tuple[str, np.ndarray, cp.Parameter, cp.Constraint, float, str]] = []
        self._x: cp.Variable | None = None
        self.rebuilds = 0

    @staticmethod
    def _mask_pattern(step: QPStep) -> tuple[bytes, ...]:
        return tuple(np.isfinite(getattr(step, side)).tobytes() for side, _, _ in SIDES)

    def _build(self, step: QPStep) -> None:
        shape = self._shape
        assert shape is not None
        n = shape.n
        x = cp.Variable(n)
        f = cp.Parameter(n)
        constraints: list[cp.Constraint] = []
        self._sides = []
        expr: dict[str, Callable[[np.ndarray], cp.Expression]] = {
            "row": lambda idx: shape.A[idx] @ x,
            "box": lambda idx: x[idx],
        }
        for side, kind, sign in SIDES:
            idx = np.flatnonzero(np.isfinite(getattr(step, side)))
            if idx.size == 0:
                continue
            p = cp.Parameter(idx.size)
            lhs, rhs = (p, expr[kind](idx)) if sign < 0 else (expr[kind](idx), p)
            constraint = lhs <= rhs
            constraints.append(constraint)
            self._sides.append((side, idx, p, constraint, sign, kind))
        objective = 0.5 * cp.quad_form(x, cp.psd_wrap(shape.H)) + f @ x
        self._problem = cp.Problem(cp.Minimize(objective), constraints)
        self._x, self._f = x, f
        self._pattern = self._mask_pattern(step)
        self._set_values(step)
        self._problem.get_problem_data(solver=self._solver, enforce_dpp=True)

    def _set_values(self, step: QPStep) -> None:
        assert self._f is not None
        self._f.value = np.asarray(step.f, dtype=float)
        for side, idx, p, _, _, _ in self._sides:
            p.value = np.asarray(getattr(step, side), dtype=float)[idx]

    def setup(self, shape: QPShape, first: QPStep) -> None:
        self._shape = shape
        self.rebuilds = 0
        self._build(first)

    def solve(self, step: QPStep) -> Solution:
        shape = self._shape
        assert shape is not None and self._problem is not None, "setup() first"
        watch = Stopwatch()
        rebuilt = self._mask_pattern(step) != self._pattern
        if rebuilt:
            self.rebuilds += 1
            self._build(step)
        else:
            self._set_values(step)
        update_s = watch.lap()
        extras: dict[str, object] = {"rebuilds": self.rebuilds, "rebuilt": rebuilt}
        try:
            self._problem.solve(
                solver=self._solver, warm_start=self.warm_start, verbose=False, **self.options
            )
        except cp.error.SolverError as exc:
            return Solution(
                found=False,
                x=np.full(shape.n, np.nan),
                status=f"SolverError: {exc}",
                update_s=update_s,
                solve_s=watch.lap(),
                extras=extras,
            )
        solve_s = watch.lap()
        status = str(self._problem.status)
        assert self._x is not None
        value = self._x.value
        x = np.full(shape.n, np.nan) if value is None else np.array(value, dtype=float)
        y, z = np.zeros(shape.m), np.zeros(shape.n)
        duals_ok = True
        for _, idx, _, constraint, sign, kind in self._sides:
            dual = constraint.dual_value
            if dual is None:
                duals_ok = False
                continue
            (y if kind == "row" else z)[idx] += sign * np.asarray(dual, dtype=float)
        stats = self._problem.solver_stats
        return Solution(
            found=status == cp.OPTIMAL,
            x=x,
            y=y if duals_ok else None,
            z=z if duals_ok else None,
            status=status,
            iterations=int(stats.num_iters or 0),
            update_s=update_s,
            solve_s=solve_s,
            extras={**extras, "solver_solve_time": stats.solve_time},
        )

    def settings(self) -> dict[str, object]:
        package = self._solver.lower()
        return {
            "package": "cvxpy",
            "version": cp.__version__,
            "solver": self._solver,
            "solver_version": importlib.metadata.version(package),
            "warm_start": self.warm_start,
            "warm_start_effect": "cached OSQP updated and warm-started from (x, y)"
            if self._solver == "OSQP"
            else "none (interior point)",
            "deterministic": DETERMINISTIC,
            **self.options,
        }
