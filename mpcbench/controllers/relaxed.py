"""The relaxed-cost law (eqs. 13-15, 18-21) and its constant-weight special case.

Per step only the nr + nu diagonal weights change, so the relaxed law has three
interchangeable numeric paths (the `solver` column names them):

- "closed-form" (dense): H and F1 as affine combinations of matrices fixed at setup,
  then one LAPACK posv (fastpaths/dense.py);
- "closed-form-riccati": a backward Riccati recursion on [x; u_prev], O(N) in the
  horizon (fastpaths/riccati.py);
- "closed-form-compiled": weights and the Riccati recursion generated to C by CasADi,
  compiled and called through a bound buffer (fastpaths/compiled.py). Without a C
  compiler it falls back to the dense path with one message.

The weights of the numpy paths come from the CasADi Function of eqs. 18-21, called
through a bound buffer (no per-call argument conversion).

The timed window (`compute`) is the weights, the solve, the optional saturation and the
law's history update. After the clock (`finish`) the benchmark checks that weights,
input and gain are finite; when they are not, the step is 'law-failed' and the
controller's `on_law_failure` policy decides: 'fallback' (default) applies the previous
input clipped to the bounds active then and goes on, as constrained MPC does after a
failed solve; 'stop' ends the run. `finish` also records whether the unconstrained plan
of the step's cost (its whole u~, unsaturated) would break a bound over the horizon.
"""

from __future__ import annotations

import sys
import time

import casadi as ca
import numpy as np
import scipy.linalg

from mpcbench.activity import PlanCheck
from mpcbench.controllers.base import (
    Bounds,
    StepResult,
    TwoPhaseStep,
    check_law_failure_policy,
    held_input,
)
from mpcbench.errors import InputError
from mpcbench.fastpaths.dense import DensePath
from mpcbench.formulations.relaxed import Reading, weights_function
from mpcbench.model import Plant, diagonal_weights

PATHS = {
    "dense": "closed-form",
    "riccati": "closed-form-riccati",
    "compiled": "closed-form-compiled",
}
"""Numeric path of the relaxed law -> its name in the solver column."""


class ConstantWeightMPC(TwoPhaseStep):
    """The paper's cost with constant diagonal Q, R: the unconstrained MPC of eq. 14.

    Constant weights: H, F1 and the Cholesky factor are built once at setup."""

    name = "unconstrained"
    solver = "closed-form"

    def __init__(self, plant: Plant, N: int, q: object, r: object, preview: bool = False) -> None:
        self.plant, self.N, self.preview = plant, N, preview
        self.q, self.r = diagonal_weights(plant, q, r)
        self._dense = DensePath(plant, N)
        H, F1 = self._dense.hessian(self.q, self.r)
        self._factor = scipy.linalg.cho_factor(H)
        self._HinvF1 = scipy.linalg.cho_solve(self._factor, F1)
        self._K_N = self._HinvF1[: plant.nu].copy()
        self._plan_check = PlanCheck(plant, N)
        self.u_prev = np.zeros(plant.nu)
        self._u_before = self.u_prev
        self._solve_ns = 0

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        self.u_prev = np.array(u0, dtype=float)

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        start = time.perf_counter_ns()
        g = self._dense.linear_term(self.q, self.r, self.u_prev, w_tilde)
        u = -(scipy.linalg.cho_solve(self._factor, g, check_finite=False)[: self.plant.nu])
        u -= self._K_N @ x
        self._solve_ns = time.perf_counter_ns() - start
        self._u_before, self.u_prev = self.u_prev, u
        return u

    def finish(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> StepResult:
        g = self._dense.linear_term(self.q, self.r, self._u_before, w_tilde)
        plan = -(scipy.linalg.cho_solve(self._factor, g) + self._HinvF1 @ x)
        plan_y, plan_u = self._plan_check.crossings(x, plan, bounds)
        diagnostics = {
            "solve_us": self._solve_ns / 1e3,
            "plan_breaks_y": float(plan_y),
            "plan_breaks_u": float(plan_u),
        }
        return StepResult(
            self.u_prev, "ok", K_N=self._K_N, q=self.q, r=self.r, diagnostics=diagnostics
        )

    def parameters(self) -> dict[str, object]:
        return {
            "type": self.name,
            "N": self.N,
            "q": self.q.tolist(),
            "r": self.r.tolist(),
            "preview": self.preview,
        }


class PackedWeights:
    """The weights of eqs. 18-21 as one CasADi Function of one contiguous vector

        [y | y_prev | u(k-1) | u(k-2) | u(k-3) | w(k+1) | ymin | ymax | umin | umax | alpha]

    called through a bound buffer: a step writes y and its data with two copies, and the
    law's history (y_prev and the three inputs) stays where the Function reads it."""

    def __init__(self, nr: int, nu: int, reading: Reading) -> None:
        function = weights_function(nr, nu, reading)
        sizes = [function.nnz_in(i) for i in range(function.n_in())]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        packed = ca.SX.sym("data", int(offsets[-1]))
        parts = [packed[int(offsets[i]) : int(offsets[i + 1])] for i in range(len(sizes))]
        q, r = function(*parts)
        self.function = ca.Function("relaxed_weights_packed", [packed], [ca.vertcat(q, r)])
        self.data = np.zeros(int(offsets[-1]))
        self.out = np.zeros(nr + nu)
        self._buffer, self.trigger = self.function.buffer()
        self._buffer.set_arg(0, memoryview(self.data))
        self._buffer.set_res(0, memoryview(self.out))
        o = offsets
        self.y, self.y_prev = self.data[o[0] : o[1]], self.data[o[1] : o[2]]
        self.u1, self.inputs = self.data[o[2] : o[3]], self.data[o[2] : o[5]]
        self.step = self.data[o[5] : o[10]]  # w(k+1), ymin, ymax, umin, umax
        self.alpha = self.data[o[10] : o[11]]
        self.q, self.r = self.out[:nr], self.out[nr:]
        self._nu = nu

    def reset(self, y0: np.ndarray, u0: np.ndarray, alpha: float) -> None:
        self.y_prev[:] = y0
        self.inputs[:] = np.tile(u0, 3)
        self.alpha[0] = alpha

    def shift(self, u: np.ndarray) -> None:
        """The history after applying u: y_prev = y, u(k-1) = u, older inputs move back."""
        nu = self._nu
        self.inputs[nu:] = self.inputs[:-nu]
        self.u1[:] = u
        self.y_prev[:] = self.y


class RelaxedMPC(TwoPhaseStep):
    """The paper's law: Q, R recomputed every step from inverse-distance terms.

    History before k = 0 is taken as at rest: y(-1) = C x0, u(-1) = u(-2) = u(-3) = u0.
    """

    name = "relaxed"

    def __init__(
        self,
        plant: Plant,
        N: int,
        alpha: float,
        reading: Reading,
        path: str = "dense",
        on_law_failure: str = "fallback",
    ) -> None:
        if not (np.isfinite(alpha) and alpha > 0):
            raise InputError(f"controller.alpha: expected a positive number, got {alpha!r}")
        if path not in PATHS:
            raise InputError(f"controller.path: expected one of {list(PATHS)}, got {path!r}")
        self.on_law_failure = check_law_failure_policy(on_law_failure, "controller")
        self.plant, self.N, self.preview = plant, N, reading.preview
        self.alpha = float(alpha)
        self.reading = reading
        self.weights = PackedWeights(plant.nr, plant.nu, reading)
        self._C = np.ascontiguousarray(plant.C, dtype=float)
        self._dense = DensePath(plant, N)
        self._plan_check = PlanCheck(plant, N)
        self._compiled = None
        self._riccati = None
        self.path = path
        if path == "riccati":
            from mpcbench.fastpaths.riccati import RiccatiPath

            self._riccati = RiccatiPath(plant, N)
        elif path == "compiled":
            self._compiled = _compiled_or_none(plant, N, reading)
            if self._compiled is None:
                self.path = "dense"
        self.solver = PATHS[self.path]
        self.reset(np.zeros(plant.n), np.zeros(plant.nu))

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        u0 = np.array(u0, dtype=float)
        x0 = np.asarray(x0, dtype=float)
        self.weights.reset(self._C @ x0, u0, self.alpha)
        self._u_applied = u0.copy()
        self._u = u0.copy()
        self._K_N: np.ndarray | None = None
        self._status = "ok"
        self._solve_ns = 0
        if self._compiled is not None:
            self._compiled.reset(x0, u0, self.alpha)

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        """Weights (eqs. 18-21), the minimiser (eq. 14), saturation, history: timed."""
        if self._compiled is not None:
            start = time.perf_counter_ns()
            u = self._compiled.compute(
                x, w_tilde, bounds.ymin, bounds.ymax, bounds.umin, bounds.umax
            )
            self._solve_ns = time.perf_counter_ns() - start
            return u
        weights = self.weights
        np.matmul(self._C, x, out=weights.y)
        np.concatenate((w_tilde[0], *_bounds(bounds)), out=weights.step)
        weights.trigger()
        start = time.perf_counter_ns()
        u = self._solve(weights.q, weights.r, x, weights.u1, w_tilde)
        self._solve_ns = time.perf_counter_ns() - start
        if self.reading.saturate_input:
            u = np.minimum(np.maximum(u, bounds.umin), bounds.umax)
        weights.shift(u)
        self._u = u
        return u

    def _solve(
        self, q: np.ndarray, r: np.ndarray, x: np.ndarray, u_prev: np.ndarray, w: np.ndarray
    ) -> np.ndarray:
        """u(k) by the chosen path; the Riccati path also gives K_N, the dense one defers
        it to `finish`. A Riccati failure is solved by the dense path, which flags it."""
        self._K_N, self._status = None, "ok"
        if self._riccati is not None:
            try:
                u, self._K_N = self._riccati.solve(q, r, x, u_prev, w)
                return u
            except np.linalg.LinAlgError:
                pass
        u, self._status = self._dense.solve(q, r, x, u_prev, w)
        return u

    def finish(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> StepResult:
        """Finite weights, input and gain, or the law-failure policy; plan activity."""
        if self._compiled is not None:
            c = self._compiled
            u, K_N, q, r, status = c.u.copy(), c.K_N.copy(), c.q.copy(), c.r.copy(), "ok"
        else:
            u, q, r, status = (
                self._u.copy(),
                self.weights.q.copy(),
                self.weights.r.copy(),
                self._status,
            )
            K_N = None if self._K_N is None else self._K_N.copy()
        u_before, diagnostics = self._u_applied, {"solve_us": self._solve_ns / 1e3}
        weights_finite = bool(np.all(np.isfinite(q)) and np.all(np.isfinite(r)))
        if K_N is None and weights_finite:
            K_N = self._dense.gain(q, r)
        if not (weights_finite and np.all(np.isfinite(u)) and np.all(np.isfinite(K_N))):
            message = "non-finite input" if weights_finite else "non-finite weights"
            if self.on_law_failure == "stop":
                nan = np.full(self.plant.nu, np.nan)
                return StepResult(nan, "law-failed", q=q, r=r, message=message, stop=True)
            u = held_input(u_before, bounds)
            self._apply_instead(u)
            return StepResult(u, "law-failed", q=q, r=r, message=message, diagnostics=diagnostics)
        plan = self._dense.plan(q, r, x, u_before, w_tilde)
        plan_y, plan_u = self._plan_check.crossings(x, plan, bounds)
        diagnostics |= {"plan_breaks_y": float(plan_y), "plan_breaks_u": float(plan_u)}
        self._u_applied = u
        return StepResult(u, status, K_N=K_N, q=q, r=r, diagnostics=diagnostics)

    def _apply_instead(self, u: np.ndarray) -> None:
        """The fallback input replaces the computed one in the law's history."""
        self._u_applied = u
        if self._compiled is not None:
            self._compiled.set_last_input(u)
        else:
            self.weights.u1[:] = u

    def parameters(self) -> dict[str, object]:
        return {
            "type": self.name,
            "N": self.N,
            "alpha": self.alpha,
            "reading": self.reading.as_dict(),
            "path": self.path,
            "on_law_failure": self.on_law_failure,
        }


def _bounds(bounds: Bounds) -> tuple[np.ndarray, ...]:
    return bounds.ymin, bounds.ymax, bounds.umin, bounds.umax


def _compiled_or_none(plant: Plant, N: int, reading: Reading) -> object | None:
    from mpcbench.fastpaths.compiled import CompiledPath, CompilerUnavailable

    try:
        return CompiledPath(plant, N, reading)
    except CompilerUnavailable as exc:
        print(
            f"relaxed law: compiled path unavailable ({exc}); using the dense path", file=sys.stderr
        )
        return None
