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
"""

from __future__ import annotations

import math
import sys

import numpy as np
import scipy.linalg

from mpcbench.casadi_call import BufferedFunction
from mpcbench.controllers.base import Bounds, StepResult
from mpcbench.fastpaths.dense import DensePath
from mpcbench.formulations.relaxed import Reading, weights_function
from mpcbench.model import InputError, Plant, as_vector

PATHS = {
    "dense": "closed-form",
    "riccati": "closed-form-riccati",
    "compiled": "closed-form-compiled",
}
"""Numeric path of the relaxed law -> its name in the solver column."""


class ConstantWeightMPC:
    """The paper's cost with constant diagonal Q, R: the unconstrained MPC of eq. 14.

    Constant weights: H, F1 and the Cholesky factor are built once at setup."""

    name = "unconstrained"
    solver = "closed-form"

    def __init__(self, plant: Plant, N: int, q: object, r: object, preview: bool = False) -> None:
        self.plant, self.N, self.preview = plant, N, preview
        self.q = as_vector(q, "controller.q", plant.nr)
        self.r = as_vector(r, "controller.r", plant.nu)
        if np.any(self.q < 0) or np.any(self.r <= 0):
            raise InputError(
                "controller.q, controller.r: expected q >= 0 and r > 0 (H positive definite)"
            )
        self._dense = DensePath(plant, N)
        H, F1 = self._dense.hessian(self.q, self.r)
        self._factor = scipy.linalg.cho_factor(H)
        self._HinvF1 = scipy.linalg.cho_solve(self._factor, F1)
        self._K_N = self._HinvF1[: plant.nu].copy()
        self.u_prev = np.zeros(plant.nu)

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        self.u_prev = np.array(u0, dtype=float)

    def step(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> StepResult:
        g = self._dense.linear_term(self.q, self.r, self.u_prev, w_tilde)
        u = -(scipy.linalg.cho_solve(self._factor, g, check_finite=False)[: self.plant.nu])
        u -= self._K_N @ x
        self.u_prev = u
        return StepResult(u, "ok", K_N=self._K_N, q=self.q, r=self.r)

    def parameters(self) -> dict[str, object]:
        return {
            "type": self.name,
            "N": self.N,
            "q": self.q.tolist(),
            "r": self.r.tolist(),
            "preview": self.preview,
        }


class RelaxedMPC:
    """The paper's law: Q, R recomputed every step from inverse-distance terms.

    History before k = 0 is taken as at rest: y(-1) = y(0), u(-1) = u(-2) = u(-3) = u0.
    """

    name = "relaxed"

    def __init__(
        self, plant: Plant, N: int, alpha: float, reading: Reading, path: str = "dense"
    ) -> None:
        if not (np.isfinite(alpha) and alpha > 0):
            raise InputError(f"controller.alpha: expected a positive number, got {alpha!r}")
        if path not in PATHS:
            raise InputError(f"controller.path: expected one of {list(PATHS)}, got {path!r}")
        self.plant, self.N, self.preview = plant, N, reading.preview
        self.alpha = float(alpha)
        self.reading = reading
        self.weights = BufferedFunction(weights_function(plant.nr, plant.nu, reading))
        self._dense = DensePath(plant, N)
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
        self.u_prev = np.zeros(plant.nu)
        self.u_history = [self.u_prev] * 3
        self.y_prev: np.ndarray | None = None

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        self.u_prev = np.array(u0, dtype=float)
        self.u_history = [self.u_prev.copy()] * 3
        self.y_prev = None

    def step(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> StepResult:
        y = self.plant.C @ x
        y_prev = y if self.y_prev is None else self.y_prev
        u1, u2, u3 = self.u_history
        if self._compiled is not None:
            u, K_N, q, r = self._compiled.step(
                x, y_prev, u1, u2, u3, w_tilde, *_bounds(bounds), self.alpha
            )
            status = "ok"
        else:
            q, r = (
                v.copy()
                for v in self.weights(
                    y, y_prev, u1, u2, u3, w_tilde[0], *_bounds(bounds), self.alpha
                )
            )
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(r))):
                return StepResult(u1.copy(), "diverged", q=q, r=r, message="non-finite weights")
            u, K_N, status = self._solve(q, r, x, u1, w_tilde)
        if not math.isfinite(u.sum() + K_N.sum()):
            return StepResult(u1.copy(), "diverged", q=q, r=r, message="non-finite input")
        if self.reading.saturate_input:
            u = np.minimum(np.maximum(u, bounds.umin), bounds.umax)
        self.u_prev = u
        self.u_history = [u, u1, u2]
        self.y_prev = y
        return StepResult(u, status, K_N=K_N, q=q, r=r)

    def _solve(
        self, q: np.ndarray, r: np.ndarray, x: np.ndarray, u_prev: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, str]:
        if self._riccati is not None:
            try:
                u, K_N = self._riccati.solve(q, r, x, u_prev, w)
                if np.all(np.isfinite(u)) and np.all(np.isfinite(K_N)):
                    return u, K_N, "ok"
            except np.linalg.LinAlgError:
                pass  # the dense path flags the step and solves by least squares
        return self._dense.solve(q, r, x, u_prev, w)

    def parameters(self) -> dict[str, object]:
        return {
            "type": self.name,
            "N": self.N,
            "alpha": self.alpha,
            "reading": self.reading.as_dict(),
            "path": self.path,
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
