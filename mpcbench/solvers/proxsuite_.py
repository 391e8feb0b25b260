"""ProxSuite's ProxQP (dense, primal-dual proximal augmented Lagrangian) as a backend.

Choices: the dense backend with `box_constraints=True`, so the box is handled natively
instead of as n extra rows of C; H and C are set (and preconditioned) once in `init` and
each step only calls `update(g, l, u, l_box, u_box)`, which keeps the preconditioner.
ProxQP returns one dual vector z of length m + n: the m row duals, then the n box duals,
both with our sign (`H x + g + C' z_rows + z_box = 0`, positive at an upper bound).
Infinite bounds are clipped to ±sqrt(DBL_MAX), ProxQP's own stand-in for a missing bound
(`helpers::infinite_bound`, also used to clip bounds in its duality gap), so no inf
reaches its arithmetic. eps_rel is 0 so eps_abs alone decides (as in ProxQP's
benchmarks), the duality gap is checked as well (|gap| <= 1e-8), and the infeasibility
tolerances are tightened to match (see DEFAULTS).
Warm start reuses the previous primal-dual result (and ProxQP's mu/rho with it); cold
start uses no initial guess. The first solve after setup is cold either way, because
proxsuite 0.8.0 segfaults on WARM_START_WITH_PREVIOUS_RESULT when update() runs before
any solve().

Not deterministic run to run (DETERMINISTIC, SPREAD): proxsuite imports the build its
CPU allows (proxsuite_pywrap_avx512 here, else _avx2, else the generic one), and both
vectorised builds' answers depend on whether heap blocks proxsuite allocates itself are
32-byte aligned; glibc's malloc only promises 16, so that changes from one process (or
one run) to the next. Measured on a captured sequence of 747 steps replayed in one
process: with every malloc placed at a fixed offset from a 64-byte boundary it is
bit-identical every time at each offset, one answer at offsets 0 and 32, another at 16
and 48, whatever the alignment of the arrays passed in; with the heap as it comes, the
answers vary (so do whole runs, also with OMP_NUM_THREADS=1, and not with address-space
randomisation off and a fixed PYTHONHASHSEED). No setting removes it: cold starts and
check_duality_gap off vary the same way; the PrimalLDLT backend does not, but takes 18
times the iterations. The generic build is bit-identical (offsets 0 and 16, 30 replays
in 3 processes) but about 25 % slower per solve on the 747's soft problem (median 82
against 66 us), so the AVX-512 build is kept and the runs are declared non-deterministic.
"""

from __future__ import annotations

import numpy as np
import proxsuite
from proxsuite import proxqp

from mpcbench.qp import QPShape, QPStep, Solution
from mpcbench.solvers.base import Stopwatch, merge_options

INFINITY = float(np.sqrt(np.finfo(float).max))

DETERMINISTIC = False
SPREAD = (
    "heap alignment changes the last bits of its solves (mpcbench/solvers/proxsuite_.py); "
    "over 8 clean runs of each paper study, the 747's alamir and alamir-soft rows differ by up "
    "to 1.2e-11 relative in IAE/ISE and overshoot, below 1e-16 absolute in violations and "
    "residuals; statuses, steps, iteration maxima and activity counts are identical"
)

DEFAULTS: dict[str, object] = {
    "eps_abs": 1e-9,
    "eps_rel": 0.0,
    "max_iter": 1000,
    "max_iter_in": 1500,
    # ProxQP's 1e-4 gave false PRIMAL_INFEASIBLE on feasible QPs after warm starts across
    # large data changes (mu_in carried over from the last solve had fallen to ~1e-7).
    "eps_primal_inf": 1e-9,
    "eps_dual_inf": 1e-9,
    # The duality gap is checked too: on residuals alone ProxQP stopped 1.3e-5 from
    # quadprog in u on the 747's bank_overshoot scenario (an output row active). With
    # |gap| <= 1e-8 every paper-study row agrees to 2e-7 at the same step times;
    # 1e-9 agrees to 4e-8 but doubles the soft 747 yaw_window's median step time.
    "check_duality_gap": True,
    "eps_duality_gap_abs": 1e-8,
    "eps_duality_gap_rel": 0.0,
    "compute_timings": False,
}


def _clip(v: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(v, dtype=float), -INFINITY, INFINITY)


class ProxSuiteBackend:
    def __init__(self, name: str, warm_start: bool, options: dict[str, object]) -> None:
        self.name = name
        self.warm_start = warm_start
        self.options = merge_options(name, options, DEFAULTS)
        self._qp: proxqp.dense.QP | None = None
        self._m = 0

    def setup(self, shape: QPShape, first: QPStep) -> None:
        self._m = shape.m
        qp = proxqp.dense.QP(shape.n, 0, shape.m, True)
        for key, value in self.options.items():
            setattr(qp.settings, key, value)
        qp.settings.verbose = False
        # The first solve is always cold: proxsuite 0.8.0 segfaults in solve() when
        # WARM_START_WITH_PREVIOUS_RESULT is set and update() ran before any solve().
        qp.settings.initial_guess = proxqp.InitialGuess.NO_INITIAL_GUESS
        qp.init(
            H=np.asarray(shape.H, dtype=float),
            g=np.asarray(first.f, dtype=float),
            C=np.asarray(shape.A, dtype=float).reshape(shape.m, shape.n),
            l=_clip(first.lower),
            u=_clip(first.upper),
            l_box=_clip(first.lb),
            u_box=_clip(first.ub),
        )
        self._qp = qp

    def solve(self, step: QPStep) -> Solution:
        qp = self._qp
        assert qp is not None, "setup() first"
        watch = Stopwatch()
        qp.update(
            g=np.asarray(step.f, dtype=float),
            l=_clip(step.lower),
            u=_clip(step.upper),
            l_box=_clip(step.lb),
            u_box=_clip(step.ub),
        )
        update_s = watch.lap()
        qp.solve()
        solve_s = watch.lap()
        results = qp.results
        status = results.info.status
        solved = status == proxqp.QPSolverOutput.PROXQP_SOLVED
        # Warm-start only from a solved result (a previous result now exists, see setup):
        # after an infeasible step the carried-over iterate and mu made the next solve
        # take ~1e6 iterations or report a feasible QP infeasible.
        qp.settings.initial_guess = (
            proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            if self.warm_start and solved
            else proxqp.InitialGuess.NO_INITIAL_GUESS
        )
        z_all = np.array(results.z, dtype=float)
        return Solution(
            found=solved,
            x=np.array(results.x, dtype=float),
            y=z_all[: self._m],
            z=z_all[self._m :],
            status=status.name,
            iterations=int(results.info.iter),
            update_s=update_s,
            solve_s=solve_s,
            extras={
                "outer_iterations": int(results.info.iter_ext),
                "pri_res": float(results.info.pri_res),
                "dua_res": float(results.info.dua_res),
            },
        )

    def settings(self) -> dict[str, object]:
        return {
            "package": "proxsuite",
            "version": proxsuite.__version__,
            "backend": "proxqp.dense, box_constraints=True",
            "warm_start": self.warm_start,
            "initial_guess": "WARM_START_WITH_PREVIOUS_RESULT"
            if self.warm_start
            else "NO_INITIAL_GUESS",
            "infinity": INFINITY,
            "build": proxqp.__name__.removesuffix(".proxqp"),
            "deterministic": DETERMINISTIC,
            "spread": SPREAD,
            **self.options,
        }
