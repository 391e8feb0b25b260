"""How numbers and statuses are written into tables and JSON, in one place for every report."""

from __future__ import annotations

import math

import pandas as pd


def fmt(value: object, digits: int = 3) -> str:
    """A table cell: '-' for missing or NaN, 'not settled' for +inf, `digits` significant."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        if math.isinf(value):
            return "not settled" if value > 0 else "-inf"
        return f"{value:.{digits}g}"
    return str(value)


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


def status_cell(row: pd.Series) -> str:
    """A run's status with where it stopped, or how many steps its law failed."""
    step = row.get("stop_step")
    if step is not None and not pd.isna(step):
        return f"{row['status']} at step {int(step)}"
    failed = row.get("law_failed_steps")
    if row["status"] == "law-failed" and failed is not None and not pd.isna(failed):
        return f"law-failed ({int(failed)} steps)"
    return str(row["status"])
