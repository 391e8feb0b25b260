"""Closed-loop scenarios: piecewise-constant reference and bound schedules."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg

from mpcbench.errors import InputError
from mpcbench.model import Plant, as_vector, bound_sizes, is_finite_number


@dataclass(frozen=True)
class Bounds:
    """Output and input bounds active at one instant.

    `stacked` is the same four as one vector [ymin | ymax | umin | umax], for a law that
    reads them as one block (a compiled step copies them into its C buffer with one
    array instead of four). The closed loop hands every law bounds whose `stacked` is
    a row of the scenario's schedule, made once per run (`Scenario.bounds_at`); bounds
    built by hand stack their four arrays at the first use."""

    ymin: np.ndarray
    ymax: np.ndarray
    umin: np.ndarray
    umax: np.ndarray

    @cached_property
    def stacked(self) -> np.ndarray:
        return np.concatenate((self.ymin, self.ymax, self.umin, self.umax))


MAX_STEPS = 100_000
"""Longest scenario in closed-loop steps: a run logs about a hundred numbers a step, and
the paper's scenarios are 60 steps long."""


@dataclass(frozen=True)
class Scenario:
    """Schedules are per step: `reference[k]` is w(k), `ymin[k]` etc. the bounds at k.

    Built from change times by `Scenario.from_changes`; a reference and a bound may
    change at the same instant.
    """

    name: str
    steps: int
    x0: np.ndarray
    u0: np.ndarray
    reference: np.ndarray  # (steps + 1, nr); `preview` holds the last value beyond
    ymin: np.ndarray
    ymax: np.ndarray
    umin: np.ndarray
    umax: np.ndarray
    reference_changes: tuple[tuple[float, tuple[float, ...]], ...] = ()
    bound_changes: tuple[tuple[float, dict[str, tuple[float, ...]]], ...] = ()

    @classmethod
    def from_changes(
        cls,
        name: str,
        plant: Plant,
        duration_s: float,
        reference: list[tuple[float, object]],
        bounds: list[tuple[float, dict[str, object]]],
        x0: object | None = None,
        u0: object | None = None,
    ) -> Scenario:
        """`reference`: [(t, w), ...]; `bounds`: [(t, {ymin, ymax, umin, umax} subset), ...].

        Each list must start at t = 0; later entries hold from their time on (bounds
        entries only change the fields they name). Times must be multiples of Ts. A field
        the entry at t = 0 leaves out takes the plant's default bound.
        """
        where = f"scenario {name}"
        steps = _step_index(duration_s, plant.Ts, f"{where}: duration_s")
        if steps < 1:
            raise InputError(f"{where}: duration_s must cover at least one sampling period")
        if steps > MAX_STEPS:
            raise InputError(
                f"{where}: duration_s = {duration_s} s is {steps} steps; at most {MAX_STEPS} "
                "(mpcbench.scenario.MAX_STEPS)"
            )
        if not reference or not bounds:
            raise InputError(f"{where}: needs at least one reference entry and one bounds entry")
        horizon = steps + 1  # w(steps) is the last preview value; later ones hold it
        w = np.empty((horizon, plant.nr))
        ref_changes = []
        for i, t, value in _sorted_from_zero(reference, f"{where}: reference"):
            k = _acting_step(t, plant.Ts, steps, duration_s, f"{where}: reference[{i}].t")
            vec = as_vector(value, f"{where}: reference[{i}].w", plant.nr)
            w[k:] = vec
            ref_changes.append((float(t), tuple(vec.tolist())))
        sizes = bound_sizes(plant.nr, plant.nu)
        schedule = {key: np.full((horizon, size), np.nan) for key, size in sizes.items()}
        bound_changes = []
        for i, t, entry in _sorted_from_zero(bounds, f"{where}: bounds"):
            k = _acting_step(t, plant.Ts, steps, duration_s, f"{where}: bounds[{i}].t")
            unknown = set(entry) - set(sizes)
            if unknown:
                raise InputError(f"{where}: bounds[{i}] has unknown fields {sorted(unknown)}")
            if t == 0.0:
                entry = _with_defaults(entry, plant, sizes, f"{where}: bounds[{i}] (t = 0)")
            change = {}
            for key, value in entry.items():
                vec = bound_vector(value, f"{where}: bounds[{i}].{key}", sizes[key])
                schedule[key][k:] = vec
                change[key] = tuple(vec.tolist())
            bound_changes.append((float(t), change))
        for low, high in (("ymin", "ymax"), ("umin", "umax")):
            bad = np.argwhere(schedule[low][:steps] > schedule[high][:steps])
            if bad.size:
                k = int(bad[0, 0])
                raise InputError(f"{where}: {low} > {high} at t = {k * plant.Ts:g} s")
        x0_vec = np.zeros(plant.n) if x0 is None else as_vector(x0, f"{where}: x0", plant.n)
        u0_vec = np.zeros(plant.nu) if u0 is None else as_vector(u0, f"{where}: u0", plant.nu)
        return cls(
            name=name,
            steps=steps,
            x0=x0_vec,
            u0=u0_vec,
            reference=w,
            reference_changes=tuple(ref_changes),
            bound_changes=tuple(bound_changes),
            **schedule,
        )

    @cached_property
    def stacked_bounds(self) -> np.ndarray:
        """[ymin | ymax | umin | umax] at every step, one row per step."""
        return np.hstack((self.ymin, self.ymax, self.umin, self.umax))

    def bounds_at(self, k: int) -> Bounds:
        """The bounds active at step k, views into the schedule (`stacked` included)."""
        bounds = Bounds(self.ymin[k], self.ymax[k], self.umin[k], self.umax[k])
        bounds.__dict__["stacked"] = self.stacked_bounds[k]
        return bounds

    def preview(self, k: int, N: int, use_preview: bool) -> np.ndarray:
        """w~ at instant k: w(k+1..k+N) from the schedule, or w(k) repeated N times."""
        if use_preview:
            index = np.minimum(np.arange(k + 1, k + 1 + N), len(self.reference) - 1)
            return self.reference[index]
        return np.repeat(self.reference[k : k + 1], N, axis=0)

    def reachability_warnings(self, plant: Plant) -> list[str]:
        """One line per reference step that no constant input holds (as most cannot with
        more outputs than inputs), whose steady-state input lies outside the input
        bounds, or whose value lies outside the output bounds, active at that instant."""
        warnings = []
        for t, w in self.reference_changes:
            k = round(t / plant.Ts)
            if k >= self.steps:
                continue
            where = f"scenario {self.name}, reference step at t = {t:g} s (w = {list(w)})"
            y_ss = nearest_steady_output(plant, np.array(w))
            residual = float(np.linalg.norm(np.array(w) - y_ss))
            if residual > 1e-6 * (1 + np.max(np.abs(w))):
                warnings.append(
                    f"{where} cannot be held by a constant input: the nearest steady-state "
                    f"output is y = {np.round(y_ss, 4).tolist()}, least-squares residual "
                    f"|w - y| = {residual:.4g}"
                )
            _, u_ss = plant.steady_state(np.array(w))
            lo, hi = self.umin[k], self.umax[k]
            if np.any(u_ss < lo - 1e-9) or np.any(u_ss > hi + 1e-9):
                warnings.append(
                    f"{where} needs steady-state input u = {np.round(u_ss, 4).tolist()}, "
                    f"outside the input bounds [{lo.tolist()}, {hi.tolist()}] active then"
                )
            if np.any(np.array(w) < self.ymin[k]) or np.any(np.array(w) > self.ymax[k]):
                warnings.append(
                    f"{where} lies outside the output bounds "
                    f"[{self.ymin[k].tolist()}, {self.ymax[k].tolist()}] active then"
                )
        return warnings


def nearest_steady_output(plant: Plant, w: np.ndarray) -> np.ndarray:
    """The output nearest to w (least squares) among all equilibria x = A x + B u; w
    itself when some constant input holds it. With more outputs than inputs most w are
    not: the solve of `Plant.steady_state` then has a residual, spread over the state
    equations and the outputs, that says little about how far w is from reachable."""
    equilibria = scipy.linalg.null_space(np.hstack([plant.A - np.eye(plant.n), plant.B]))
    outputs = plant.C @ equilibria[: plant.n]
    z, *_ = np.linalg.lstsq(outputs, w, rcond=None)
    return outputs @ z


def _with_defaults(
    entry: dict[str, object], plant: Plant, sizes: dict[str, int], where: str
) -> dict[str, object]:
    """The first bounds entry with every field it leaves out taken from the plant."""
    entry = {**plant.default_bounds, **entry}
    missing = sorted(set(sizes) - set(entry))
    if missing:
        raise InputError(
            f"{where} must give all of {sorted(sizes)}, or the plant must give them as "
            f"default bounds: {missing} missing"
        )
    return entry


def _step_index(t: object, Ts: float, field_name: str) -> int:
    if not is_finite_number(t):  # "2.0", true, nan and inf are not times
        raise InputError(f"{field_name}: expected a time in seconds (a finite number), got {t!r}")
    t = float(t)  # type: ignore[arg-type]
    k = round(t / Ts)
    if t < 0 or abs(k * Ts - t) > 1e-9 * max(1.0, abs(t)):
        raise InputError(f"{field_name}: expected a non-negative multiple of Ts = {Ts} s, got {t}")
    return k


def _sorted_from_zero(
    entries: list[tuple[float, object]], field_name: str
) -> list[tuple[int, float, object]]:
    """Entries as (position in the file, t, value), sorted by t."""
    for i, (t, _) in enumerate(entries):
        if isinstance(t, bool) or not isinstance(t, int | float):
            raise InputError(f"{field_name}[{i}].t: expected a time in seconds, got {t!r}")
    ordered = sorted(((i, float(t), v) for i, (t, v) in enumerate(entries)), key=lambda e: e[1])
    if ordered[0][1] != 0.0:
        raise InputError(f"{field_name}: the first entry must be at t = 0, got t = {ordered[0][1]}")
    times = [e[1] for e in ordered]
    if len(set(times)) != len(times):
        raise InputError(f"{field_name}: two entries at the same time")
    return ordered


NO_BOUND_HINT = (
    "infinite bounds are not supported (the relaxed law's weights are distances to finite "
    "bounds); for 'no bound' write a value far outside the operating range, e.g. 1e6"
)


def bound_vector(value: object, field_name: str, length: int) -> np.ndarray:
    """A bound vector; inf or NaN is refused with how to write 'no bound'."""
    try:
        data = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        data = np.zeros(0)
    if data.size == length and not np.all(np.isfinite(data)):
        raise InputError(f"{field_name}: contains NaN or inf; {NO_BOUND_HINT}")
    return as_vector(value, field_name, length)


def _acting_step(t: object, Ts: float, steps: int, duration_s: float, field_name: str) -> int:
    """The step at which a change at time t acts; one at or after the end of the run
    would never act and is refused rather than dropped."""
    k = _step_index(t, Ts, field_name)
    if k >= steps:
        raise InputError(
            f"{field_name}: t = {t} s is not before duration_s = {duration_s} s, "
            "so the change would never act"
        )
    return k
