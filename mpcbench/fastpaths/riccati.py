"""The unconstrained step of eq. 14 by a backward Riccati recursion, O(N) in the horizon.

Same problem as the dense path (fastpaths/dense.py): with Q = diag(q), R = diag(r) and
u(k-1) = u_p,

    J = sum_{i=1..N} |C x(k+i) - w(k+i)|_Q^2 + sum_{i=0..N-1} |u(k+i) - u(k+i-1)|_R^2.

Derivation. Augmented homogeneous state z_i = [x(k+i); u(k+i-1); -1] (size m = n + nu + 1),
input v_i = u(k+i): z_{i+1} = Ab z_i + Bb v_i, Ab = [[A, 0, 0], [0, 0, 0], [0, 0, 1]],
Bb = [B; I; 0]. The move u(k+i) - u(k+i-1) and the next output error
C x(k+i+1) - w(k+i+1) = CA x + CB v - w are linear in [z_i; v_i], so stage i costs
l_i = |X_i [z_i; v_i]|^2 with the rows

    sqrt(r) [0, -I, 0, I]                  (move; for i = 0 it is u(k) - u_p)
    sqrt(q) [CA, 0, w(k+i+1), CB]          (output; the reference rides in column -1).

With V_N = 0 and V_i(z) = z' P_i z (quadratic, linear and constant terms in one P_i),
G_i = X_i'X_i + [Ab, Bb]' P_{i+1} [Ab, Bb] = [[G_zz, G_zv], [G_vz, G_vv]] and, for
i = N-1, ..., 0,

    Kb_i = G_vv^-1 G_vz,   v_i* = -Kb_i z_i,   P_i = G_zz - G_zv Kb_i.

u(k) = -Kb_0 [x; u_p; -1]; Kb_0 = [K_x, K_u, k_ff] and K_N = K_x, since the dense
Pi_1 H^-1 F1 is du(k)/dx(k) with u_p and w~ held.

Square-root form. With P_{i+1} = U'U (U upper, m x m), G_i = Y_i'Y_i for
Y_i = [X_i; U [Ab, Bb]]; one RQ factorisation of Y_i' (LAPACK dgerqf) gives G_i = T T',
T = [[T_zz, T_zv], [0, T_vv]] upper, so P_i = T_zz T_zz' (U <- T_zz'), G_vv = T_vv T_vv'
and Kb_i = T_vv'^-1 T_zv'. Per stage that is one dtrmm (U [Ab, Bb], written in place into
the next Y) and one dgerqf (in place). P stays symmetric positive semidefinite by
construction; the covariance form P = G_zz - G_zv Kb lets P drift asymmetric and lost up
to ~1e-10 relative in tests. G_vv are the block pivots of eliminating v_{N-1}, ..., v_0
from H in turn, so H is positive definite iff every T_vv is nonsingular. The error of
Kb grows like eps / (pivot / |its row of T_vv|), so a ratio below sqrt(eps) (error
beyond ~1e-8) raises np.linalg.LinAlgError, as do non-finite data and q < 0 or r < 0.
Weights spanning 1e18 (the relaxed law's near a bound) stay accurate to ~1e-9 here, where
cond(H) is beyond float64 and the dense Cholesky may succeed and still be wrong.

Cost: N fixed-size stages ((n + nu + 1 + nu) x (n + nu + 1 + nr + nu) factorisations),
O(N (n + nu)^3), against O((N nu)^3) for factoring the dense H. The stage rows of all N
stages are written by two batched products per call; everything that depends only on the
plant (the row template, [Ab, Bb], the buffer views the loop uses) is built in __init__.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg.blas import dtrmm
from scipy.linalg.lapack import dgerqf, dtrtrs

from mpcbench.errors import InputError
from mpcbench.model import Plant

_PIVOT_TOL2 = float(np.finfo(float).eps)  # pivot^2 / |row|^2 at or below this: not PD


class RiccatiPath:
    """u(k) and K_N of eq. 14 for weights q, r given per call, by the recursion above.

    Holds work buffers: one instance must not be shared between threads."""

    def __init__(self, plant: Plant, N: int) -> None:
        if not (isinstance(N, int | np.integer) and N >= 1):
            raise InputError(f"horizon N: expected a positive integer, got {N!r}")
        A, B, C = (np.asarray(a, dtype=float) for a in (plant.A, plant.B, plant.C))
        n, nu, nr, N = plant.n, plant.nu, plant.nr, int(N)
        m = n + nu + 1
        cols = m + nu  # [z; v]
        k = nu + nr  # stage rows; rows k: of Y_i hold U [Ab, Bb]
        self.n, self.nu, self.nr, self.N, self.m, self._k = n, nu, nr, N, m, k
        template = np.zeros((k + m, cols))
        template[:nu, n : n + nu] = -np.eye(nu)
        template[:nu, m:] = np.eye(nu)
        template[nu:k, :n] = C @ A
        template[nu:k, m:] = C @ B
        template[k:][:n, :n] = A  # [Ab, Bb]
        template[k:][:n, m:] = B
        template[k:][n : n + nu, m:] = np.eye(nu)
        template[k:][m - 1, m - 1] = 1.0
        self._template = template
        # Y_i of every stage in C order: Y_i' = Y[i].T is Fortran-contiguous (dgerqf works
        # on it in place, leaving T in its last cols columns, so T_zz is the leading m x m
        # of the column block Y[i].T[:, nr : nr + m]), and so is Y[i - 1, k:].T, which
        # dtrmm overwrites with [Ab, Bb]' T_zz = (U [Ab, Bb])'.
        Y = np.empty((N, k + m, cols))
        self._stack = Y
        self._stages = [
            (Y[i].T, Y[i].T[:, nr : nr + m], Y[i - 1, k:].T) for i in range(N - 1, 0, -1)
        ]
        self._in_place = _lapack_works_in_place(Y, k, nr, m)
        self._scale = np.ones((k + m, 1))
        self._weights = np.empty(k)
        self._z0 = np.empty(m)
        self._z0[m - 1] = -1.0
        self._lower = np.tril(np.ones((nu, nu)))

    def solve(
        self,
        q: np.ndarray,
        r: np.ndarray,
        x: np.ndarray,
        u_prev: np.ndarray,
        w_tilde: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(u(k), K_N) minimising J; w_tilde is (N, nr) for k+1..k+N. Raises
        np.linalg.LinAlgError where the problem is not finite or not positive definite
        (the caller falls back or flags the step)."""
        n, nu, nr, N, m, k = self.n, self.nu, self.nr, self.N, self.m, self._k
        weights = self._weights
        weights[:nu] = r
        weights[nu:] = q
        if not weights.min() >= 0.0:  # False for NaN too
            raise np.linalg.LinAlgError("weights must be non-negative numbers")
        scale = self._scale
        np.sqrt(weights, out=scale[:k, 0])
        z0 = self._z0
        z0[:n] = x
        z0[n : n + nu] = u_prev
        Y = self._stack
        np.multiply(self._template, scale, out=Y)
        np.multiply(np.reshape(w_tilde, (N, nr)), scale[nu:k, 0], out=Y[:, nu:k, m - 1])
        Y[N - 1, k:] = 0.0  # P_N = 0

        if self._in_place:
            for Yt, Tzz, next_rows in self._stages:
                dgerqf(Yt, overwrite_a=1)
                dtrmm(1.0, Tzz, next_rows, side=1, overwrite_b=1)
        else:  # a SciPy whose wrappers copy: same recursion, results copied back
            for Yt, Tzz, next_rows in self._stages:
                Yt[...] = dgerqf(Yt)[0]
                next_rows[...] = dtrmm(1.0, Tzz, next_rows, side=1)
        T = dgerqf(Y[0].T, overwrite_a=1)[0]
        if not self._in_place:
            Y[0].T[...] = T

        # Pivots of every stage at once: Y[:, nr + m:, m:] is T_vv' (its lower part).
        Tvv_T = Y[:, nr + m :, m:]
        row_sq = np.einsum("ilj,ilj,lj->ij", Tvv_T, Tvv_T, self._lower)
        pivots = np.einsum("ijj->ij", Tvv_T)
        if not (pivots * pivots > _PIVOT_TOL2 * row_sq).all():  # False for NaN too
            raise np.linalg.LinAlgError("H not positive definite or data not finite")
        Kb, info = dtrtrs(T[m:, nr + m :], T[:m, nr + m :].T, trans=1)
        u = -(Kb @ z0)
        if info != 0 or not math.isfinite(u.sum() + Kb.sum()):
            raise np.linalg.LinAlgError("non-finite data or result")
        return u, Kb[:, :n].copy()


def _lapack_works_in_place(Y: np.ndarray, k: int, nr: int, m: int) -> bool:
    """Whether dgerqf and dtrmm overwrite the buffer views the fast loop passes them."""
    probe = np.zeros((2, *Y.shape[1:]))
    probe[:, np.arange(Y.shape[2]), np.arange(Y.shape[2])] = 1.0
    T = dgerqf(probe[1].T, overwrite_a=1)[0]
    b = dtrmm(1.0, probe[1].T[:, nr : nr + m], probe[0, k:].T, side=1, overwrite_b=1)
    return np.shares_memory(T, probe[1]) and np.shares_memory(b, probe[0])
