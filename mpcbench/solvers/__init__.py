"""Registry of QP backends: one module each, constructed by name.

A backend whose package is missing is listed by `missing()` with its install hint;
asking for it by name raises SolverNotFound with that hint. Each backend module declares
whether it is deterministic run to run (`DETERMINISTIC`, and the measured `SPREAD` where
it is not; `nondeterministic()`).
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from mpcbench.errors import CompilerUnavailable, SolverNotFound
from mpcbench.toolchain import find_compiler

if TYPE_CHECKING:  # the backends' protocol imports mpcbench.qp and its numba kernels
    from mpcbench.solvers.base import Backend


@dataclass(frozen=True)
class BackendInfo:
    name: str
    module: str
    cls: str
    requires: tuple[str, ...]
    install: str
    description: str
    casadi_plugin: str | None = None
    """For backends behind casadi.conic: the plugin that the casadi build must have."""
    needs_stages: bool = False
    """Needs the multi-stage structure (QPShape.stages) of a sparse formulation."""
    needs_compiler: bool = False
    """Builds native code at its first run: without a C compiler it is not installed."""


REGISTRY: dict[str, BackendInfo] = {
    info.name: info
    for info in (
        BackendInfo(
            "osqp",
            "osqp_",
            "OSQPBackend",
            ("osqp",),
            'pip install "mpcbench[osqp]"',
            "OSQP (ADMM, sparse), warm-started with x and y",
        ),
        BackendInfo(
            "proxsuite",
            "proxsuite_",
            "ProxSuiteBackend",
            ("proxsuite",),
            'pip install "mpcbench[proxsuite]"',
            "ProxSuite ProxQP dense, with update",
        ),
        BackendInfo(
            "qpalm",
            "qpalm_",
            "QPALMBackend",
            ("qpalm",),
            'pip install "mpcbench[qpalm]"',
            "QPALM (proximal augmented Lagrangian), updated per step, warm-started with x and y",
        ),
        BackendInfo(
            "cvxpy-osqp",
            "cvxpy_",
            "CvxpyBackend",
            ("cvxpy", "osqp"),
            'pip install "mpcbench[cvxpy]"',
            "cvxpy parametrised problem, OSQP behind it",
        ),
        BackendInfo(
            "cvxpy-clarabel",
            "cvxpy_",
            "CvxpyBackend",
            ("cvxpy", "clarabel"),
            'pip install "mpcbench[cvxpy]"',
            "cvxpy parametrised problem, Clarabel behind it",
        ),
        BackendInfo(
            "daqp",
            "daqp_",
            "DAQPBackend",
            ("daqp",),
            'pip install "mpcbench[daqp]"',
            "DAQP dual active set",
        ),
        BackendInfo(
            "daqp-compiled",
            "daqp_compiled",
            "DAQPCompiledBackend",
            ("numpy",),
            "set CC to a C compiler, or install gcc",
            "DAQP's C solver and the QP data map in one native call per step (compiled tier)",
            needs_compiler=True,
        ),
        BackendInfo(
            "quadprog",
            "quadprog_",
            "QuadprogBackend",
            ("quadprog",),
            'pip install "mpcbench[quadprog]"',
            "Goldfarb-Idnani dual active set",
        ),
        BackendInfo(
            "qpoases",
            "casadi_conic",
            "CasadiConicBackend",
            ("casadi",),
            "pip install casadi",
            "qpOASES through casadi.conic (dense)",
            "qpoases",
        ),
        BackendInfo(
            "hpipm",
            "casadi_conic",
            "CasadiConicBackend",
            ("casadi",),
            "pip install casadi",
            "HPIPM through casadi.conic (needs the sparse multi-stage formulation)",
            "hpipm",
            needs_stages=True,
        ),
        BackendInfo(
            "piqp",
            "casadi_conic",
            "CasadiConicBackend",
            ("casadi",),
            "pip install casadi",
            "PIQP (proximal interior point) through casadi.conic; set up anew every call",
            "piqp",
        ),
        BackendInfo(
            "hildreth",
            "hildreth",
            "HildrethBackend",
            ("numba",),
            "pip install numba",
            "Hildreth's dual coordinate ascent as in Wang (2009)",
        ),
    )
}


def is_installed(name: str) -> bool:
    info = _info(name)
    if not all(importlib.util.find_spec(package) is not None for package in info.requires):
        return False
    if info.needs_compiler and not _has_compiler():
        return False
    if info.casadi_plugin is not None:
        import casadi

        return bool(casadi.has_conic(info.casadi_plugin))
    return True


def _has_compiler() -> bool:
    try:
        find_compiler()
    except CompilerUnavailable:
        return False
    return True


def installed() -> list[str]:
    """Names of the backends whose packages import here, in registry order."""
    return [name for name in REGISTRY if is_installed(name)]


def missing() -> dict[str, str]:
    """Backends that cannot run here, with their install hints."""
    return {name: info.install for name, info in REGISTRY.items() if not is_installed(name)}


def nondeterministic() -> dict[str, str]:
    """Installed backends whose module declares `DETERMINISTIC = False`, each with the
    spread it measured (`SPREAD`): their non-timing results may differ from one run to
    the next. Every other backend gives the same bytes run to run
    (tests/test_determinism.py)."""
    spreads = {}
    for name in installed():
        try:
            module = importlib.import_module(f"mpcbench.solvers.{_info(name).module}")
        except ImportError:  # broken install: make_backend says so when it is asked for
            continue
        if not module.DETERMINISTIC:
            spreads[name] = str(module.SPREAD)
    return spreads


def make_backend(
    name: str, warm_start: bool = True, options: dict[str, Any] | None = None
) -> Backend:
    """A fresh backend; `options` are the solver's own settings (tolerances, limits)."""
    info = _info(name)
    if info.needs_compiler and not _has_compiler():
        raise SolverNotFound(f"solver {name!r}: needs a C compiler; {info.install}")
    if not is_installed(name):
        raise SolverNotFound(
            f"solver {name!r}: package {'/'.join(info.requires)} "
            f"{'(with its ' + info.casadi_plugin + ' plugin) ' if info.casadi_plugin else ''}"
            "is not installed; "
            f"install it with: {info.install}"
        )
    try:
        module = importlib.import_module(f"mpcbench.solvers.{info.module}")
    except ImportError as exc:  # present but broken (a failed build, a missing library)
        raise SolverNotFound(
            f"solver {name!r}: its package is installed but does not import ({exc}); "
            f"reinstall it with: {info.install}"
        ) from exc
    return getattr(module, info.cls)(name, warm_start, dict(options or {}))


def _info(name: str) -> BackendInfo:
    if name not in REGISTRY:
        raise SolverNotFound(f"solver: expected one of {sorted(REGISTRY)}, got {name!r}")
    return REGISTRY[name]
