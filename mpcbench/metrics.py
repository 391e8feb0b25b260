"""Per-run metrics: one flat, CSV-ready row per Trajectory.

Tracking (IAE, ISE, overshoot, 2 % settling per output), constraint violations,
S_N range and controller timing. Integrals use the rectangle rule over the
recorded rows, since u(k) is held on [t_k, t_k + Ts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mpcbench.simulate import Trajectory

VIOLATION_TOL = 1e-9
"""Absolute violation above which a step counts in viol_steps_* (solver round-off stays out)."""

STEP_TOL = 1e-12
"""Reference changes smaller than this are not steps (no overshoot or settling to measure)."""

SETTLING_BAND = 0.02
"""Settling band as a fraction of the step size (the 2 % criterion)."""


@dataclass(frozen=True)
class Step:
    """One reference step of one output and its response metrics.

    `output` is 0-based; the response segment is rows k0 + 1 .. k1 inclusive.
    `settling_s` is math.inf when the segment ends outside the band.
    """

    output: int
    k0: int
    k1: int
    size: float
    overshoot_pct: float
    settling_s: float


def _as_columns(a: np.ndarray) -> np.ndarray:
    """View a (K,) or (K, m) array as (K, m) floats so one code path serves both."""
    a = np.asarray(a, dtype=float)
    return a.reshape(-1, 1) if a.ndim == 1 else a


def _change_rows(y0: float, w: np.ndarray) -> list[int]:
    """Rows where this output's reference moves by at least STEP_TOL.

    Row 0 counts when w(0) differs from the initial output y(0).
    """
    previous = np.concatenate([[y0], w[:-1]])
    return [int(k) for k in np.flatnonzero(np.abs(w - previous) >= STEP_TOL)]


def _overshoot_pct(y_seg: np.ndarray, target: float, size: float) -> float:
    """Largest excursion past the new reference in the step's direction, in % of |size|."""
    excess = float(np.max(np.sign(size) * (y_seg - target)))
    return 100.0 * max(0.0, excess) / abs(size)


def _settling_row(y_seg: np.ndarray, target: float, size: float) -> int | None:
    """Index into y_seg from which the response stays in the band, or None if it ends outside."""
    outside = np.flatnonzero(np.abs(y_seg - target) > SETTLING_BAND * abs(size))
    if outside.size == 0:
        return 0
    last = int(outside[-1])
    return None if last == len(y_seg) - 1 else last + 1


def _output_steps(output: int, t: np.ndarray, y: np.ndarray, w: np.ndarray) -> list[Step]:
    """Steps of one output (1-D y and w of equal length)."""
    K = len(y)
    if K == 0:
        return []
    rows = _change_rows(float(y[0]), w)
    steps = []
    for index, k0 in enumerate(rows):
        k1 = min(rows[index + 1], K - 1) if index + 1 < len(rows) else K - 1
        if k0 >= K - 1:
            continue
        w_old = float(y[0]) if k0 == 0 else float(w[k0 - 1])
        target = float(w[k0])
        size = target - w_old
        segment = y[k0 + 1 : k1 + 1]
        j = _settling_row(segment, target, size)
        settling = math.inf if j is None else float(t[k0 + 1 + j] - t[k0])
        steps.append(Step(output, k0, k1, size, _overshoot_pct(segment, target, size), settling))
    return steps


def reference_steps(t: np.ndarray, y: np.ndarray, w: np.ndarray) -> list[Step]:
    """All reference steps of all outputs, ordered by output then k0.

    A step at k0 >= 1 is a change w(k0) != w(k0 - 1); at k0 = 0 it is the move from
    y(0) to w(0). Its segment ends at the next change of the same output (that row
    included, as y(k1) still follows inputs computed under this reference) or at
    K - 1. Changes below STEP_TOL and steps with an empty segment are skipped.
    """
    t = np.asarray(t, dtype=float)
    y, w = _as_columns(y), _as_columns(w)
    steps: list[Step] = []
    for i in range(y.shape[1]):
        steps.extend(_output_steps(i, t, y[:, i], w[:, i]))
    return steps


def timing_stats(step_ns: np.ndarray) -> dict[str, float]:
    """Controller time per step: median, p95, p99, max (microseconds) and total (seconds).

    All values are NaN for an empty record, so an empty run is not mistaken for a fast one.
    """
    ns = np.asarray(step_ns, dtype=np.int64)
    if ns.size == 0:
        return dict.fromkeys(("median_us", "p95_us", "p99_us", "max_us", "total_s"), math.nan)
    us = ns / 1e3
    return {
        "median_us": float(np.median(us)),
        "p95_us": float(np.percentile(us, 95)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(np.max(us)),
        "total_s": float(np.sum(ns)) * 1e-9,
    }


def _violations(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per-step, per-signal amount outside [lo, hi] (0 inside; infinite bounds never bind)."""
    v, lo, hi = _as_columns(v), _as_columns(lo), _as_columns(hi)
    return np.maximum(0.0, np.maximum(v - hi, lo - v))


def _violation_metrics(viol: np.ndarray, Ts: float, suffix: str) -> dict[str, object]:
    """max_viol (worst signal, worst step) and int_viol (summed over signals, times Ts)."""
    per_step = viol.max(axis=1) if viol.size else np.zeros(0)
    return {
        f"max_viol_{suffix}": float(per_step.max()) if per_step.size else 0.0,
        f"int_viol_{suffix}": float(viol.sum()) * Ts,
        f"viol_steps_{suffix}": int(np.count_nonzero(per_step > VIOLATION_TOL)),
    }


def _integrals(traj: Trajectory, nr: int) -> dict[str, float]:
    """IAE and ISE per output (rectangle rule); NaN when there are no rows to integrate."""
    row: dict[str, float] = {}
    if traj.steps == 0:
        for i in range(1, nr + 1):
            row[f"iae_y{i}"], row[f"ise_y{i}"] = math.nan, math.nan
        return row
    Ts = float(traj.plant.Ts)
    e = _as_columns(traj.y) - _as_columns(traj.w)
    for i in range(nr):
        row[f"iae_y{i + 1}"] = float(np.sum(np.abs(e[:, i]))) * Ts
        row[f"ise_y{i + 1}"] = float(np.sum(e[:, i] ** 2)) * Ts
    return row


def _step_extremes(traj: Trajectory, nr: int) -> dict[str, float]:
    """Worst overshoot and settling per output: 0.0 with no step, NaN with no rows."""
    none = 0.0 if traj.steps else math.nan
    steps = reference_steps(traj.t, traj.y, traj.w) if traj.steps else []
    row: dict[str, float] = {}
    for i in range(nr):
        mine = [s for s in steps if s.output == i]
        row[f"overshoot_pct_y{i + 1}"] = max((s.overshoot_pct for s in mine), default=none)
        row[f"settling_s_y{i + 1}"] = max((s.settling_s for s in mine), default=none)
    return row


def _constraints(traj: Trajectory) -> dict[str, object]:
    """Output then input violation metrics, keys in the documented CSV order."""
    Ts = float(traj.plant.Ts)
    y = _violation_metrics(_violations(traj.y, traj.ymin, traj.ymax), Ts, "y")
    u = _violation_metrics(_violations(traj.u, traj.umin, traj.umax), Ts, "u")
    keys = ("max_viol_y", "int_viol_y", "max_viol_u", "int_viol_u", "viol_steps_y", "viol_steps_u")
    both = {**y, **u}
    return {key: both[key] for key in keys}


def _sn_range(sn: np.ndarray) -> dict[str, float]:
    """Range of S_N over steps where the law had a gain (NaN entries skipped)."""
    finite = np.asarray(sn, dtype=float)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return {"sn_min": math.nan, "sn_max": math.nan}
    return {"sn_min": float(finite.min()), "sn_max": float(finite.max())}


def _timing(traj: Trajectory) -> dict[str, float]:
    """Per-step controller time and its share of the whole loop's wall time."""
    return repeat_timing([traj])


def repeat_timing(runs: list[Trajectory]) -> dict[str, float]:
    """Timing of one run repeated K times: per-step statistics over all K runs' steps;
    compute_s, total_s (and so the share) the median over the runs; the spread of the
    per-run medians. With K = 1 the spread columns equal the median."""
    stats = timing_stats(np.concatenate([t.step_ns for t in runs]))
    medians = [timing_stats(t.step_ns)["median_us"] for t in runs]
    compute_s = float(np.median([timing_stats(t.step_ns)["total_s"] for t in runs]))
    total_s = float(np.median([t.total_s for t in runs]))
    pct = 100.0 * compute_s / total_s if total_s > 0 else math.nan
    return {
        "step_us_median": stats["median_us"],
        "step_us_p95": stats["p95_us"],
        "step_us_max": stats["max_us"],
        "compute_s": compute_s,
        "total_s": total_s,
        "compute_pct": pct,
        "step_us_p99": stats["p99_us"],
        "repeats": len(runs),
        "step_us_median_min": float(np.min(medians)),
        "step_us_median_max": float(np.max(medians)),
    }


def run_metrics(traj: Trajectory) -> dict[str, object]:
    """One flat row of metrics for `traj`, keys in the CSV column order.

    Keys: plant, scenario, controller, solver, status, steps, steps_requested,
    diverged_step, ill_conditioned_steps (steps solved by least squares),
    failed_steps (constrained MPC: fallback input applied), inaccurate_steps (answer
    applied although its residual check failed);
    iae_y<i>, ise_y<i> per output; overshoot_pct_y<i>, settling_s_y<i>
    per output (max over that output's steps; 0.0 when it has none, settling inf
    when a step never settles); max_viol_y, int_viol_y, max_viol_u, int_viol_u,
    viol_steps_y, viol_steps_u; sn_min, sn_max; step_us_median, step_us_p95,
    step_us_max, compute_s, total_s, compute_pct, step_us_p99, repeats,
    step_us_median_min, step_us_median_max (spread over repeats, see repeat_timing);
    solve_us_median, solve_us_p95, iterations_max, primal_residual_max,
    update_us_median, wrapper_us_median (constrained MPC only, else NaN; wrapper is
    the controller call minus the backend's update and solve: QP data from CasADi,
    data and residual checks); q<i>_min, q<i>_max, r<j>_min, r<j>_max (weight ranges).

    An empty trajectory (diverged at step 0) still gives the full row so the CSV
    keeps its columns: tracking and timing metrics NaN (total_s stays the measured
    loop time), violations 0, steps 0. Output count comes from the plant for that reason.
    """
    head: dict[str, object] = {
        "plant": traj.plant.name,
        "scenario": traj.scenario.name,
        "controller": traj.controller_name,
        "solver": traj.solver,
        "status": traj.run_status,
        "steps": int(traj.steps),
        "steps_requested": int(traj.scenario.steps),
        "diverged_step": None if traj.diverged_step is None else int(traj.diverged_step),
        "ill_conditioned_steps": sum(s == "ill-conditioned" for s in traj.status),
        "failed_steps": sum(s == "failed" for s in traj.status),
        "inaccurate_steps": sum(s == "inaccurate" for s in traj.status),
    }
    return {
        **head,
        **_integrals(traj, traj.plant.nr),
        **_step_extremes(traj, traj.plant.nr),
        **_constraints(traj),
        **_sn_range(traj.sn),
        **_timing(traj),
        **_solver_stats(traj),
        **_weight_ranges(traj),
    }


def _weight_ranges(traj: Trajectory) -> dict[str, float]:
    """Range of each weight the law used: q<i>_min, q<i>_max per output, then r<j>_min,
    r<j>_max per input (NaN for laws without diagonal weights or with no steps)."""
    row: dict[str, float] = {}
    for prefix, data, size in (("q", traj.q, traj.plant.nr), ("r", traj.r, traj.plant.nu)):
        for i in range(size):
            empty = data is None or len(data) == 0
            row[f"{prefix}{i + 1}_min"] = math.nan if empty else float(np.min(data[:, i]))
            row[f"{prefix}{i + 1}_max"] = math.nan if empty else float(np.max(data[:, i]))
    return row


def _solver_stats(traj: Trajectory) -> dict[str, object]:
    """Backend figures of a constrained MPC run: the solve call alone (without the data
    update and the residual checks), iterations and the largest recomputed primal
    residual. NaN for laws without a QP solver."""

    def column(key: str) -> np.ndarray:
        values = traj.extras.get(key)
        return np.asarray(values, dtype=float) if values is not None else np.array([])

    keys = ("solve_us_median", "solve_us_p95", "iterations_max", "primal_residual_max")
    keys += ("update_us_median", "wrapper_us_median")
    solve_us = column("solve_us")
    if not np.any(np.isfinite(solve_us)):
        return dict.fromkeys(keys, math.nan)
    update_us = column("update_us")
    wrapper_us = traj.step_ns / 1e3 - update_us - solve_us
    values = (
        np.nanmedian(solve_us),
        np.nanpercentile(solve_us, 95),
        np.nanmax(column("iterations")),
        np.nanmax(column("primal_residual")),
        np.nanmedian(update_us),
        np.nanmedian(wrapper_us),
    )
    return {key: float(value) for key, value in zip(keys, values, strict=True)}
