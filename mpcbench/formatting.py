"""How numbers and statuses are written into tables and JSON, in one place for every report."""

from __future__ import annotations

import math

import pandas as pd

FIXED_RANGE = (1e-4, 1e6)
"""Magnitudes written in positional notation (1460, 0.0408); outside it, scientific
(6.54e-11, 1e+245), where positional digits would be unreadable."""


def fmt(value: object, digits: int = 3, inf: str = "inf") -> str:
    """A table cell: '-' for missing or NaN, `inf` for +inf (a settling time says 'not
    settled'), `digits` significant digits without trailing zeros; positional notation
    inside FIXED_RANGE."""
    if value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        if math.isinf(value):
            return inf if value > 0 else "-inf"
        return _significant(value, digits)
    return str(value)


def _significant(value: float, digits: int) -> str:
    if value == 0:
        return "0"
    if not FIXED_RANGE[0] <= abs(value) < FIXED_RANGE[1]:
        return f"{value:.{digits}g}"
    rounded = float(f"{value:.{digits}g}")  # rounding first: 999.7 -> 1000, not 999.7
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(rounded))))
    text = f"{rounded:.{decimals}f}"
    return text.rstrip("0").rstrip(".") if "." in text else text


def strict_json(value: object) -> object:
    """inf and NaN (unbounded increments, an unsettled output) as the strings "inf",
    "-inf", "nan": JSON has no such numbers, and strict parsers reject Python's."""
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict_json(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def counted(count: int, noun: str) -> str:
    """'1 input', '2 inputs', '0 inputs'."""
    return f"{count} {noun}{'' if count == 1 else 's'}"


FAILED_STEP_COLUMNS = {
    "law-failed": ("law_failed_steps",),
    "solver-failed": ("failed_steps", "inaccurate_steps"),
}
"""The metrics columns that count the steps a status refers to."""


def status_cell(row: pd.Series) -> str:
    """A run's status with where it stopped, or on how many steps its law or its solver
    failed."""
    step = row.get("stop_step")
    if step is not None and not pd.isna(step):
        return f"{row['status']} at step {int(step)}"
    columns = FAILED_STEP_COLUMNS.get(str(row["status"]), ())
    counts = [row.get(column) for column in columns]
    if columns and all(c is not None and not pd.isna(c) for c in counts):
        failed = int(sum(counts))
        return f"{row['status']} on {counted(failed, 'step')}"
    return str(row["status"])
