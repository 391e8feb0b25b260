"""DAQP's C solver with the step's QP data map, in one native call (the compiled tier).

The `daqp` backend runs DAQP's C solver from Python: the data map is a numpy product,
the update and the solve are two calls through the package's Cython, and their results
are copied into Python objects, so most of its timed window is Python around a
microsecond-scale solve. This backend puts the whole constrained step in native code,
as the relaxed law's compiled path does, so that the two are compared in one tier.

Choices:
- **DAQP's own C sources, vendored** (`daqp_csrc/`: DAQP 0.11.0, the version of the
  Python package this benchmark pins, MIT licence in that folder). CasADi's wheel also
  ships DAQP, but an older version, and its static library is not position-independent,
  so it cannot be linked into a shared library. The sources are compiled with the
  flags of DAQP's own Python build (DAQP_FLAGS, without its timing macro: the step is
  timed as a whole); `daqp_step.c` (the map, the step, the history) with the toolchain's
  IEEE flags (mpcbench.toolchain).
- **One library for every plant and horizon.** The map is data, not code: the
  formulation's exact affine map out = M [p; 1] (mpcbench.formulations.qp.AffineStep) is
  handed to the library as a CSR matrix at `bind`, so the library is compiled once per
  machine (about 4 s on two cores; cached under mpcbench.toolchain's cache folder by a
  hash of every source, flag and the compiler) and no plant or horizon needs a compiler
  run. CSR is the structure of the map: the bound rows are tiled copies of the step's
  bounds (one entry each, plus x's terms for an output row), only f's rows are dense;
  and a missing bound stays ±inf (a dense product would give inf * 0 = NaN). Measured
  on the 747 (N = 20, 200 rows, about 2300 entries): the map about 0.9 us, the LDP update
  about 0.9 us, DAQP's solve 1.2 us, the Python around them (the concatenate and the
  ctypes call) about 1.3 us; storing f's rows by columns (vectorised) was no faster.
- **The workspace persists across steps** (`setup`: H factored and A transformed once,
  from the first step's data, as `daqp.Model.setup` does). A step updates the LDP for f
  and the bounds only, and starts from the last working set (warm) or from an empty one
  (cold: `sense` reset to zeros, as the `daqp` backend does).
- **Same settings as `daqp`** (mpcbench.solvers.daqp_settings), same clipping of ±inf to
  DAQP's 1e30, same box-first multipliers in our sign. A step whose bounds cross (the
  LDP update refuses them) is answered with DAQP's flag and x = NaN, without a solve on
  data that were not formed.
- **Timing inside the window.** The C step reads CLOCK_MONOTONIC three times: the data
  map and the LDP update as `update_s`, DAQP's solve as `solve_s` (about 60 ns in all).

`solve(step)` solves a given QP through the same C code (no map): the Backend protocol,
and the check that this backend answers as `daqp` does. `bind` + `step` is the whole
step, used by the compiled constrained law (mpcbench.controllers.constrained). Without a
C compiler the backend is not installed (mpcbench.solvers.missing says so).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np

from mpcbench.errors import InputError
from mpcbench.qp import QPShape, QPStep, Solution
from mpcbench.solvers.base import merge_options
from mpcbench.solvers.daqp_settings import DEFAULTS, INFINITY, status, warm_start_settings
from mpcbench.toolchain import Unit, cached_library, compile_shared, default_flags, find_compiler

DAQP_VERSION = "0.11.0"
"""The version of the vendored sources (daqp_csrc/)."""
SOURCES = Path(__file__).with_name("daqp_csrc")
STEP_SOURCE = Path(__file__).with_name("daqp_step.c")
DAQP_FLAGS = ("-O3", "-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math")
"""The flags of DAQP's own Python build (its setup.py), without -DPROFILING."""
DETERMINISTIC = True
TIER = "compiled"

_P = ctypes.c_void_p
_I = ctypes.c_int


def _units() -> list[Unit]:
    include = (SOURCES / "include",)
    return [Unit(path, DAQP_FLAGS, include) for path in sorted((SOURCES / "src").glob("*.c"))]


def library_key(flags: tuple[str, ...]) -> str:
    """sha256 over every source (vendored and ours), the flags and the compiler."""
    digest = hashlib.sha256()
    for path in [STEP_SOURCE, *sorted(SOURCES.rglob("*.[ch]"))]:
        digest.update(path.relative_to(SOURCES.parent).as_posix().encode())
        digest.update(path.read_bytes())
    meta = {"flags": flags, "daqp_flags": DAQP_FLAGS, "compiler": find_compiler()}
    digest.update(json.dumps(meta, sort_keys=True).encode())
    return digest.hexdigest()


@cache
def library() -> tuple[ctypes.CDLL, Path]:
    """The step library (built once per machine, then loaded from the cache) and its
    path. Raises CompilerUnavailable."""
    flags = default_flags()

    def build(path: Path) -> None:
        include = (SOURCES / "include",)
        compile_shared(STEP_SOURCE.read_text(), path, flags, _units(), include)

    lib, path = cached_library("daqp_step", library_key(flags), build)
    lib.mpcb_new.restype = _P
    lib.mpcb_new.argtypes = [_I, _I, *[_P] * 9, _P, _I, _P]
    lib.mpcb_bind.restype = None
    lib.mpcb_bind.argtypes = [_P, _I, _P, _P, _P, _P, *[_I] * 7, _P]
    for name in ("mpcb_step", "mpcb_solve"):
        getattr(lib, name).restype = _I
        getattr(lib, name).argtypes = [_P]
    lib.mpcb_free.restype = None
    lib.mpcb_free.argtypes = [_P]
    return lib, path


def _pointer(array: np.ndarray) -> int:
    return array.ctypes.data


class DAQPCompiledBackend:
    tier = TIER

    def __init__(self, name: str, warm_start: bool, options: dict[str, object]) -> None:
        self.name = name
        self.warm_start = warm_start
        self.options = merge_options(name, options, DEFAULTS)
        self._handle: int | None = None
        self.handle = ctypes.c_void_p()
        """The C step's workspace (NULL when setup failed), for `native_step`."""
        self._lib: ctypes.CDLL | None = None
        self._library = Path()
        self._setup_flag = 0
        self._n = 0
        self._csr: tuple[np.ndarray, ...] = ()
        self._info = np.zeros(4, dtype=np.intc)
        self._p = np.zeros(0)
        self.native_step: Callable[[ctypes.c_void_p], int] | None = None
        """The C step (after `bind`): the map, the solve, `u` and the history."""
        self.head = np.zeros(0)
        """The step's data in p (after `bind`): x, then the other blocks in bind order."""
        self.u = np.zeros(0)
        """The last step's applied input (the library writes it; after `bind`)."""
        self.x_prev = np.zeros(0)
        self.u_prev = np.zeros(0)
        """The step's history, x(k-1) and u(k-1): views where the library reads and
        writes them (after `bind`)."""

    # -- setup ---------------------------------------------------------------------------

    def setup(self, shape: QPShape, first: QPStep) -> None:
        """DAQP's workspace from H, A and the first step's data (set up once per run)."""
        self.close()
        self._lib, self._library = library()
        n, m = shape.n, shape.m
        self._n = n
        self._data = np.zeros(3 * n + 2 * m)
        self._qp_step = QPStep.in_buffer(self._data, n, m)
        for name in QPStep.BUFFER_ORDER:
            getattr(self._qp_step, name)[:] = getattr(first, name)
        self._bupper, self._blower = np.empty(n + m), np.empty(n + m)
        lo, hi = self._qp_step.stacked
        np.minimum(hi, INFINITY, out=self._bupper)
        np.maximum(lo, -INFINITY, out=self._blower)
        self._x, self._lam = np.zeros(n), np.zeros(n + m)
        self._cold_sense = np.zeros(n + m, dtype=np.intc)
        self._H = np.ascontiguousarray(shape.H, dtype=float)
        self._A = np.ascontiguousarray(shape.A, dtype=float).reshape(m, n)
        settings = np.array([float(v) for v in self.options.values()])  # type: ignore[arg-type]
        flag = ctypes.c_int(0)
        arrays = (self._H, self._A, self._data, self._bupper, self._blower, self._x, self._lam)
        pointers = [_pointer(a) for a in (*arrays, self._cold_sense, self._info, settings)]
        handle = self._lib.mpcb_new(n, m, *pointers, int(self.warm_start), ctypes.byref(flag))
        self._setup_flag = int(flag.value)
        self._handle = handle if self._setup_flag >= 0 else None
        self.handle = ctypes.c_void_p(self._handle)

    def bind(self, M: np.ndarray, blocks: dict[str, int], move_at: int, incremental: bool) -> None:
        """Make the whole step: the affine map data = M [p; 1] (M's columns: the blocks
        of p in `blocks` order, which must include x, x_prev and u_prev, then the
        constant); the first planned move starts at `move_at` of the QP's x.

        The library's p is laid out [x | the other step data | x_prev | u_prev | 1]: a
        step writes its data into `head` with one concatenate, calls `native_step` with
        `handle`, and reads the applied input from `u`; the history stays where the C
        code writes it (`x_prev`, `u_prev`). Without a workspace (setup failed) the call
        returns at once and `u` stays NaN."""
        order = ["x", *(k for k in blocks if k not in ("x", "x_prev", "u_prev")), "x_prev"]
        order.append("u_prev")
        if sum(blocks.values()) + 1 != M.shape[1] or not {"x", "x_prev", "u_prev"} <= set(blocks):
            raise InputError(f"solver {self.name}: the map's columns do not match {blocks}")
        starts = dict(zip(blocks, np.cumsum([0, *blocks.values()])[:-1], strict=True))
        columns = [np.arange(starts[k], starts[k] + blocks[k]) for k in order]
        reordered = M[:, np.concatenate([*columns, [M.shape[1] - 1]]).astype(int)]
        rows, cols = np.nonzero(reordered)
        self._csr = (
            np.searchsorted(rows, np.arange(M.shape[0] + 1)).astype(np.intc),
            cols.astype(np.intc),
            np.ascontiguousarray(reordered[rows, cols]),
        )
        offsets = dict(zip(order, np.cumsum([0, *(blocks[k] for k in order)])[:-1], strict=True))
        self._p = np.zeros(M.shape[1])
        self._p[-1] = 1.0
        self.head = self._p[: offsets["x_prev"]]
        self.x_prev = self._p[offsets["x_prev"] : offsets["u_prev"]]
        self.u_prev = self._p[offsets["u_prev"] : -1]
        self.u = np.full(blocks["u_prev"], np.nan)
        assert self._lib is not None, "setup() first"
        self.native_step = self._lib.mpcb_step
        if self._handle is None:
            return
        self._lib.mpcb_bind(
            self.handle,
            M.shape[0],
            *(_pointer(a) for a in (*self._csr, self._p)),
            blocks["x"],
            blocks["u_prev"],
            int(offsets["x"]),
            int(offsets["x_prev"]),
            int(offsets["u_prev"]),
            move_at,
            int(incremental),
            _pointer(self.u),
        )

    def last(self) -> tuple[QPStep, Solution]:
        """The last step's QP data (the library's buffer, valid until the next step) and
        DAQP's answer (copied)."""
        return self._qp_step, self._solution()

    def solve(self, step: QPStep) -> Solution:
        """A given QP through the C code (the Backend protocol)."""
        for name in QPStep.BUFFER_ORDER:
            getattr(self._qp_step, name)[:] = getattr(step, name)
        if self._handle is not None:
            assert self._lib is not None
            self._lib.mpcb_solve(self._handle)
        return self._solution()

    def _solution(self) -> Solution:
        n = self._n
        if self._handle is None:  # e.g. -5: H not positive definite; nothing solved
            return Solution(
                found=False, x=np.full(n, np.nan), status=f"setup {status(self._setup_flag)}"
            )
        exitflag, iterations, update_ns, solve_ns = (int(v) for v in self._info)
        return Solution(
            found=exitflag == 1,
            x=self._x.copy(),
            y=self._lam[n:].copy(),
            z=self._lam[:n].copy(),
            status=status(exitflag),
            iterations=iterations,
            update_s=update_ns * 1e-9,
            solve_s=solve_ns * 1e-9,
            extras={"exitflag": exitflag},
        )

    def close(self) -> None:
        """Free the C workspace (a later `setup` makes a new one)."""
        handle, lib = getattr(self, "_handle", None), getattr(self, "_lib", None)
        if handle is not None and lib is not None:
            lib.mpcb_free(handle)
        self._handle = None
        self.handle = ctypes.c_void_p()

    def __del__(self) -> None:
        self.close()

    def settings(self) -> dict[str, object]:
        return {
            "package": "daqp C sources (vendored)",
            "version": DAQP_VERSION,
            "interface": "one native call per step: data map, LDP update, solve, input",
            "daqp_flags": list(DAQP_FLAGS),
            "step_flags": list(default_flags()),
            "library": self._library.name,
            **warm_start_settings(self.warm_start),
            "deterministic": DETERMINISTIC,
            **self.options,
        }
