"""Alamir-style constrained MPC (the paper's section 4, its ref. [7]): the cost of eq. 13 with
constant diagonal Q, R, condensed in the input sequence u~.

Hard input bounds are the box; output bounds over k+1..k+N are rows C Phi x + C Psi u~.
With `soft_outputs`, each output row gets a slack s >= 0 priced by an exact L1 penalty
plus a quadratic term (which keeps H positive definite and leaves the exact-penalty
property intact: its gradient is zero at s = 0), so a step whose output bounds cannot
be met still has a solution. The bounds are those active at k, held over
the horizon (the controller is not told future bound changes).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpcbench.errors import InputError
from mpcbench.formulations.qp import (
    QPFormulation,
    export_qp,
    parameter_symbols,
    tile,
    unconstrained_gain,
)
from mpcbench.model import Plant, diagonal_weights, is_finite_number, prediction_matrices


@dataclass(frozen=True)
class AlamirSettings:
    """Settings of the condensed constrained MPC."""

    N: int
    q: np.ndarray
    """Output weights (diagonal of Q), >= 0."""
    r: np.ndarray
    """Input-move weights (diagonal of R), > 0."""
    soft_outputs: bool = False
    """Output bounds as soft constraints (slack per row) instead of hard rows."""
    slack_l1: float = 1e4
    """Exact-penalty weight on sum(s); above the largest output multiplier the soft
    problem has the hard problem's solution whenever that one is feasible."""
    slack_l2: float = 1e5
    """Quadratic weight on s's (> 0 keeps H positive definite for every backend). 1e5, not
    1: with 1 the slack block is so ill-scaled for ADMM that OSQP needed up to 1e5
    iterations a step and ended up to 0.35 from the hard answer in u on the paper
    scenarios; with 1e5 it agrees to 8e-7 in at most ~8e3 iterations (1e6 made HPIPM hit
    its iteration limit on an infeasible soft problem)."""

    @classmethod
    def checked(cls, plant: Plant, N: int, q: object, r: object, **soft: object) -> AlamirSettings:
        q_v, r_v = diagonal_weights(plant, q, r)
        settings = cls(N, q_v, r_v, **soft)  # type: ignore[arg-type]
        if not isinstance(settings.soft_outputs, bool):
            raise InputError(
                f"controller.soft_outputs: expected true or false, got {settings.soft_outputs!r}"
            )
        for name in ("slack_l1", "slack_l2"):
            value = getattr(settings, name)
            if not is_finite_number(value):
                raise InputError(f"controller.{name}: expected a finite number, got {value!r}")
        if settings.slack_l1 < 0 or settings.slack_l2 <= 0:
            raise InputError("controller.slack_l1 >= 0 and controller.slack_l2 > 0 expected")
        return settings

    def as_dict(self) -> dict[str, object]:
        return {
            "N": self.N,
            "q": self.q.tolist(),
            "r": self.r.tolist(),
            "soft_outputs": self.soft_outputs,
            "slack_l1": self.slack_l1,
            "slack_l2": self.slack_l2,
        }


def condensed_closed_loop(plant: Plant, settings: AlamirSettings) -> np.ndarray:
    """A - B K_N of the condensed problem without its constraints, in numpy: with
    J = ||CPhi x + CPsi u - w||^2_Q + ||D u - [u_p; 0]||^2_R, setting dJ/du = 0 gives
    u = -H^-1 (CPsi' Q CPhi x + ...), H = CPsi' Q CPsi + D' R D, so K_N is the first nu
    rows of H^-1 CPsi' Q CPhi. The same K_N as `alamir_condensed`'s (which AD gives),
    without building the condensed QP: the sparse formulation needs only this."""
    N, nu = settings.N, plant.nu
    pr = prediction_matrices(plant, N)
    Q, R = np.tile(settings.q, N), np.tile(settings.r, N)
    H = pr.CPsi.T @ (Q[:, None] * pr.CPsi) + pr.D.T @ (R[:, None] * pr.D)
    K_N = np.linalg.solve(H, pr.CPsi.T @ (Q[:, None] * pr.CPhi))[:nu]
    return plant.A - plant.B @ K_N


def alamir_condensed(plant: Plant, settings: AlamirSettings) -> QPFormulation:
    N, nu, nr = settings.N, plant.nu, plant.nr
    pr = prediction_matrices(plant, N)
    p = parameter_symbols(plant, N)
    u = ca.SX.sym("u", N * nu)
    y = ca.DM(pr.CPhi) @ p["x"] + ca.DM(pr.CPsi) @ u
    e = y - p["w"]
    moves = ca.DM(pr.D) @ u - ca.vertcat(p["u_prev"], ca.DM.zeros((N - 1) * nu))
    Q = ca.DM(np.tile(settings.q, N))
    R = ca.DM(np.tile(settings.r, N))
    J = ca.dot(Q * e, e) + ca.dot(R * moves, moves)
    y_lo, y_hi = tile(p["ymin"], N), tile(p["ymax"], N)
    u_lo, u_hi = tile(p["umin"], N), tile(p["umax"], N)
    if settings.soft_outputs:
        s = ca.SX.sym("s", N * nr)
        z = ca.vertcat(u, s)
        J += settings.slack_l1 * ca.sum1(s) + settings.slack_l2 * ca.dot(s, s)
        g = ca.vertcat(y + s, y - s)
        inf = ca.DM.inf(N * nr)
        g_bounds = (ca.vertcat(y_lo, -inf), ca.vertcat(inf, y_hi))
        z_bounds = (ca.vertcat(u_lo, ca.DM.zeros(N * nr)), ca.vertcat(u_hi, inf))
    else:
        z, g, g_bounds, z_bounds = u, y, (y_lo, y_hi), (u_lo, u_hi)
    name = "alamir-soft" if settings.soft_outputs else "alamir"
    shape, function = export_qp(name, z, p, J, g, g_bounds, z_bounds)
    K_N = -unconstrained_gain(shape, function, "x")[:nu]
    return QPFormulation(
        name=name,
        shape=shape,
        step_function=function,
        nu=nu,
        input_offsets=tuple(range(0, N * nu, nu)),
        incremental=False,
        closed_loop=plant.A - plant.B @ K_N,
        settings={"formulation": name, **settings.as_dict()},
    )
