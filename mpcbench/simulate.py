"""The closed loop: plant, scenario, a law and its judge. Only the law's compute is timed."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable

import numpy as np
from threadpoolctl import threadpool_limits

from mpcbench.judge import Judged, StepResult
from mpcbench.law import Law
from mpcbench.model import Plant
from mpcbench.records import Trajectory
from mpcbench.scenario import Bounds, Scenario
from mpcbench.signals import raise_if_interrupted
from mpcbench.tolerance import violated

DIVERGENCE_FACTOR = 1e3
"""A run is 'diverged' once |y| exceeds this factor times the scenario's scale
(the largest of 1, |w| and the output bounds), or anything goes non-finite."""


def spectral_radius(A: np.ndarray, B: np.ndarray, K_N: np.ndarray) -> float:
    """S_N = max |eig(A - B K_N)| (eq. 23)."""
    return float(np.max(np.abs(np.linalg.eigvals(A - B @ K_N))))


def simulate(
    plant: Plant,
    scenario: Scenario,
    controller: Judged | Law,
    simulated_plant: Plant | None = None,
    warmup_steps: int = 0,
    noise_std: float | np.ndarray = 0.0,
    noise_seed: int = 0,
    on_step: Callable[[int], None] | None = None,
) -> Trajectory:
    """Run `scenario` in closed loop.

    `simulated_plant` (default: `plant`) is the system the loop integrates, so a
    mismatch study can give the controller the nominal model only. `controller` is a
    law with its judge (mpcbench.judge.Judged), or a bare law, judged then under the
    default policy. Only the law's `compute` is timed (step_ns); the judge's checks and
    fallback, S_N and logging are timed apart (verify_ns). S_N uses the
    controller's model. Garbage collection is off and BLAS is pinned to one thread
    during the loop. With `warmup_steps`, the controller first runs that many steps of
    the scenario (at most all of them) untimed (first-call costs, caches, JIT) and is
    then reset, so every step of the recorded run is counted. With `noise_std` (a number
    or one per state), the controller sees the state plus seeded Gaussian noise of that
    standard deviation (state units); the plant, the log and the metrics use the true
    state. `on_step(k)` (a progress bar) is called after each step's bookkeeping, inside
    verify_ns.

    A run that stops early (the plant left its scale, or a law failure under the
    'stop' policy) logs the state at the stopping step as a last row without an input.
    """
    true_plant = simulated_plant or plant
    controller = controller if isinstance(controller, Judged) else Judged(controller, plant)
    compute = controller.law.compute
    warmup_steps = min(warmup_steps, scenario.steps)  # recorded as run: no more steps exist
    if warmup_steps:
        _warm_up(true_plant, scenario, controller, warmup_steps)
    K = scenario.steps
    n, nu, nr = plant.n, plant.nu, plant.nr
    x_log = np.zeros((K, n))
    u_log = np.full((K, nu), np.nan)
    q_log = np.full((K, nr), np.nan)
    r_log = np.full((K, nu), np.nan)
    log_q_log = np.full((K, nr), np.nan)
    log_r_log = np.full((K, nu), np.nan)
    sn = np.full(K, np.nan)
    step_ns = np.zeros(K, dtype=np.int64)
    verify_ns = np.zeros(K, dtype=np.int64)
    status: list[str] = []
    has_weights = has_logs = False
    scale = _scale(scenario, K)
    stop_step, stop_status, message = None, "", ""

    diagnostics: dict[str, np.ndarray] = {}
    _reset(controller, scenario)
    x = scenario.x0.copy()
    noise = np.random.default_rng(noise_seed).standard_normal((K, n)) * noise_std
    gc_was_enabled = gc.isenabled()
    clock = time.perf_counter_ns
    loop_start = clock()
    # A law that overflows is reported by its status, not by numpy warnings.
    with threadpool_limits(limits=1), np.errstate(over="ignore", invalid="ignore"):
        gc.disable()
        try:
            for k in range(K):
                x_log[k] = x
                y = true_plant.C @ x
                if not np.all(np.isfinite(x)) or np.max(np.abs(y)) > DIVERGENCE_FACTOR * scale:
                    stop_step, stop_status = k, "diverged"
                    message = f"output left {DIVERGENCE_FACTOR:g} x the scenario scale at step {k}"
                    status.append("diverged")
                    break
                bounds = _bounds(scenario, k)
                w_tilde = scenario.preview(k, controller.N, controller.preview)
                x_measured = x + noise[k]
                start = clock()
                u = compute(x_measured, w_tilde, bounds)
                checked = clock()
                step_ns[k] = checked - start
                result = controller.finish(x_measured, w_tilde, bounds, u)
                status.append(result.status)
                if result.q is not None:
                    has_weights = True
                    q_log[k], r_log[k] = result.q, result.r
                if result.log_q is not None:
                    has_logs = True
                    log_q_log[k], log_r_log[k] = result.log_q, result.log_r
                if result.stop or not np.all(np.isfinite(result.u)):
                    stop_step, stop_status = k, "law-failed"
                    message = f"step {k}: {result.message or 'non-finite input'}"
                    verify_ns[k] = clock() - checked
                    break
                u_log[k] = result.u
                sn[k] = _stability_indicator(plant, result)
                for key, value in result.diagnostics.items():
                    diagnostics.setdefault(key, np.full(K, np.nan))[k] = value
                if result.status != "ok" and result.message and not message:
                    message = f"first {result.status} step {k}: {result.message}"
                x = true_plant.A @ x + true_plant.B @ result.u
                if on_step is not None:
                    on_step(k)
                verify_ns[k] = clock() - checked
                raise_if_interrupted()  # Ctrl-C held during the step (mpcbench.signals)
        finally:
            if gc_was_enabled:
                gc.enable()
    total_s = (clock() - loop_start) * 1e-9
    rows = slice(0, len(status))
    traj = Trajectory(
        plant=plant,
        scenario=scenario,
        controller_name=controller.name,
        solver=controller.solver,
        t=np.arange(len(status)) * plant.Ts,
        x=x_log[rows],
        y=x_log[rows] @ true_plant.C.T,
        w=scenario.reference[rows],
        u=u_log[rows],
        ymin=scenario.ymin[rows],
        ymax=scenario.ymax[rows],
        umin=scenario.umin[rows],
        umax=scenario.umax[rows],
        sn=sn[rows],
        step_ns=step_ns[rows],
        verify_ns=verify_ns[rows],
        status=status,
        q=q_log[rows] if has_weights else None,
        r=r_log[rows] if has_weights else None,
        log_q=log_q_log[rows] if has_logs else None,
        log_r=log_r_log[rows] if has_logs else None,
        total_s=total_s,
        warmup_steps=warmup_steps,
        stop_step=stop_step,
        message=message,
        extras={key: values[rows] for key, values in diagnostics.items()},
    )
    traj.run_status = run_status(traj, stop_status)
    return traj


SOLVER_FAILED_STEPS = ("failed", "inaccurate")
"""Per-step statuses of a QP answer that failed its checks (docs/statuses.md): the
documented fallback was applied, or the unchecked answer by choice."""


def run_status(traj: Trajectory, stop_status: str = "") -> str:
    """The run-status vocabulary (docs/statuses.md), from what happened:

    'diverged' the plant left its scale; 'law-failed' the law produced non-finite
    weights or inputs at some step (whatever its policy then did); 'solver-failed' some
    step's QP answer failed its checks (the fallback, or the unchecked answer, was
    applied); 'violated' every step done and some bound broken beyond the tolerance
    (mpcbench.tolerance); 'ok' otherwise: every step the law's own checked answer, no
    bound broken.
    """
    if stop_status:
        return stop_status
    if "law-failed" in traj.status:
        return "law-failed"
    if any(s in SOLVER_FAILED_STEPS for s in traj.status):
        return "solver-failed"
    y_broken = violated(traj.y, traj.ymin, traj.ymax).any()
    u_broken = violated(np.nan_to_num(traj.u, nan=0.0), traj.umin, traj.umax).any()
    return "violated" if (y_broken or u_broken) else "ok"


class EmptyController:
    """A controller that computes nothing: timing it the way the loop times a law gives
    the harness's floor (the cost of the call and the clock themselves)."""

    def __init__(self, nu: int) -> None:
        self._u = np.zeros(nu)

    def compute(self, x: np.ndarray, w_tilde: np.ndarray, bounds: Bounds) -> np.ndarray:
        return self._u


def timing_floor_ns(plant: Plant, scenario: Scenario, calls: int = 2000) -> dict[str, float]:
    """Median and p95 (ns) of an empty controller call, timed as `simulate` times
    `compute` (same clock, GC off, BLAS pinned, the same argument objects)."""
    compute = EmptyController(plant.nu).compute
    x = scenario.x0.copy()
    bounds = _bounds(scenario, 0)
    w_tilde = scenario.preview(0, 1, False)
    ns = np.zeros(calls, dtype=np.int64)
    clock = time.perf_counter_ns
    gc_was_enabled = gc.isenabled()
    with threadpool_limits(limits=1):
        gc.disable()
        try:
            for i in range(calls):
                start = clock()
                compute(x, w_tilde, bounds)
                ns[i] = clock() - start
        finally:
            if gc_was_enabled:
                gc.enable()
    return {"median_ns": float(np.median(ns)), "p95_ns": float(np.percentile(ns, 95))}


def _warm_up(plant: Plant, scenario: Scenario, controller: Judged, steps: int) -> None:
    """Untimed closed-loop steps; the recorded run resets the controller afterwards."""
    _reset(controller, scenario)
    x = scenario.x0.copy()
    with threadpool_limits(limits=1):
        for k in range(steps):
            result = controller.step(
                x, scenario.preview(k, controller.N, controller.preview), _bounds(scenario, k)
            )
            if result.stop or not np.all(np.isfinite(result.u)):
                return
            x = plant.A @ x + plant.B @ result.u


def _reset(controller: Judged, scenario: Scenario) -> None:
    """Reset with the scenario's start and the first step's data (for solver setup)."""
    controller.reset(
        scenario.x0,
        scenario.u0,
        scenario.preview(0, controller.N, controller.preview),
        _bounds(scenario, 0),
    )


def _bounds(scenario: Scenario, k: int) -> Bounds:
    return scenario.bounds_at(k)


def _stability_indicator(plant: Plant, result: StepResult) -> float:
    """S_N of eq. 23: from the law's closed-loop matrix when it gives one, else A - B K_N."""
    if result.closed_loop is not None:
        if not np.all(np.isfinite(result.closed_loop)):
            return np.nan
        return float(np.max(np.abs(np.linalg.eigvals(result.closed_loop))))
    if result.K_N is None:
        return np.nan
    return spectral_radius(plant.A, plant.B, result.K_N)


def _scale(scenario: Scenario, K: int) -> float:
    """Largest of 1, |w| and |output bounds| over the run (bounds are finite by validation)."""
    magnitudes = [np.abs(a[:K]).max() for a in (scenario.reference, scenario.ymin, scenario.ymax)]
    return float(max(1.0, *magnitudes))
