"""The one violation tolerance every status, count and verdict uses.

A signal v breaks its interval [lo, hi] when it lies outside by more than
VIOLATION_RTOL * (1 + |bound|): relative to the bound's size, so solver-tolerance
noise (a QP answer 2e-9 past a bound of 0.3) is not a violation step, while a real
excursion of a small bound still is.
"""

from __future__ import annotations

import numpy as np

VIOLATION_RTOL = 1e-6


def violation_amount(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Amount outside [lo, hi] per entry (0 inside; NaN where v is NaN)."""
    v, lo, hi = (np.asarray(a, dtype=float) for a in (v, lo, hi))
    return np.maximum(0.0, np.maximum(v - hi, lo - v))


def violated(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """True per entry where v is outside [lo, hi] by more than the tolerance."""
    v, lo, hi = (np.asarray(a, dtype=float) for a in (v, lo, hi))
    above = v - hi > VIOLATION_RTOL * (1.0 + np.abs(hi))
    below = lo - v > VIOLATION_RTOL * (1.0 + np.abs(lo))
    return above | below
