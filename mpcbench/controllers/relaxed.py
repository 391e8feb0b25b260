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
through a bound buffer (no per-call argument conversion). The reading's `arithmetic`
says how the law is computed: 'exact' (default) keeps the weights as logarithms and
solves stiff steps by the stiff solver (fastpaths/stiff.py) on every path, so the answer
is the law's to double accuracy; 'double' runs the text in IEEE double (docs/method.md).

The timed window (`compute`) is the weights, the solve, the optional saturation and the
law's history update. After the clock, `answer` gives the benchmark's judge
(mpcbench.judge) the weights (with their logarithms), the input, K_N and the step's whole
unsaturated plan u~, computed in the reading's arithmetic; the judge checks them and
applies its law-failure policy, passing a fallback input back through `use_input`.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import scipy.linalg

from mpcbench.controllers.relaxed_paths import PATHS, PathAnswer
from mpcbench.errors import CompilerUnavailable, InputError
from mpcbench.fastpaths.dense import DensePath
from mpcbench.fastpaths.gain import GainStep
from mpcbench.fastpaths.stiff import FAST_SPREAD, StiffSolver, scaled_weights, spread
from mpcbench.formulations.relaxed import Reading
from mpcbench.law import Answer
from mpcbench.model import Plant, diagonal_weights
from mpcbench.scenario import Bounds

LOG = logging.getLogger("mpcbench")
_concatenate = np.concatenate  # one global lookup in compute(), not two
CONSTANT_WEIGHT_PATHS = ("dense", "compiled")
"""The constant-weight law's numeric paths: the gain product in numpy (interpreted) or
in C (compiled, fastpaths/gain.py)."""


class ConstantWeightMPC:
    """The paper's cost with constant diagonal Q, R: the unconstrained MPC of eq. 14.

    Constant weights make the law a fixed linear feedback u(k) = -(K_x x + K_w w~ + K_u
    u(k-1)), the first move of -H^-1 (F1 x + F2 w~ + F3 u(k-1)): the gain is computed once
    at setup (H's Cholesky factor applied to F1 and to the columns of F2 and F3) and the
    timed window is one product with the stacked [x; w~; u(k-1)]. The whole plan, for
    the judge, is solved after the clock from the same factor.

    `path = "compiled"` runs the same product as one native call (fastpaths/gain.py, the
    compiled tier); without a C compiler it falls back to numpy with one message."""

    name = "unconstrained"
    solver = "closed-form"
    tier = "interpreted"

    def __init__(
        self,
        plant: Plant,
        N: int,
        q: object,
        r: object,
        preview: bool = False,
        path: str = "dense",
    ) -> None:
        if path not in CONSTANT_WEIGHT_PATHS:
            raise InputError(f"path: expected one of {list(CONSTANT_WEIGHT_PATHS)}, got {path!r}")
        self.plant, self.N, self.preview = plant, N, preview
        self.q, self.r = diagonal_weights(plant, q, r)
        self._dense = DensePath(plant, N)
        H, F1 = self._dense.hessian(self.q, self.r)
        self._factor = scipy.linalg.cho_factor(H)
        self._HinvF1 = scipy.linalg.cho_solve(self._factor, F1)
        self._K_N = self._HinvF1[: plant.nu].copy()
        self._gain = self._feedback_gain()
        self._data = np.zeros(self._gain.shape[1])
        self._w_slice = slice(plant.n, plant.n + N * plant.nr)
        self.u_prev = np.zeros(plant.nu)
        self._u_before = self.u_prev
        self._solve_ns = 0
        self._native = self._compiled() if path == "compiled" else None
        if self._native is not None:
            self.compute = self._compute_native  # type: ignore[method-assign]
            self.solver, self.tier = "closed-form-compiled", "compiled"
            self._head, self._u = self._native.head, self._native.u.view()
            self._u.flags.writeable = False
            self._step, self._handle = self._native.native_step, self._native.handle

    def _compiled(self) -> GainStep | None:
        try:
            return GainStep(self._gain, self.plant.nu)
        except CompilerUnavailable as exc:
            LOG.warning("unconstrained: %s; the gain product runs in numpy instead", exc)
            return None

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        self.u_prev = np.array(u0, dtype=float)
        if self._native is not None:
            self._native.u_prev[:] = self.u_prev

    def _feedback_gain(self) -> np.ndarray:
        """-[K_x | K_w | K_u]: the first move of the minimiser as one matrix of the
        stacked [x; w~ (N nr, row by row); u(k-1)]."""
        F2, F3 = self._dense.linear_term_matrices(self.q, self.r)
        K_wu = scipy.linalg.cho_solve(self._factor, np.hstack([F2, F3]))[: self.plant.nu]
        return -np.ascontiguousarray(np.hstack([self._K_N, K_wu]))

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        start = time.perf_counter_ns()
        data = self._data
        data[: self.plant.n] = x
        data[self._w_slice] = w_tilde.ravel()
        data[self._w_slice.stop :] = self.u_prev
        u = np.dot(self._gain, data)  # measured 30 % below `@` at these sizes
        self._solve_ns = time.perf_counter_ns() - start
        self._u_before, self.u_prev = self.u_prev, u
        return u

    def _compute_native(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        """The compiled path's window: x and w~ into the native buffer, one call (the
        product and u(k-1) <- u). The input is the library's buffer, read-only."""
        _concatenate((x, w_tilde.reshape(-1)), out=self._head)
        self._step(self._handle)
        return self._u

    def answer(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> Answer:
        """The weights, K_N and the whole unsaturated plan u~ of the step (after the clock)."""
        if self._native is not None:  # the history the native step used, and its input
            self._u_before, self.u_prev = self.u_prev, self._native.u.copy()
        g = self._dense.linear_term(self.q, self.r, self._u_before, w_tilde)
        plan = -(scipy.linalg.cho_solve(self._factor, g) + self._HinvF1 @ x)
        return Answer(
            self.u_prev,
            K_N=self._K_N,
            q=self.q,
            r=self.r,
            plan=plan,
            diagnostics={} if self._native is not None else {"solve_us": self._solve_ns / 1e3},
        )

    def use_input(self, u: np.ndarray) -> None:
        self.u_prev = u
        if self._native is not None:
            self._native.u_prev[:] = u

    def parameters(self) -> dict[str, object]:
        return {
            "type": self.name,
            "path": "compiled" if self._native is not None else "dense",
            "N": self.N,
            "q": self.q.tolist(),
            "r": self.r.tolist(),
            "preview": self.preview,
        }


class RelaxedMPC:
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
    ) -> None:
        if not (np.isfinite(alpha) and alpha > 0):
            raise InputError(f"controller.alpha: expected a positive number, got {alpha!r}")
        if path not in PATHS:
            raise InputError(f"controller.path: expected one of {list(PATHS)}, got {path!r}")
        self.plant, self.N, self.preview = plant, N, reading.preview
        self.alpha = float(alpha)
        self.reading = reading
        self._dense = DensePath(plant, N)  # the benchmark's checks: gain, plan
        self._stiff = StiffSolver(plant, N) if reading.arithmetic == "exact" else None
        self._path = PATHS[path](plant, N, reading, self._dense)
        self.path, self.solver = self._path.name, self._path.solver
        self.tier = "compiled" if self.path == "compiled" else "interpreted"  # no compiler: dense
        self.reset(np.zeros(plant.n), np.zeros(plant.nu))

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        self._path.reset(x0, u0, self.alpha)
        self._u_applied = np.array(u0, dtype=float)

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        """Weights (eqs. 18-21), the minimiser (eq. 14), saturation, history: timed."""
        return self._path.compute(x, w_tilde, bounds)

    def answer(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> Answer:
        """The step's weights (and logarithms), input, K_N and unsaturated plan u~, for
        the judge. K_N and the plan use the stiff solver where the weights are stiff;
        neither is computed from weights that are not finite (log w = inf)."""
        answer = self._path.answer()
        u, K_N = answer.u, answer.K_N
        u_before, self._u_applied = self._u_applied, u
        weights_finite = bool(np.all(answer.log_q < np.inf) and np.all(answer.log_r < np.inf))
        if K_N is None and weights_finite:
            K_N = self._gain(answer)
        plan = None
        if weights_finite and np.all(np.isfinite(u)) and np.all(np.isfinite(K_N)):
            plan = self._plan(answer, x, u_before, w_tilde)
        return Answer(
            u,
            answer.status,
            K_N=K_N,
            q=answer.q,
            r=answer.r,
            log_q=answer.log_q,
            log_r=answer.log_r,
            plan=plan,
            diagnostics={"solve_us": self._path.solve_ns / 1e3},
        )

    def use_input(self, u: np.ndarray) -> None:
        """The judge applied u (a fallback): it replaces u(k-1) in the law's history."""
        self._u_applied = u
        self._path.set_last_input(u)

    def _stiff_step(self, answer: PathAnswer) -> bool:
        """Whether the benchmark's own solves of this step need the stiff solver."""
        return self._stiff is not None and spread(answer.log_q, answer.log_r) > FAST_SPREAD

    def _gain(self, answer: PathAnswer) -> np.ndarray:
        """K_N of eq. 23 for the step's weights, in the reading's arithmetic."""
        if self._stiff_step(answer):
            return self._stiff.gain(answer.log_q, answer.log_r)  # type: ignore[union-attr]
        if self._stiff is not None:
            return self._dense.gain(*scaled_weights(answer.log_q, answer.log_r))
        return self._dense.gain(answer.q, answer.r)

    def _plan(
        self, answer: PathAnswer, x: np.ndarray, u_before: np.ndarray, w_tilde: np.ndarray
    ) -> np.ndarray:
        """The step's whole unsaturated plan u~, in the reading's arithmetic."""
        log_q, log_r = answer.log_q, answer.log_r
        if self._stiff_step(answer):
            return self._stiff.plan(log_q, log_r, x, u_before, w_tilde)  # type: ignore[union-attr]
        q, r = scaled_weights(log_q, log_r) if self._stiff is not None else (answer.q, answer.r)
        return self._dense.plan(q, r, x, u_before, w_tilde)

    def parameters(self) -> dict[str, object]:
        return {
            "type": self.name,
            "N": self.N,
            "alpha": self.alpha,
            "reading": self.reading.as_dict(),  # arithmetic included
            "path": self.path,
        }
