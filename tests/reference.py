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


# --- high-precision reference of the relaxed law's step (mpmath) -------------------------
#
# The per-step problem of eq. 14 for given log-weights, by the normal equations at a
# precision chosen from the weights' spread, and eqs. 18-21 as logarithms. Written from
# the paper's equations with mpmath, sharing nothing with mpcbench or numpy's LAPACK.

import math  # noqa: E402

import mpmath as mp  # noqa: E402

REF_DIGITS = 60
"""Digits kept beyond the weights' spread (the normal equations square nothing here: the
spread alone is cond(H) up to the plant's own condition, far below 1e60)."""
REF_GAP_DIGITS = (250, 300)
"""Beyond 600 digits of spread, gaps between sorted weights wider than this many digits
are narrowed to it; the minimiser is solved for both widths and must agree to 1e-40
(it is then in its asymptotic regime, where it no longer depends on the ratio)."""


def _mp_matmul(X, Y):
    return [[mp.fsum(X[i][k] * Y[k][j] for k in range(len(Y))) for j in range(len(Y[0]))]
            for i in range(len(X))]


class RelaxedStepReference:
    """u~ of eq. 14 for diagonal weights given by their natural logarithms, exactly."""

    def __init__(self, A, B, C, N):
        self.A, self.B, self.C = (np.asarray(M, dtype=float) for M in (A, B, C))
        self.N = int(N)
        self._stacks = {}

    def _rows(self, dps):
        """Per output p: the rows C A^(i-j) B of y(k+i) over u~ and the rows C A^i of x."""
        if dps not in self._stacks:
            with mp.workdps(dps):
                n, nu = self.B.shape
                nr, N = self.C.shape[0], self.N
                A = [[mp.mpf(v) for v in row] for row in self.A]
                B = [[mp.mpf(v) for v in row] for row in self.B]
                CA = [[[mp.mpf(v) for v in row] for row in self.C]]  # C A^i
                for _ in range(N):
                    CA.append(_mp_matmul(CA[-1], A))
                markov = [_mp_matmul(CA[i], B) for i in range(N)]  # C A^i B
                rows = [[[mp.mpf(0)] * (N * nu) for _ in range(N)] for _ in range(nr)]
                for i in range(1, N + 1):
                    for j in range(1, i + 1):
                        for p in range(nr):
                            for c in range(nu):
                                rows[p][i - 1][(j - 1) * nu + c] = markov[i - j][p][c]
                free = [[CA[i][p] for i in range(1, N + 1)] for p in range(nr)]
                normal = [
                    [[mp.fsum(a[c1] * a[c2] for a in rows[p]) for c2 in range(N * nu)]
                     for c1 in range(N * nu)]
                    for p in range(nr)
                ]
                self._stacks[dps] = (rows, free, normal)
        return self._stacks[dps]

    def _solve(self, x, u_prev, w_tilde, log_w, dps):
        """u~ for weights exp(log_w) (mp numbers, largest 0) at dps digits."""
        rows, free, normal = self._rows(dps)
        nu, nr, N = self.B.shape[1], self.C.shape[0], self.N
        m = N * nu
        with mp.workdps(dps):
            wq = [mp.exp(v) for v in log_w[:nr]]
            wr = [mp.exp(v) for v in log_w[nr:]]
            xs = [mp.mpf(float(v)) for v in x]
            H = [[mp.fsum(wq[p] * normal[p][i][j] for p in range(nr)) for j in range(m)]
                 for i in range(m)]
            g = [mp.mpf(0)] * m
            for p in range(nr):
                for i in range(N):
                    target = mp.mpf(float(w_tilde[i][p])) - mp.fsum(
                        a * b for a, b in zip(free[p][i], xs, strict=True)
                    )
                    for c, a in enumerate(rows[p][i]):
                        if a:
                            g[c] += wq[p] * a * target
            for i in range(N):  # moves: u(k) - u_p, then u(k+i) - u(k+i-1), weight r_j
                for j in range(nu):
                    c = i * nu + j
                    H[c][c] += wr[j]
                    if i == 0:
                        g[c] += wr[j] * mp.mpf(float(u_prev[j]))
                    else:
                        H[c - nu][c - nu] += wr[j]
                        H[c][c - nu] -= wr[j]
                        H[c - nu][c] -= wr[j]
            return _gauss(H, g)

    def plan(self, x, u_prev, w_tilde, log_q, log_r):
        """u~ (as floats) minimising sum_i |C x(k+i) - w(k+i)|^2_Q + sum |moves|^2_R with
        Q = diag(e^log_q), R = diag(e^log_r); w_tilde is (N, nr)."""
        log_w = [float(v) for v in (*log_q, *log_r)]
        top = max(log_w)
        digits = (top - min(log_w)) / math.log(10)
        if digits <= 600:
            dps = 50 * math.ceil((digits + REF_DIGITS) / 50)
            with mp.workdps(dps):
                shifted = [mp.mpf(v) - mp.mpf(top) for v in log_w]
            return [float(v) for v in self._solve(x, u_prev, w_tilde, shifted, dps)]
        answers = []
        for gap in REF_GAP_DIGITS:
            narrowed = _narrowed(log_w, gap * math.log(10))
            span = (max(narrowed) - min(narrowed)) / math.log(10)
            dps = 50 * math.ceil((span + REF_DIGITS) / 50)
            with mp.workdps(dps):
                answers.append(self._solve(x, u_prev, w_tilde, [mp.mpf(v) for v in narrowed], dps))
        scale = 1 + max(abs(v) for v in answers[0])
        assert max(abs(a - b) for a, b in zip(*answers, strict=True)) < mp.mpf(10) ** -40 * scale
        return [float(v) for v in answers[1]]


def _narrowed(log_w, gap):
    """log_w - max, with every gap between sorted values wider than `gap` narrowed to it."""
    order = sorted(range(len(log_w)), key=lambda i: -log_w[i])
    out = [0.0] * len(log_w)
    level = 0.0
    for a, b in zip(order, order[1:], strict=False):
        level -= min(log_w[a] - log_w[b], gap)
        out[b] = level
    return out


def _gauss(H, g):
    """H^-1 g by Gaussian elimination with partial pivoting (lists of mpf)."""
    m = len(g)
    M = [row[:] + [g[i]] for i, row in enumerate(H)]
    for k in range(m):
        pivot = max(range(k, m), key=lambda i: abs(M[i][k]))
        M[k], M[pivot] = M[pivot], M[k]
        inverse = 1 / M[k][k]
        for i in range(k + 1, m):
            factor = M[i][k] * inverse
            if factor:
                for j in range(k, m + 1):
                    M[i][j] -= factor * M[k][j]
    u = [mp.mpf(0)] * m
    for i in reversed(range(m)):
        u[i] = (M[i][m] - mp.fsum(M[i][j] * u[j] for j in range(i + 1, m))) / M[i][i]
    return u


def relaxed_log_weights(y, y_prev, u1, u2, u3, w, ymin, ymax, umin, umax, alpha, reading):
    """log q, log r of eqs. 18-21 (causal indexing) in 50-digit arithmetic, from a reading
    given as a dict (q_form, distance, guard_eps, previous_increment, c_rule)."""
    with mp.workdps(50):
        f = [[mp.mpf(float(v)) for v in vec] for vec in (y, y_prev, u1, u2, u3, w)]
        y, y_prev, u1, u2, u3, w = f
        bounds = (ymin, ymax, umin, umax)
        ymin, ymax, umin, umax = ([mp.mpf(float(v)) for v in vec] for vec in bounds)
        eps = mp.mpf(reading["guard_eps"])

        def distance(v, lo, hi):
            if reading["distance"] == "literal":
                return min(abs(v - hi), abs(v - lo))
            return max(min(v - lo, hi - v), eps)

        u_hat = [2 * a - b for a, b in zip(u1, u2, strict=True)]
        du_hat = [a - b for a, b in zip(u1, u2, strict=True)]
        same = reading["previous_increment"] == "same-increment"
        du_prev = du_hat if same else [a - b for a, b in zip(u2, u3, strict=True)]
        d_u = [distance(v, lo, hi) for v, lo, hi in zip(u_hat, umin, umax, strict=True)]
        c = [1 / d if d else mp.inf for d in d_u]
        y_hat = [2 * a - b for a, b in zip(y, y_prev, strict=True)]
        sigma = []
        for v, target, lo, hi in zip(y_hat, w, ymin, ymax, strict=True):
            d = distance(v, lo, hi)
            sigma.append(mp.mpf(alpha) + (abs(v - target) / d if d else mp.inf))
        c_out = c if reading["c_rule"] == "paired" else [max(c)] * len(y)
        if reading["q_form"] == "exp-product":
            log_q = [s * cc for s, cc in zip(sigma, c_out, strict=True)]
        else:
            log_q = [s + mp.log(cc) for s, cc in zip(sigma, c_out, strict=True)]
        log_r = [mp.log(cc + abs(a - b)) for cc, a, b in zip(c, du_hat, du_prev, strict=True)]
        return [float(v) for v in log_q], [float(v) for v in log_r]
