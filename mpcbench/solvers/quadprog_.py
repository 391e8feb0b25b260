"""quadprog (Goldfarb-Idnani dual active set) as a backend.

Choices: `solve_qp(..., factorized=True)` with R^{-1} computed once at setup, where
H = R' R and R is the upper Cholesky factor (quadprog's convention: pass R^{-1} itself,
not its transpose; checked against `factorized=False`). quadprog only takes one-sided
`C' x >= b`, so the constraint matrix for all four sides (row lower, row upper, box
lower, box upper) is stacked once and each step keeps the columns whose bound is finite
(the selection is cached while the finiteness pattern stays the same). Its multipliers
are >= 0 for `C' x >= b`, so a lower side maps to -lambda and an upper side to +lambda
in our `H x + f + A' y + z = 0`. quadprog has no warm start: every solve is cold. It
raises ValueError on inconsistent constraints; that becomes found=False.
"""

from __future__ import annotations

import importlib.metadata

import numpy as np
import quadprog
import scipy.linalg

from mpcbench.qp import QPShape, QPStep, Solution
from mpcbench.solvers.base import Stopwatch, merge_options

DETERMINISTIC = True  # bit-identical run to run (tests/test_determinism.py)

DEFAULTS: dict[str, object] = {}


class QuadprogBackend:
    def __init__(self, name: str, warm_start: bool, options: dict[str, object]) -> None:
        self.name = name
        self.warm_start = warm_start
        self.options = merge_options(name, options, DEFAULTS)
        self._n = 0
        self._m = 0
        self._Rinv: np.ndarray | None = None
        self._setup_error = ""
        self._C_all = np.zeros((0, 0))
        self._sign = np.zeros(0)
        self._mask: np.ndarray | None = None
        self._C = np.zeros((0, 0))

    def setup(self, shape: QPShape, first: QPStep) -> None:
        n, m = shape.n, shape.m
        self._n, self._m = n, m
        try:
            R = scipy.linalg.cholesky(np.array(shape.H, dtype=float), lower=False)
            self._Rinv = scipy.linalg.solve_triangular(R, np.eye(n), lower=False)
            self._setup_error = ""
        except np.linalg.LinAlgError as exc:
            self._Rinv = None
            self._setup_error = f"H is not positive definite: {exc}"
        A = np.array(shape.A, dtype=float).reshape(m, n)
        eye = np.eye(n)
        # columns: rows >= lower, -rows >= -upper, x >= lb, -x >= -ub
        self._C_all = np.hstack([A.T, -A.T, eye, -eye])
        self._sign = np.concatenate([-np.ones(m), np.ones(m), -np.ones(n), np.ones(n)])
        self._mask = None

    def solve(self, step: QPStep) -> Solution:
        n, m = self._n, self._m
        if self._Rinv is None:
            return Solution(found=False, x=np.full(n, np.nan), status=self._setup_error)
        watch = Stopwatch()
        b_all = np.concatenate([step.lower, -step.upper, step.lb, -step.ub])
        mask = np.isfinite(b_all)
        if self._mask is None or not np.array_equal(mask, self._mask):
            self._mask = mask
            self._C = np.ascontiguousarray(self._C_all[:, mask])
        b = b_all[mask]
        a = -np.asarray(step.f, dtype=float)
        update_s = watch.lap()
        try:
            if b.size:
                x, _, _, iterations, lagrangian, _ = quadprog.solve_qp(
                    self._Rinv, a, self._C, b, 0, True
                )
            else:  # quadprog rejects an (n, 0) C; None means unconstrained
                x, _, _, iterations, lagrangian, _ = quadprog.solve_qp(
                    self._Rinv, a, None, None, 0, True
                )
                lagrangian = np.zeros(0)
        except ValueError as exc:
            return Solution(
                found=False,
                x=np.full(n, np.nan),
                status=str(exc),
                update_s=update_s,
                solve_s=watch.lap(),
            )
        solve_s = watch.lap()
        duals = np.zeros(2 * (m + n))
        duals[mask] = lagrangian
        signed = duals * self._sign
        y = signed[:m] + signed[m : 2 * m]
        z = signed[2 * m : 2 * m + n] + signed[2 * m + n :]
        return Solution(
            found=True,
            x=np.array(x, dtype=float),
            y=y,
            z=z,
            status="solved",
            iterations=int(iterations[0]),
            update_s=update_s,
            solve_s=solve_s,
            extras={"constraints_dropped": int(iterations[1]), "kept_sides": int(b.size)},
        )

    def settings(self) -> dict[str, object]:
        return {
            "package": "quadprog",
            "version": importlib.metadata.version("quadprog"),
            "factorized": True,
            "warm_start": "unsupported (every solve is cold)",
            "warm_start_requested": self.warm_start,
            "tolerances": "none exposed (exact active-set method)",
            "deterministic": DETERMINISTIC,
            **self.options,
        }
