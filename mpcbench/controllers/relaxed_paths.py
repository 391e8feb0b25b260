"""The relaxed law's numeric paths, behind one interface.

Every path is a whole step of the law, from the measured state, reference and bounds
to the applied input: the weights of eqs. 18-21, the minimiser of eq. 14, the optional
saturation and the law's history (y(k-1), u(k-1..k-3)). RelaxedMPC only calls it:

    reset(x0, u0, alpha)        history at rest before k = 0
    compute(x, w_tilde, bounds) -> u        the timed window
    answer() -> PathAnswer      that step's u, K_N (None: not computed), q, r, status
    set_last_input(u)           the fallback input replaces u(k-1) in the history

    name        solver column           how
    dense       closed-form             weights by CasADi, one LAPACK posv (fastpaths/dense)
    riccati     closed-form-riccati     weights by CasADi, Riccati recursion, O(N);
                                        a step it cannot factor goes to the dense solve
    compiled    closed-form-compiled    weights and recursion as generated C
                                        (fastpaths/compiled); without a C compiler the
                                        dense path, with one message

In exact arithmetic (Reading.arithmetic, the default) every path computes the weights'
logarithms, runs its own method on the weights over the largest where they span at most
FAST_SPREAD, and gives a stiffer step to the stiff solver (fastpaths/stiff.py), inside
the timed window; such a step is 'ill-conditioned'. In double arithmetic each path
executes the text in IEEE double, overflow included.

Adding a path is one factory here (with its class where it needs one), one line in
PATHS and one in SOLVER_NAMES (its name in the solver column).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import casadi as ca
import numpy as np

from mpcbench.errors import CompilerUnavailable
from mpcbench.fastpaths.compiled import CompiledPath
from mpcbench.fastpaths.dense import DensePath
from mpcbench.fastpaths.riccati import RiccatiPath
from mpcbench.fastpaths.stiff import FAST_SPREAD, StiffSolver
from mpcbench.formulations.relaxed import Reading, log_weights_function, weights_function
from mpcbench.model import Plant
from mpcbench.scenario import Bounds

LOG = logging.getLogger("mpcbench")


@dataclass(frozen=True)
class PathAnswer:
    """One step's results, copied out of the path's buffers: the weights also as natural
    logarithms (exact arithmetic computes only those; q, r are then their exponentials,
    inf beyond the double range)."""

    u: np.ndarray
    K_N: np.ndarray | None
    q: np.ndarray
    r: np.ndarray
    status: str
    log_q: np.ndarray
    log_r: np.ndarray


def path_answer(
    u: np.ndarray, K_N: np.ndarray | None, weights: np.ndarray, nr: int, status: str, log: bool
) -> PathAnswer:
    """A PathAnswer from the packed weights [q | r], given as logarithms when `log`."""
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        if log:
            plain, logs = np.exp(weights), weights.copy()
        else:
            plain, logs = weights.copy(), np.log(weights)
    return PathAnswer(
        u.copy(),
        None if K_N is None else K_N.copy(),
        plain[:nr],
        plain[nr:],
        status,
        logs[:nr],
        logs[nr:],
    )


SOLVER_NAMES = {
    "dense": "closed-form",
    "riccati": "closed-form-riccati",
    "compiled": "closed-form-compiled",
}
"""Path name -> its name in the solver column: each path's `solver` is read from here."""


class RelaxedPath(Protocol):
    name: str
    solver: str
    solve_ns: int
    """Time of the minimiser alone (compiled: of the whole call), for diagnostics."""

    def reset(self, x0: np.ndarray, u0: np.ndarray, alpha: float) -> None: ...

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray: ...

    def answer(self) -> PathAnswer: ...

    def set_last_input(self, u: np.ndarray) -> None: ...


class PackedWeights:
    """The weights Function (eqs. 18-21) over one packed input vector

        [y | y_prev | u(k-1) | u(k-2) | u(k-3) | w(k+1) | ymin | ymax | umin | umax | alpha]

    called through a bound buffer: a step writes y and its data with two copies, and the
    law's history (y_prev and the three inputs) stays where the Function reads it. In
    exact arithmetic the Function gives the weights' logarithms (`log` True; q and r
    then hold log q and log r)."""

    def __init__(self, nr: int, nu: int, reading: Reading) -> None:
        self.log = reading.arithmetic == "exact"
        function = (log_weights_function if self.log else weights_function)(nr, nu, reading)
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
        self._nu, self.nr = nu, nr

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


Minimiser = Callable[
    [np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    tuple[np.ndarray, np.ndarray | None, str],
]
"""(q, r, x, u_prev, w_tilde) -> (u, K_N or None, status)."""


def defined(log_weights: list[float], top: float) -> bool:
    """Whether the law is defined at log-weights whose largest is `top`: none NaN (a sum,
    since max and min of a list skip a NaN that is not first), none +inf, not all -inf."""
    return not math.isnan(sum(log_weights)) and -math.inf < top < math.inf


class ExactMinimiser:
    """The minimiser of eq. 14 from log-weights (exact arithmetic, docs/method.md).

    Where the weights span at most FAST_SPREAD the path's own fast method answers, on the
    weights divided by the largest (same minimiser, no overflow); beyond it the stiff
    solver does (fastpaths/stiff.py) and the step is flagged 'ill-conditioned'. A log
    weight of +inf or NaN (the law undefined there) gives a NaN input, which the
    benchmark's checks after the clock see. `packed` is the [log q | log r] buffer that
    the call's log_q and log_r view: its spread is read in one pass (a few small numpy
    reductions cost more than the solve's data update)."""

    def __init__(self, fast: Minimiser, stiff: StiffSolver, packed: np.ndarray, nr: int) -> None:
        self._fast, self._stiff, self._packed = fast, stiff, packed
        self._scaled = np.empty_like(packed)
        self._q, self._r = self._scaled[:nr], self._scaled[nr:]
        self._nan = np.full(len(packed) - nr, np.nan)

    def __call__(
        self,
        log_q: np.ndarray,
        log_r: np.ndarray,
        x: np.ndarray,
        u_prev: np.ndarray,
        w_tilde: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray | None, str]:
        values = self._packed.tolist()
        top, low = max(values), min(values)
        if not defined(values, top):
            return self._nan.copy(), None, "ok"
        if top - low <= FAST_SPREAD:
            scaled = self._scaled
            np.subtract(self._packed, top, out=scaled)
            np.exp(scaled, out=scaled)
            return self._fast(self._q, self._r, x, u_prev, w_tilde)
        u = self._stiff.plan(log_q, log_r, x, u_prev, w_tilde)[: len(self._nan)]
        return u, None, "ill-conditioned"


class WeightsThenMinimiser:
    """The numpy paths: the weights Function, then a minimiser of eq. 14."""

    def __init__(
        self, name: str, solver: str, plant: Plant, N: int, reading: Reading, minimise: Minimiser
    ) -> None:
        self.name, self.solver = name, solver
        self.weights = PackedWeights(plant.nr, plant.nu, reading)
        if self.weights.log:
            stiff = StiffSolver(plant, N)
            minimise = ExactMinimiser(minimise, stiff, self.weights.out, plant.nr)
        self._C = np.ascontiguousarray(plant.C, dtype=float)
        self._saturate = reading.saturate_input
        self._minimise = minimise
        self.solve_ns = 0
        self._answer: tuple[np.ndarray, np.ndarray | None, str] | None = None

    def reset(self, x0: np.ndarray, u0: np.ndarray, alpha: float) -> None:
        self.weights.reset(self._C @ np.asarray(x0, dtype=float), np.array(u0, float), alpha)
        self._answer, self.solve_ns = None, 0

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        weights = self.weights
        np.matmul(self._C, x, out=weights.y)
        np.concatenate(
            (w_tilde[0], bounds.ymin, bounds.ymax, bounds.umin, bounds.umax), out=weights.step
        )
        weights.trigger()
        start = time.perf_counter_ns()
        u, K_N, status = self._minimise(weights.q, weights.r, x, weights.u1, w_tilde)
        self.solve_ns = time.perf_counter_ns() - start
        if self._saturate:
            u = np.minimum(np.maximum(u, bounds.umin), bounds.umax)
        weights.shift(u)
        self._answer = (u, K_N, status)
        return u

    def answer(self) -> PathAnswer:
        assert self._answer is not None, "compute() first"
        u, K_N, status = self._answer
        weights = self.weights
        return path_answer(u, K_N, weights.out, weights.nr, status, weights.log)

    def set_last_input(self, u: np.ndarray) -> None:
        self.weights.u1[:] = u


class Compiled:
    """The generated-C step (weights, Riccati recursion, saturation, history).

    Its explicit Cholesky of the stage matrix has no fallback in C. In exact arithmetic a
    step whose log-weights span more than FAST_SPREAD, or whose input came back
    non-finite, is solved again by the stiff solver (fastpaths/stiff.py) and flagged
    'ill-conditioned'. In double arithmetic, when the
    input comes back non-finite while the weights are finite (a factor of a matrix that
    is positive definite in exact arithmetic failed in floating point), the step is solved
    by the dense path (its least-squares fallback included), flagged as the dense path
    flags it. Either way the C history is corrected, inside the timed window, as the
    numpy paths' own fallbacks run there.
    """

    name, solver = "compiled", SOLVER_NAMES["compiled"]

    def __init__(
        self, path: CompiledPath, dense: DensePath, reading: Reading, stiff: StiffSolver | None
    ) -> None:
        self._path, self._dense, self._stiff = path, dense, stiff
        self._saturate = reading.saturate_input
        self._log = reading.arithmetic == "exact"
        self._fallback: tuple[np.ndarray, str] | None = None
        self.solve_ns = 0

    def reset(self, x0: np.ndarray, u0: np.ndarray, alpha: float) -> None:
        self._path.reset(x0, u0, alpha)
        self._fallback, self.solve_ns = None, 0

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        path = self._path
        start = time.perf_counter_ns()
        u = path.compute_stacked(x, w_tilde, bounds.stacked)
        self._fallback = None
        again = self._solve_again(x, w_tilde)
        if again is not None:
            u = again[0]
            if self._saturate:
                u = np.minimum(np.maximum(u, bounds.umin), bounds.umax)
            path.set_last_input(u)
            self._fallback = (u, again[1])
        self.solve_ns = time.perf_counter_ns() - start
        return u

    def _solve_again(self, x: np.ndarray, w_tilde: np.ndarray) -> tuple[np.ndarray, str] | None:
        """The step's input by another solver where the C answer is not trusted, or None."""
        path = self._path
        finite_u = math.isfinite(path.u.dot(path.u))
        if not self._log:  # double: a non-finite input with finite weights, by the dense path
            if finite_u or not np.isfinite(path.weights).all():
                return None
            return self._dense.solve(path.q, path.r, x, path.u_km2, w_tilde)
        values = path.weights.tolist()  # nr + nu numbers: cheaper than numpy reductions
        top = max(values)
        if not defined(values, top):  # the NaN input stands
            return None
        if top - min(values) <= FAST_SPREAD and finite_u:
            return None
        u = self._stiff.plan(path.q, path.r, x, path.u_km2, w_tilde)[: path.plant.nu]
        return u, "ill-conditioned"  # u_km2: u(k-1), the history already shifted

    def answer(self) -> PathAnswer:
        p = self._path
        nr = p.plant.nr
        if self._fallback is not None:  # K_N by the benchmark after the clock
            u, status = self._fallback
            return path_answer(u, None, p.weights, nr, status, self._log)
        return path_answer(p.u, p.K_N, p.weights, nr, "ok", self._log)

    def set_last_input(self, u: np.ndarray) -> None:
        self._path.set_last_input(u)


def _stiff(plant: Plant, N: int, reading: Reading) -> StiffSolver | None:
    return StiffSolver(plant, N) if reading.arithmetic == "exact" else None


def dense_path(plant: Plant, N: int, reading: Reading, dense: DensePath) -> RelaxedPath:
    def minimise(q, r, x, u_prev, w):  # type: ignore[no-untyped-def]
        u, status = dense.solve(q, r, x, u_prev, w)
        return u, None, status

    return WeightsThenMinimiser("dense", SOLVER_NAMES["dense"], plant, N, reading, minimise)


def riccati_path(plant: Plant, N: int, reading: Reading, dense: DensePath) -> RelaxedPath:
    riccati = RiccatiPath(plant, N)

    def minimise(q, r, x, u_prev, w):  # type: ignore[no-untyped-def]
        try:
            u, K_N = riccati.solve(q, r, x, u_prev, w)
            return u, K_N, "ok"
        except np.linalg.LinAlgError:  # the dense solve answers and flags the step
            u, status = dense.solve(q, r, x, u_prev, w)
            return u, None, status

    return WeightsThenMinimiser("riccati", SOLVER_NAMES["riccati"], plant, N, reading, minimise)


def compiled_path(plant: Plant, N: int, reading: Reading, dense: DensePath) -> RelaxedPath:
    try:
        path = CompiledPath(plant, N, reading)
        return Compiled(path, dense, reading, _stiff(plant, N, reading))
    except CompilerUnavailable as exc:
        LOG.warning("relaxed law: compiled path unavailable (%s); using the dense path", exc)
        return dense_path(plant, N, reading, dense)


PATHS: dict[str, Callable[[Plant, int, Reading, DensePath], RelaxedPath]] = {
    "dense": dense_path,
    "riccati": riccati_path,
    "compiled": compiled_path,
}
