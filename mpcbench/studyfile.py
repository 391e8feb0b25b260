"""Study files (TOML): one plant, its scenarios and the controllers to compare.

    name = "paper_tape"                 # results land in results/<name>/
    plant = "tape_transport"            # bundled name, a .toml or .py file, or a table
    paper = "tape"                      # optional: key of mpcbench.paper.PAPER_CASES
    [[controllers]]
    type = "<a type>"                   # a registered type (run-study --list), or a law
                                        # file "laws/my_law.py" (relative to this file;
                                        # mpcbench.controllers.law_file)
    role = "candidate"                  # optional: candidate, constrained or baseline
                                        # (default: the type's; mpcbench.law.ROLES)
    name = "mine"                       # optional label, defaults to the type
    N = 10
    q = [10.0, 100.0]                   # the type's own fields (docs/studies.md)
    r = [1.0, 1.0]
    solvers = "installed"               # a per-backend type: or a list; one run each
    on_law_failure = "fallback"         # the judge's policies (mpcbench.judge.Policy)
    fallback = "shifted-plan"           # (those the type's answers are judged by)
    [controllers.solver_options.osqp]   # a backend's own options (tolerances, limits)
    eps_abs = 1e-9
    [timing]                            # optional (docs/timing.md)
    warmup_steps = 5                    # untimed steps before each recorded run
    repeat = 1                          # record each run K times; spread in metrics.csv
    [[scenarios]]
    name = "fig2"
    duration_s = 12.0
    reference = [{t = 0.0, w = [0.0, 0.0]}, {t = 0.5, w = [1.0, 0.05]}]
    bounds = [{t = 0.0, ymin = [...], ymax = [...], umin = [...], umax = [...]},
              {t = 6.0, umax = [...]}]

`solvers = "installed"` runs every installed backend that suits the formulation (a
backend that needs stage structure only where the QP has it); a missing backend is then
skipped with a warning, while one named explicitly must be installed.

An inline plant table has the fields of a TOML plant file (mpcbench.plants.plant_file):
`A, B, C, Ts` (discrete) or `Ac, Bc, Cc, Ts` (discretised by zero-order hold), and
optional `name`, `description`, `D` (zeros), `*_names`, `*_units` and `bounds`.
"""

from __future__ import annotations

import hashlib
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mpcbench.claims import Claim, claims_from_tables
from mpcbench.controllers.law_file import is_law_file, load_law_file
from mpcbench.controllers.types import (
    TYPES,
    ControllerSpec,
    check_role,
    controller_type,
)
from mpcbench.errors import InputError
from mpcbench.model import Plant
from mpcbench.names import check_name, unique_names
from mpcbench.paper import PAPER_CASES
from mpcbench.plants import get_plant
from mpcbench.plants.plant_file import plant_from_table
from mpcbench.scenario import MAX_STEPS, Scenario

COMMON_FIELDS = {"type", "name", "N", "role"}
SUMMARY_KINDS = ("default", "readings")
MAX_REPEAT = 1000
"""Largest `repeat`: every repeat keeps its trajectory until the run ends (timing pools
them all), and 1000 repeats of one 120-step paper_tape run (alamir on OSQP) take about
25 s here, so the study's 90 runs most of an hour."""
TIMING_LIMITS = {
    "warmup_steps": (0, MAX_STEPS, "mpcbench.scenario.MAX_STEPS, the longest scenario"),
    "repeat": (1, MAX_REPEAT, "mpcbench.studyfile.MAX_REPEAT"),
}
"""Lowest and highest value of each timing field, and where the highest comes from. A
warm-up longer than a scenario is cut to its length (`RunItem.timing` says so)."""


@dataclass(frozen=True)
class Timing:
    """How runs are timed; `run-study --repeat/--warmup` override the study's values."""

    warmup_steps: int = 5
    """Untimed closed-loop steps before each recorded run (then the controller is reset)."""
    repeat: int = 1
    """Each run is recorded this many times; timing statistics pool all of them."""


def timing_from_dict(data: object, where: str = "study.timing") -> Timing:
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a table with warmup_steps and/or repeat")
    unknown = set(data) - {"warmup_steps", "repeat"}
    if unknown:
        raise InputError(f"{where}: unknown fields {sorted(unknown)}")
    timing = Timing(**data)
    check_timing(timing, where)
    return timing


def check_timing(timing: Timing, where: str) -> None:
    for key in TIMING_LIMITS:
        check_timing_value(key, getattr(timing, key), f"{where}.{key}")


def check_timing_value(key: str, value: object, where: str) -> None:
    """`value` of the timing field `key` an integer within TIMING_LIMITS, or an InputError:
    an unbounded repeat or warm-up would run until killed."""
    low, high, source = TIMING_LIMITS[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise InputError(f"{where}: expected an integer >= {low}, got {value!r}")
    if value > high:
        raise InputError(f"{where}: {value} is above the supported maximum {high} ({source})")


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
    timing: Timing = field(default_factory=lambda: Timing())
    summary: str = "default"
    """'readings': summary.md opens with the readings audit table."""
    claims: tuple[Claim, ...] = ()
    """What the study's laws are claimed to do, to be judged (mpcbench.claims)."""


@dataclass(frozen=True)
class Suite:
    """Several studies run with one timing and written to one results folder:

    name = "bench_paper"
    description = "..."
    suite = ["paper_tape.toml", "paper_jet.toml"]   # paths relative to this file
    [timing]
    repeat = 5
    """

    name: str
    description: str
    studies: tuple[Study, ...]
    timing: Timing
    source: Path
    sha256: str


def read_file(path: Path) -> tuple[dict[str, Any], str]:
    """The TOML table of a study file and the SHA-256 of its bytes, read once."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"study file {path}: is a directory, expected a .toml file")
    if not path.is_file():
        raise InputError(f"study file {path} does not exist")
    raw = path.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8-sig"))  # an editor's byte-order mark is fine
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"study file {path}: not valid TOML: {exc}") from exc
    return data, hashlib.sha256(raw).hexdigest()


def kind_of(data: dict[str, Any], path: Path | str = "study file") -> str:
    """The file's kind: its `kind` field; without one, "suite" when it lists studies
    (`suite = [...]`), else "study". Which kinds exist is mpcbench.kinds.KINDS's to say."""
    kind = data.get("kind", "suite" if "suite" in data else "study")
    if not isinstance(kind, str):
        raise InputError(f"{path}: kind: expected a string, got {kind!r}")
    return kind


def load_study(path: Path) -> Study:
    """Read and validate a study file; raise InputError naming the bad field."""
    loaded = load_study_or_suite(path)
    if isinstance(loaded, Suite):
        raise InputError(f"study file {path}: is a suite (it has a 'suite' list)")
    return loaded


def load_study_or_suite(path: Path) -> Study | Suite:
    data, sha256 = read_file(path)
    return study_from_file(Path(path), data, sha256)


def study_from_file(path: Path, data: dict[str, Any], sha256: str) -> Study | Suite:
    """A study or a suite from a file already read (`read_file`)."""
    kind = kind_of(data, path)
    if kind == "suite":
        return suite_from_dict({k: v for k, v in data.items() if k != "kind"}, path, sha256)
    if kind != "study":
        raise InputError(f"study file {path}: is a {kind} file, not a study")
    return study_from_dict({k: v for k, v in data.items() if k != "kind"}, path, sha256)


def suite_from_dict(data: dict[str, Any], source: Path, sha256: str) -> Suite:
    unknown = set(data) - {"name", "description", "suite", "timing", "relaxed_paths"}
    if unknown:
        raise InputError(f"suite: unknown fields {sorted(unknown)}")
    files = data.get("suite")
    if not isinstance(files, list) or not files or not all(isinstance(f, str) for f in files):
        raise InputError("suite.suite: expected a non-empty list of study file paths")
    timing = timing_from_dict(data.get("timing", {}), "suite.timing")
    studies = tuple(replace(load_study(source.parent / f), timing=timing) for f in files)
    if "relaxed_paths" in data:
        studies = tuple(_with_paths(s, data["relaxed_paths"]) for s in studies)
    unique_names([s.name for s in studies], "suite.suite (study names)")
    return Suite(
        name=check_name(_required(data, "name", "suite"), "suite.name"),
        description=str(data.get("description", "")),
        studies=studies,
        timing=timing,
        source=source,
        sha256=sha256,
    )


def study_from_dict(data: dict[str, Any], source: Path | None = None, sha256: str = "") -> Study:
    known = {"name", "description", "plant", "paper", "controllers", "scenarios", "timing"}
    known |= {"scenarios_from", "summary", "claims", "claims_from"}
    unknown = set(data) - known
    if unknown:
        raise InputError(
            f"study: unknown fields {sorted(unknown)}; expected some of {sorted(known)}"
        )
    name = check_name(_required(data, "name", "study"), "study.name")
    base_dir = source.parent if source else Path.cwd()
    plant = _plant(_required(data, "plant", "study"), base_dir)
    paper = data.get("paper")
    if paper is not None and paper not in PAPER_CASES:
        raise InputError(f"study.paper: expected one of {sorted(PAPER_CASES)}, got {paper!r}")
    tables = _table_list(data, "controllers")
    expanded = [_controllers(c, i, base_dir) for i, c in enumerate(tables)]
    unique_names(
        [n for specs, _ in expanded for n in dict.fromkeys(s.name for s in specs)],
        "controllers[].name",
    )
    controllers = tuple(spec for specs, _ in expanded for spec in specs)
    solver_warnings = tuple(w for _, warnings in expanded for w in warnings)
    for spec in controllers:
        spec.check(plant)  # fail before running; builds nothing
    scenario_tables = _scenario_tables(data, base_dir)
    scenarios = tuple(
        _as_input_error(f"scenarios[{i}]", _scenario, s, i, plant)
        for i, s in enumerate(scenario_tables)
    )
    summary = data.get("summary", "default")
    if summary not in SUMMARY_KINDS:
        raise InputError(f"study.summary: expected one of {list(SUMMARY_KINDS)}, got {summary!r}")
    unique_names([s.name for s in scenarios], "scenarios[].name")
    claims = claims_from_tables(_claim_tables(data, base_dir), {c.name for c in controllers})
    warnings = solver_warnings + tuple(w for s in scenarios for w in s.reachability_warnings(plant))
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
        timing=timing_from_dict(data.get("timing", {})),
        summary=summary,
        claims=claims,
    )


def _claim_tables(data: dict[str, Any], base_dir: Path) -> list[Any]:
    """The study's [[claims]], or those of the study file named by `claims_from` (the
    paper's claims, written once in the paper's study files); none when it gives neither."""
    if "claims_from" not in data:
        return list(data.get("claims", []))
    if "claims" in data:
        raise InputError("study: give either claims or claims_from, not both")
    path = base_dir / str(data["claims_from"])
    if not path.is_file():
        raise InputError(f"study.claims_from: {path} does not exist")
    return list(read_file(path)[0].get("claims", []))


def _scenario_tables(data: dict[str, Any], base_dir: Path) -> list[dict[str, Any]]:
    """The study's [[scenarios]], or those of the study file named by `scenarios_from`
    (so a readings study runs exactly the paper study's scenarios)."""
    if "scenarios_from" not in data:
        return _table_list(data, "scenarios")
    if "scenarios" in data:
        raise InputError("study: give either scenarios or scenarios_from, not both")
    path = base_dir / str(data["scenarios_from"])
    if not path.is_file():
        raise InputError(f"study.scenarios_from: {path} does not exist")
    return _table_list(read_file(path)[0], "scenarios", f"{path.name}")


def _as_input_error(where: str, function: Any, *args: Any) -> Any:
    """Call `function`; a TypeError or ValueError from a wrongly typed value becomes an
    InputError naming `where`."""
    try:
        return function(*args)
    except InputError:
        raise
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: a value has the wrong type or form ({exc})") from exc


def _plant(spec: Any, base_dir: Path) -> Plant:
    """A bundled plant, one from a .toml or .py file (a relative path starts at the study
    file's folder), or an inline table; its name becomes part of file names, so it
    follows the name rule whatever its source."""
    if isinstance(spec, str):
        if not spec.endswith((".toml", ".py")):
            return get_plant(spec)
        path = Path(spec) if Path(spec).is_absolute() else base_dir / spec
        plant = get_plant(str(path))
        in_toml = spec.endswith(".toml")  # the name is a field of the file, or code's
        check_name(
            plant.name,
            f"plant: {path}: name" if in_toml else f"study.plant ({path.name}): Plant.name",
        )
        return plant
    if not isinstance(spec, dict):
        raise InputError(
            "study.plant: expected a plant name, a .toml or .py path or a table of matrices"
        )
    plant = _as_input_error("study.plant", plant_from_table, spec, "study.plant")
    check_name(plant.name, "study.plant.name")
    return plant


def _controllers(
    spec: dict[str, Any], index: int, base_dir: Path
) -> tuple[list[ControllerSpec], list[str]]:
    """The specs of one [[controllers]] table (one per backend) and skip warnings. A
    `type` ending in .py is a law file, relative to the study file's folder."""
    where = f"controllers[{index}]"
    kind = spec.get("type")
    if isinstance(kind, str) and is_law_file(kind):
        kind = str(Path(kind) if Path(kind).is_absolute() else (base_dir / kind).resolve())
    elif kind not in TYPES:
        raise InputError(
            f"{where}.type: expected one of {list(TYPES)} or a law file (.py), got {kind!r}"
        )
    controller_kind = controller_type(kind)
    unknown = set(spec) - COMMON_FIELDS - controller_kind.fields
    if unknown:
        label = controller_kind.label or kind
        raise InputError(f"{where}: unknown fields {sorted(unknown)} for type {label!r}")
    settings = {k: v for k, v in spec.items() if k not in ("type", "name", "role")}
    name = check_name(spec.get("name", controller_kind.label or kind), f"{where}.name")
    where = f"controller {name}"
    role = check_role(spec["role"], where) if "role" in spec else None
    specs, warnings = controller_kind.specs(name, kind, settings, where)
    sha256 = load_law_file(kind).sha256 if is_law_file(kind) else ""  # pinned for the runs
    return [replace(s, role_override=role, law_sha256=sha256) for s in specs], warnings


def _with_paths(study: Study, paths: Any) -> Study:
    """The study with each controller that has numeric paths (ControllerType.paths) run
    on every path of `paths` that its type has."""
    controllers: list[ControllerSpec] = []
    expanded_names: set[tuple[str, str]] = set()
    known = [p for kind in TYPES.values() for p in kind.paths]
    if not isinstance(paths, list) or not paths or any(p not in known for p in paths):
        raise InputError(f"suite.relaxed_paths: expected a list of {list(dict.fromkeys(known))}")
    for spec in study.controllers:
        own = [p for p in paths if p in spec.kind.paths]
        if not own:
            controllers.append(spec)
            continue
        key = (spec.name, repr(spec.settings.get("reading")))
        if key in expanded_names:  # already expanded from another of its paths
            continue
        expanded_names.add(key)
        settings = {**spec.settings, "path": own}
        specs, _ = spec.kind.specs(spec.name, spec.type, settings, "suite.relaxed_paths")
        for expanded in specs:
            expanded.check(study.plant)
        controllers += specs
    return replace(study, controllers=tuple(controllers))


def _scenario(spec: dict[str, Any], index: int, plant: Plant) -> Scenario:
    where = f"scenarios[{index}]"
    allowed = {"name", "duration_s", "reference", "bounds", "x0", "u0"}
    unknown = set(spec) - allowed
    if unknown:
        raise InputError(
            f"{where}: unknown fields {sorted(unknown)}; expected some of {sorted(allowed)}"
        )
    for key in ("name", "duration_s", "reference"):
        _required(spec, key, where)
    check_name(spec["name"], f"{where}.name")
    spec = {"bounds": [{"t": 0.0}], **spec}  # without bounds: the plant's default bounds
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


def _required(table: dict[str, Any], key: str, where: str) -> Any:
    if not isinstance(table, dict) or key not in table:
        raise InputError(f"{where}.{key}: missing")
    return table[key]


def _table_list(data: dict[str, Any], key: str, where: str = "study") -> list[dict[str, Any]]:
    value = data.get(key)
    if not isinstance(value, list) or not value or not all(isinstance(v, dict) for v in value):
        raise InputError(f"{where}.{key}: expected a non-empty array of tables")
    return value
