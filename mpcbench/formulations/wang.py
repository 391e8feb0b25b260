"""Wang's delta-u MPC (the paper's section 4, its ref. [31]; Wang 2009, ch. 1-2).

Augmented model with an embedded integrator, x_a(k) = [x(k) - x(k-1); y(k)]:

    A_a = [[A, 0], [C A, I]],  B_a = [B; C B],  C_a = [0, I]

Predictions Y = F x_a + Phi dU over N steps, dU the increments over the control
horizon Nc <= N (later increments are zero). Cost (Rs - Y)' Q (Rs - Y) + dU' R dU
(the book has Q = I, R = rw I). Constraints on du (box), u(k+i) = u(k-1) + sum du
for i < Nc, and y over the N predictions; stacked as two-sided rows, which is the
book's M dU <= gamma with both sides kept. With Nc = N and a nominal model this is
the Alamir cost of eq. 13 in other coordinates, which the tests use.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpcbench.errors import InputError
from mpcbench.formulations.qp import QPFormulation, export_qp, parameter_symbols, tile
from mpcbench.model import Plant, as_vector, diagonal_weights


@dataclass(frozen=True)
class WangSettings:
    """Settings of the delta-u MPC."""

    N: int
    Nc: int
    """Control horizon: number of free increments, 1 <= Nc <= N."""
    q: np.ndarray
    """Output weights (diagonal of Q), >= 0."""
    r: np.ndarray
    """Increment weights (diagonal of R, the book's rw), > 0."""
    dumin: np.ndarray
    """Lower bound on each increment (-inf: none)."""
    dumax: np.ndarray
    """Upper bound on each increment (inf: none)."""

    @classmethod
    def checked(
        cls,
        plant: Plant,
        N: int,
        q: object,
        r: object,
        Nc: int | None = None,
        dumin: object = None,
        dumax: object = None,
    ) -> WangSettings:
        Nc = N if Nc is None else Nc
        if isinstance(Nc, bool) or not isinstance(Nc, int) or not 1 <= Nc <= N:
            raise InputError(f"controller.Nc: expected an integer 1 <= Nc <= N = {N}, got {Nc!r}")
        q_v, r_v = diagonal_weights(plant, q, r)
        inf = np.full(plant.nu, np.inf)
        lo = -inf if dumin is None else as_vector(dumin, "controller.dumin", plant.nu)
        hi = inf if dumax is None else as_vector(dumax, "controller.dumax", plant.nu)
        if np.any(lo > 0) or np.any(hi < 0):
            raise InputError("controller.dumin <= 0 <= controller.dumax expected")
        return cls(N, Nc, q_v, r_v, lo, hi)

    def as_dict(self) -> dict[str, object]:
        return {
            "N": self.N,
            "Nc": self.Nc,
            "q": self.q.tolist(),
            "r": self.r.tolist(),
            "dumin": self.dumin.tolist(),
            "dumax": self.dumax.tolist(),
        }


def augmented_model(plant: Plant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A_a, B_a, C_a of Wang (2009), eq. 1.6."""
    A, B, C = plant.A, plant.B, plant.C
    n, nr = plant.n, plant.nr
    A_a = np.block([[A, np.zeros((n, nr))], [C @ A, np.eye(nr)]])
    B_a = np.vstack([B, C @ B])
    C_a = np.hstack([np.zeros((nr, n)), np.eye(nr)])
    return A_a, B_a, C_a


def wang_predictions(plant: Plant, N: int, Nc: int) -> tuple[np.ndarray, np.ndarray]:
    """F and Phi of Y = F x_a + Phi dU (Wang 2009, eq. 1.9)."""
    A_a, B_a, C_a = augmented_model(plant)
    nr, nu = plant.nr, plant.nu
    powers = [np.eye(A_a.shape[0])]
    for _ in range(N):
        powers.append(A_a @ powers[-1])
    F = np.vstack([C_a @ powers[i] for i in range(1, N + 1)])
    Phi = np.zeros((N * nr, Nc * nu))
    for i in range(N):
        for j in range(min(i + 1, Nc)):
            Phi[i * nr : (i + 1) * nr, j * nu : (j + 1) * nu] = C_a @ powers[i - j] @ B_a
    return F, Phi


def wang_delta_u(plant: Plant, settings: WangSettings) -> QPFormulation:
    N, Nc, nu = settings.N, settings.Nc, plant.nu
    F, Phi = wang_predictions(plant, N, Nc)
    p = parameter_symbols(plant, N)
    dU = ca.SX.sym("dU", Nc * nu)
    x_a = ca.vertcat(p["x"] - p["x_prev"], ca.DM(plant.C) @ p["x"])
    Y = ca.DM(F) @ x_a + ca.DM(Phi) @ dU
    e = p["w"] - Y
    Q = ca.DM(np.tile(settings.q, N))
    R = ca.DM(np.tile(settings.r, Nc))
    J = ca.dot(Q * e, e) + ca.dot(R * dU, dU)
    cumulative = np.kron(np.tril(np.ones((Nc, Nc))), np.eye(nu))
    u_rows = tile(p["u_prev"], Nc) + ca.DM(cumulative) @ dU
    g = ca.vertcat(u_rows, Y)
    g_bounds = (
        ca.vertcat(tile(p["umin"], Nc), tile(p["ymin"], N)),
        ca.vertcat(tile(p["umax"], Nc), tile(p["ymax"], N)),
    )
    z_bounds = (ca.DM(np.tile(settings.dumin, Nc)), ca.DM(np.tile(settings.dumax, Nc)))
    shape, function = export_qp("wang", dU, p, J, g, g_bounds, z_bounds)
    # Unconstrained gain on x_a (Wang 2009, eq. 1.15): du(k) = -K_mpc x_a + K_r r.
    Qd = np.tile(settings.q, N)
    K_mpc = np.linalg.solve(shape.H, 2.0 * Phi.T @ (Qd[:, None] * F))[:nu]
    A_a, B_a, _ = augmented_model(plant)
    return QPFormulation(
        name="wang",
        shape=shape,
        step_function=function,
        nu=nu,
        input_offsets=tuple(range(0, Nc * nu, nu)),
        incremental=True,
        closed_loop=A_a - B_a @ K_mpc,
        settings={"formulation": "wang", **settings.as_dict()},
    )
