"""One signature for every QP backend (qpsolvers' layout: one module per solver).

A backend is `Cls(name, warm_start, options)`; `setup(shape, first)` once per run with
the constant data (mpcbench.qp.QPShape, stages included), then `solve(step)` every step.
The QP, its sign conventions and the checks of an answer live in mpcbench.qp.
"""

from __future__ import annotations

import math
import time
from typing import Any, Protocol

import numpy as np

from mpcbench.errors import InputError
from mpcbench.qp import QPShape, QPStep, Solution


class Backend(Protocol):
    name: str

    def setup(self, shape: QPShape, first: QPStep) -> None:
        """Build the solver's data once (factorisations, workspaces)."""

    def solve(self, step: QPStep) -> Solution:
        """Update only what changes, then solve (warm-started when `warm_start`)."""

    def settings(self) -> dict[str, object]:
        """Tolerances, iteration limits, warm start: everything that decides the answer."""


class WholeStep(Backend, Protocol):
    """A backend of the compiled tier: after `setup`, `bind` hands it the formulation's
    affine data map (mpcbench.formulations.qp.AffineStep.M, its column blocks by
    name, where the first planned move starts, whether the QP is in increments), and
    `native_step(handle)` then runs a whole step on the step's data written into `head`
    (x, then the other blocks in their order), leaving the applied input in `u` and the
    history in `x_prev`, `u_prev`; `last()` gives that step's QP data and answer."""

    tier: str
    handle: Any
    native_step: Any
    head: np.ndarray
    u: np.ndarray
    x_prev: np.ndarray
    u_prev: np.ndarray

    def bind(
        self, M: np.ndarray, blocks: dict[str, int], move_at: int, incremental: bool
    ) -> None: ...

    def last(self) -> tuple[QPStep, Solution]: ...


class Stopwatch:
    """perf_counter_ns split into named laps (update, solve) for a backend's timings."""

    def __init__(self) -> None:
        self._last = time.perf_counter_ns()

    def lap(self) -> float:
        now = time.perf_counter_ns()
        elapsed, self._last = (now - self._last) * 1e-9, now
        return elapsed


def merge_options(
    backend: str, options: dict[str, object], defaults: dict[str, object]
) -> dict[str, object]:
    """The backend's defaults updated by the study's options; unknown keys, and values
    not of their default's kind (a finite number for a number, true/false for a flag,
    text for text), are an error."""
    unknown = sorted(set(options) - set(defaults))
    if unknown:
        raise InputError(
            f"solver {backend}: unknown options {unknown}; expected some of {sorted(defaults)}"
        )
    for key, value in options.items():
        if not _same_kind(value, defaults[key]):
            raise InputError(
                f"solver {backend}: option {key} = {value!r}; expected "
                f"{type(defaults[key]).__name__} like the default {defaults[key]!r}"
            )
    return {**defaults, **options}


def _same_kind(value: object, default: object) -> bool:
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, int | float):
        return (
            isinstance(value, int | float)
            and math.isfinite(value)  # TOML's nan and inf are no tolerance or limit
            and (isinstance(default, float) or value == int(value))
        )
    return default is None or isinstance(value, type(default))
