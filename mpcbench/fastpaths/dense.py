"""Dense path of the relaxed law: H and F1 as affine combinations of fixed matrices.

With diagonal Q = diag(q) and R = diag(r) held over the horizon (eq. 13),

    H  = sum_p q_p M_p + sum_j r_j M'_j,   M_p = 2 sum_i (C Psi)_{i,p}' (C Psi)_{i,p},
                                          M'_j = 2 sum_i D_{i,j}' D_{i,j}
    F1 = sum_p q_p G_p,                    G_p = 2 sum_i (C Psi)_{i,p}' (C Phi)_{i,p}

where (C Psi)_{i,p} is the row of output p at prediction step i. The M, G stacks are
built once; per step H and F1 are one matrix-vector product each with the nr + nu
weights, then one LAPACK posv solves for [f, F1] together. Few, large numpy calls:
per-call overhead, not flops, dominates at these sizes (DESIGN.md).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from scipy.linalg.lapack import dposv

from mpcbench.model import Plant, prediction_matrices


class DensePath:
    """u(k) and K_N of the paper's cost for given diagonal weights (eq. 14 and 23)."""

    def __init__(self, plant: Plant, N: int) -> None:
        pr = prediction_matrices(plant, N)
        nr, nu, n = plant.nr, plant.nu, plant.n
        self.nu, self.n, self.size = nu, n, N * nu
        rows_of = [np.arange(p, N * nr, nr) for p in range(nr)]
        moves_of = [np.arange(j, N * nu, nu) for j in range(nu)]
        M = [2.0 * pr.CPsi[rows].T @ pr.CPsi[rows] for rows in rows_of]
        M += [2.0 * pr.D[rows].T @ pr.D[rows] for rows in moves_of]
        self._M = np.stack(M).reshape(nr + nu, -1)
        self._G = np.stack([2.0 * pr.CPsi[rows].T @ pr.CPhi[rows] for rows in rows_of]).reshape(
            nr, -1
        )
        self._CPsi_T = np.ascontiguousarray(pr.CPsi.T)
        self._q_index = np.tile(np.arange(nr), N)
        self._weights = np.empty(nr + nu)
        self._rhs = np.empty((self.size, 1 + n), order="F")

    def hessian(self, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """H and F1 of eq. 13 for weights q, r."""
        w = self._weights
        w[: len(q)], w[len(q) :] = q, r
        H = (w @ self._M).reshape(self.size, self.size)
        F1 = (q @ self._G).reshape(self.size, self.n)
        return H, F1

    def linear_term(
        self, q: np.ndarray, r: np.ndarray, u_prev: np.ndarray, w_tilde: np.ndarray
    ) -> np.ndarray:
        """F2 w~ + F3 u_p of eq. 13 (the part of f that does not multiply x)."""
        g = -2.0 * (self._CPsi_T @ (q[self._q_index] * w_tilde.reshape(-1)))
        g[: self.nu] -= 2.0 * r * u_prev
        return g

    def solve(
        self,
        q: np.ndarray,
        r: np.ndarray,
        x: np.ndarray,
        u_prev: np.ndarray,
        w_tilde: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, str]:
        """u(k), K_N and 'ok', or 'ill-conditioned' when Cholesky failed on an H that is
        positive definite in exact arithmetic (weights spanning more than ~1e16) and a
        least-squares solve gave the minimiser to the accuracy the data allow."""
        H, F1 = self.hessian(q, r)
        rhs = self._rhs
        rhs[:, 0] = self.linear_term(q, r, u_prev, w_tilde)
        rhs[:, 1:] = F1
        _, solution, info = dposv(H, rhs, lower=0, overwrite_a=1, overwrite_b=0)
        status = "ok"
        if info != 0:
            H, _ = self.hessian(q, r)
            solution = scipy.linalg.lstsq(H, rhs, check_finite=False)[0]
            status = "ill-conditioned"
        K_N = solution[: self.nu, 1:]
        u = -(solution[: self.nu, 0] + K_N @ x)
        return u, K_N, status
