"""OSQP (ADMM on a sparse KKT system) behind the common backend signature.

Choices: the box is stacked under the rows as `[A; I]`, so one `update(q, l, u)` per step
pushes everything that changes and the KKT factorisation from `setup` is reused. The
tolerances default far below OSQP's own (1e-3) so its answers are comparable with the
active-set solvers (1e-10: in the soft-output problems the exact-penalty term 1e4 sum(s)
sets the relative scale of the dual residual; every alamir, alamir-soft and wang row of
the paper studies then ends within 8e-7 of alamir on quadprog in u, at 1e-9 within 5e-6).
The soft problems take at most ~8e3 iterations (mean <= 1.5e3 on the 747) only because
of the formulation's slack_l2 = 1e5: with slack_l2 = 1, adaptive rho swung between 1e-3
and 1 at every update, up to 1e5 iterations a step did not reach 1e-5 in u, and no
setting tried (rho fixed 1e-4..100 or adaptive with intervals 25..1000, scaling 0..50,
alpha, sigma, polishing) gave both 1e-5 agreement and fewer than ~2e4 iterations per
step on the 747 (rho = 3e-3 fixed: 7.7e-6 but ~2e4 iterations every step).
Polishing is off: it prints a line per solve, changes the iteration count, and with
looser eps does not keep the margin (eps 1e-6 plus polishing: 7.5e-6 off in u).
`adaptive_rho_interval` is fixed so rho updates depend on iterations, not on measured
setup time, and runs are reproducible. Warm start uses the previous (x, y); a cold
backend turns `warm_starting` off so every solve starts from zero (rho as adapted by
earlier solves is kept either way, as OSQP does). OSQP's y for `[A; I]` already follows
`P x + q + A' y = 0`, so its first m entries are our y and the last n our z.
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from mpcbench.errors import Interrupted
from mpcbench.qp import QPShape, QPStep, Solution
from mpcbench.solvers.base import Stopwatch, merge_options

DETERMINISTIC = True  # bit-identical run to run (tests/test_determinism.py)

DEFAULTS: dict[str, object] = {
    "eps_abs": 1e-10,
    "eps_rel": 1e-10,
    "eps_prim_inf": 1e-4,
    "eps_dual_inf": 1e-4,
    "max_iter": 100000,
    "polishing": False,
    "adaptive_rho": 1,  # 1 = every `adaptive_rho_interval` iterations (2 would be by time)
    "adaptive_rho_interval": 25,
    "check_termination": 25,
    "rho": 0.1,
    "sigma": 1e-6,
    "alpha": 1.6,
    "scaling": 10,
}


class OSQPBackend:
    def __init__(self, name: str, warm_start: bool, options: dict[str, object]) -> None:
        self.name = name
        self.warm_start = warm_start
        self.options = merge_options(name, options, DEFAULTS)
        self._infinity = float(osqp.constant("OSQP_INFTY"))
        self._solver: osqp.OSQP | None = None
        self._m = 0
        self._previous: tuple[np.ndarray, np.ndarray] | None = None

    def _bounds(self, step: QPStep) -> tuple[np.ndarray, np.ndarray]:
        lower = np.maximum(np.concatenate([step.lower, step.lb]), -self._infinity)
        upper = np.minimum(np.concatenate([step.upper, step.ub]), self._infinity)
        return lower, upper

    def setup(self, shape: QPShape, first: QPStep) -> None:
        self._m = shape.m
        P = sp.triu(sp.csc_matrix(shape.H), format="csc")
        M = sp.vstack([sp.csc_matrix(shape.A), sp.identity(shape.n)], format="csc")
        lower, upper = self._bounds(first)
        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            np.asarray(first.f, dtype=float),
            M,
            lower,
            upper,
            verbose=False,
            warm_starting=self.warm_start,
            **self.options,
        )
        self._previous = None

    def solve(self, step: QPStep) -> Solution:
        assert self._solver is not None, "setup() first"
        watch = Stopwatch()
        lower, upper = self._bounds(step)
        self._solver.update(q=np.asarray(step.f, dtype=float), l=lower, u=upper)
        if self.warm_start and self._previous is not None:
            self._solver.warm_start(x=self._previous[0], y=self._previous[1])
        update_s = watch.lap()
        result = self._solver.solve(raise_error=False)
        solve_s = watch.lap()
        info = result.info
        if info.status_val == osqp.SolverStatus.OSQP_SIGINT:
            raise Interrupted("OSQP caught SIGINT and stopped early")
        x = np.array(result.x, dtype=float)
        y_all = np.array(result.y, dtype=float)
        found = info.status == "solved"
        self._previous = (x, y_all) if found else None
        return Solution(
            found=found,
            x=x,
            y=y_all[: self._m],
            z=y_all[self._m :],
            status=str(info.status),
            iterations=int(info.iter),
            update_s=update_s,
            solve_s=solve_s,
            extras={"rho_updates": int(info.rho_updates), "osqp_solve_time": info.solve_time},
        )

    def settings(self) -> dict[str, object]:
        return {
            "package": "osqp",
            "version": osqp.__version__,
            "warm_start": self.warm_start,
            "warm_start_mechanism": "warm_starting=1 and warm_start(x, y) of the last solve"
            if self.warm_start
            else "warm_starting=0 (cold)",
            "infinity": self._infinity,
            "deterministic": DETERMINISTIC,
            **self.options,
        }
