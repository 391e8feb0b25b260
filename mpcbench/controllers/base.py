"""The interface every controller offers to the closed loop."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Bounds:
    """Output and input bounds active at one instant."""

    ymin: np.ndarray
    ymax: np.ndarray
    umin: np.ndarray
    umax: np.ndarray


@dataclass
class StepResult:
    """What one controller call returns.

    `status` is 'ok'; 'ill-conditioned' when Cholesky failed on a Hessian that is
    positive definite in exact arithmetic and a least-squares solve was used; or
    'diverged' when the law produced non-finite weights (the run then stops cleanly).
    A constrained MPC step is 'inaccurate' when the solver's answer failed the residual
    checks but was applied by choice, or 'failed' when the documented fallback input
    was applied instead. `K_N` is the state-feedback gain of eq. 23 when the law has
    one; `closed_loop`, when given, is the matrix whose spectral radius is S_N (for
    laws whose state is not the plant's, such as Wang's augmented model).
    `diagnostics` are per-step numbers (iterations, residuals, solve time) to log.
    """

    u: np.ndarray
    status: str = "ok"
    K_N: np.ndarray | None = None
    q: np.ndarray | None = None
    r: np.ndarray | None = None
    message: str = ""
    closed_loop: np.ndarray | None = None
    diagnostics: dict[str, float] = field(default_factory=dict)


class Controller(Protocol):
    name: str
    solver: str
    N: int
    preview: bool

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        """Start a new run from state x0 with u0 as the input applied before k = 0.

        `w_tilde` and `bounds` of k = 0, when given, let a solver be set up (not timed)
        with the data of the first step."""

    def step(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> StepResult:
        """One control move at instant k; `w_tilde` is the (N, nr) reference over k+1..k+N."""

    def parameters(self) -> dict[str, object]:
        """Every setting that decides the control law, for the manifest."""
