"""The unconstrained step of eq. 14 by a backward Riccati recursion, O(N) in the horizon.

Same problem as the dense path (fastpaths/dense.py): with Q = diag(q), R = diag(r) and
u(k-1) = u_p,

    J = sum_{i=1..N} |C x(k+i) - w(k+i)|_Q^2 + sum_{i=0..N-1} |u(k+i) - u(k+i-1)|_R^2.

Derivation. Take the homogeneous augmented state z_i = [x(k+i); u(k+i-1); 1] (size
m = n + nu + 1) and input v_i = u(k+i): z_{i+1} = Ab z_i + Bb v_i with
Ab = [[A, 0, 0], [0, 0, 0], [0, 0, 1]], Bb = [B; I; 0]. The move u(k+i) - u(k+i-1) and the
output error of the next instant, C x(k+i+1) - w(k+i+1), are linear in [z_i; v_i], so
the stage cost is one sum of squares, l_i = |X_i [z_i; v_i]|^2 with the rows

    sqrt(r) [0, -I, 0, I]                     (move)
    sqrt(q) [CA, 0, -w(k+i+1), CB]            (output; w enters the constant column).

With V_N = 0 and V_i(z) = z' P_i z (P_i carries the quadratic, linear and constant terms),
G_i = L_i + [Ab, Bb]' P_{i+1} [Ab, Bb] = [[G_zz, G_zv], [G_vz, G_vv]] and

    Kb_i = G_vv^-1 G_vz,   v_i* = -Kb_i z_i,   P_i = G_zz - G_zv Kb_i,   i = N-1, ..., 0,

u(k) = -Kb_0 [x; u_p; 1], and Kb_0 = [K_x, K_u, k_ff] with K_N = K_x: the dense
Pi_1 H^-1 F1 is du(k)/dx(k) with u_p and w~ held.

The recursion runs in square-root form: with P_{i+1} = U' U (U upper, m x m), G_i = Y'Y
for Y = [X_i; U [Ab, Bb]], and one RQ factorisation of Y' (LAPACK dgerqf, in place) gives
G_i = T T' with T = [[T_zz, T_zv], [0, T_vv]] upper; then P_i = T_zz T_zz' (so U <- T_zz'),
G_vv = T_vv T_vv' and Kb = T_vv'^-1 T_zv'. Two LAPACK/BLAS calls a stage (dtrmm for U [Ab, Bb],
dgerqf), P stays symmetric positive semidefinite by construction (the covariance form
P = G_zz - G_zv Kb drifts asymmetric, losing up to ~1e-10 relative), and the accuracy
follows cond(T_vv) = sqrt(cond(G_vv)). G_vv are the block pivots of eliminating
v_{N-1}, ..., v_0 from H in turn, so H is positive definite iff every T_vv is nonsingular;
a pivot below sqrt(eps) of its row (about where Cholesky of the dense H fails) raises
LinAlgError, as do non-finite data and q < 0 or r < 0.

Cost: N stages of fixed-size ((n + nu) x (n + nr + nu) factorisations), O(N (n + nu)^3),
against O((N nu)^3) for the dense H; the stage rows of all N stages are written in one
batched product, and everything that depends only on the plant is built in `__init__`.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.blas import dtrmm
from scipy.linalg.lapack import dgerqf, dtrtrs

from mpcbench.model import InputError, Plant

_PIVOT_TOL = float(np.sqrt(np.finfo(float).eps))


class RiccatiPath:
    """u(k) and K_N of eq. 14 for weights q, r given per call, by the recursion above.

    Holds work buffers: one instance must not be shared across threads."""

    def __init__(self, plant: Plant, N: int) -> None:
        if not (isinstance(N, int | np.integer) and N >= 1):
            raise InputError(f"horizon N: expected a positive integer, got {N!r}")
        A, B, C = (np.asarray(a, dtype=float) for a in (plant.A, plant.B, plant.C))
        n, nu, nr, N = plant.n, plant.nu, plant.nr, int(N)
        m = n + nu + 1
        cols = m + nu  # [z; v]
        k = nu + nr  # stage rows; rows k: hold U [Ab, Bb]
        self.n, self.nu, self.nr, self.N, self.m, self._k = n, nu, nr, N, m, k
        AB = np.zeros((m, cols))  # [Ab, Bb]
        AB[:n, :n] = A
        AB[m - 1, m - 1] = 1.0
        AB[:n, m:] = B
        AB[n : n + nu, m:] = np.eye(nu)
        template = np.zeros((k + m, cols))
        template[:nu, n : n + nu] = -np.eye(nu)
        template[:nu, m:] = np.eye(nu)
        template[nu:k, :n] = C @ A
        template[nu:k, m:] = C @ B
        template[k:] = AB
        self._template = template
        # Y_i of every stage, C order, so Y_i' = stack[i].T is Fortran-contiguous and its
        # column block stack[i, k:].T takes dtrmm's result in place.
        self._stack = np.empty((N, k + m, cols))
        self._scale = np.ones((k + m, 1))
        self._z0 = np.empty(m)
        self._z0[m - 1] = 1.0

    def solve(
        self,
        q: np.ndarray,
        r: np.ndarray,
        x: np.ndarray,
        u_prev: np.ndarray,
        w_tilde: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(u(k), K_N) minimising J; raises np.linalg.LinAlgError where the problem is not
        finite or not positive definite (the caller falls back or flags the step)."""
        n, nu, nr, N, m, k = self.n, self.nu, self.nr, self.N, self.m, self._k
        q = np.asarray(q, dtype=float).reshape(nr)
        r = np.asarray(r, dtype=float).reshape(nu)
        w = np.asarray(w_tilde, dtype=float).reshape(N, nr)
        z0 = self._z0
        z0[:n] = x
        z0[n : n + nu] = u_prev
        if not (np.isfinite(z0).all() and np.isfinite(w).all()):
            raise np.linalg.LinAlgError("non-finite state, input or reference")
        if not (q.min() >= 0.0 and r.min() >= 0.0 and np.isfinite(q.sum() + r.sum())):
            raise np.linalg.LinAlgError("weights must be finite and non-negative")
        sq = np.sqrt(q)
        scale = self._scale
        scale[:nu, 0] = np.sqrt(r)
        scale[nu:k, 0] = sq
        Y = self._stack
        np.multiply(self._template, scale, out=Y)
        np.multiply(w, -sq, out=Y[:, nu:k, m - 1])
        Y[N - 1, k:] = 0.0  # P_N = 0

        off = nr  # Y' is cols x (k + m); T sits in its last cols columns
        for i in range(N - 1, 0, -1):
            T = dgerqf(Y[i].T, overwrite_a=1)[0]
            dtrmm(1.0, T[:m, off : off + m], Y[i - 1, k:].T, side=1, overwrite_b=1)
        T = dgerqf(Y[0].T, overwrite_a=1)[0]

        # Pivots of every stage (T_vv' lies in Y[:, off + m:, m:]), checked in one go.
        Tvv_T = np.tril(Y[:, off + m :, m:])
        row_norms = np.sqrt(np.einsum("ilj,ilj->ij", Tvv_T, Tvv_T))
        pivots = np.abs(np.diagonal(Tvv_T, axis1=1, axis2=2))
        if not np.all(pivots > _PIVOT_TOL * row_norms):
            raise np.linalg.LinAlgError("H not positive definite (a Riccati pivot vanished)")
        Kb, info = dtrtrs(T[m:, off + m :], T[:m, off + m :].T, trans=1)
        u = -(Kb @ z0)
        if info != 0 or not np.isfinite(u.sum() + Kb.sum()):
            raise np.linalg.LinAlgError("non-finite result")
        return u, Kb[:, :n].copy()
