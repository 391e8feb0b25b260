"""The relaxed law's minimiser for any weights: sorted, pivoted QR on the square-root system.

With Q = diag(q), R = diag(r), eq. 14 is the weighted least-squares problem

    min over u~  sum_rows  w_row (a_row' u~ - b_row)^2
    rows: (C Psi)_{i,p} u~ ~ w(k+i)_p - (C Phi)_{i,p} x   with weight q_p   (i = 1..N)
          D_{i,j} u~ ~ [u_p]_j (i = 1) or 0 (i > 1)         with weight r_j

Near a bound the relaxed weights span 1e12 to far beyond the double range (q = e^(sigma c)
reaches e^4000). The normal equations H = sum w M square that spread (cond(H) ~ spread x
cond at equal weights), and a Cholesky that succeeds can still be far off the minimiser.

Method (Powell and Reid 1969; Cox and Higham, "Stability of Householder QR factorization
for weighted least squares problems", 1998; Bjorck, "Numerical Methods for Least Squares
Problems", 1996, section 4.4): scale each row by sqrt(w_row / w_max), sort the rows by
their scaled infinity norm, heaviest first, and factor with Householder QR with column
pivoting (LAPACK dgeqp3). That factorisation is row-wise backward stable: the computed
minimiser is exact for rows each perturbed by a few eps relative to itself, whatever the
weights. The error then depends on the problem's conditioning under row-wise relative
perturbations, which is bounded independently of the weights (Stewart 1989, Forsgren
1996), not on the spread; without the sort or the pivoting it does (tests).

The weights arrive as natural logarithms (`log_weights_function`): dividing the cost by
w_max changes no minimiser, so only differences of logarithms are used and nothing
overflows. Sorted log-weights more than GAP_CAP apart (a ratio below 1e-100) are moved
closer, to GAP_CAP: the lighter rows then only decide the directions the heavier rows
leave free, at a ratio of 1e-100 as at 1e-1000 (the minimiser changes by O(ratio)), and
the scaled rows stay normal doubles (the scales span at most e^-MAX_SPAN/2, not below
1e-250), so no lighter row is lost to underflow.

A step is `stiff` when its log-weights span more than FAST_SPREAD (1e6): below that, the
fast paths (Cholesky on H, the Riccati recursion, the generated C) have been measured to
agree with a 100+ digit reference to 2e-11 on the bundled studies; above, they are not
trusted and this solver answers.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg.lapack import dgeqp3, dormqr, dtrtrs

from mpcbench.model import Plant, prediction_matrices

FAST_SPREAD = math.log(1e6)
"""Largest log-weight spread at which the fast paths' answers are used."""
GAP_CAP = math.log(1e100)
"""Gaps between sorted log-weights beyond this are moved down to it."""
MAX_SPAN = 1150.0
"""Largest log-weight spread after the gaps are capped (row scales above e^-575)."""


def spread(log_q: np.ndarray, log_r: np.ndarray) -> float:
    """max - min of the log-weights: log of the ratio of the largest weight to the smallest
    (NaN when one is NaN, inf when one is infinite)."""
    log_w = np.concatenate((log_q, log_r))
    return float(log_w.max() - log_w.min())


def scaled_weights(log_q: np.ndarray, log_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """q / w_max and r / w_max from their logarithms: the same minimiser, no overflow."""
    top = max(log_q.max(), log_r.max())
    return np.exp(log_q - top), np.exp(log_r - top)


def compressed(log_w: np.ndarray) -> np.ndarray:
    """Log-weights relative to the largest (<= 0), each gap between consecutive sorted
    values capped at min(GAP_CAP, MAX_SPAN / (count - 1)); order and small gaps kept."""
    count = log_w.size
    cap = min(GAP_CAP, MAX_SPAN / max(count - 1, 1))
    order = np.argsort(-log_w, kind="stable")
    gaps = np.minimum(-np.diff(log_w[order]), cap)  # -inf weights: an infinite gap, capped
    out = np.empty(count)
    out[order[0]] = 0.0
    out[order[1:]] = -np.cumsum(gaps)
    return out


class StiffSolver:
    """u~ of eq. 14 and K_N of eq. 23 from log-weights, by the method above.

    Holds work buffers: one instance must not be shared between threads."""

    def __init__(self, plant: Plant, N: int) -> None:
        pr = prediction_matrices(plant, N)
        nr, nu = plant.nr, plant.nu
        self.nu, self.size, self._outputs = nu, N * nu, N * nr
        self._rows = np.vstack([pr.CPsi, pr.D])
        self._group = np.concatenate([np.tile(np.arange(nr), N), nr + np.tile(np.arange(nu), N)])
        self._norm = np.abs(self._rows).max(axis=1)
        self._CPhi = np.ascontiguousarray(pr.CPhi)
        self._x_columns = np.vstack([pr.CPhi, np.zeros((N * nu, plant.n))])
        self._b = np.zeros(len(self._rows))

    def _factor(
        self, log_q: np.ndarray, log_r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Row order, row scales, and dgeqp3's (qr, jpvt, tau) of the sorted scaled rows."""
        scale = np.exp(0.5 * compressed(np.concatenate((log_q, log_r))))[self._group]
        order = np.argsort(-(self._norm * scale), kind="stable")
        scale = scale[order]
        qr, jpvt, tau, _, info = dgeqp3(self._rows[order] * scale[:, None], overwrite_a=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"dgeqp3 failed (info {info})")
        return order, scale, qr, jpvt, tau

    def _solve(self, factor: tuple[np.ndarray, ...], b: np.ndarray) -> np.ndarray:
        """Least-squares solution for right-hand sides b (rows x k), in original order."""
        order, scale, qr, jpvt, tau = factor
        rhs = b[order] * (scale[:, None] if b.ndim == 2 else scale)
        rhs = rhs.reshape(len(order), -1)
        c, _, info = dormqr("L", "T", qr, tau, rhs, lwork=64 * max(1, rhs.shape[1]))
        m = self.size
        z, info = dtrtrs(qr[:m, :m], c[:m])
        if info != 0:
            raise np.linalg.LinAlgError(f"dtrtrs: zero pivot {info} (a weight of zero)")
        solution = np.empty_like(z)
        solution[jpvt - 1] = z
        return solution

    def plan(
        self,
        log_q: np.ndarray,
        log_r: np.ndarray,
        x: np.ndarray,
        u_prev: np.ndarray,
        w_tilde: np.ndarray,
    ) -> np.ndarray:
        """The whole minimiser u~ (N nu) of eq. 14."""
        b = self._b
        np.subtract(np.ravel(w_tilde), self._CPhi @ x, out=b[: self._outputs])
        b[self._outputs : self._outputs + self.nu] = u_prev
        return self._solve(self._factor(log_q, log_r), b)[:, 0]

    def gain(self, log_q: np.ndarray, log_r: np.ndarray) -> np.ndarray:
        """K_N = Pi_1 H^-1 F1 (eq. 23): u(k) = -K_N x(k) + terms in w~ and u_p."""
        return self._solve(self._factor(log_q, log_r), self._x_columns)[: self.nu]
