"""The interface every controller offers to the closed loop."""

from __future__ import annotations

from dataclasses import dataclass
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
    `K_N` is the state-feedback gain of eq. 23 when the law has one.
    """

    u: np.ndarray
    status: str = "ok"
    K_N: np.ndarray | None = None
    q: np.ndarray | None = None
    r: np.ndarray | None = None
    message: str = ""


class Controller(Protocol):
    name: str
    solver: str
    N: int
    preview: bool

    def reset(self, x0: np.ndarray, u0: np.ndarray) -> None:
        """Start a new run from state x0 with u0 as the input applied before k = 0."""

    def step(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> StepResult:
        """One control move at instant k; `w_tilde` is the (N, nr) reference over k+1..k+N."""

    def parameters(self) -> dict[str, object]:
        """Every setting that decides the control law, for the manifest."""
