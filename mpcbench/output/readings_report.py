"""The readings audit table of a `summary = "readings"` study.

One row per named reading: bounded or diverged, overshoot and settling beside the
paper's reported values, IAE, violations, the S_N range beside the paper's figure, and
the weight ranges beside the figure axes. A sentence under the table says, from those
numbers and the criteria in `REPRODUCES`, which readings reproduce the paper.
"""

from __future__ import annotations

import math

import pandas as pd

from mpcbench.formatting import fmt, status_cell
from mpcbench.formulations.relaxed import READINGS
from mpcbench.paper import PaperCase
from mpcbench.tolerance import VIOLATION_RTOL

SN_MARGIN = 0.05
AXIS_FACTOR = 10.0
REPRODUCES = (
    f"the run's status is `ok` (every step done, finite weights, no output or input beyond "
    f"its bounds by more than {VIOLATION_RTOL:g} x (1 + |bound|)), S_N stays within "
    f"{SN_MARGIN:g} of the paper's figure range, and every weight stays below "
    f"{AXIS_FACTOR:g} times the paper's figure axis"
)


def verdict(row: pd.Series, paper: PaperCase, nr: int, nu: int) -> list[str]:
    """Reasons why a reading does not reproduce the paper (empty: it does)."""
    reasons = []
    if row["status"] not in ("ok", "violated"):
        reasons.append(status_cell(row))
    if row["viol_steps_y"] > 0 or row["viol_steps_u"] > 0:
        reasons.append(
            f"leaves its bounds (y by {fmt(row['max_viol_y'])}, u by {fmt(row['max_viol_u'])})"
        )
    low, high = paper.sn_range
    if not (low - SN_MARGIN <= row["sn_min"] and row["sn_max"] <= high + SN_MARGIN):
        reasons.append(f"S_N {fmt(row['sn_min'])}-{fmt(row['sn_max'])}")
    for prefix, axes in (("q", paper.q_axis_max), ("r", paper.r_axis_max)):
        for i, axis in enumerate(axes, start=1):
            top = row.get(f"{prefix}{i}_max")
            if top is None or not math.isfinite(top) or top > AXIS_FACTOR * axis:
                reasons.append(f"{prefix}{i} up to {fmt(top)} (axis {axis:g})")
    return reasons


def readings_table(
    scenario: str, rows: pd.DataFrame, nr: int, nu: int, paper: PaperCase
) -> list[str]:
    relaxed = rows[rows["controller"].isin(list(READINGS))]
    if relaxed.empty:
        return []
    header = ["reading", "run"]
    for i in range(1, nr + 1):
        header += [f"overshoot y{i} %", f"settling y{i} s", f"IAE y{i}"]
    header += ["max viol y", "max viol u", "viol steps y/u", "S_N range"]
    header += [f"q{i} range" for i in range(1, nr + 1)] + [f"r{j} range" for j in range(1, nu + 1)]
    lines = [
        f"### Readings of the relaxed weights: scenario `{scenario}`",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    verdicts = {}
    for _, row in relaxed.iterrows():
        run = status_cell(row)
        cells = [str(row["controller"]), run]
        for i in range(1, nr + 1):
            cells += [
                fmt(row[f"overshoot_pct_y{i}"]),
                fmt(row[f"settling_s_y{i}"]),
                fmt(row[f"iae_y{i}"]),
            ]
        cells += [
            fmt(row["max_viol_y"]),
            fmt(row["max_viol_u"]),
            f"{fmt(row['viol_steps_y'])}/{fmt(row['viol_steps_u'])}",
            f"{fmt(row['sn_min'])}-{fmt(row['sn_max'])}",
        ]
        for prefix, size in (("q", nr), ("r", nu)):
            cells += [
                f"{fmt(row[f'{prefix}{i}_min'])}-{fmt(row[f'{prefix}{i}_max'])}"
                for i in range(1, size + 1)
            ]
        lines.append("| " + " | ".join(cells) + " |")
        verdicts[str(row["controller"])] = verdict(row, paper, nr, nu)
    cells = ["**paper** (reported)", "ok"]
    for i in range(nr):
        cells += [paper.overshoot_pct[i], fmt(paper.settling_s[i]), "-"]
    cells += ["0", "0", "0/0", f"{fmt(paper.sn_range[0])}-{fmt(paper.sn_range[1])}"]
    cells += [f"axis 0-{axis:g}" for axis in (*paper.q_axis_max, *paper.r_axis_max)]
    lines.append("| " + " | ".join(cells) + " |")
    good = [name for name, reasons in verdicts.items() if not reasons]
    bad = [f"`{name}` ({'; '.join(reasons)})" for name, reasons in verdicts.items() if reasons]
    lines += [
        "",
        f"Criteria: {REPRODUCES}. Overshoot and settling are shown, not judged: the "
        "paper's scenario is not published, so the signals differ. "
        + (
            f"Readings that reproduce the paper: {', '.join(f'`{g}`' for g in good)}. "
            if good
            else "No reading reproduces the paper by these criteria. "
        )
        + (f"Readings that do not: {', '.join(bad)}." if bad else ""),
        "",
    ]
    return lines + _versus_constrained(rows, relaxed, nr)


def _versus_constrained(rows: pd.DataFrame, relaxed: pd.DataFrame, nr: int) -> list[str]:
    """IAE of each reading relative to the constrained MPC run in the same study."""
    constrained = rows[~rows["controller"].isin(list(READINGS)) & (rows["solver"] != "closed-form")]
    constrained = constrained[constrained.apply(_complete, axis=1)]
    if constrained.empty:
        return []
    ref = constrained.iloc[0]
    header = ["reading"] + [f"IAE y{i} / constrained" for i in range(1, nr + 1)]
    header += ["max viol y", "max viol u"]
    lines = [
        f"Tracking versus constrained MPC (`{ref['controller']}` on `{ref['solver']}`, IAE "
        + ", ".join(fmt(ref[f"iae_y{i}"]) for i in range(1, nr + 1))
        + ", max violations "
        + f"{fmt(ref['max_viol_y'])} / {fmt(ref['max_viol_u'])}):",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for _, row in relaxed.iterrows():
        if not _complete(row):  # an IAE over a truncated run compares nothing
            ratios = [status_cell(row)] * nr
        else:
            ratios = [
                fmt(row[f"iae_y{i}"] / ref[f"iae_y{i}"]) if ref[f"iae_y{i}"] else "-"
                for i in range(1, nr + 1)
            ]
        cells = [str(row["controller"]), *ratios, fmt(row["max_viol_y"]), fmt(row["max_viol_u"])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines + [""]


def _complete(row: pd.Series) -> bool:
    value = row.get("complete")
    return bool(value) and not pd.isna(value)
