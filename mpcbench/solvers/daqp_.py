"""DAQP (dual active-set on the LDP form) as a backend, through its reusable `daqp.Model`.

Choices: `daqp.Model` (DAQP >= 0.7) instead of the one-shot `daqp.solve`, so H is factored
and A transformed once at `setup`, and each step only calls `update(f, bupper, blower)`.
The box is given as DAQP's "simple bounds": bupper/blower hold the n box bounds first,
then the m rows; ±inf become ±1e30, DAQP's infinity. `info["lam"]` has the same layout
(box first) and already our sign (`H x + f + A' lam_rows + lam_box = 0`, positive at an
upper bound). Warm start is DAQP's own: after a solve the workspace keeps its working set
(each constraint's active and lower/upper bits in `sense`) and the next solve starts
from it. Passing `sense=1` by hand, as `daqp.solve` would need, marks a constraint active
at its *upper* bound only (bit 2 flags "at lower"), so the workspace is the safer route.
A cold backend resets `sense` to zeros before every solve. primal_tol is tightened from
1e-6 to 1e-9 to match the other backends; dual_tol stays at DAQP's 1e-12.
"""

from __future__ import annotations

import importlib.metadata

import daqp
import numpy as np

from mpcbench.solvers.base import QPShape, QPStep, Solution, Stopwatch, merge_options

INFINITY = 1e30

EXITFLAGS = {
    2: "soft optimal",
    1: "optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "overdetermined initial working set",
}

DEFAULTS: dict[str, object] = {
    "primal_tol": 1e-9,
    "dual_tol": 1e-12,
    "zero_tol": 1e-11,
    "pivot_tol": 1e-8,
    "progress_tol": 1e-14,
    "cycle_tol": 10,
    "iter_limit": 10000,
    "eps_prox": 0.0,
}


class DAQPBackend:
    def __init__(self, name: str, warm_start: bool, options: dict[str, object]) -> None:
        self.name = name
        self.warm_start = warm_start
        self.options = merge_options(name, options, DEFAULTS)
        self._model: daqp.Model | None = None
        self._n = 0
        self._cold_sense = np.zeros(0, dtype=np.int32)
        self._setup_flag = 0

    @staticmethod
    def _bounds(step: QPStep) -> tuple[np.ndarray, np.ndarray]:
        upper = np.minimum(np.concatenate([step.ub, step.upper]), INFINITY)
        lower = np.maximum(np.concatenate([step.lb, step.lower]), -INFINITY)
        return upper, lower

    def setup(self, shape: QPShape, first: QPStep) -> None:
        self._n = shape.n
        self._cold_sense = np.zeros(shape.n + shape.m, dtype=np.int32)
        upper, lower = self._bounds(first)
        model = daqp.Model()
        model.settings = dict(self.options)  # before setup: eps_prox shapes the factorisation
        exitflag, _ = model.setup(
            np.array(shape.H, dtype=float),
            np.array(first.f, dtype=float),
            np.array(shape.A, dtype=float).reshape(shape.m, shape.n),
            upper,
            lower,
            self._cold_sense.copy(),
        )
        self._setup_flag = int(exitflag)
        self._model = model

    def solve(self, step: QPStep) -> Solution:
        model = self._model
        assert model is not None, "setup() first"
        if self._setup_flag < 0:  # e.g. -5: H not positive definite; nothing to solve
            flag = self._setup_flag
            return Solution(
                found=False,
                x=np.full(self._n, np.nan),
                status=f"setup {flag} ({EXITFLAGS.get(flag, 'unknown exitflag')})",
            )
        watch = Stopwatch()
        upper, lower = self._bounds(step)
        f = np.array(step.f, dtype=float)
        if self.warm_start:
            model.update(f=f, bupper=upper, blower=lower)
        else:
            model.update(f=f, bupper=upper, blower=lower, sense=self._cold_sense.copy())
        update_s = watch.lap()
        x, _, exitflag, info = model.solve()
        solve_s = watch.lap()
        lam = np.array(info["lam"], dtype=float)
        return Solution(
            found=exitflag == 1,
            x=np.array(x, dtype=float),
            y=lam[self._n :],
            z=lam[: self._n],
            status=f"{exitflag} ({EXITFLAGS.get(exitflag, 'unknown exitflag')})",
            iterations=int(info["iterations"]),
            update_s=update_s,
            solve_s=solve_s,
            extras={"exitflag": int(exitflag), "daqp_solve_time": float(info["solve_time"])},
        )

    def settings(self) -> dict[str, object]:
        return {
            "package": "daqp",
            "version": importlib.metadata.version("daqp"),
            "interface": "daqp.Model (setup once, update per step)",
            "warm_start": self.warm_start,
            "warm_start_mechanism": "working set kept in the workspace"
            if self.warm_start
            else "sense reset to zeros before each solve",
            "infinity": INFINITY,
            **self.options,
        }
