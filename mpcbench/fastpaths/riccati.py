"""The unconstrained step of eq. 14 by a backward Riccati recursion, O(N) in the horizon.

Same problem as the dense path (`controllers.relaxed._QuadraticLaw`): with Q = diag(q),
R = diag(r), u(k-1) = u_p,

    J = sum_{i=1..N} |C x(k+i) - w(k+i)|_Q^2 + sum_{i=0..N-1} |u(k+i) - u(k+i-1)|_R^2.

Derivation. Take the homogeneous augmented state z_i = [x(k+i); u(k+i-1); 1] (size
m = n + nu + 1) and input v_i = u(k+i), so z_{i+1} = Ab z_i + Bb v_i with
Ab = [[A, 0, 0], [0, 0, 0], [0, 0, 1]], Bb = [B; I; 0], and write M = [Ab, Bb]. The move
cost and the output cost of the *next* instant are then one stage cost in (z_i, v_i):

    l_i = |S [z_i; v_i]|_R^2 + |O_i [z_i; v_i]|_Q^2,
    S = [0, -I, 0, I],  O_i = [CA, 0, -w(k+i+1), CB]   (C x(k+i+1) - w(k+i+1)),

i.e. l_i = [z; v]' L_i [z; v] with L_i = S'RS + O_i'QO_i (the reference enters O_i's
constant column, so the linear and affine terms ride in the last row/column of L_i).
With V_N = 0 and V_i(z) = z' P_i z (P_i holds the quadratic, linear and constant part):

    G     = L_i + M' P_{i+1} M            = [[G_zz, G_zv], [G_vz, G_vv]]
    Kb_i  = G_vv^-1 G_vz                  (v_i* = -Kb_i z_i; one Cholesky of nu x nu)
    P_i   = G_zz - G_zv Kb_i              for i = N-1, ..., 0,

and u(k) = -Kb_0 [x; u_p; 1]. Kb_0 = [K_x, K_u, k_ff]: the dense K_N = Pi_1 H^-1 F1 is
du(k)/dx(k) with u_p and w~ held, i.e. K_N = K_x. G_vv is the block pivot of eliminating
v_{N-1}, ..., v_0 from H in turn, so H is positive definite iff every G_vv is: the
Cholesky (LAPACK dposv) failing here is exactly the dense cho_factor failing.

Cost: N stages of fixed-size (m + nu) matrix products and one nu x nu Cholesky solve,
O(N (n + nu)^3), against O((N nu)^3) for factoring the dense H; the N stage matrices L_i
are formed in one batched product. Everything that depends only on the plant (M, M',
[CA, 0, 0, CB], S) is built once in `__init__`.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from mpcbench.model import InputError, Plant


class RiccatiPath:
    """u(k) and K_N of eq. 14 for weights q, r given per call, by the recursion above."""

    def __init__(self, plant: Plant, N: int) -> None:
        if not (isinstance(N, int | np.integer) and N >= 1):
            raise InputError(f"horizon N: expected a positive integer, got {N!r}")
        A, B, C = (np.asarray(a, dtype=float) for a in (plant.A, plant.B, plant.C))
        n, nu, nr = plant.n, plant.nu, plant.nr
        m = n + nu + 1
        self.n, self.nu, self.nr, self.N, self.m = n, nu, nr, int(N), m
        M = np.zeros((m, m + nu))
        M[:n, :n] = A
        M[m - 1, m - 1] = 1.0
        M[:n, m:] = B
        M[n : n + nu, m:] = np.eye(nu)
        self._M = M
        self._MT = np.ascontiguousarray(M.T)
        # O_i for all stages; solve() writes -w(k+i+1) into column m - 1.
        O = np.zeros((self.N, nr, m + nu))
        O[:, :, :n] = C @ A
        O[:, :, m:] = C @ B
        self._O = O
        S = np.zeros((nu, m + nu))
        S[:, n : n + nu] = -np.eye(nu)
        S[:, m:] = np.eye(nu)
        self._S = S
        self._ST = np.ascontiguousarray(S.T)

    def solve(
        self,
        q: np.ndarray,
        r: np.ndarray,
        x: np.ndarray,
        u_prev: np.ndarray,
        w_tilde: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(u(k), K_N) minimising J; raises np.linalg.LinAlgError if the problem is not
        finite or not positive definite (the caller falls back or flags the step)."""
        n, nu, nr, N, m = self.n, self.nu, self.nr, self.N, self.m
        q = np.asarray(q, dtype=float).reshape(nr)
        r = np.asarray(r, dtype=float).reshape(nu)
        z0 = np.empty(m)
        z0[:n] = x
        z0[n : n + nu] = u_prev
        z0[m - 1] = 1.0
        w = np.asarray(w_tilde, dtype=float).reshape(N, nr)
        if not (np.isfinite(q).all() and np.isfinite(r).all() and np.isfinite(z0).all()):
            raise np.linalg.LinAlgError("non-finite weights or state")
        if not np.isfinite(w).all():
            raise np.linalg.LinAlgError("non-finite reference")

        O = self._O.copy()
        O[:, :, m - 1] = -w
        # L_i = O_i' Q O_i + S' R S for all i in one batched product.
        L = np.matmul(O.transpose(0, 2, 1) * q, O)
        L += (self._ST * r) @ self._S

        M, MT, dposv = self._M, self._MT, lapack.dposv
        G = L[N - 1]  # stage N - 1: P_N = 0
        for i in range(N - 1, -1, -1):
            _, Kb, info = dposv(G[m:, m:], G[m:, :m])
            if info != 0:
                raise np.linalg.LinAlgError(f"stage {i}: G_vv not positive definite")
            if i:
                P = G[:m, :m] - G[:m, m:] @ Kb
                G = MT @ (P @ M)
                G += L[i - 1]
        u = -(Kb @ z0)
        K_N = Kb[:, :n]
        if not (np.isfinite(u).all() and np.isfinite(K_N).all()):
            raise np.linalg.LinAlgError("non-finite result")
        return u, K_N.copy()
