"""The closed loop: plant, scenario, controller. Only the controller call is timed."""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from mpcbench.controllers.base import Bounds, Controller, StepResult
from mpcbench.model import Plant
from mpcbench.scenario import Scenario

DIVERGENCE_FACTOR = 1e3
"""A run is 'diverged' once |y| exceeds this factor times the scenario's scale
(the largest of 1, |w| and the output bounds), or anything goes non-finite."""


@dataclass
class Trajectory:
    """Per-step record of one run (the trajectory contract of DESIGN.md).

    Row k holds x(k), y(k) = C x(k), the reference w(k) and bounds active at k, the
    input u(k) applied on [t_k, t_k + Ts), the weights the law used, S_N of eq. 23,
    and the controller's wall time; `extras` holds per-step diagnostics the controller
    reported (iterations, residuals, solve time). A run that diverged stops at the failing step:
    rows cover 0..diverged_step - 1 only, so no NaN reaches a metric.
    """

    plant: Plant
    scenario: Scenario
    controller_name: str
    solver: str
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    w: np.ndarray
    u: np.ndarray
    ymin: np.ndarray
    ymax: np.ndarray
    umin: np.ndarray
    umax: np.ndarray
    sn: np.ndarray
    step_ns: np.ndarray
    status: list[str]
    q: np.ndarray | None
    r: np.ndarray | None
    total_s: float
    warmup_steps: int = 0
    run_status: str = "ok"
    diverged_step: int | None = None
    message: str = ""
    extras: dict[str, object] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.t)


def spectral_radius(A: np.ndarray, B: np.ndarray, K_N: np.ndarray) -> float:
    """S_N = max |eig(A - B K_N)| (eq. 23)."""
    return float(np.max(np.abs(np.linalg.eigvals(A - B @ K_N))))


def simulate(
    plant: Plant,
    scenario: Scenario,
    controller: Controller,
    simulated_plant: Plant | None = None,
    warmup_steps: int = 0,
    noise_std: float | np.ndarray = 0.0,
    noise_seed: int = 0,
) -> Trajectory:
    """Run `scenario` in closed loop.

    `simulated_plant` (default: `plant`) is the system the loop integrates, so a
    mismatch study can give the controller the nominal model only. S_N uses the
    controller's model and is computed outside the timed call. Garbage collection
    is off and BLAS is pinned to one thread during the loop. With `warmup_steps`, the
    controller first runs that many steps of the scenario untimed (first-call costs,
    caches, JIT) and is then reset, so every step of the recorded run is counted.
    With `noise_std` (a number or one per state), the controller sees the state plus
    seeded Gaussian noise of that standard deviation (state units); the plant, the log
    and the metrics use the true state.
    """
    true_plant = simulated_plant or plant
    if warmup_steps:
        _warm_up(true_plant, scenario, controller, min(warmup_steps, scenario.steps))
    K = scenario.steps
    n, nu, nr = plant.n, plant.nu, plant.nr
    x_log = np.zeros((K, n))
    u_log = np.zeros((K, nu))
    q_log = np.zeros((K, nr))
    r_log = np.zeros((K, nu))
    sn = np.zeros(K)
    step_ns = np.zeros(K, dtype=np.int64)
    status: list[str] = []
    has_weights = False
    scale = _scale(scenario, K)
    run_status, diverged_step, message = "ok", None, ""

    diagnostics: dict[str, np.ndarray] = {}
    _reset(controller, scenario)
    x = scenario.x0.copy()
    noise = np.random.default_rng(noise_seed).standard_normal((K, n)) * noise_std
    gc_was_enabled = gc.isenabled()
    loop_start = time.perf_counter_ns()
    with threadpool_limits(limits=1):
        gc.disable()
        try:
            for k in range(K):
                y = true_plant.C @ x
                if not np.all(np.isfinite(x)) or np.max(np.abs(y)) > DIVERGENCE_FACTOR * scale:
                    run_status, diverged_step = "diverged", k
                    message = f"output left {DIVERGENCE_FACTOR:g} x the scenario scale at step {k}"
                    break
                bounds = _bounds(scenario, k)
                w_tilde = scenario.preview(k, controller.N, controller.preview)
                x_measured = x + noise[k]
                start = time.perf_counter_ns()
                result = controller.step(x_measured, w_tilde, bounds)
                step_ns[k] = time.perf_counter_ns() - start
                if result.status == "diverged" or not np.all(np.isfinite(result.u)):
                    run_status, diverged_step = "diverged", k
                    message = f"step {k}: {result.message or 'non-finite input'}"
                    break
                x_log[k], u_log[k] = x, result.u
                if result.q is not None:
                    has_weights = True
                    q_log[k], r_log[k] = result.q, result.r
                sn[k] = _stability_indicator(plant, result)
                for key, value in result.diagnostics.items():
                    diagnostics.setdefault(key, np.full(K, np.nan))[k] = value
                status.append(result.status)
                if result.status != "ok" and result.message and not message:
                    message = f"first {result.status} step {k}: {result.message}"
                x = true_plant.A @ x + true_plant.B @ result.u
        finally:
            if gc_was_enabled:
                gc.enable()
    total_s = (time.perf_counter_ns() - loop_start) * 1e-9
    steps = len(status)
    rows = slice(0, steps)
    return Trajectory(
        plant=plant,
        scenario=scenario,
        controller_name=controller.name,
        solver=controller.solver,
        t=np.arange(steps) * plant.Ts,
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
        status=status,
        q=q_log[rows] if has_weights else None,
        r=r_log[rows] if has_weights else None,
        total_s=total_s,
        warmup_steps=warmup_steps,
        run_status=run_status,
        diverged_step=diverged_step,
        message=message,
        extras={key: values[rows] for key, values in diagnostics.items()},
    )


def _warm_up(plant: Plant, scenario: Scenario, controller: Controller, steps: int) -> None:
    """Untimed closed-loop steps; the recorded run resets the controller afterwards."""
    _reset(controller, scenario)
    x = scenario.x0.copy()
    with threadpool_limits(limits=1):
        for k in range(steps):
            result = controller.step(
                x, scenario.preview(k, controller.N, controller.preview), _bounds(scenario, k)
            )
            if result.status == "diverged" or not np.all(np.isfinite(result.u)):
                return
            x = plant.A @ x + plant.B @ result.u


def _reset(controller: Controller, scenario: Scenario) -> None:
    """Reset with the scenario's start and the first step's data (for solver setup)."""
    controller.reset(
        scenario.x0,
        scenario.u0,
        scenario.preview(0, controller.N, controller.preview),
        _bounds(scenario, 0),
    )


def _bounds(scenario: Scenario, k: int) -> Bounds:
    return Bounds(scenario.ymin[k], scenario.ymax[k], scenario.umin[k], scenario.umax[k])


def _stability_indicator(plant: Plant, result: StepResult) -> float:
    """S_N of eq. 23: from the law's closed-loop matrix when it gives one, else A - B K_N."""
    if result.closed_loop is not None:
        return float(np.max(np.abs(np.linalg.eigvals(result.closed_loop))))
    if result.K_N is None:
        return np.nan
    return spectral_radius(plant.A, plant.B, result.K_N)


def _scale(scenario: Scenario, K: int) -> float:
    """Largest of 1, |w| and |output bounds| over the run (bounds are finite by validation)."""
    magnitudes = [np.abs(a[:K]).max() for a in (scenario.reference, scenario.ymin, scenario.ymax)]
    return float(max(1.0, *magnitudes))
