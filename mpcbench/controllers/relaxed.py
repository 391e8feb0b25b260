"""The relaxed-cost law (eqs. 13-15, 18-21) and its constant-weight special case.

The numeric step keeps C Psi, C Phi and the move-difference matrix D from setup;
per step it only forms H and f from the new diagonal weights and does one
Cholesky solve. The weights come from the CasADi Function of eqs. 18-21, called
through a bound buffer (no per-call argument conversion).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from mpcbench.casadi_call import BufferedFunction
from mpcbench.controllers.base import Bounds, StepResult
from mpcbench.formulations.relaxed import Reading, weights_function
from mpcbench.model import InputError, Plant, as_vector, prediction_matrices


class _QuadraticLaw:
    """Shared numeric core: given diagonal q, r, minimise J and return u(k) and K_N."""

    solver = "closed-form"

    def __init__(self, plant: Plant, N: int, preview: bool) -> None:
        self.plant = plant
        self.N = N
        self.preview = preview
        self.prediction = prediction_matrices(plant, N)
        pr = self.prediction
        self._CPsi_T = pr.CPsi.T.copy()
        self._D_T = pr.D.T.copy()
        self.u_prev = np.zeros(plant.nu)

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        self.u_prev = np.array(u0, dtype=float)

    def _assemble(self, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """H, F1 and -F2 / 2 of eq. 13 for diagonal weights q, r (the weight-dependent part)."""
        pr = self.prediction
        CPsi_T_Q = self._CPsi_T * np.tile(q, self.N)
        H = 2.0 * (CPsi_T_Q @ pr.CPsi + (self._D_T * np.tile(r, self.N)) @ pr.D)
        return H, 2.0 * CPsi_T_Q @ pr.CPhi, CPsi_T_Q

    def _gradient(
        self,
        x: np.ndarray,
        w_tilde: np.ndarray,
        r: np.ndarray,
        F1: np.ndarray,
        CPsi_T_Q: np.ndarray,
    ) -> np.ndarray:
        """f = F1 x + F2 w~ + F3 u_p."""
        f = F1 @ x - 2.0 * CPsi_T_Q @ w_tilde.reshape(-1)
        f[: self.plant.nu] -= 2.0 * r * self.u_prev
        return f

    def _solve(
        self, x: np.ndarray, w_tilde: np.ndarray, q: np.ndarray, r: np.ndarray
    ) -> StepResult:
        H, F1, CPsi_T_Q = self._assemble(q, r)
        f = self._gradient(x, w_tilde, r, F1, CPsi_T_Q)
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(f))):
            return StepResult(self.u_prev.copy(), "diverged", q=q, r=r, message="non-finite H or f")
        rhs = np.column_stack([f, F1])
        nu = self.plant.nu
        try:
            factor = scipy.linalg.cho_factor(H, check_finite=False)
            solution, status = scipy.linalg.cho_solve(factor, rhs, check_finite=False), "ok"
        except np.linalg.LinAlgError:
            # H is positive definite in exact arithmetic (r > 0), but weights spanning
            # more than ~1e16 make Cholesky fail; the least-squares solve still gives
            # the minimiser to the accuracy the data allow. The step is flagged.
            solution, status = scipy.linalg.lstsq(H, rhs, check_finite=False)[0], "ill-conditioned"
        return StepResult(-solution[:nu, 0], status, K_N=solution[:nu, 1:], q=q, r=r)


class ConstantWeightMPC(_QuadraticLaw):
    """The paper's cost with constant diagonal Q, R: the unconstrained MPC of eq. 14."""

    name = "unconstrained"

    def __init__(self, plant: Plant, N: int, q: object, r: object, preview: bool = False) -> None:
        super().__init__(plant, N, preview)
        self.q = as_vector(q, "controller.q", plant.nr)
        self.r = as_vector(r, "controller.r", plant.nu)
        if np.any(self.q < 0) or np.any(self.r <= 0):
            raise InputError(
                "controller.q, controller.r: expected q >= 0 and r > 0 (H positive definite)"
            )
        # Constant weights: H, F1 and the factorisation do not change, so build them once.
        H, self._F1, self._CPsi_T_Q = self._assemble(self.q, self.r)
        self._factor = scipy.linalg.cho_factor(H)
        self._K_N = scipy.linalg.cho_solve(self._factor, self._F1)[: plant.nu]

    def step(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> StepResult:
        f = self._gradient(x, w_tilde, self.r, self._F1, self._CPsi_T_Q)
        u = -scipy.linalg.cho_solve(self._factor, f, check_finite=False)[: self.plant.nu]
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


class RelaxedMPC(_QuadraticLaw):
    """The paper's law: Q, R recomputed every step from inverse-distance terms.

    History before k = 0 is taken as at rest: y(-1) = y(0), u(-1) = u(-2) = u(-3) = u0.
    """

    name = "relaxed"

    def __init__(self, plant: Plant, N: int, alpha: float, reading: Reading) -> None:
        super().__init__(plant, N, reading.preview)
        if not (np.isfinite(alpha) and alpha > 0):
            raise InputError(f"controller.alpha: expected a positive number, got {alpha!r}")
        self.alpha = float(alpha)
        self.reading = reading
        self.weights = BufferedFunction(weights_function(plant.nr, plant.nu, reading))
        self.u_history = [self.u_prev] * 3
        self.y_prev: np.ndarray | None = None

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        super().reset(x0, u0)
        self.u_history = [self.u_prev.copy()] * 3
        self.y_prev = None

    def step(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> StepResult:
        y = self.plant.C @ x
        y_prev = y if self.y_prev is None else self.y_prev
        u1, u2, u3 = self.u_history
        q, r = self.weights(
            y,
            y_prev,
            u1,
            u2,
            u3,
            w_tilde[0],
            bounds.ymin,
            bounds.ymax,
            bounds.umin,
            bounds.umax,
            self.alpha,
        )
        q, r = q.copy(), r.copy()
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(r))):
            return StepResult(
                self.u_prev.copy(), "diverged", q=q, r=r, message="non-finite weights"
            )
        result = self._solve(x, w_tilde, q, r)
        if result.status != "diverged":
            if self.reading.saturate_input:
                result.u = np.clip(result.u, bounds.umin, bounds.umax)
            self.u_prev = result.u
            self.u_history = [result.u, u1, u2]
            self.y_prev = y
        return result

    def parameters(self) -> dict[str, object]:
        return {
            "type": self.name,
            "N": self.N,
            "alpha": self.alpha,
            "reading": self.reading.as_dict(),
        }
