"""Independent numpy references for the tests: eq. 13 and eq. 14 of the paper, written
from the paper's eqs. 8-15 with explicit block selectors, sharing no code with mpcbench."""

from __future__ import annotations

import numpy as np


def selector(i: int, m: int, N: int) -> np.ndarray:
    """Pi_i^(m,N): picks block i (1-based) of size m from a stacked vector of N blocks."""
    P = np.zeros((m, m * N))
    P[:, (i - 1) * m : i * m] = np.eye(m)
    return P


def eq13(A, B, C, N, q, r):
    """H, F1, F2, F3 of eq. 13 by the sums over i, with Psi_i, Phi_i from matrix powers."""
    n, nu = B.shape
    nr = C.shape[0]
    Q, R = np.diag(q), np.diag(r)
    H = selector(1, nu, N).T @ R @ selector(1, nu, N)
    F1 = np.zeros((N * nu, n))
    F2 = np.zeros((N * nu, N * nr))
    for i in range(1, N + 1):
        Phi_i = np.linalg.matrix_power(A, i)
        Psi_i = np.zeros((n, N * nu))
        for j in range(1, i + 1):  # block j multiplies u(k+j-1): A^(i-j) B
            Psi_i[:, (j - 1) * nu : j * nu] = np.linalg.matrix_power(A, i - j) @ B
        H = H + Psi_i.T @ C.T @ Q @ C @ Psi_i
        F1 = F1 + Psi_i.T @ C.T @ Q @ C @ Phi_i
        F2 = F2 - Psi_i.T @ C.T @ Q @ selector(i, nr, N)
        if i >= 2:
            Dd = selector(i, nu, N) - selector(i - 1, nu, N)
            H = H + Dd.T @ R @ Dd
    F3 = -2 * selector(1, nu, N).T @ R
    return 2 * H, 2 * F1, 2 * F2, F3


def eq14_first_move(A, B, C, N, q, r, x, w_tilde, u_p):
    """u(k) = Pi_1 u~* with u~* = -H^-1 (F1 x + F2 w~ + F3 u_p) (eqs. 14-15), and K_N of eq. 23."""
    H, F1, F2, F3 = eq13(A, B, C, N, q, r)
    nu = B.shape[1]
    u_tilde = -np.linalg.solve(H, F1 @ x + F2 @ w_tilde + F3 @ u_p)
    K_N = selector(1, nu, N) @ np.linalg.solve(H, F1)
    return u_tilde[:nu], K_N


def random_plant(rng: np.random.Generator, n: int, nu: int, nr: int):
    A = rng.standard_normal((n, n))
    A *= 0.95 / max(1e-9, np.max(np.abs(np.linalg.eigvals(A))))
    return A, rng.standard_normal((n, nu)), rng.standard_normal((nr, n))
