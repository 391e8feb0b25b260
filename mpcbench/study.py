"""Study files (TOML): one plant, its scenarios and the controllers to compare.

    name = "paper_tape"                 # results land in results/<name>/
    plant = "tape_transport"            # bundled name, a .py file, or an inline table
    paper = "tape"                      # optional: key of mpcbench.paper.PAPER_CASES
    [[controllers]]
    type = "relaxed"                    # or "unconstrained" (constant q, r, optional preview)
    name = "relaxed"                    # optional label, defaults to type
    N = 10
    alpha = 3.7
    reading = "bounded"                 # from READINGS, or {base = ..., field = ...};
                                        # default "paper-literal"
    [[scenarios]]
    name = "fig2"
    duration_s = 12.0
    reference = [{t = 0.0, w = [0.0, 0.0]}, {t = 0.5, w = [1.0, 0.05]}]
    bounds = [{t = 0.0, ymin = [...], ymax = [...], umin = [...], umax = [...]},
              {t = 6.0, umax = [...]}]

An inline plant table gives `A, B, C, Ts` (discrete) or `Ac, Bc, Cc, Ts` (discretised
by zero-order hold), and optional `name`, `*_names`, `*_units`.
"""

from __future__ import annotations

import hashlib
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpcbench.controllers.base import Controller
from mpcbench.controllers.relaxed import ConstantWeightMPC, RelaxedMPC
from mpcbench.formulations.relaxed import reading_from_spec
from mpcbench.model import InputError, Plant, as_matrix
from mpcbench.paper import PAPER_CASES
from mpcbench.scenario import Scenario

CONTROLLER_TYPES = ("relaxed", "unconstrained")
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")


@dataclass(frozen=True)
class ControllerSpec:
    """A controller as the study file gives it; `build` makes a fresh instance per run."""

    name: str
    type: str
    settings: dict[str, Any]

    def build(self, plant: Plant) -> Controller:
        s = self.settings
        if self.type == "relaxed":
            controller: Controller = RelaxedMPC(
                plant,
                _horizon(s, self.name),
                _setting(s, "alpha", self.name),
                reading_from_spec(s.get("reading", "paper-literal")),
            )
        else:
            controller = ConstantWeightMPC(
                plant,
                _horizon(s, self.name),
                _setting(s, "q", self.name),
                _setting(s, "r", self.name),
                preview=bool(s.get("preview", False)),
            )
        controller.name = self.name
        return controller


@dataclass(frozen=True)
class Study:
    name: str
    description: str
    plant: Plant
    scenarios: tuple[Scenario, ...]
    controllers: tuple[ControllerSpec, ...]
    paper: str | None
    source: Path | None
    sha256: str
    warnings: tuple[str, ...] = field(default_factory=tuple)


def load_study(path: Path) -> Study:
    """Read and validate a study file; raise InputError naming the bad field."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"study file {path} does not exist")
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"study file {path}: not valid TOML: {exc}") from exc
    return study_from_dict(data, source=path, sha256=hashlib.sha256(raw).hexdigest())


def study_from_dict(data: dict[str, Any], source: Path | None = None, sha256: str = "") -> Study:
    known = {"name", "description", "plant", "paper", "controllers", "scenarios"}
    unknown = set(data) - known
    if unknown:
        raise InputError(
            f"study: unknown fields {sorted(unknown)}; expected some of {sorted(known)}"
        )
    name = _check_name(_required(data, "name", "study"), "study.name")
    base_dir = source.parent if source else Path.cwd()
    plant = _plant(_required(data, "plant", "study"), base_dir)
    paper = data.get("paper")
    if paper is not None and paper not in PAPER_CASES:
        raise InputError(f"study.paper: expected one of {sorted(PAPER_CASES)}, got {paper!r}")
    controllers = tuple(_controller(c, i) for i, c in enumerate(_table_list(data, "controllers")))
    _unique([c.name for c in controllers], "controllers[].name")
    for i, spec in enumerate(controllers):
        _as_input_error(f"controllers[{i}] ({spec.name})", spec.build, plant)  # fail before running
    scenarios = tuple(
        _as_input_error(f"scenarios[{i}]", _scenario, s, i, plant)
        for i, s in enumerate(_table_list(data, "scenarios"))
    )
    _unique([s.name for s in scenarios], "scenarios[].name")
    warnings = tuple(w for s in scenarios for w in s.reachability_warnings(plant))
    return Study(
        name=name,
        description=str(data.get("description", "")),
        plant=plant,
        scenarios=scenarios,
        controllers=controllers,
        paper=paper,
        source=source,
        sha256=sha256,
        warnings=warnings,
    )


def _as_input_error(where: str, function: Any, *args: Any) -> Any:
    """Call `function`; a TypeError or ValueError from a wrongly typed value becomes an
    InputError naming `where`."""
    try:
        return function(*args)
    except InputError:
        raise
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: a value has the wrong type or form ({exc})") from exc


def _check_name(name: object, field_name: str) -> str:
    """Names become parts of file names: letters, digits and . + - _ only, no '__'."""
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name) or "__" in name:
        raise InputError(
            f"{field_name}: expected a name of letters, digits and . + - _ (no '__'), got {name!r}"
        )
    return name


def _plant(spec: Any, base_dir: Path) -> Plant:
    from plants import get_plant

    if isinstance(spec, str):
        if not spec.endswith(".py"):
            return get_plant(spec)
        path = Path(spec) if Path(spec).is_absolute() else base_dir / spec
        return get_plant(str(path))
    if not isinstance(spec, dict):
        raise InputError("study.plant: expected a plant name, a .py path or a table of matrices")
    return _as_input_error("study.plant", _inline_plant, spec)


def _inline_plant(spec: dict[str, Any]) -> Plant:
    name = _check_name(spec.get("name", "user_plant"), "study.plant.name")
    if "Ts" not in spec:
        raise InputError("study.plant.Ts: missing sampling time in seconds")
    Ts = float(spec["Ts"])
    continuous = "Ac" in spec
    keys = ("Ac", "Bc", "Cc") if continuous else ("A", "B", "C")
    for key in keys:
        if key not in spec:
            raise InputError(f"study.plant.{key}: missing (give A, B, C or Ac, Bc, Cc)")
    A, B, C = (as_matrix(spec[k], f"study.plant.{k}", (None, None)) for k in keys)
    n, nu, nr = A.shape[0], B.shape[1], C.shape[0]

    def labels(kind: str, size: int, prefix: str) -> dict[str, tuple[str, ...]]:
        names = tuple(spec.get(f"{kind}_names", [f"{prefix}{i + 1}" for i in range(size)]))
        units = tuple(spec.get(f"{kind}_units", ["-"] * size))
        return {f"{kind}_names": names, f"{kind}_units": units}

    meta = {**labels("state", n, "x"), **labels("input", nu, "u"), **labels("output", nr, "y")}
    if continuous:
        return Plant.from_continuous(name, A, B, C, Ts, **meta)
    return Plant(name=name, A=A, B=B, C=C, Ts=Ts, **meta)


def _controller(spec: dict[str, Any], index: int) -> ControllerSpec:
    where = f"controllers[{index}]"
    kind = spec.get("type")
    if kind not in CONTROLLER_TYPES:
        raise InputError(f"{where}.type: expected one of {list(CONTROLLER_TYPES)}, got {kind!r}")
    allowed = {"type", "name", "N"} | (
        {"alpha", "reading"} if kind == "relaxed" else {"q", "r", "preview"}
    )
    unknown = set(spec) - allowed
    if unknown:
        raise InputError(f"{where}: unknown fields {sorted(unknown)} for type {kind!r}")
    settings = {k: v for k, v in spec.items() if k not in ("type", "name")}
    name = _check_name(spec.get("name", kind), f"{where}.name")
    return ControllerSpec(name=name, type=kind, settings=settings)


def _scenario(spec: dict[str, Any], index: int, plant: Plant) -> Scenario:
    where = f"scenarios[{index}]"
    allowed = {"name", "duration_s", "reference", "bounds", "x0", "u0"}
    unknown = set(spec) - allowed
    if unknown:
        raise InputError(
            f"{where}: unknown fields {sorted(unknown)}; expected some of {sorted(allowed)}"
        )
    for key in ("name", "duration_s", "reference", "bounds"):
        _required(spec, key, where)
    _check_name(spec["name"], f"{where}.name")
    for key in ("reference", "bounds"):
        _table_list(spec, key, where)
    reference = [
        (_required(e, "t", f"{where}.reference[]"), _required(e, "w", f"{where}.reference[]"))
        for e in spec["reference"]
    ]
    bounds = [
        (_required(e, "t", f"{where}.bounds[]"), {k: v for k, v in e.items() if k != "t"})
        for e in spec["bounds"]
    ]
    return Scenario.from_changes(
        str(spec["name"]),
        plant,
        spec["duration_s"],
        reference,
        bounds,
        spec.get("x0"),
        spec.get("u0"),
    )


def _horizon(settings: dict[str, Any], name: str) -> int:
    N = _setting(settings, "N", name)
    if isinstance(N, bool) or not isinstance(N, int) or N < 1:
        raise InputError(f"controller {name}.N: expected a positive integer horizon, got {N!r}")
    return N


def _setting(settings: dict[str, Any], key: str, controller: str) -> Any:
    if key not in settings:
        raise InputError(f"controller {controller}.{key}: missing")
    return settings[key]


def _required(table: dict[str, Any], key: str, where: str) -> Any:
    if not isinstance(table, dict) or key not in table:
        raise InputError(f"{where}.{key}: missing")
    return table[key]


def _table_list(data: dict[str, Any], key: str, where: str = "study") -> list[dict[str, Any]]:
    value = data.get(key)
    if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
        raise InputError(f"{where}.{key}: expected a non-empty array of tables")
    return value


def _unique(names: list[str], field_name: str) -> None:
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise InputError(f"{field_name}: duplicate names {duplicates}")
