"""The Alamir constrained MPC of `alamir.alamir_condensed`, not condensed: a multi-stage
QP in the inputs and the predicted states, laid out for HPIPM (through casadi.conic).

Same optimal control problem as the condensed one: the cost

    sum_i ||C x_{i} - w_i||^2_Q  (i = 1..N)  +  ||u_0 - u_prev||^2_R
    + sum_i ||u_i - u_{i-1}||^2_R  (i = 1..N-1)

with the dynamics x_{i+1} = A x_i + B u_i from x_0 = x(k) as equality rows, the input
box, and output bounds on y_{i+1} = C x_{i+1} (hard, or soft with a slack per row).

CasADi's HPIPM interface (casadi/interfaces/hpipm/hpipm_interface.cpp) wants

- z ordered stage by stage, [x_0 u_0 x_1 u_1 ... x_{N-1} u_{N-1} x_N]; the last stage
  has no inputs (nu[N] must be 0 in CasADi 3.8), nx[0] may be 0;
- rows ordered [gap_0 lincon_0 gap_1 lincon_1 ... gap_{N-1} lincon_{N-1} lincon_N], a
  gap_k being the nx[k+1] rows  A_k x_k + B_k u_k + I x_{k+1}  (I a nonzero diagonal,
  lower == upper; we use x_{k+1} - A x_k - B u_k = b) and lincon_k the ng[k] rows
  C_k x_k + D_k u_k;
- H block diagonal per stage: [Q_k S_k'; S_k R_k] on (x_k, u_k), no coupling between
  stages.

The move cost couples u_i with u_{i-1}, so stage i's state carries a copy of the last
input: xi_i = [x_i; v_i] with v_{i+1} = u_i (stages 1..N-1; stage N holds x_N only).
Stage 0 has no state (nx[0] = 0): x(k) and u_prev enter through the gap_0 bounds and
the linear cost. The output rows of y_{i+1} sit in stage i as C A x_i + C B u_i (with
x_0 = x(k)), so that a soft row's slack s_{i+1} can be one of stage i's inputs (the
last stage may not have inputs). Stage inputs are [u_i] or [u_i; s_{i+1}].
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpcbench.errors import InputError
from mpcbench.formulations.alamir import AlamirSettings, condensed_closed_loop
from mpcbench.formulations.qp import QPFormulation, Stages, export_qp, parameter_symbols
from mpcbench.model import Plant


@dataclass(frozen=True)
class SparseLayout:
    """Where each block sits in z (offsets of the first entry).

    `x[i]` is the predicted state x(k+1+i) (i = 0..N-1), `u[i]` the planned input
    u(k+i), `v[i]` the copy of u(k+i) held in stage i+2's state (i = 0..N-2), `s[i]`
    the slacks of the output rows of y(k+1+i) (empty unless soft)."""

    nz: int
    x: tuple[int, ...]
    u: tuple[int, ...]
    v: tuple[int, ...]
    s: tuple[int, ...]
    stages: Stages

    def predicted_states(self, z: np.ndarray, n: int) -> np.ndarray:
        """x(k+1), ..., x(k+N) stacked, as in prediction_matrices' Phi x + Psi u~."""
        return np.concatenate([z[o : o + n] for o in self.x])


def sparse_layout(plant: Plant, N: int, soft_outputs: bool) -> SparseLayout:
    n, nu, nr = plant.n, plant.nu, plant.nr
    if not (isinstance(N, int | np.integer) and N >= 1):
        raise InputError(f"alamir-sparse: horizon N must be a positive integer, got {N!r}")
    ns = nr if soft_outputs else 0
    rows = 2 * nr if soft_outputs else nr
    x, u, v, s = [], [], [], []
    offset = 0
    for k in range(N):  # stage k: [x_k; v_k] (k >= 1), then [u_k; s_{k+1}]
        if k >= 1:
            x.append(offset)
            v.append(offset + n)
            offset += n + nu
        u.append(offset)
        offset += nu
        if soft_outputs:
            s.append(offset)
            offset += ns
    x.append(offset)  # stage N: x_N only
    offset += n
    nx = (0,) + (n + nu,) * (N - 1) + (n,)
    stage_nu = (nu + ns,) * N + (0,)
    ng = (rows,) * N + (0,)
    return SparseLayout(
        nz=offset,
        x=tuple(x),
        u=tuple(u),
        v=tuple(v),
        s=tuple(s),
        stages=Stages(N=N, nx=nx, nu=stage_nu, ng=ng),
    )


def alamir_sparse(plant: Plant, settings: AlamirSettings) -> QPFormulation:
    N, n, nu, nr = settings.N, plant.n, plant.nu, plant.nr
    soft = settings.soft_outputs
    layout = sparse_layout(plant, N, soft)
    p = parameter_symbols(plant, N)
    A, B, C = (ca.DM(M) for M in (plant.A, plant.B, plant.C))
    Q, R = ca.DM(settings.q), ca.DM(settings.r)

    u = [ca.SX.sym(f"u{k}", nu) for k in range(N)]
    x = [p["x"]] + [ca.SX.sym(f"x{k}", n) for k in range(1, N + 1)]
    v = [None] + [ca.SX.sym(f"v{k}", nu) for k in range(1, N)]
    s = [ca.SX.sym(f"s{k + 1}", nr) for k in range(N)] if soft else []

    parts: list[ca.SX] = []
    rows: list[ca.SX] = []
    lower: list[ca.SX] = []
    upper: list[ca.SX] = []
    zeros_n, zeros_u = ca.DM.zeros(n), ca.DM.zeros(nu)
    inf_y = ca.DM.inf(nr)
    for k in range(N):
        if k >= 1:
            parts += [x[k], v[k]]
        parts.append(u[k])
        if soft:
            parts.append(s[k])
        # gap_k: x_{k+1} - A x_k - B u_k = 0 (x_0 = x(k) moves to the bounds), v_{k+1} = u_k
        rows.append(x[k + 1] - A @ x[k] - B @ u[k])
        lower.append(zeros_n)
        upper.append(zeros_n)
        if k + 1 < N:
            rows.append(v[k + 1] - u[k])
            lower.append(zeros_u)
            upper.append(zeros_u)
        # lincon_k: y_{k+1} predicted from stage k's variables
        y_next = C @ (A @ x[k] + B @ u[k])
        if soft:
            rows += [y_next + s[k], y_next - s[k]]
            lower += [p["ymin"], -inf_y]
            upper += [inf_y, p["ymax"]]
        else:
            rows.append(y_next)
            lower.append(p["ymin"])
            upper.append(p["ymax"])
    parts.append(x[N])
    z = ca.vertcat(*parts)
    g = ca.vertcat(*rows)
    # the layout's offsets name the same entries as the symbols (one source of truth)
    assert z.numel() == layout.nz
    for offsets, blocks in ((layout.u, u), (layout.x, x[1:]), (layout.v, v[1:]), (layout.s, s)):
        assert all(ca.is_equal(z[o], b[0]) for o, b in zip(offsets, blocks, strict=True))

    J = ca.SX(0)
    for i in range(1, N + 1):
        e = C @ x[i] - p["w"][(i - 1) * nr : i * nr]
        J += ca.dot(Q * e, e)
    moves = [u[0] - p["u_prev"]] + [u[k] - v[k] for k in range(1, N)]
    for move in moves:
        J += ca.dot(R * move, move)
    if soft:
        s_all = ca.vertcat(*s)
        J += settings.slack_l1 * ca.sum1(s_all) + settings.slack_l2 * ca.dot(s_all, s_all)

    z_lo = ca.SX.zeros(layout.nz)
    z_hi = ca.SX.zeros(layout.nz)
    z_lo[:] = -np.inf
    z_hi[:] = np.inf
    for o in layout.u:
        z_lo[o : o + nu] = p["umin"]
        z_hi[o : o + nu] = p["umax"]
    for o in layout.s:
        z_lo[o : o + nr] = 0.0

    name = "alamir-sparse-soft" if soft else "alamir-sparse"
    shape, function = export_qp(
        name,
        z,
        p,
        J,
        g,
        (ca.vertcat(*lower), ca.vertcat(*upper)),
        (z_lo, z_hi),
        layout.stages,
    )
    return QPFormulation(
        name=name,
        shape=shape,
        step_function=function,
        nu=nu,
        input_offsets=layout.u,
        incremental=False,
        # the unconstrained law is the condensed one's: same problem, same K_N (the slacks
        # do not move it: no cost couples them with u)
        closed_loop=condensed_closed_loop(plant, settings),
        settings={"formulation": name, **settings.as_dict()},
    )
