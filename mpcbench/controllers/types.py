"""Controller types by name: the fields a study may give each, their defaults, a cheap
check and the build.

    type            law                                           per backend
    relaxed         the paper's relaxed-weight law (closed form)  no (numeric paths)
    unconstrained   constant diagonal Q, R, closed form (eq. 14)  no
    alamir          condensed constrained MPC                     yes
    alamir-sparse   multi-stage constrained MPC (for HPIPM)       yes
    wang            Wang's delta-u MPC                            yes
    cvxpy-mpc       the alamir problem written in cvxpy           yes (its own solvers)
    a .py path      a law from a file (mpcbench.controllers.law_file)   no

Every type builds a law (mpcbench.law) and wraps it with the benchmark's judge
(mpcbench.judge), under the policy fields the type accepts. Every type has a role
(mpcbench.law.ROLES), which a study may override per controller; the outputs read the
role, never the type.

`check` validates every setting against the plant and builds nothing expensive, so a
study is validated before any run starts and a compiled path compiles at its run, not
at load. Errors name the controller: `controller alamir/osqp.q: expected 2 numbers`.
Adding a type is one ControllerType and one line in TYPES. Modules that import a heavy
package (cvxpy) are imported only when their type is checked or built.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mpcbench import solvers
from mpcbench.controllers.constrained import CompiledConstrainedMPC, ConstrainedMPC
from mpcbench.controllers.law_file import LawFile, is_law_file, load_law_file
from mpcbench.controllers.relaxed import CONSTANT_WEIGHT_PATHS, ConstantWeightMPC, RelaxedMPC
from mpcbench.controllers.relaxed_paths import PATHS as RELAXED_PATHS
from mpcbench.controllers.relaxed_paths import SOLVER_NAMES
from mpcbench.errors import InputError, SolverNotFound
from mpcbench.formulations.alamir import AlamirSettings, alamir_condensed
from mpcbench.formulations.alamir_sparse import alamir_sparse
from mpcbench.formulations.qp import QPFormulation
from mpcbench.formulations.relaxed import READINGS, reading_from_spec, weights_function
from mpcbench.formulations.wang import WangSettings, wang_delta_u
from mpcbench.judge import Judged, Policy
from mpcbench.law import ROLES
from mpcbench.model import Plant, check_horizon, diagonal_weights
from mpcbench.names import check_name, unique_names

DEFAULT_READING = "paper-literal"
"""The reading of a relaxed controller that names none (docs/readings.md)."""


@dataclass(frozen=True)
class ControllerSpec:
    """A controller as the study file gives it; `build` makes a fresh instance per run.

    A constrained controller is one spec per backend (`solver` set); a relaxed one is
    one spec per reading and numeric path."""

    name: str
    type: str
    settings: dict[str, Any]
    solver: str | None = None
    role_override: str | None = None
    """The study's `role` for this controller, when it sets one."""
    law_sha256: str = ""
    """For a law file: the SHA-256 its study was planned with (mpcbench.controllers.law_file)."""

    @property
    def kind(self) -> ControllerType:
        """The type: a registered one, or the law file `type` names."""
        return controller_type(self.type, self.law_sha256)

    @property
    def role(self) -> str:
        return self.role_override or self.kind.role

    @property
    def type_label(self) -> str:
        """What the controller_type column says: the type, or the law file's name."""
        return self.kind.label or self.type

    @property
    def label(self) -> str:
        return f"{self.name}/{self.solver}" if self.solver else self.name

    @property
    def solver_name(self) -> str:
        """What the solver column says: the backend, or the closed form's numeric path."""
        if self.solver:
            return self.solver
        if self.kind.paths:
            return SOLVER_NAMES.get(self.settings.get("path", "dense"), "closed-form")
        return self.kind.solver_name

    def check(self, plant: Plant) -> None:
        """Every setting valid for `plant`, or an InputError naming this controller."""
        _named(self, self.kind.check, self, plant)
        _named(self, self.policy)

    def policy(self) -> Policy:
        """The judge's policy: the type's policy fields as set, or their defaults."""
        fields = self.kind.policy_fields
        return Policy(**{key: self.settings[key] for key in fields if key in self.settings})

    def build(self, plant: Plant) -> Judged:
        """A fresh law of this controller with its judge."""
        law = _named(self, self.kind.build, self, plant)
        return Judged(
            law,
            plant,
            _named(self, self.policy),
            name=self.name,
            default_solver=self.solver_name,
            reported=self.kind.policy_fields,
        )

    def with_horizon(self, N: int) -> ControllerSpec:
        """The same controller with horizon N (a control horizon equal to N follows it)."""
        settings = {**self.settings, "N": N}
        if settings.get("Nc") == self.settings.get("N"):
            settings["Nc"] = N
        return replace(self, settings=settings)


@dataclass(frozen=True)
class ControllerType:
    fields: frozenset[str]
    """Fields a study may give besides type, name and N."""
    check: Callable[[ControllerSpec, Plant], None]
    build: Callable[[ControllerSpec, Plant], Any]
    """The law (mpcbench.law) of a checked spec."""
    role: str = "baseline"
    """Its role unless the study sets one (mpcbench.law.ROLES)."""
    policy_fields: tuple[str, ...] = ("on_law_failure",)
    """The judge's policy fields (mpcbench.judge.Policy) that apply to its answers."""
    label: str = ""
    """What the controller_type column says, when not the type's key (a law file)."""
    solver_name: str = "closed-form"
    """What the solver column says for a type that is not run per backend."""
    note: str = ""
    """A label the timing table adds to its rows (what a user of that tool writes)."""
    expand: Callable[[str, str, dict[str, Any], str], tuple[list[Any], list[str]]] | None = None
    """(name, type, settings, where) -> (specs, warnings): how one [[controllers]] table
    becomes runs; None: one spec (single_spec)."""

    def specs(
        self, name: str, kind: str, settings: dict[str, Any], where: str
    ) -> tuple[list[ControllerSpec], list[str]]:
        return (self.expand or single_spec)(name, kind, settings, where)

    per_backend: bool = False
    """One run per QP backend (`solvers = [...]`)."""
    paths: tuple[str, ...] = ()
    """Its numeric paths (the `path` field; mpcbench.controllers.relaxed_paths.SOLVER_NAMES
    names each in the solver column): a suite's `relaxed_paths` runs it on those it has."""
    stages: bool = False
    """Its QP carries the multi-stage structure (backends that need stages suit it)."""
    defaults: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    """One line for `run-study --list`."""
    exact_law: Callable[[ControllerSpec], ControllerSpec] | None = None
    """The same law computed exactly on its reference numeric path, for the benchmark's
    sensitivity check after each run (two closed loops whose x0 differ by 1e-12,
    mpcbench.metrics.sensitivity); None: the type has no such check."""
    own_solvers: Callable[[], dict[str, str]] | None = None
    """For a per-backend type whose solvers are not QP backends of solvers.REGISTRY: every
    solver name it accepts, mapped to '' where it can run here, else to why not (with the
    install hint). studyfile expands `solvers` from it the way it does from the registry."""


def horizon(spec: ControllerSpec) -> int:
    if "N" not in spec.settings:
        raise InputError("controller.N: missing")
    return check_horizon(spec.settings["N"])


def setting(spec: ControllerSpec, key: str) -> Any:
    """A setting, its type's default, or an InputError when it has neither."""
    if key in spec.settings:
        return spec.settings[key]
    defaults = spec.kind.defaults
    if key not in defaults:
        raise InputError(f"controller.{key}: missing")
    return defaults[key]


def _named(spec: ControllerSpec, function: Callable[..., Any], *args: Any) -> Any:
    """Call `function`; an InputError (or a TypeError/ValueError from a wrongly typed
    value) is raised again with the controller's label in its message."""
    try:
        return function(*args)
    except InputError as exc:
        raise type(exc)(_with_label(str(exc), spec.label)) from exc
    except (TypeError, ValueError) as exc:
        message = f"controller.{spec.type_label}: a value has the wrong type or form ({exc})"
        raise InputError(_with_label(message, spec.label)) from exc


def _with_label(message: str, label: str) -> str:
    if message.startswith(f"controller {label}"):
        return message
    if message.startswith("controller."):
        return message.replace("controller.", f"controller {label}.")
    return f"controller {label}: {message}"


# -- relaxed and unconstrained -----------------------------------------------------------


def _check_relaxed(spec: ControllerSpec, plant: Plant) -> None:
    horizon(spec)
    alpha = setting(spec, "alpha")
    if isinstance(alpha, bool) or not isinstance(alpha, int | float) or not alpha > 0:
        raise InputError(f"controller.alpha: expected a positive number, got {alpha!r}")
    if not np.isfinite(alpha):
        raise InputError(f"controller.alpha: expected a finite number, got {alpha!r}")
    weights_function(plant.nr, plant.nu, reading_from_spec(setting(spec, "reading")))
    path = setting(spec, "path")
    if path not in RELAXED_PATHS:
        raise InputError(f"controller.path: expected one of {list(RELAXED_PATHS)}, got {path!r}")


def _build_relaxed(spec: ControllerSpec, plant: Plant) -> RelaxedMPC:
    return RelaxedMPC(
        plant,
        horizon(spec),
        setting(spec, "alpha"),
        reading_from_spec(setting(spec, "reading")),
        path=setting(spec, "path"),
    )


def _exact_dense_relaxed(spec: ControllerSpec) -> ControllerSpec:
    """The relaxed law of `spec` in exact arithmetic on the dense path."""
    reading = setting(spec, "reading")
    table = dict(reading) if isinstance(reading, dict) else {"base": reading}
    table["arithmetic"] = "exact"
    return replace(spec, settings={**spec.settings, "path": "dense", "reading": table})


def flag(spec: ControllerSpec, key: str) -> bool:
    """A true/false setting; anything else (such as the string "no") is an InputError."""
    value = setting(spec, key)
    if not isinstance(value, bool):
        raise InputError(f"controller.{key}: expected true or false, got {value!r}")
    return value


def _check_unconstrained(spec: ControllerSpec, plant: Plant) -> None:
    horizon(spec)
    flag(spec, "preview")
    diagonal_weights(plant, setting(spec, "q"), setting(spec, "r"))
    path = setting(spec, "path")
    if path not in CONSTANT_WEIGHT_PATHS:
        raise InputError(
            f"controller.path: expected one of {list(CONSTANT_WEIGHT_PATHS)}, got {path!r}"
        )


def _build_unconstrained(spec: ControllerSpec, plant: Plant) -> ConstantWeightMPC:
    return ConstantWeightMPC(
        plant,
        horizon(spec),
        setting(spec, "q"),
        setting(spec, "r"),
        preview=flag(spec, "preview"),
        path=setting(spec, "path"),
    )


# -- constrained --------------------------------------------------------------------------

SOFT_FIELDS = frozenset({"soft_outputs", "slack_l1", "slack_l2"})
WANG_FIELDS = frozenset({"Nc", "dumin", "dumax"})
CONSTRAINED_FIELDS = frozenset(
    {"q", "r", "preview", "solvers", "warm_start", "fallback", "on_inaccurate", "solver_options"}
)
QP_POLICY_FIELDS = ("fallback", "on_inaccurate")
CONSTRAINED_DEFAULTS: dict[str, Any] = {
    "preview": False,
    "soft_outputs": False,
    "solvers": "installed",
    "warm_start": True,
    "fallback": "shifted-plan",
    "on_inaccurate": "fallback",
    "solver_options": {},
}


def _formulation_settings(spec: ControllerSpec, plant: Plant) -> AlamirSettings | WangSettings:
    N, s = horizon(spec), spec.settings
    q, r = setting(spec, "q"), setting(spec, "r")
    if spec.type == "wang":
        return WangSettings.checked(plant, N, q, r, **{k: s[k] for k in WANG_FIELDS if k in s})
    return AlamirSettings.checked(plant, N, q, r, **{k: s[k] for k in SOFT_FIELDS if k in s})


def solver_options(spec: ControllerSpec, solver: str) -> dict[str, object]:
    """The spec's options for `solver` from its table of tables by solver name."""
    options = setting(spec, "solver_options")
    if not isinstance(options, dict):
        raise InputError(
            f"controller.solver_options: expected a table of options per solver, got {options!r}"
        )
    return options.get(solver, {})


def _backend(spec: ControllerSpec) -> solvers.Backend:
    assert spec.solver is not None, "a constrained spec names its backend"
    warm_start = setting(spec, "warm_start")
    if not isinstance(warm_start, bool):
        raise InputError(f"controller.warm_start: expected true or false, got {warm_start!r}")
    return solvers.make_backend(spec.solver, warm_start, solver_options(spec, spec.solver))


def _check_constrained(spec: ControllerSpec, plant: Plant) -> None:
    flag(spec, "preview")
    flag(spec, "soft_outputs")
    _formulation_settings(spec, plant)
    _backend(spec)
    if solvers.REGISTRY[spec.solver].needs_stages and not TYPES[spec.type].stages:
        raise InputError(
            f"controller.solvers: {spec.solver} needs the sparse multi-stage formulation; "
            'use type = "alamir-sparse"'
        )


def _build_constrained(spec: ControllerSpec, plant: Plant) -> ConstrainedMPC:
    """The law on its backend: a backend of the compiled tier runs the whole step."""
    _check_constrained(spec, plant)
    backend = _backend(spec)
    law = CompiledConstrainedMPC if getattr(backend, "tier", "") == "compiled" else ConstrainedMPC
    return law(plant, formulation(spec, plant), backend, preview=flag(spec, "preview"))


def _cvxpy_mpc() -> Any:
    """The cvxpy-mpc subpackage, imported when a cvxpy-mpc controller is checked or built."""
    return importlib.import_module("mpcbench.controllers.cvxpy_mpc")


def _cvxpy_solver_status() -> dict[str, str]:
    return _cvxpy_mpc().solver_status()


def _check_cvxpy_mpc(spec: ControllerSpec, plant: Plant) -> None:
    """Settings as for alamir, the policies, the solver and its options; no cvxpy build."""
    flag(spec, "preview")
    flag(spec, "soft_outputs")
    flag(spec, "warm_start")
    _formulation_settings(spec, plant)
    cvxpy_mpc = _cvxpy_mpc()
    solver = cvxpy_mpc.check_solver(spec.solver)
    cvxpy_mpc.solver_settings(solver, solver_options(spec, solver))


def _build_cvxpy_mpc(spec: ControllerSpec, plant: Plant) -> Any:
    _check_cvxpy_mpc(spec, plant)
    settings = _formulation_settings(spec, plant)
    assert isinstance(settings, AlamirSettings) and spec.solver is not None
    return _cvxpy_mpc().CvxpyMPC(
        plant,
        settings,
        spec.solver,
        preview=flag(spec, "preview"),
        warm_start=flag(spec, "warm_start"),
        options=solver_options(spec, spec.solver),
    )


FORMULATIONS: dict[str, Callable[[Plant, Any], QPFormulation]] = {
    "alamir": alamir_condensed,
    "alamir-sparse": alamir_sparse,
    "wang": wang_delta_u,
}
_BUILT: dict[tuple[object, ...], QPFormulation] = {}
"""Formulations already built: every backend of a controller (and every repeat) solves
the same QP, and building it symbolically costs far more than a run at large N. A
formulation is read-only once built (each controller makes its own step buffer)."""


def formulation(spec: ControllerSpec, plant: Plant) -> QPFormulation:
    """The QP of a constrained spec, built once per (type, settings, plant)."""
    settings = _formulation_settings(spec, plant)
    key = (
        spec.type,
        repr(settings.as_dict()),
        plant.Ts,
        *(m.tobytes() + str(m.shape).encode() for m in (plant.A, plant.B, plant.C)),
    )
    if key not in _BUILT:
        if len(_BUILT) > 64:
            _BUILT.clear()
        _BUILT[key] = FORMULATIONS[spec.type](plant, settings)
    return _BUILT[key]


# -- expansion: a study's [[controllers]] table into specs ------------------------------


def single_spec(
    name: str, kind: str, settings: dict[str, Any], where: str
) -> tuple[list[ControllerSpec], list[str]]:
    """One controller, one spec."""
    return [ControllerSpec(name=name, type=kind, settings=settings)], []


def backend_specs(
    name: str, kind: str, settings: dict[str, Any], where: str
) -> tuple[list[ControllerSpec], list[str]]:
    """One spec per backend of `solvers` (with `solver_options` per backend), and a
    warning per backend that "installed" skips."""
    names, warnings = _backend_names(settings.get("solvers", "installed"), kind, where)
    options = settings.get("solver_options", {})
    if not isinstance(options, dict) or not all(isinstance(v, dict) for v in options.values()):
        raise InputError(f"{where}.solver_options: expected tables of options per solver")
    unused = sorted(set(options) - set(names))
    if unused:
        raise InputError(f"{where}.solver_options: {unused} are not among the solvers {names}")
    specs = [ControllerSpec(name=name, type=kind, settings=settings, solver=b) for b in names]
    return specs, [f"controller {name}: {w}" for w in warnings]


def relaxed_specs(
    name: str, kind: str, settings: dict[str, Any], where: str
) -> tuple[list[ControllerSpec], list[str]]:
    """One spec per reading and numeric path. `reading = "all"` (every named reading) or a
    list of names gives one controller per reading, named after it."""
    readings = settings.get("reading", DEFAULT_READING)
    if readings == "all" or isinstance(readings, list):
        names = list(READINGS) if readings == "all" else readings
        if not names or any(not isinstance(r, str) or r not in READINGS for r in names):
            raise InputError(f'{where}.reading: expected "all" or names from {list(READINGS)}')
        unique_names(names, f"{where}.reading")
        specs = [
            spec
            for reading in names
            for spec in relaxed_specs(
                check_name(reading, f"{where}.reading"),
                kind,
                {**settings, "reading": reading},
                where,
            )[0]
        ]
        return specs, []
    return path_specs(name, kind, settings, where)


def path_specs(
    name: str, kind: str, settings: dict[str, Any], where: str
) -> tuple[list[ControllerSpec], list[str]]:
    """One spec per numeric path of `path` (one name or a list of the type's paths)."""
    allowed = controller_type(kind).paths
    paths = settings.get("path", "dense")
    paths = [paths] if isinstance(paths, str) else paths
    if not isinstance(paths, list) or not paths or any(p not in allowed for p in paths):
        raise InputError(f"{where}.path: expected one or a list of {list(allowed)}")
    unique_names(paths, f"{where}.path")
    specs = [
        ControllerSpec(
            name=name,
            type=kind,
            settings={**settings, "path": p},
            solver=SOLVER_NAMES[p] if len(paths) > 1 else None,
        )
        for p in paths
    ]
    return specs, []


def _backend_names(value: Any, kind: str, where: str) -> tuple[list[str], list[str]]:
    """Explicit names must be installed (SolverNotFound otherwise); "installed" takes the
    backends that suit the formulation and reports the missing ones. A type with solvers
    of its own (`ControllerType.own_solvers`, such as cvxpy-mpc) takes them from there."""
    own_solvers = controller_type(kind).own_solvers
    if own_solvers is not None:
        return _own_solver_names(value, own_solvers(), where)
    if value == "installed":
        suits = [
            name
            for name, info in solvers.REGISTRY.items()
            if info.needs_stages == controller_type(kind).stages
        ]
        missing = solvers.missing()
        names = [name for name in suits if name not in missing]
        warnings = [
            f"solver {n} skipped: not installed ({missing[n]})" for n in suits if n in missing
        ]
        if not names:
            raise InputError(f"{where}.solvers: none of {suits} is installed")
        return names, warnings
    for name in _name_list(value, where):
        if name not in solvers.REGISTRY:
            raise InputError(
                f"{where}.solvers: unknown solver {name!r}; expected some of "
                f"{list(solvers.REGISTRY)}"
            )
        if not solvers.is_installed(name):
            try:
                solvers.make_backend(name)  # raises SolverNotFound with the install hint
            except SolverNotFound as exc:
                raise SolverNotFound(f"{where}.solvers: {exc}") from exc
    return list(value), []


def _name_list(value: Any, where: str) -> list[str]:
    """An explicit `solvers` list: non-empty, names, no repeats."""
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise InputError(f'{where}.solvers: expected "installed" or a list of solver names')
    unique_names(value, f"{where}.solvers")
    return value


def _own_solver_names(
    value: Any, status: dict[str, str], where: str
) -> tuple[list[str], list[str]]:
    """`_backend_names` for solvers that are not QP backends: `status` maps every name the
    type accepts to '' (usable here) or to why not, with the install hint."""
    if value == "installed":
        names = [name for name, why in status.items() if not why]
        warnings = [f"solver {name} skipped: {why}" for name, why in status.items() if why]
        if not names:
            raise InputError(f"{where}.solvers: none of {list(status)} can run here")
        return names, warnings
    for name in _name_list(value, where):
        if name not in status:
            raise InputError(f"{where}.solvers: expected some of {list(status)}, got {name!r}")
        if status[name]:
            raise SolverNotFound(f"{where}.solvers: {name} cannot run here: {status[name]}")
    return list(value), []


TYPES: dict[str, ControllerType] = {
    "relaxed": ControllerType(
        frozenset({"alpha", "reading", "path", "on_law_failure"}),
        _check_relaxed,
        _build_relaxed,
        defaults={"reading": DEFAULT_READING, "path": "dense", "on_law_failure": "fallback"},
        description="the paper's relaxed-cost law: unconstrained QP, weights recomputed each step",
        exact_law=_exact_dense_relaxed,
        role="candidate",
        expand=relaxed_specs,
        paths=tuple(RELAXED_PATHS),
    ),
    "unconstrained": ControllerType(
        frozenset({"q", "r", "preview", "path", "on_law_failure"}),
        _check_unconstrained,
        _build_unconstrained,
        defaults={"preview": False, "path": "dense"},
        description="the same cost with constant weights q, r, no constraints "
        "(path: dense numpy or compiled C)",
        expand=path_specs,
        paths=CONSTANT_WEIGHT_PATHS,
    ),
    "alamir": ControllerType(
        CONSTRAINED_FIELDS | SOFT_FIELDS,
        _check_constrained,
        _build_constrained,
        per_backend=True,
        expand=backend_specs,
        defaults=CONSTRAINED_DEFAULTS,
        role="constrained",
        policy_fields=QP_POLICY_FIELDS,
        description="condensed constrained MPC (Alamir), one run per QP backend",
    ),
    "alamir-sparse": ControllerType(
        CONSTRAINED_FIELDS | SOFT_FIELDS,
        _check_constrained,
        _build_constrained,
        per_backend=True,
        expand=backend_specs,
        stages=True,
        defaults=CONSTRAINED_DEFAULTS,
        role="constrained",
        policy_fields=QP_POLICY_FIELDS,
        description="sparse (multi-stage) constrained MPC, for stage-structured backends",
    ),
    "wang": ControllerType(
        CONSTRAINED_FIELDS | WANG_FIELDS,
        _check_constrained,
        _build_constrained,
        per_backend=True,
        expand=backend_specs,
        defaults=CONSTRAINED_DEFAULTS,
        role="constrained",
        policy_fields=QP_POLICY_FIELDS,
        description="Wang's delta-u constrained MPC (augmented model), one run per QP backend",
    ),
    "cvxpy-mpc": ControllerType(
        CONSTRAINED_FIELDS | SOFT_FIELDS,
        _check_cvxpy_mpc,
        _build_cvxpy_mpc,
        per_backend=True,
        expand=backend_specs,
        defaults=CONSTRAINED_DEFAULTS,
        role="constrained",
        policy_fields=QP_POLICY_FIELDS,
        own_solvers=_cvxpy_solver_status,
        note="the cvxpy user's path",
        description="constrained MPC written as a cvxpy user would (cvxpy, cvxpygen)",
    ),
}


def controller_type(name: str, law_sha256: str = "") -> ControllerType:
    """The type `name`: a registered one, or the law file at the (resolved) path `name`
    (with `law_sha256`: the content it must still have)."""
    if name in TYPES:
        return TYPES[name]
    if is_law_file(name):
        return _file_type(load_law_file(name, law_sha256))
    raise InputError(
        f"controller.type: expected one of {list(TYPES)} or a law file (.py), got {name!r}"
    )


def check_role(role: object, where: str) -> str:
    if role not in ROLES:
        raise InputError(f"{where}.role: expected one of {list(ROLES)}, got {role!r}")
    return str(role)


_FILE_TYPES: dict[tuple[str, str], ControllerType] = {}
FILE_POLICY_FIELDS = ("on_law_failure", *QP_POLICY_FIELDS)
"""A law file may answer with its weights or with a QP: every policy applies."""


def _file_type(law_file: LawFile) -> ControllerType:
    """The ControllerType of a loaded law file (one per file content)."""
    key = (str(law_file.path), law_file.sha256)
    if key not in _FILE_TYPES:
        _FILE_TYPES[key] = ControllerType(
            frozenset(law_file.fields) | set(FILE_POLICY_FIELDS),
            lambda spec, plant: law_file.check(spec.settings, plant),
            lambda spec, plant: law_file.build(spec.settings, plant),
            defaults=law_file.defaults,
            description=law_file.description,
            role=law_file.role,
            label=law_file.path.name,
            solver_name=law_file.solver,
            policy_fields=FILE_POLICY_FIELDS,
        )
    return _FILE_TYPES[key]
