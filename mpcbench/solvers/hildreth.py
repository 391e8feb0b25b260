"""Hildreth's quadratic programming procedure as in Wang (2009), section 2.4 (QPhild).

Dual coordinate ascent on min 1/2 x'Hx + f'x s.t. M x <= gamma: with
P = M H^-1 M' and d = M H^-1 f + gamma, sweep lambda_i = max(0, -(P_i lambda -
P_ii lambda_i + d_i) / P_ii) until the squared change of lambda is below `tol`, then
x = -H^-1 (f + M' lambda). The book's code stops after 38 sweeps (`max_sweeps = 38`,
`tol = 1e-7`); the default here is the uncapped variant (a large sweep limit and a
tight tolerance), so the method can serve as a reference. Only finite bound sides
become rows of M. The sweeps are compiled by numba.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.linalg

from mpcbench.qp import QPShape, QPStep, Solution
from mpcbench.solvers.base import Stopwatch, merge_options

DETERMINISTIC = True  # bit-identical run to run (tests/test_determinism.py)

DEFAULTS: dict[str, object] = {"max_sweeps": 200_000, "tol": 1e-22}
BOOK = {"max_sweeps": 38, "tol": 1e-7}
"""Wang (2009)'s QPhild: at most 38 sweeps, stop when |d lambda|^2 < 10e-8."""


def _sweeps(P: np.ndarray, d: np.ndarray, lam: np.ndarray, max_sweeps: int, tol: float) -> int:
    """Gauss-Seidel sweeps of Hildreth's method on lam, in place; returns the count,
    or -count when the limit was reached before the change fell below tol."""
    m = d.shape[0]
    for sweep in range(1, max_sweeps + 1):
        change = 0.0
        for i in range(m):
            w = d[i]
            for j in range(m):
                w += P[i, j] * lam[j]
            new = max(0.0, lam[i] - w / P[i, i])
            change += (new - lam[i]) ** 2
            lam[i] = new
        if change < tol:
            return sweep
    return -max_sweeps


_sweeps_compiled = numba.njit(cache=True)(_sweeps)


class HildrethBackend:
    def __init__(self, name: str, warm_start: bool, options: dict[str, object]) -> None:
        self.name = name
        self.warm_start = warm_start
        self.options = merge_options(name, options, DEFAULTS)
        self.max_sweeps = int(self.options["max_sweeps"])  # type: ignore[arg-type]
        self.tol = float(self.options["tol"])  # type: ignore[arg-type]

    def setup(self, shape: QPShape, first: QPStep) -> None:
        n = shape.n
        self._factor = scipy.linalg.cho_factor(shape.H)
        self._M_all = np.vstack([shape.A, -shape.A, np.eye(n), -np.eye(n)])
        HinvMT = scipy.linalg.cho_solve(self._factor, self._M_all.T)
        self._HinvMT_all = HinvMT
        self._P_all = self._M_all @ HinvMT
        self._mask: np.ndarray | None = None
        self._lam_all = np.zeros(self._M_all.shape[0])
        _sweeps_compiled(np.eye(1), np.zeros(1), np.zeros(1), 1, 0.0)  # compile at setup

    def _select(self, step: QPStep) -> tuple[np.ndarray, np.ndarray]:
        gamma_all = np.concatenate([step.upper, -step.lower, step.ub, -step.lb])
        mask = np.isfinite(gamma_all)
        if self._mask is None or not np.array_equal(mask, self._mask):
            self._mask = mask
            self._M = self._M_all[mask]
            self._HinvMT = self._HinvMT_all[:, mask]
            self._P = np.ascontiguousarray(self._P_all[np.ix_(mask, mask)])
        return gamma_all[mask], mask

    def solve(self, step: QPStep) -> Solution:
        watch = Stopwatch()
        gamma, mask = self._select(step)
        x_free = -scipy.linalg.cho_solve(self._factor, step.f, check_finite=False)
        lam = self._lam_all[mask].copy() if self.warm_start else np.zeros(mask.sum())
        update_s = watch.lap()
        slack = gamma - self._M @ x_free  # d = M H^-1 f + gamma of the book
        if not np.any(slack < 0):  # the unconstrained minimiser is feasible: optimal
            sweeps, lam, x = 0, np.zeros_like(lam), x_free
        else:
            d = slack
            sweeps = int(_sweeps_compiled(self._P, d, lam, self.max_sweeps, self.tol))
            x = x_free - self._HinvMT @ lam
        solve_s = watch.lap()
        self._lam_all[:] = 0.0
        self._lam_all[mask] = lam
        n, m = len(step.lb), len(step.lower)
        duals = self._lam_all
        y = duals[:m] - duals[m : 2 * m]
        z = duals[2 * m : 2 * m + n] - duals[2 * m + n :]
        converged = sweeps >= 0
        return Solution(
            found=converged,
            x=x,
            y=y,
            z=z,
            status="converged" if converged else f"sweep limit {self.max_sweeps} reached",
            iterations=abs(sweeps),
            update_s=update_s,
            solve_s=solve_s,
        )

    def settings(self) -> dict[str, object]:
        return {
            "backend": self.name,
            "package": "mpcbench (numba-compiled)",
            "version": numba.__version__,
            "max_sweeps": self.max_sweeps,
            "tol": self.tol,
            "warm_start": self.warm_start,
            "compiled": f"numba {numba.__version__}",
            "deterministic": DETERMINISTIC,
        }
