"""The relaxed law's step compiled to C: weights (eqs. 18-21) and the minimiser in one call.

`relaxed_step_function` builds one CasADi SX Function

    relaxed_step(x, y_prev, u_km1, u_km2, u_km3, w_tilde, ymin, ymax, umin, umax, alpha)
        -> (u, K_N, q, r)

that evaluates the weights with `weights_function` (inlined, y = C x) and then minimises
the paper's cost J (no 1/2 factor) with those diagonal weights by a backward Riccati
recursion on the augmented state xi = [x; u_prev]: the instruction count, the generated
C and the step time grow linearly in N, where the dense eq. 14 grows as N^3. u = u(k) is
the unsaturated first move and K_N = Pi_1 H^-1 F1 (eq. 23; u(k) = -K_N x(k) + terms in
w~ and u(k-1)), the convention of `RelaxedMPC` and tests/reference.py.

`CompiledPath` generates C from it, compiles a shared library with the system C compiler
once per (plant, N, reading, CasADi version, source, flags), caches it on disk, loads it
with `casadi.external` and calls it through a bound `Function.buffer()`. Without a
working compiler it raises `CompilerUnavailable`; the caller falls back to numpy.
Saturation (reading.saturate_input) and the non-finite-weight check are the caller's.
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from mpcbench.formulations.relaxed import Reading, weights_function
from mpcbench.model import InputError, Plant

FUNCTION_NAME = "relaxed_step"
INPUT_NAMES = [
    "x",
    "y_prev",
    "u_km1",
    "u_km2",
    "u_km3",
    "w_tilde",
    "ymin",
    "ymax",
    "umin",
    "umax",
    "alpha",
]
OUTPUT_NAMES = ["u", "K_N", "q", "r"]
DEFAULT_FLAGS = ("-O2",)
"""Optimisation flags; `-shared -fPIC -lm` are always added. No -ffast-math: the
weights' fmin/fmax and NaN/inf must keep IEEE semantics."""


class CompilerUnavailable(RuntimeError):
    """No working C compiler: the compiled fast path cannot be built."""


def default_cache_dir() -> Path:
    """$MPCBENCH_CACHE/compiled when set, else ~/.cache/mpcbench/compiled."""
    root = os.environ.get("MPCBENCH_CACHE")
    return Path(root) / "compiled" if root else Path.home() / ".cache" / "mpcbench" / "compiled"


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


# --- the symbolic step -------------------------------------------------------------------


def _symmetric(M: ca.SX) -> ca.SX:
    """M with its lower triangle replaced by the upper one (exact symmetry, half the ops)."""
    return ca.triu(M) + ca.triu(M, False).T


def _cholesky(M: ca.SX) -> tuple[list[list[ca.SX]], list[ca.SX]]:
    """Lower Cholesky factor of a small SX matrix, as rows of scalars, and 1 / diag(L)."""
    m = M.shape[0]
    L: list[list[ca.SX]] = [[ca.SX(0)] * m for _ in range(m)]
    inv_diag: list[ca.SX] = [ca.SX(0)] * m
    for j in range(m):
        s = M[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = ca.sqrt(s)
        inv_diag[j] = 1 / L[j][j]
        for i in range(j + 1, m):
            s = M[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k]
            L[i][j] = s * inv_diag[j]
    return L, inv_diag


def _forward(L: list[list[ca.SX]], inv_diag: list[ca.SX], X: ca.SX) -> ca.SX:
    """L^-1 X by forward substitution, row by row."""
    rows: list[ca.SX] = []
    for i in range(len(inv_diag)):
        row = X[i, :]
        for k in range(i):
            row = row - L[i][k] * rows[k]
        rows.append(row * inv_diag[i])
    return ca.vertcat(*rows)


def _backward(L: list[list[ca.SX]], inv_diag: list[ca.SX], X: ca.SX) -> ca.SX:
    """L^-T X by back substitution, row by row."""
    m = len(inv_diag)
    rows: list[ca.SX | None] = [None] * m
    for i in reversed(range(m)):
        row = X[i, :]
        for k in range(i + 1, m):
            row = row - L[k][i] * rows[k]
        rows[i] = row * inv_diag[i]
    return ca.vertcat(*rows)


def relaxed_step_function(plant: Plant, N: int, reading: Reading) -> ca.Function:
    """The SX Function of one relaxed step: weights, then the Riccati minimiser.

    Value function V_j(xi) = xi' P_j xi + 2 p_j' xi + const on xi_j = [x(k+j); u(k+j-1)],
    with P = [[Pxx, Pxu], [Pxu', Puu]]. V_N is the output cost at k+N; going back, each
    stage adds the move cost ||u - u_prev||^2_R of its input and, for j >= 1, the output
    cost at k+j. M = R + Ba' P Ba is factored by an explicit Cholesky (nu x nu).
    """
    n, nu, nr = plant.n, plant.nu, plant.nr
    if not (isinstance(N, int | np.integer) and N >= 1):
        raise InputError(f"horizon N: expected a positive integer, got {N!r}")
    N = int(N)
    A, B, C = (ca.sparsify(ca.DM(M)) for M in (plant.A, plant.B, plant.C))
    x = ca.SX.sym("x", n)
    y_prev = ca.SX.sym("y_prev", nr)
    u1, u2, u3 = (ca.SX.sym(s, nu) for s in ("u_km1", "u_km2", "u_km3"))
    w_tilde = ca.SX.sym("w_tilde", N * nr)
    ymin, ymax = ca.SX.sym("ymin", nr), ca.SX.sym("ymax", nr)
    umin, umax = ca.SX.sym("umin", nu), ca.SX.sym("umax", nu)
    alpha = ca.SX.sym("alpha")

    weights = weights_function(nr, nu, reading)
    q, r = weights(C @ x, y_prev, u1, u2, u3, w_tilde[:nr], ymin, ymax, umin, umax, alpha)
    R = ca.diag(r)
    CtQ = C.T @ ca.diag(q)  # n x nr
    CtQC = _symmetric(CtQ @ C)

    def w(i: int) -> ca.SX:  # w(k+i), i = 1..N
        return w_tilde[(i - 1) * nr : i * nr]

    Pxx, Pxu, Puu = CtQC, ca.SX(n, nu), ca.SX(nu, nu)
    px, pu = -CtQ @ w(N), ca.SX(nu, 1)
    for j in reversed(range(N)):
        PxxB = Pxx @ B
        BtPxx_Pux = PxxB.T + Pxu.T  # B'Pxx + Pux, nu x n
        M = _symmetric(R + BtPxx_Pux @ B + B.T @ Pxu + Puu)
        Gx = BtPxx_Pux @ A  # Ba'P Aa restricted to x; the u_prev column block is -R
        g = B.T @ px + pu
        L, inv_diag = _cholesky(M)
        Z = _forward(L, inv_diag, ca.horzcat(Gx, -R, g))
        Zx, Zu, zg = Z[:, :n], Z[:, n : n + nu], Z[:, n + nu]
        if j == 0:
            u = -_backward(L, inv_diag, Zx @ x + Zu @ u1 + zg)
            K_N = _backward(L, inv_diag, Zx)  # M^-1 Gx = Pi_1 H^-1 F1
            break
        Pxx = _symmetric(A.T @ Pxx @ A - Zx.T @ Zx + CtQC)
        Pxu = -Zx.T @ Zu
        Puu = _symmetric(R - Zu.T @ Zu)
        px = A.T @ px - Zx.T @ zg - CtQ @ w(j)
        pu = -Zu.T @ zg
    inputs = [x, y_prev, u1, u2, u3, w_tilde, ymin, ymax, umin, umax, alpha]
    outputs = [ca.densify(u), ca.densify(K_N), ca.densify(q), ca.densify(r)]
    return ca.Function(FUNCTION_NAME, inputs, outputs, INPUT_NAMES, OUTPUT_NAMES)


def generate_source(function: ca.Function) -> str:
    """Self-contained C for `function` (no header, no main)."""
    generator = ca.CodeGenerator(f"{function.name()}.c", {"with_header": False})
    generator.add(function)
    return generator.dump()


# --- the compiled path -------------------------------------------------------------------


def cache_key(plant: Plant, N: int, reading: Reading, source: str, flags: tuple[str, ...]) -> str:
    """sha256 over the plant matrices (shape, dtype, bytes), N, the reading, the CasADi
    version, the generated source and the optimisation flags."""
    digest = hashlib.sha256()
    for M in (plant.A, plant.B, plant.C):
        M = np.ascontiguousarray(M, dtype=float)
        digest.update(repr(M.shape).encode())
        digest.update(M.tobytes())
    meta = {"N": int(N), "reading": reading.as_dict(), "casadi": ca.__version__, "flags": flags}
    digest.update(json.dumps(meta, sort_keys=True).encode())
    digest.update(source.encode())
    return digest.hexdigest()


def compile_shared(source: str, target: Path, flags: tuple[str, ...]) -> None:
    """Compile C `source` into the shared library `target`, atomically (temp file + rename).

    Raises CompilerUnavailable when no compiler is found or compilation fails.
    """
    compiler = find_compiler()
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build-") as build:
            c_file = Path(build) / f"{FUNCTION_NAME}.c"
            so_file = Path(build) / target.name
            c_file.write_text(source)
            command = [*compiler, *flags, "-shared", "-fPIC", "-o", str(so_file), str(c_file)]
            done = subprocess.run([*command, "-lm"], capture_output=True, text=True, check=False)
            if done.returncode != 0 or not so_file.is_file():
                lines = done.stderr.strip().splitlines() or [f"exit status {done.returncode}"]
                raise CompilerUnavailable(f"compiled fast path: {compiler[0]} failed: {lines[0]}")
            os.replace(so_file, target)
    except OSError as exc:  # cannot run the compiler, or the cache directory is not writable
        raise CompilerUnavailable(f"compiled fast path: cannot build {target}: {exc}") from exc


class CompiledPath:
    """One relaxed step (weights + minimiser) as compiled C, called through a bound buffer.

    Attributes after construction: `so_path` (the cached library), `compiled` (True when
    this construction compiled it, False when it was loaded from the cache),
    `compile_seconds` (None when cached), `source_chars` (size of the generated C) and
    `function` (the SX Function, for reference evaluation).
    """

    def __init__(
        self,
        plant: Plant,
        N: int,
        reading: Reading,
        cache_dir: Path | None = None,
        *,
        flags: tuple[str, ...] = DEFAULT_FLAGS,
    ) -> None:
        self.plant, self.N, self.reading = plant, int(N), reading
        self.function = relaxed_step_function(plant, N, reading)
        source = generate_source(self.function)
        self.source_chars = len(source)
        key = cache_key(plant, self.N, reading, source, tuple(flags))
        directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.so_path = directory / f"{FUNCTION_NAME}_{key[:24]}.so"
        self.compiled = not self.so_path.is_file()
        self.compile_seconds: float | None = None
        if self.compiled:
            start = time.perf_counter()
            compile_shared(source, self.so_path, tuple(flags))
            self.compile_seconds = time.perf_counter() - start
        try:
            external = ca.external(FUNCTION_NAME, str(self.so_path))
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise CompilerUnavailable(
                f"compiled fast path: cannot load {self.so_path}: {first}"
            ) from exc
        n, nu, nr = plant.n, plant.nu, plant.nr
        sizes_in = [n, nr, nu, nu, nu, self.N * nr, nr, nr, nu, nu, 1]
        sizes_out = [nu, nu * n, nr, nu]
        if [external.nnz_in(i) for i in range(external.n_in())] != sizes_in or [
            external.nnz_out(i) for i in range(external.n_out())
        ] != sizes_out:
            raise CompilerUnavailable(f"compiled fast path: {self.so_path} has unexpected layout")
        # Bound once, as in casadi_call.BufferedFunction; a call then costs the copies in,
        # the C code and (by default) the copies out.
        self._inputs = [np.zeros(size) for size in sizes_in]
        self._outputs = [np.zeros(size) for size in sizes_out]
        self._buffer, self._trigger = external.buffer()
        for i, array in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(array))
        self._w_stacked = self._inputs[5]
        self._w_rows = self._w_stacked.reshape(self.N, nr)
        u, K, q, r = self._outputs
        # CasADi stores the dense nu x n output column-major: K[i, j] = buffer[j * nu + i].
        views = (u.view(), K.reshape(n, nu).T, q.view(), r.view())
        for view in views:
            view.flags.writeable = False
        self._views = views

    def step(
        self,
        x: np.ndarray,
        y_prev: np.ndarray,
        u_km1: np.ndarray,
        u_km2: np.ndarray,
        u_km3: np.ndarray,
        w_tilde: np.ndarray,
        ymin: np.ndarray,
        ymax: np.ndarray,
        umin: np.ndarray,
        umax: np.ndarray,
        alpha: float,
        *,
        copy: bool = True,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(u, K_N, q, r) of one step; w_tilde is w(k+1..k+N), (N, nr) or stacked (N * nr,).

        Returns fresh arrays; with copy=False, read-only views of the output buffers that
        the next call overwrites. u is unsaturated; non-finite weights come back as they are.
        """
        i_x, i_yp, i_u1, i_u2, i_u3, _, i_ymin, i_ymax, i_umin, i_umax, i_alpha = self._inputs
        i_x[:] = x
        i_yp[:] = y_prev
        i_u1[:] = u_km1
        i_u2[:] = u_km2
        i_u3[:] = u_km3
        if getattr(w_tilde, "ndim", 1) == 2:
            self._w_rows[:] = w_tilde
        else:
            self._w_stacked[:] = w_tilde
        i_ymin[:] = ymin
        i_ymax[:] = ymax
        i_umin[:] = umin
        i_umax[:] = umax
        i_alpha[0] = alpha
        self._trigger()
        if copy:
            return tuple(v.copy() for v in self._views)  # type: ignore[return-value]
        return self._views
