"""The system C toolchain: which compiler, which flags, where builds are cached.

- Compiler (`find_compiler`): $CC when set (split like a shell word list), else `gcc`,
  else `cc` on PATH. None found is CompilerUnavailable, and each caller falls back (the
  relaxed law's compiled path to numpy; cvxpygen is reported missing).
- Flags (`default_flags`): DEFAULT_FLAGS, which keep IEEE semantics (no -ffast-math, no
  FMA contraction), plus -mavx on an x86-64 Linux CPU with AVX; `compile_shared` always
  adds `-shared -fPIC` and `-lm`.
- Several units (`compile_shared`'s `units`): C files compiled each with its own flags
  (a vendored solver keeps its authors' flags) into objects linked with the main source.
- Cache (`default_cache_dir`): $MPCBENCH_CACHE/compiled when set, else
  ~/.cache/mpcbench/compiled: outside the repository and the results folders, so that a
  build (seconds) outlasts its run and every later run and study reuses it. The callers
  name each build by a hash of all its inputs, flags included, so no entry goes stale,
  and put it in place by one rename, so concurrent runs can share the folder.

Imports only the standard library and mpcbench.errors (a leaf: the fast paths and the
controllers build on it).
"""

from __future__ import annotations

import ctypes
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from mpcbench.errors import CompilerUnavailable

DEFAULT_FLAGS = ("-O2", "-ffp-contract=off", "-fno-math-errno", "-fno-semantic-interposition")
"""Optimisation flags; `-shared -fPIC -lm` are always added. No -ffast-math: the
weights' fmin/fmax and NaN/inf must keep IEEE semantics; -ffp-contract=off keeps a * b + c
two roundings where the target has FMA, as in CasADi's own evaluation. -fno-math-errno
only drops the errno side path of sqrt (inlined as one instruction);
-fno-semantic-interposition lets the compiler inline CasADi's exported helpers
(casadi_sq, ...) instead of calling them through the PLT. None changes an arithmetic
result. See `default_flags`."""


def default_cache_dir() -> Path:
    """$MPCBENCH_CACHE/compiled when set, else ~/.cache/mpcbench/compiled."""
    root = os.environ.get("MPCBENCH_CACHE")
    return Path(root) / "compiled" if root else Path.home() / ".cache" / "mpcbench" / "compiled"


@cache
def default_flags() -> tuple[str, ...]:
    """DEFAULT_FLAGS, plus -mavx on an x86-64 Linux host whose CPU has AVX.

    The VEX encoding drops the register copies of two-operand SSE2: fewer instructions,
    and the step's time follows its machine code more than its flop count (~5 % for the
    747 at N = 20 with the stage calls, ~20 % for the fully inlined step). -mavx enables
    no FMA: the same IEEE operations in the same order as the SSE2 build. The flags are
    in the cache key, so a host without AVX builds and loads its own library.
    """
    if platform.machine().lower() in ("x86_64", "amd64") and _cpu_has("avx"):
        return (*DEFAULT_FLAGS, "-mavx")
    return DEFAULT_FLAGS


def _cpu_has(flag: str, cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether the first `flags` line of Linux's cpuinfo lists `flag` (False without one)."""
    try:
        with open(cpuinfo) as lines:
            for line in lines:
                if line.startswith("flags"):
                    return flag in line.split(":", 1)[1].split()
    except OSError:
        pass
    return False


def find_compiler() -> list[str]:
    """The C compiler command: $CC when set (split like a shell word list), else gcc or cc.

    Raises CompilerUnavailable when none is found.
    """
    cc = os.environ.get("CC", "").strip()
    if cc:
        argv = shlex.split(cc)
        path = shutil.which(argv[0])
        if path is None:
            raise CompilerUnavailable(f"compiled fast path: CC={cc!r} is not an executable")
        return [path, *argv[1:]]
    path = shutil.which("gcc") or shutil.which("cc")
    if path is None:
        raise CompilerUnavailable(
            "compiled fast path: no C compiler found (set CC, or install gcc)"
        )
    return [path]


def cached_library(
    stem: str, key: str, build: Callable[[Path], None], cache_dir: Path | None = None
) -> tuple[ctypes.CDLL, Path]:
    """The ctypes library `<stem>_<key[:24]>.so` of the cache folder, built by
    `build(path)` when it is not there yet; `key` must hash every input of the build.

    Raises CompilerUnavailable when it cannot be built or loaded."""
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = directory / f"{stem}_{key[:24]}.so"
    if not path.is_file():
        build(path)
    try:
        return ctypes.CDLL(str(path)), path
    except OSError as exc:
        raise CompilerUnavailable(f"{stem}: cannot load {path}: {exc}") from exc


@dataclass(frozen=True)
class Unit:
    """One more C file of a library, compiled with its own flags and include folders."""

    path: Path
    flags: tuple[str, ...]
    include: tuple[Path, ...] = ()


def compile_shared(
    source: str,
    target: Path,
    flags: tuple[str, ...],
    units: Sequence[Unit] = (),
    include: tuple[Path, ...] = (),
) -> None:
    """Compile C `source` (and `units`, each to an object with its own flags, in parallel)
    into the shared library `target`, atomically (temp file + rename); `include` are the
    main source's include folders.

    Raises CompilerUnavailable when no compiler is found or compilation fails.
    """
    compiler = find_compiler()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build-") as build:
            objects = _objects(compiler, units, Path(build))
            c_file = Path(build) / f"{target.stem}.c"
            so_file = Path(build) / target.name
            c_file.write_text(source)
            includes = [f"-I{folder}" for folder in include]
            command = [*compiler, *flags, *includes, "-shared", "-fPIC", "-o", str(so_file)]
            _run(compiler, [*command, str(c_file), *objects, "-lm"])
            if not so_file.is_file():  # a compiler that exits 0 without writing anything
                _check(compiler, -1, "exit status 0")
            os.replace(so_file, target)
    except OSError as exc:  # cannot run the compiler, or the cache directory is not writable
        raise CompilerUnavailable(f"compiled fast path: cannot build {target}: {exc}") from exc


def _objects(compiler: list[str], units: Sequence[Unit], build: Path) -> list[str]:
    """Each unit compiled to an object in `build`, all at once; their paths."""
    objects, running = [], []
    for index, unit in enumerate(units):
        obj = build / f"{index}_{unit.path.stem}.o"
        includes = [f"-I{folder}" for folder in unit.include]
        command = [*compiler, *unit.flags, *includes, "-fPIC", "-c", str(unit.path)]
        running.append(
            subprocess.Popen(
                [*command, "-o", str(obj)], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL
            )
        )
        objects.append(str(obj))
    for process in running:
        _, stderr = process.communicate()
        _check(compiler, process.returncode, stderr.decode(errors="replace"))
    return objects


def _run(compiler: list[str], command: list[str]) -> None:
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    _check(compiler, done.returncode, done.stderr)


def _check(compiler: list[str], returncode: int, stderr: str) -> None:
    if returncode != 0:
        lines = stderr.strip().splitlines() or [f"exit status {returncode}"]
        raise CompilerUnavailable(f"compiled fast path: {compiler[0]} failed: {lines[0]}")
