"""Constrained MPC: a QP formulation (CasADi) solved each step by one backend.

The timed window (`compute`) is the QP data update, the backend's solve and the input
extraction. After the clock, `answer` hands the benchmark's judge (mpcbench.judge) the
step's QP data and the solver's answer, which the judge checks against the data, not
only by the solver's flag; a rejected answer gets the judge's fallback, which it passes
back through `use_input` so the history holds the input applied.

`CompiledConstrainedMPC` is the same law on a backend of the compiled tier (a
`WholeStep`, such as daqp-compiled): the timed window is one native call
(the data map, the solve, the input and the history), and `answer` reads the step's data
and the solver's answer from the backend's buffers after the clock.
"""

from __future__ import annotations

import time
from typing import cast

import numpy as np

from mpcbench.activity import QPActivity
from mpcbench.formulations.qp import PARAMETERS, QPFormulation
from mpcbench.law import Answer, QPAnswer
from mpcbench.model import Plant
from mpcbench.qp import QPStep, Solution
from mpcbench.scenario import Bounds
from mpcbench.solvers.base import Backend, WholeStep

_concatenate = np.concatenate  # one global lookup in compute(), not two


class ConstrainedMPC:
    def __init__(
        self,
        plant: Plant,
        formulation: QPFormulation,
        backend: Backend,
        preview: bool = False,
    ) -> None:
        self.plant = plant
        self.formulation = formulation
        self.backend = backend
        self.name = formulation.name
        self.solver = backend.name
        self.N = int(formulation.settings["N"])  # type: ignore[call-overload]
        self.preview = preview
        self._step_data = formulation.step_data()
        self._activity_check = QPActivity(plant, formulation)
        self.setup_s = float("nan")
        self._x_prev = np.zeros(plant.n)
        self._u_prev = np.zeros(plant.nu)
        self._u_before = self._u_prev
        self._pending: tuple[QPStep, Solution | None] | None = None

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        """History at rest before k = 0 (x(-1) = x0); the backend is set up here, untimed
        by the loop, with the first step's data when given."""
        self._x_prev = np.array(x0, dtype=float)
        self._u_prev = np.array(u0, dtype=float)
        if w_tilde is None:
            w_tilde = np.zeros((self.N, self.plant.nr))
        if bounds is None:
            inf_y, inf_u = np.full(self.plant.nr, np.inf), np.full(self.plant.nu, np.inf)
            bounds = Bounds(-inf_y, inf_y, -inf_u, inf_u)
        first = self._data(self._x_prev, w_tilde, bounds, exact=True)
        start = time.perf_counter()
        self.backend.setup(self.formulation.shape, first)
        self.setup_s = time.perf_counter() - start

    def _data(
        self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds, exact: bool = False
    ) -> QPStep:
        """The step's QP data; `exact` (setup, where bounds may be infinite) evaluates the
        CasADi Function itself instead of the affine map."""
        call = self._step_data.exact if exact else self._step_data
        return call(
            x,
            self._x_prev,
            self._u_prev,
            w_tilde.reshape(-1),
            bounds.ymin,
            bounds.ymax,
            bounds.umin,
            bounds.umax,
        )

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        """QP data, solve, first planned move: the timed window."""
        data = self._data(x, w_tilde, bounds)
        solution = self.backend.solve(data)
        u = self.formulation.planned_input(solution.x, 0, self._u_prev)
        self._pending = (data, solution)
        self._u_before = self._u_prev
        self._x_prev = x.copy()
        self._u_prev = u
        return u

    def answer(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> Answer:
        """The step's QP and the backend's answer, for the judge (after the clock)."""
        assert self._pending is not None, "compute() first"
        data, solution = self._pending
        self._pending = None
        form, nu = self.formulation, self.plant.nu
        z = solution.x
        qp = QPAnswer(
            shape=form.shape,
            data=data,
            solution=solution,
            rows=self._activity_check.rows,
            moves=np.array([z[start : start + nu] for start in form.input_offsets]),
            unconstrained_plan=self._activity_check.unconstrained_plan(data, self._u_before),
            incremental=form.incremental,
        )
        diagnostics = {"update_us": solution.update_s * 1e6, "solve_us": solution.solve_s * 1e6}
        return Answer(self._u_prev, closed_loop=form.closed_loop, qp=qp, diagnostics=diagnostics)

    def use_input(self, u: np.ndarray) -> None:
        """The judge applied u (a fallback): it is u(k-1) of the next step's data."""
        self._u_prev = u

    def parameters(self) -> dict[str, object]:
        return {
            "type": self.formulation.name,
            **self.formulation.settings,
            "preview": self.preview,
            "solver": self.backend.settings(),
            "setup_s": self.setup_s,
        }


class CompiledConstrainedMPC(ConstrainedMPC):
    """ConstrainedMPC whose whole step runs in the backend's native code."""

    tier = "compiled"

    @property
    def _native(self) -> WholeStep:
        return cast(WholeStep, self.backend)

    def reset(
        self,
        x0: np.ndarray,
        u0: np.ndarray,
        w_tilde: np.ndarray | None = None,
        bounds: Bounds | None = None,
    ) -> None:
        super().reset(x0, u0, w_tilde, bounds)
        form, native = self.formulation, self._native
        sizes = {name: int(form.step_function.nnz_in(name)) for name in PARAMETERS}
        native.bind(form.affine.M, sizes, form.input_offsets[0], form.incremental)
        native.x_prev[:] = self._x_prev
        native.u_prev[:] = self._u_prev
        self._head, self._u = native.head, native.u.view()
        self._u.flags.writeable = False
        self._native_step, self._handle = native.native_step, native.handle

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        """The step's data into the native buffer (x, w~ and the bounds as one vector,
        Bounds.stacked), one native call (data map, solve, first planned move,
        history): the timed window. The input is the backend's
        buffer, read-only until the next step, as the relaxed law's compiled path gives
        it."""
        _concatenate((x, w_tilde.reshape(-1), bounds.stacked), out=self._head)
        self._native_step(self._handle)
        return self._u

    def answer(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> Answer:
        """The step's data and the solver's answer from the backend's buffers, after the
        clock; the input is the one the native step applied."""
        self._pending = self._native.last()
        self._u_before = self._u_prev
        self._u_prev = self._native.u.copy()
        return super().answer(x, w_tilde, bounds)

    def use_input(self, u: np.ndarray) -> None:
        """The judge applied u: the native history's u(k-1) too."""
        super().use_input(u)
        self._native.u_prev[:] = u
