"""Plant files in TOML, and the inline `[plant]` tables of study files: one format.

    name = "dc_servo"                   # default: the file's stem ("user_plant" inline)
    description = "..."
    Ts = 0.002                          # s
    Ac = [[...]]                        # continuous, zero-order hold; or A, B, C
    Bc = [[...]]
    Cc = [[...]]
    D = [[0.0], [0.0]]                  # optional, zeros only
    state_names = ["angle", ...]        # and state_units, input_*, output_*
    [bounds]                            # optional defaults for scenarios
    umin = [-6.0]

An error names the file (or `study.plant`) and the field; a TOML syntax error also the
line tomllib reports.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mpcbench.errors import InputError
from mpcbench.model import Plant, as_matrix, bound_sizes
from mpcbench.scenario import bound_vector

FORMS = {"discrete": ("A", "B", "C"), "continuous": ("Ac", "Bc", "Cc")}
LABELS = {"state": ("n", "x"), "input": ("nu", "u"), "output": ("nr", "y")}
LABEL_FIELDS = tuple(f"{kind}_{what}" for kind in LABELS for what in ("names", "units"))
FIELDS = {"name", "description", "Ts", "D", "bounds", *LABEL_FIELDS}
FIELDS |= {key for keys in FORMS.values() for key in keys}


def load_toml(path: Path) -> Plant:
    """The plant a TOML plant file describes; InputError naming the file and field."""
    if not path.is_file():
        raise InputError(f"plant: file {path} does not exist")
    try:
        table = tomllib.loads(path.read_bytes().decode("utf-8-sig"))  # a byte-order mark is fine
    except UnicodeDecodeError as exc:
        raise InputError(f"plant: {path}: not UTF-8 text ({exc.reason})") from exc
    except tomllib.TOMLDecodeError as exc:
        line = re.search(r"at line (\d+)", str(exc))
        where = f"{path}:{line.group(1)}" if line else str(path)
        raise InputError(f"plant: {where}: not valid TOML: {exc}") from exc
    return plant_from_table(table, f"plant: {path}", ": ", path.stem)


def plant_from_table(
    table: dict[str, Any], where: str, sep: str = ".", default_name: str = "user_plant"
) -> Plant:
    """The plant of a plant file's table or an inline one; a field is named
    `<where><sep><key>` (`study.plant.Ts`, `plant: motor.toml: Ts`)."""

    def at(key: str) -> str:
        return f"{where}{sep}{key}"

    unknown = sorted(set(table) - FIELDS)
    if unknown:
        raise InputError(f"{where}: unknown fields {unknown}; expected some of {sorted(FIELDS)}")
    Ts = _sampling_time(table.get("Ts"), at("Ts"))
    form = _form(table, where)
    A, B, C = _matrices(table, FORMS[form], at)
    nr, nu = C.shape[0], B.shape[1]
    _check_feedthrough(table.get("D"), (nr, nu), at("D"))
    sizes = {"n": A.shape[0], "nu": nu, "nr": nr}
    meta: dict[str, Any] = {key: _labels(table, key, sizes, at) for key in LABEL_FIELDS}
    meta["description"] = _text(table, "description", "", at)
    meta["default_bounds"] = _bounds(table.get("bounds", {}), bound_sizes(nr, nu), at("bounds"))
    name = _text(table, "name", default_name, at)
    if form == "continuous":
        return Plant.from_continuous(name, A, B, C, Ts, **meta)
    return Plant(name=name, A=A, B=B, C=C, Ts=Ts, **meta)


def _sampling_time(Ts: object, field_name: str) -> float:
    if Ts is None:
        raise InputError(f"{field_name}: missing sampling time in seconds")
    if isinstance(Ts, bool) or not isinstance(Ts, int | float) or not 0 < Ts < float("inf"):
        raise InputError(f"{field_name}: expected a positive sampling time in seconds, got {Ts!r}")
    return float(Ts)


def _form(table: dict[str, Any], where: str) -> str:
    """'discrete' (A, B, C) or 'continuous' (Ac, Bc, Cc): exactly one, complete."""
    given = {form: [k for k in keys if k in table] for form, keys in FORMS.items()}
    if given["discrete"] and given["continuous"]:
        found = given["discrete"] + given["continuous"]
        raise InputError(
            f"{where}: give either A, B, C (discrete) or Ac, Bc, Cc (continuous), not both "
            f"(found {found})"
        )
    form = "continuous" if given["continuous"] else "discrete"
    missing = [k for k in FORMS[form] if k not in table]
    if missing:
        raise InputError(
            f"{where}: missing {missing}; give A, B, C (discrete) or Ac, Bc, Cc (continuous)"
        )
    return form


def _matrices(
    table: dict[str, Any], keys: tuple[str, ...], at: Callable[[str], str]
) -> tuple[np.ndarray, ...]:
    """A (or Ac) square, B with a row per state and at least one input, C with a column
    per state."""
    n = as_matrix(table[keys[0]], at(keys[0]), (None, None)).shape[0]
    shapes = ((n, n), (n, None), (None, n))
    A, B, C = (as_matrix(table[k], at(k), s) for k, s in zip(keys, shapes, strict=True))
    if B.shape[1] == 0:
        raise InputError(f"{at(keys[1])}: expected at least one column (one per input)")
    return A, B, C


def _check_feedthrough(D: object, shape: tuple[int, int], field_name: str) -> None:
    """D may be given for completeness (0, or a zero matrix of nr rows and nu columns), but
    only as zeros: the framework's models have y = C x."""
    if D is None or (isinstance(D, int | float) and not isinstance(D, bool) and D == 0):
        return
    if np.any(as_matrix(D, field_name, shape) != 0):
        raise InputError(
            f"{field_name}: a direct feedthrough is not supported (the framework's models "
            "have y = C x); give D = 0 or leave it out"
        )


def _text(table: dict[str, Any], key: str, default: str, at: Callable[[str], str]) -> str:
    value = table.get(key, default)
    if not isinstance(value, str):
        raise InputError(f"{at(key)}: expected a string, got {value!r}")
    return value


def _labels(
    table: dict[str, Any], key: str, sizes: dict[str, int], at: Callable[[str], str]
) -> tuple[str, ...]:
    """Names default to x1.., u1.., y1..; units to "-"; one string per state, input or output."""
    kind, what = key.split("_")
    size_name, prefix = LABELS[kind]
    size = sizes[size_name]
    default = [f"{prefix}{i + 1}" for i in range(size)] if what == "names" else ["-"] * size
    value = table.get(key, default)
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise InputError(f"{at(key)}: expected a list of {size} strings, got {value!r}")
    if len(value) != size:
        raise InputError(
            f"{at(key)}: expected {size} strings, one per {kind} ({size_name} = {size}), "
            f"got {len(value)}"
        )
    return tuple(value)


def _bounds(table: object, sizes: dict[str, int], where: str) -> dict[str, tuple[float, ...]]:
    """Default bounds: finite vectors (as in a scenario), min <= max where both are given."""
    if not isinstance(table, dict):
        raise InputError(f"{where}: expected a table with some of {list(sizes)}")
    unknown = sorted(set(table) - set(sizes))
    if unknown:
        raise InputError(f"{where}: unknown fields {unknown}; expected some of {list(sizes)}")
    bounds = {
        key: tuple(bound_vector(table[key], f"{where}.{key}", size).tolist())
        for key, size in sizes.items()
        if key in table
    }
    for low, high in (("ymin", "ymax"), ("umin", "umax")):
        if low in bounds and high in bounds and np.any(np.greater(bounds[low], bounds[high])):
            raise InputError(f"{where}: {low} > {high}")
    return bounds
