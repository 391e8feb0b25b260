"""What DAQP's two backends share: their settings, DAQP's infinity and exit flags.

`daqp` (the Python package's `daqp.Model`) and `daqp-compiled` (DAQP's C sources in one
native step) solve with the same settings, so that their answers differ only by where
the step runs. primal_tol is tightened from DAQP's 1e-6 to 1e-9 to match the other
backends; dual_tol stays at DAQP's 1e-12. Imports nothing from DAQP itself: the compiled
backend does not need the Python package.
"""

from __future__ import annotations

INFINITY = 1e30
"""DAQP's infinity: ±inf bounds are clipped to it."""

EXITFLAGS = {
    2: "soft optimal",
    1: "optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "overdetermined initial working set",
}
STATUS = {flag: f"{flag} ({text})" for flag, text in EXITFLAGS.items()}

DEFAULTS: dict[str, object] = {
    "primal_tol": 1e-9,
    "dual_tol": 1e-12,
    "zero_tol": 1e-11,
    "pivot_tol": 1e-8,
    "progress_tol": 1e-14,
    "cycle_tol": 10,
    "iter_limit": 10000,
    "eps_prox": 0.0,
}
"""In the order the compiled step reads them (daqp_step.c, mpcb_new)."""


def status(exitflag: int) -> str:
    return STATUS.get(exitflag) or f"{exitflag} (unknown exitflag)"


def warm_start_settings(warm_start: bool) -> dict[str, object]:
    """The manifest's warm-start entries, the same for both backends."""
    mechanism = "working set kept in the workspace" if warm_start else "sense reset to zeros"
    return {
        "warm_start": warm_start,
        "warm_start_mechanism": mechanism + ("" if warm_start else " before each solve"),
        "infinity": INFINITY,
    }
