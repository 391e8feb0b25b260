"""DAQP (dual active-set on the LDP form) as a backend, through its reusable `daqp.Model`.

Choices: `daqp.Model` (DAQP >= 0.7) instead of the one-shot `daqp.solve`, so H is factored
and A transformed once at `setup`, and each step only calls `update(f, bupper, blower)`.
The box is given as DAQP's "simple bounds": bupper/blower hold the n box bounds first,
then the m rows, which is the order of `QPStep.stacked`; ±inf become ±1e30, DAQP's
infinity, clipped into two arrays allocated at setup (one ufunc call each, no
concatenation). `Model.update` keeps references to the arrays it gets, without copying
(`np.ascontiguousarray` of a float64 vector is the vector itself), and computes the LDP
data from them before it returns; `Model.solve` returns fresh copies of x and of
`info["lam"]`, so a Solution is never overwritten by a later solve and is not copied
again here. `info["lam"]` has the box-first layout and already our sign
(`H x + f + A' lam_rows + lam_box = 0`, positive at an upper bound). Warm start is
DAQP's own: after a solve the workspace keeps its working set (each constraint's active
and lower/upper bits in `sense`) and the next solve starts from it. Passing `sense=1` by
hand, as `daqp.solve` would need, marks a constraint active at its *upper* bound only
(bit 2 flags "at lower"), so the workspace is the safer route. A cold backend resets
`sense` to zeros before every solve (DAQP copies the array into its workspace and
leaves ours as it is). The settings are mpcbench.solvers.daqp_settings', shared with
the compiled backend.
"""

from __future__ import annotations

import importlib.metadata

import daqp
import numpy as np

from mpcbench.qp import QPShape, QPStep, Solution
from mpcbench.solvers.base import Stopwatch, merge_options
from mpcbench.solvers.daqp_settings import DEFAULTS, INFINITY, status, warm_start_settings

DETERMINISTIC = True  # bit-identical run to run (tests/test_determinism.py)


class DAQPBackend:
    def __init__(self, name: str, warm_start: bool, options: dict[str, object]) -> None:
        self.name = name
        self.warm_start = warm_start
        self.options = merge_options(name, options, DEFAULTS)
        self._model: daqp.Model | None = None
        self._n = 0
        self._cold_sense = np.zeros(0, dtype=np.int32)
        self._upper = np.zeros(0)
        self._lower = np.zeros(0)
        self._setup_flag = 0

    def _bounds(self, step: QPStep) -> tuple[np.ndarray, np.ndarray]:
        """[box; rows] bounds clipped to ±INFINITY, into the arrays made at setup."""
        lo, hi = step.stacked
        np.minimum(hi, INFINITY, out=self._upper)
        np.maximum(lo, -INFINITY, out=self._lower)
        return self._upper, self._lower

    def setup(self, shape: QPShape, first: QPStep) -> None:
        self._n = shape.n
        self._cold_sense = np.zeros(shape.n + shape.m, dtype=np.int32)
        self._upper = np.empty(shape.n + shape.m)
        self._lower = np.empty(shape.n + shape.m)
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
                status=f"setup {status(flag)}",
            )
        watch = Stopwatch()
        upper, lower = self._bounds(step)
        # update() reads f (converted only when it is not a float64 vector) before it returns
        if self.warm_start:
            model.update(f=step.f, bupper=upper, blower=lower)
        else:
            model.update(f=step.f, bupper=upper, blower=lower, sense=self._cold_sense)
        update_s = watch.lap()
        x, _, exitflag, info = model.solve()
        solve_s = watch.lap()
        lam = info["lam"]  # a copy made by solve(), box first
        n = self._n
        return Solution(
            found=exitflag == 1,
            x=x,
            y=lam[n:],
            z=lam[:n],
            status=status(exitflag),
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
            **warm_start_settings(self.warm_start),
            "deterministic": DETERMINISTIC,
            **self.options,
        }
