"""The relaxed law's step compiled to C: weights (eqs. 18-21), minimiser and saturation.

`relaxed_step_function` builds one CasADi Function of one packed input vector and one
packed output vector,

    relaxed_step(z) -> out
    z   = [x | w_tilde | ymin | ymax | umin | umax | y_prev | u_km1 | u_km2 | u_km3 | alpha]
    out = [u | K_N | q | r | y | u | u_km1 | u_km2 | u_unsaturated]
              (next history: y(k) = C x, then the inputs shifted by one)

(INPUT_LAYOUT, OUTPUT_LAYOUT; w_tilde = w(k+1..k+N) stacked row by row, K_N column-major).
It evaluates the weights with `weights_function` (inlined, y = C x; in exact arithmetic
`log_weights_function`, the q and r blocks then hold log q and log r, and the recursion
runs on the weights divided by the largest, which have the same minimiser and cannot
overflow; the stiff steps are the caller's, fastpaths/stiff.py) and then minimises
the paper's cost J (no 1/2 factor) with those diagonal weights by a backward Riccati
recursion on the augmented state xi = [x; u_prev]: the step time grows linearly in N,
where the dense eq. 14 grows as N^3. The recursion's stages are one SX Function chained
by an MX Function (blocks of STAGE_BLOCK calls under a `Function.fold`), so the
generated C holds one copy of the stage whatever N is: only a table of N nr indices
(the preview read backwards) grows with N, and gcc's time does not.
u_unsaturated = u(k) is the first move and K_N = Pi_1 H^-1 F1 (eq. 23; u(k) = -K_N x(k)
+ terms in w~ and u(k-1)), the convention of `RelaxedMPC` and tests/reference.py; u is
the applied input, u_unsaturated clipped to [umin, umax] when reading.saturate_input
(np.clip semantics, NaN propagates). `packed=False` gives the same maths with the
per-argument layout (INPUT_NAMES -> OUTPUT_NAMES, u unsaturated), the reference.

`CompiledPath` generates C from it, compiles a shared library with the system C compiler
once per (plant, N, reading, CasADi version, source, flags), caches it on disk (the
compiler, the flags and the cache folder are mpcbench.toolchain's), loads it with
`casadi.external` and binds the two vectors once with `Function.buffer()`. The law's
history lives in the input vector, where the C code reads it: `compute` writes the
step's data with one concatenate, calls the C code and moves the next-history block into
place with one slice copy. Without a working compiler it raises `CompilerUnavailable`;
the caller falls back to numpy. The non-finite-weight check is the caller's.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from mpcbench.errors import CompilerUnavailable, InputError
from mpcbench.formulations.relaxed import Reading, log_weights_function, weights_function
from mpcbench.model import Plant
from mpcbench.toolchain import compile_shared, default_cache_dir, default_flags

FUNCTION_NAME = "relaxed_step"
_concatenate = np.concatenate  # one global lookup in compute(), not two
INPUT_LAYOUT = (
    "x",
    "w_tilde",
    "ymin",
    "ymax",
    "umin",
    "umax",
    "y_prev",
    "u_km1",
    "u_km2",
    "u_km3",
    "alpha",
)
"""Blocks of the packed input vector, in order: the step's data (x .. umax, written by
one concatenate per step), the law's history (y_prev .. u_km3) and alpha."""
OUTPUT_LAYOUT = (
    "u",
    "K_N",
    "q",
    "r",
    "next_y_prev",
    "next_u_km1",
    "next_u_km2",
    "next_u_km3",
    "u_unsaturated",
)
"""Blocks of the packed output vector: the applied input, the gain (nu x n, column-major),
the weights, the next history [C x; u; u_km1; u_km2] and the unsaturated first move."""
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
"""Arguments and results of the per-argument reference layout (packed=False)."""


def block_sizes(plant: Plant, N: int) -> tuple[dict[str, int], dict[str, int]]:
    """Sizes of the blocks of the packed input and output vectors, in layout order."""
    n, nu, nr = plant.n, plant.nu, plant.nr
    size = {"x": n, "w_tilde": N * nr, "ymin": nr, "ymax": nr, "umin": nu, "umax": nu}
    size |= {"y_prev": nr, "u_km1": nu, "u_km2": nu, "u_km3": nu, "alpha": 1}
    size |= {"u": nu, "K_N": nu * n, "q": nr, "r": nu, "u_unsaturated": nu}
    size |= {f"next_{name}": size[name] for name in ("y_prev", "u_km1", "u_km2", "u_km3")}
    return {k: size[k] for k in INPUT_LAYOUT}, {k: size[k] for k in OUTPUT_LAYOUT}


def block_slices(sizes: dict[str, int]) -> dict[str, slice]:
    """Consecutive slices of the blocks `sizes` (in their order) in one vector."""
    slices, start = {}, 0
    for name, size in sizes.items():
        slices[name] = slice(start, start + size)
        start += size
    return slices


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


def _clip(u: ca.SX, lo: ca.SX, hi: ca.SX) -> ca.SX:
    """min(max(u, lo), hi) as np.clip computes it: a NaN u stays NaN (C fmin/fmax would
    drop it), and lo > hi gives hi."""
    above_lo = ca.if_else(u < lo, lo, u)
    return ca.if_else(above_lo > hi, hi, above_lo)


def _factor_stage(
    A: ca.DM, B: ca.DM, Pxx: ca.SX, Pxu: ca.SX, Puu: ca.SX, px: ca.SX, pu: ca.SX, R: ca.SX
) -> tuple[list[list[ca.SX]], list[ca.SX], ca.SX, ca.SX, ca.SX]:
    """Cholesky factor of M = R + Ba' P Ba and Z = L^-1 [Gx, -R, g], split (Zx, Zu, zg)."""
    n, nu = B.shape
    PxxB = Pxx @ B
    BtPxx_Pux = PxxB.T + Pxu.T  # B'Pxx + Pux, nu x n
    M = _symmetric(R + BtPxx_Pux @ B + B.T @ Pxu + Puu)
    Gx = BtPxx_Pux @ A  # Ba'P Aa restricted to x; the u_prev column block is -R
    g = B.T @ px + pu
    L, inv_diag = _cholesky(M)
    Z = _forward(L, inv_diag, ca.horzcat(Gx, -R, g))
    return L, inv_diag, Z[:, :n], Z[:, n : n + nu], Z[:, n + nu]


def _update_stage(
    A: ca.DM,
    B: ca.DM,
    P: tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX],
    R: ca.SX,
    CtQ: ca.SX,
    CtQC: ca.SX,
    w_j: ca.SX,
) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
    """(Pxx, Pxu, Puu, px, pu) of stage j from those of stage j + 1 (1 <= j < N)."""
    Pxx, Pxu, Puu, px, pu = P
    _, _, Zx, Zu, zg = _factor_stage(A, B, Pxx, Pxu, Puu, px, pu, R)
    return (
        _symmetric(A.T @ Pxx @ A - Zx.T @ Zx + CtQC),
        -Zx.T @ Zu,
        _symmetric(R - Zu.T @ Zu),
        A.T @ px - Zx.T @ zg - CtQ @ w_j,
        -Zu.T @ zg,
    )


def _accumulator(P: tuple[ca.SX, ...], r: ca.SX, q: ca.SX) -> ca.SX:
    """The stage's packed state [Pxx | Pxu | Puu | px | pu | r | q]: the symmetric Pxx
    and Puu by their upper triangles, the rest by column (P dense)."""
    Pxx, Pxu, Puu, px, pu = P
    return ca.vertcat(ca.triu(Pxx).nz[:], Pxu.nz[:], ca.triu(Puu).nz[:], px, pu, r, q)


def _accumulator_size(n: int, nu: int, nr: int) -> int:
    return n * (n + 1) // 2 + n * nu + nu * (nu + 1) // 2 + n + 2 * nu + nr


def _unpacked(acc: ca.SX, n: int, nu: int) -> tuple[tuple[ca.SX, ...], ca.SX, ca.SX]:
    """(P, r, q) from a packed accumulator (`_accumulator`).

    Pxx and Puu are rebuilt as `_symmetric` builds them (the lower triangle a copy of
    the upper one), so the values are those that were packed."""
    blocks, start = [], 0
    for rows, cols, symmetric in ((n, n, True), (n, nu, False), (nu, nu, True)):
        if symmetric:
            upper = ca.Sparsity.upper(rows)
            U = ca.SX(upper, acc[start : start + upper.nnz()])
            blocks.append(U + ca.triu(U, False).T)
            start += upper.nnz()
        else:
            blocks.append(ca.reshape(acc[start : start + rows * cols], rows, cols))
            start += rows * cols
    blocks += [acc[start : start + n], acc[start + n : start + n + nu]]
    start += n + nu
    return tuple(blocks), acc[start : start + nu], acc[start + nu :]


def _output_weights(C: ca.DM, q: ca.SX) -> tuple[ca.SX, ca.SX]:
    """C' Q (n x nr) and C' Q C, Q = diag(q)."""
    CtQ = C.T @ ca.diag(q)
    return CtQ, _symmetric(CtQ @ C)


def _stage_function(A: ca.DM, B: ca.DM, C: ca.DM) -> ca.Function:
    """`_update_stage` as a Function that the step calls instead of inlining: the
    generated C then holds one copy of the stage, not N copies.

    (acc, w) -> acc_next on the packed accumulator of `_accumulator`: P is updated, r
    and q pass through (C'Q and C'QC are formed again from q in each stage, which costs
    less than carrying them), so that `_chained` can chain it. P is dense and q, r
    have no constant entry, so a call runs the operations the inlined stage would on a
    dense P with no constant entry; the caller only calls it there. never_inline keeps
    it a call inside an SX graph (`_step_expressions`), which would otherwise inline it;
    the MX Functions of `_folded_step` never inline the Functions they call."""
    (n, nu), nr = B.shape, C.shape[0]
    acc, w_j = ca.SX.sym("acc", _accumulator_size(n, nu, nr)), ca.SX.sym("w", nr)
    P, r, q = _unpacked(acc, n, nu)
    nxt = _update_stage(A, B, P, ca.diag(r), *_output_weights(C, q), w_j)
    acc_next = _accumulator(tuple(ca.densify(M) for M in nxt), r, q)
    return ca.Function(
        "relaxed_stage", [acc, w_j], [acc_next], ["acc", "w"], ["acc_next"], {"never_inline": True}
    )


def _is_symbolic(M: ca.SX) -> bool:
    """No constant nonzero: operations on M are those on a symbol of its sparsity."""
    return not any(e.is_constant() for e in M.nonzeros())


@dataclass(frozen=True)
class _Start:
    """The plant's matrices as CasADi constants, the step's symbols, its weights and the
    stage Function (None: every stage inlined)."""

    A: ca.DM
    B: ca.DM
    symbols: dict[str, ca.SX]
    y: ca.SX
    q: ca.SX
    r: ca.SX
    CtQ: ca.SX
    CtQC: ca.SX
    stage: ca.Function | None
    reported: tuple[ca.SX, ca.SX] | None = None
    """What the q and r output blocks hold when not q, r themselves: in exact arithmetic
    log q and log r (q, r are then the weights divided by the largest)."""


def _start(plant: Plant, N: int, reading: Reading, stage_calls: bool) -> _Start:
    n, nu, nr = plant.n, plant.nu, plant.nr
    x = ca.SX.sym("x", n)
    y_prev = ca.SX.sym("y_prev", nr)
    u1, u2, u3 = (ca.SX.sym(s, nu) for s in ("u_km1", "u_km2", "u_km3"))
    w_tilde = ca.SX.sym("w_tilde", N * nr)
    ymin, ymax = ca.SX.sym("ymin", nr), ca.SX.sym("ymax", nr)
    umin, umax = ca.SX.sym("umin", nu), ca.SX.sym("umax", nu)
    alpha = ca.SX.sym("alpha")
    symbols = {"x": x, "w_tilde": w_tilde, "ymin": ymin, "ymax": ymax, "umin": umin}
    symbols |= {"umax": umax, "y_prev": y_prev, "u_km1": u1, "u_km2": u2, "u_km3": u3}
    symbols["alpha"] = alpha
    A, B, C = (ca.sparsify(ca.DM(M)) for M in (plant.A, plant.B, plant.C))
    y = C @ x
    data = (y, y_prev, u1, u2, u3, w_tilde[:nr], ymin, ymax, umin, umax, alpha)
    reported = None
    if reading.arithmetic == "exact":  # same minimiser, no overflow: q, r over the largest
        log_q, log_r = log_weights_function(nr, nu, reading)(*data)
        top = ca.fmax(ca.mmax(log_q), ca.mmax(log_r))
        q, r, reported = ca.exp(log_q - top), ca.exp(log_r - top), (log_q, log_r)
    else:
        q, r = weights_function(nr, nu, reading)(*data)
    CtQ, CtQC = _output_weights(C, q)
    stage = None
    if stage_calls and N > 2 and q.is_dense() and r.is_dense() and _is_symbolic(ca.vertcat(q, r)):
        stage = _stage_function(A, B, C)
    symbols = {k: symbols[k] for k in INPUT_LAYOUT}
    return _Start(A, B, symbols, y, q, r, CtQ, CtQC, stage, reported)


def _w(start: _Start, nr: int, i: int) -> ca.SX:
    """w(k+i), i = 1..N, from the stacked preview."""
    return start.symbols["w_tilde"][(i - 1) * nr : i * nr]


def _inlined_stages(plant: Plant, N: int, start: _Start) -> tuple[tuple[ca.SX, ...], int]:
    """P after the stages N - 1, N - 2, ... that are inlined, and the stage j it stops at:
    the first one the stage Function can run (P dense, no constant entry), 0 when none."""
    n, nu, nr = plant.n, plant.nu, plant.nr
    R = ca.diag(start.r)
    P = (start.CtQC, ca.SX(n, nu), ca.SX(nu, nu), -start.CtQ @ _w(start, nr, N), ca.SX(nu, 1))
    for j in reversed(range(1, N)):
        if start.stage is not None and all(M.is_dense() and _is_symbolic(M) for M in P):
            return P, j
        P = _update_stage(start.A, start.B, P, R, start.CtQ, start.CtQC, _w(start, nr, j))
    return P, 0


def _results(start: _Start, P: tuple[ca.SX, ...], q: ca.SX, r: ca.SX) -> dict[str, ca.SX]:
    """Stage 0 (the first move) from P_1, and the results (OUTPUT_LAYOUT) before
    saturation."""
    x, u1, u2 = (start.symbols[k] for k in ("x", "u_km1", "u_km2"))
    L, inv_diag, Zx, Zu, zg = _factor_stage(start.A, start.B, *P, ca.diag(r))
    u = -_backward(L, inv_diag, Zx @ x + Zu @ u1 + zg)
    K_N = _backward(L, inv_diag, Zx)  # M^-1 Gx = Pi_1 H^-1 F1
    q, r = start.reported or (q, r)
    results = {"u": u, "K_N": ca.vec(K_N), "q": q, "r": r}
    results |= {"next_y_prev": start.y, "next_u_km1": u, "next_u_km2": u1}
    results |= {"next_u_km3": u2, "u_unsaturated": u}
    return results


def _saturated(
    results: dict[str, ca.SX], symbols: dict[str, ca.SX], reading: Reading
) -> dict[str, ca.SX]:
    """The applied input (clipped when the reading saturates) in u and next_u_km1."""
    if reading.saturate_input:
        u = _clip(results["u_unsaturated"], symbols["umin"], symbols["umax"])
        results = {**results, "u": u, "next_u_km1": u}
    return {name: ca.densify(results[name]) for name in OUTPUT_LAYOUT}


def _step_expressions(
    plant: Plant, N: int, reading: Reading, stage_calls: bool = True
) -> tuple[dict[str, ca.SX], dict[str, ca.SX]]:
    """The symbols (INPUT_LAYOUT) and results (OUTPUT_LAYOUT) of one relaxed step, as
    one SX graph.

    Value function V_j(xi) = xi' P_j xi + 2 p_j' xi + const on xi_j = [x(k+j); u(k+j-1)],
    with P = [[Pxx, Pxu], [Pxu', Puu]]. V_N is the output cost at k+N; going back, each
    stage adds the move cost ||u - u_prev||^2_R of its input and, for j >= 1, the output
    cost at k+j. M = R + Ba' P Ba is factored by an explicit Cholesky (nu x nu).

    stage_calls: once P is structurally dense (from stage N - 2 for a dense A), stages
    1 <= j < N are calls to one `_stage_function` rather than inlined copies: the same
    operations on the same values (bit-identical results).
    """
    N = _horizon(N)
    start = _start(plant, N, reading, stage_calls)
    P, j = _inlined_stages(plant, N, start)
    nr = plant.nr
    if j:
        assert start.stage is not None
        acc = _accumulator(P, start.r, start.q)
        for i in reversed(range(1, j + 1)):
            acc = start.stage(acc, _w(start, nr, i))
        P = _unpacked(acc, plant.n, plant.nu)[0]
    results = _results(start, P, start.q, start.r)
    return start.symbols, _saturated(results, start.symbols, reading)


def _folded_step(plant: Plant, N: int, reading: Reading) -> ca.Function | None:
    """The packed step z -> out as an MX Function that chains the stage calls
    (`_chained`), or None when no stage is called.

    head (SX: weights and the inlined stages) -> the stage over w(j), j = J..1 -> tail
    (SX: stage 0, saturation, packing). The same SX operations in the same order as
    `_step_expressions`, so the same bits; only the call structure differs. The
    generated C holds one copy of each piece whatever N is: what grows with N is the
    fold's count, the w_tilde block and an index table of N nr entries (the columns of
    the preview in backward order)."""
    start = _start(plant, N, reading, stage_calls=True)
    P, J = _inlined_stages(plant, N, start)
    if not J:
        return None
    n, nu, nr = plant.n, plant.nu, plant.nr
    z_sx = ca.vertcat(*start.symbols.values())
    acc0 = _accumulator(P, start.r, start.q)
    head = ca.Function("relaxed_head", [z_sx], [acc0])
    acc = ca.SX.sym("acc", acc0.shape[0])
    P_final, r, q = _unpacked(acc, n, nu)
    results = _saturated(_results(start, P_final, q, r), start.symbols, reading)
    tail = ca.Function("relaxed_tail", [z_sx, acc], [ca.vertcat(*results.values())])
    assert start.stage is not None
    z = ca.MX.sym("z", z_sx.shape[0])
    w_block = block_slices(block_sizes(plant, N)[0])["w_tilde"]
    W = ca.reshape(z[w_block], nr, N)  # column i - 1 is w(k+i)
    backward = W[:, list(range(J - 1, -1, -1))]  # w(J), ..., w(1)
    acc_mx = _chained(start.stage, head(z), backward)
    return ca.Function(FUNCTION_NAME, [z], [tail(z, acc_mx)], ["z"], ["out"])


STAGE_BLOCK = 8
"""Stages per block of `_chained`: the C holds STAGE_BLOCK call sites plus at most
STAGE_BLOCK - 1 for the remainder, whatever N is."""


def _chained(stage: ca.Function, acc: ca.MX, W: ca.MX) -> ca.MX:
    """stage applied along the columns of W (acc <- stage(acc, W[:, i]), i = 0, 1, ...).

    Blocks of STAGE_BLOCK unrolled calls, folded over the blocks, then the remainder:
    a fold keeps every intermediate result (one per iteration) in the work vector, so
    folding single stages would touch J accumulators per step; blocks touch J / 8."""
    J = W.shape[1]
    full = J // STAGE_BLOCK
    if full:
        acc_s = ca.MX.sym("acc", stage.size_in(0))
        W_s = ca.MX.sym("W", W.shape[0], STAGE_BLOCK)
        out = acc_s
        for i in range(STAGE_BLOCK):
            out = stage(out, W_s[:, i])
        block = ca.Function("relaxed_stages", [acc_s, W_s], [out])
        acc = block.fold(full)(acc, W[:, : full * STAGE_BLOCK])
    for i in range(full * STAGE_BLOCK, J):
        acc = stage(acc, W[:, i])
    return acc


def _horizon(N: object) -> int:
    if not (isinstance(N, int | np.integer) and N >= 1):
        raise InputError(f"horizon N: expected a positive integer, got {N!r}")
    return int(N)


def relaxed_step_function(
    plant: Plant, N: int, reading: Reading, *, packed: bool = True, stage_calls: bool = True
) -> ca.Function:
    """The Function of one relaxed step: weights, the Riccati minimiser, saturation.

    packed (default): z -> out, one vector each (INPUT_LAYOUT, OUTPUT_LAYOUT), the
    Function `CompiledPath` compiles: with stage_calls an MX Function whose stages are
    one fold (`_folded_step`), else one inlined SX graph. packed=False: the SX
    expressions (stage calls inside one SX graph) with the per-argument reference layout
    (INPUT_NAMES) -> (u unsaturated, K_N nu x n, q, r).
    """
    N = _horizon(N)
    if packed and stage_calls:
        folded = _folded_step(plant, N, reading)
        if folded is not None:
            return folded
    symbols, results = _step_expressions(plant, N, reading, stage_calls)
    if packed:
        z, out = ca.vertcat(*symbols.values()), ca.vertcat(*results.values())
        return ca.Function(FUNCTION_NAME, [z], [out], ["z"], ["out"])
    K_N = ca.reshape(results["K_N"], plant.nu, plant.n)
    outputs = [results["u_unsaturated"], K_N, results["q"], results["r"]]
    inputs = [symbols[name] for name in INPUT_NAMES]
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


class CompiledPath:
    """One relaxed step (weights + minimiser + saturation) as compiled C, with the law's
    history kept in the bound input vector.

    Per step: `compute(x, w_tilde, ymin, ymax, umin, umax)` returns the applied input u;
    the read-only views `u`, `K_N` (nu x n), `q`, `r` and `u_unsaturated` show that
    step's results and are overwritten by the next call (copy what must outlive it). The
    history the next call reads is shown by the read-only views `y_prev`, `u_km1`,
    `u_km2`, `u_km3`: `reset` puts it at rest, each `compute` shifts it (y_prev = C x,
    u_km1 = u, u_km2 = old u_km1, u_km3 = old u_km2), and `set_last_input` replaces the
    u_km1 entry when the caller applies another input than the computed one.

    Attributes after construction: `so_path` (the cached library), `compiled` (True when
    this construction compiled it, False when it was loaded from the cache),
    `compile_seconds` (None when cached), `source_chars` (size of the generated C),
    `flags` (default: `default_flags()`), `function` (the packed Function, for
    reference evaluation: `function(z)` with z = `input_vector`), and `input_slices` /
    `output_slices` (the blocks of INPUT_LAYOUT / OUTPUT_LAYOUT in the two vectors).
    stage_calls=False compiles the fully inlined recursion (same results, ~4x the C; see
    `_step_expressions`).
    """

    def __init__(
        self,
        plant: Plant,
        N: int,
        reading: Reading,
        cache_dir: Path | None = None,
        *,
        flags: tuple[str, ...] | None = None,
        stage_calls: bool = True,
    ) -> None:
        self.plant, self.N, self.reading = plant, int(N), reading
        self.flags = tuple(default_flags() if flags is None else flags)
        self.function = relaxed_step_function(plant, N, reading, stage_calls=stage_calls)
        source = generate_source(self.function)
        self.source_chars = len(source)
        key = cache_key(plant, self.N, reading, source, self.flags)
        directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.so_path = directory / f"{FUNCTION_NAME}_{key[:24]}.so"
        self.compiled = not self.so_path.is_file()
        self.compile_seconds: float | None = None
        if self.compiled:
            start = time.perf_counter()
            compile_shared(source, self.so_path, self.flags)
            self.compile_seconds = time.perf_counter() - start
        try:
            external = ca.external(FUNCTION_NAME, str(self.so_path))
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise CompilerUnavailable(
                f"compiled fast path: cannot load {self.so_path}: {first}"
            ) from exc
        sizes_in, sizes_out = block_sizes(plant, self.N)
        layout = ([external.nnz_in(i) for i in range(external.n_in())], external.n_out())
        if layout != ([sum(sizes_in.values())], 1) or external.nnz_out(0) != sum(
            sizes_out.values()
        ):
            raise CompilerUnavailable(f"compiled fast path: {self.so_path} has unexpected layout")
        self.input_slices = block_slices(sizes_in)
        self.output_slices = block_slices(sizes_out)
        # Bound once: a call is then the C code plus the copies compute() makes.
        self._z = np.zeros(sum(sizes_in.values()))
        self._out = np.zeros(sum(sizes_out.values()))
        self._buffer, self._trigger = external.buffer()
        self._buffer.set_arg(0, memoryview(self._z))
        self._buffer.set_res(0, memoryview(self._out))
        s_in, s_out = self.input_slices, self.output_slices
        self._data = self._z[: s_in["umax"].stop]  # x | w_tilde | ymin | ymax | umin | umax
        self._history = self._z[s_in["y_prev"].start : s_in["u_km3"].stop]
        self._next_history = self._out[s_out["next_y_prev"].start : s_out["next_u_km3"].stop]
        self._last_input = self._z[s_in["u_km1"]]
        self._alpha = self._z[s_in["alpha"]]

        def view(array: np.ndarray) -> np.ndarray:
            array = array.view()
            array.flags.writeable = False
            return array

        n, nu = plant.n, plant.nu
        self.u = view(self._out[s_out["u"]])
        # CasADi's column-major nu x n: K_N[i, j] = out[K_N.start + j * nu + i].
        self.K_N = view(self._out[s_out["K_N"]].reshape(n, nu).T)
        self.q = view(self._out[s_out["q"]])
        self.r = view(self._out[s_out["r"]])
        self.weights = view(self._out[s_out["q"].start : s_out["r"].stop])  # [q | r]
        self.u_unsaturated = view(self._out[s_out["u_unsaturated"]])
        self.y_prev, self.u_km1, self.u_km2, self.u_km3 = (
            view(self._z[s_in[name]]) for name in ("y_prev", "u_km1", "u_km2", "u_km3")
        )
        self.input_vector = view(self._z)
        self.output_vector = view(self._out)

    @property
    def alpha(self) -> float:
        return float(self._alpha[0])

    def reset(self, x0: np.ndarray, u0: np.ndarray, alpha: float) -> None:
        """History at rest before k = 0: y_prev = C x0, u_km1 = u_km2 = u_km3 = u0."""
        s = self.input_slices
        self._z[s["y_prev"]] = self.plant.C @ np.asarray(x0, dtype=float)
        for name in ("u_km1", "u_km2", "u_km3"):
            self._z[s[name]] = u0
        self._alpha[0] = alpha

    def compute(
        self,
        x: np.ndarray,
        w_tilde: np.ndarray,
        ymin: np.ndarray,
        ymax: np.ndarray,
        umin: np.ndarray,
        umax: np.ndarray,
    ) -> np.ndarray:
        """The applied input u(k) of one step, as the read-only view `u`.

        w_tilde = w(k+1..k+N), an (N, nr) array or stacked (N * nr,); all arguments are
        float arrays. Also sets `K_N`, `q`, `r`, `u_unsaturated` and shifts the history.
        Non-finite weights and inputs come back as they are.
        """
        _concatenate((x, w_tilde.reshape(-1), ymin, ymax, umin, umax), out=self._data)
        return self._run()

    def compute_stacked(
        self, x: np.ndarray, w_tilde: np.ndarray, bounds: np.ndarray
    ) -> np.ndarray:
        """`compute` with the bounds as one vector [ymin | ymax | umin | umax]
        (mpcbench.scenario.Bounds.stacked): one concatenate of three arrays."""
        _concatenate((x, w_tilde.reshape(-1), bounds), out=self._data)
        return self._run()

    def _run(self) -> np.ndarray:
        """The C code on the step's data, then the history shifted."""
        self._trigger()
        self._history[:] = self._next_history
        return self.u

    def call(self) -> None:
        """The C code alone on the bound vectors as they are: no copy in or out, the
        history not shifted (a benchmark's measure of the C solve time)."""
        self._trigger()

    def set_last_input(self, u: np.ndarray) -> None:
        """Make u the input applied at the last step (u_km1 of the next one), in place of
        the computed one; y_prev, u_km2 and u_km3 are unchanged."""
        self._last_input[:] = u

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
        """Slow reference: (u, K_N, q, r) of one step from explicit history, no state.

        The explicit-history entry point, for tests that set any history (~2x compute's
        time: eleven slice writes and the copies out). u is
        unsaturated; w_tilde is w(k+1..k+N), (N, nr) or stacked (N * nr,). Returns
        fresh arrays; with copy=False, the read-only views (`u_unsaturated`, `K_N`, `q`,
        `r`) that the next call overwrites. Shares the input vector with `compute`: it
        leaves there the history and alpha it was given, unshifted. Non-finite weights
        come back as they are.
        """
        z, s = self._z, self.input_slices
        z[s["x"]] = x
        z[s["w_tilde"]] = np.reshape(w_tilde, -1)
        for name, value in (("ymin", ymin), ("ymax", ymax), ("umin", umin), ("umax", umax)):
            z[s[name]] = value
        for name, value in (("y_prev", y_prev), ("u_km1", u_km1), ("u_km2", u_km2)):
            z[s[name]] = value
        z[s["u_km3"]] = u_km3
        self._alpha[0] = alpha
        self._trigger()
        views = (self.u_unsaturated, self.K_N, self.q, self.r)
        if copy:
            return tuple(v.copy() for v in views)  # type: ignore[return-value]
        return views
