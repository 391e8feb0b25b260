"""Export a constrained MPC problem, built symbolically in CasADi, as QP data.

A formulation writes its cost J(z, p) and constraints g(z, p) in CasADi SX, with
z the decision vector and p the step's parameters (PARAMETERS). `export_qp`
differentiates them once: H = d2J/dz2 and A = dg/dz must not depend on p (constant
weights), so they are evaluated at setup; f, the row bounds and the box bounds are
affine in p and become one CasADi Function called every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpcbench.casadi_call import BufferedFunction
from mpcbench.model import InputError, Plant
from mpcbench.solvers.base import QPShape, QPStep

PARAMETERS = ("x", "x_prev", "u_prev", "w", "ymin", "ymax", "umin", "umax")
"""Per-step parameters, in call order: state x(k), the state one step earlier, the
input applied before k, the stacked reference over k+1..k+N, and the bounds active at k."""


@dataclass(frozen=True)
class Stages:
    """Multi-stage structure of a sparse formulation (for HPIPM): z is ordered stage by
    stage, and rows are the dynamics of every stage first, then the stage constraints."""

    N: int
    nx: tuple[int, ...]
    nu: tuple[int, ...]
    ng: tuple[int, ...]


@dataclass
class QPFormulation:
    """A constrained MPC law's QP, ready for any backend.

    `input_offsets[j]` is where the j-th planned move of z starts (so a fallback can
    apply the shifted previous plan); with `incremental`, z holds input increments and
    u = u_prev + du. `closed_loop` is the matrix whose spectral radius is S_N.
    """

    name: str
    shape: QPShape
    step_function: ca.Function
    nu: int
    input_offsets: tuple[int, ...]
    incremental: bool
    closed_loop: np.ndarray
    settings: dict[str, object]
    stages: Stages | None = None

    def step_data(self) -> StepData:
        return StepData(self.step_function)

    def planned_input(self, z: np.ndarray, j: int, u_prev: np.ndarray) -> np.ndarray:
        """The input the plan in z schedules j steps after it was made."""
        start = self.input_offsets[j]
        move = z[start : start + self.nu]
        return u_prev + move if self.incremental else move.copy()


class StepData:
    """Evaluate a formulation's per-step QP data through a bound CasADi buffer."""

    def __init__(self, function: ca.Function) -> None:
        self._call = BufferedFunction(function)

    def __call__(self, *params: np.ndarray) -> QPStep:
        f, lower, upper, lb, ub = (v.copy() for v in self._call(*params))
        return QPStep(f=f, lower=lower, upper=upper, lb=lb, ub=ub)


def parameter_symbols(plant: Plant, N: int) -> dict[str, ca.SX]:
    n, nu, nr = plant.n, plant.nu, plant.nr
    sizes = {"x": n, "x_prev": n, "u_prev": nu, "w": N * nr, "ymin": nr, "ymax": nr}
    sizes |= {"umin": nu, "umax": nu}
    return {name: ca.SX.sym(name, sizes[name]) for name in PARAMETERS}


def export_qp(
    name: str,
    z: ca.SX,
    p: dict[str, ca.SX],
    J: ca.SX,
    g: ca.SX,
    g_bounds: tuple[ca.SX, ca.SX],
    z_bounds: tuple[ca.SX, ca.SX],
) -> tuple[QPShape, ca.Function]:
    """H, A (constant) and the Function p -> (f, lower, upper, lb, ub) of
    min J(z, p) s.t. g_lower <= g(z, p) <= g_upper, z_lower <= z <= z_upper."""
    p_all = ca.vertcat(*(p[k] for k in PARAMETERS))
    H = ca.hessian(J, z)[0]
    A = ca.jacobian(g, z) if g.numel() else ca.SX(0, z.numel())
    for label, expr in (("Hessian", H), ("constraint matrix", A)):
        if expr.numel() and ca.depends_on(expr, p_all):
            raise InputError(f"formulation {name}: the {label} depends on the parameters")
    if ca.depends_on(H, z) or (A.numel() and ca.depends_on(A, z)):
        raise InputError(f"formulation {name}: the problem is not a QP in z")
    zero = ca.DM.zeros(z.numel())
    f = ca.substitute(ca.gradient(J, z), z, zero)
    g0 = ca.substitute(g, z, zero) if g.numel() else ca.SX(0, 1)
    outputs = [f, g_bounds[0] - g0, g_bounds[1] - g0, z_bounds[0], z_bounds[1]]
    function = ca.Function(
        f"{name.replace('-', '_')}_qp_step",
        [p[k] for k in PARAMETERS],
        [ca.densify(o) for o in outputs],
        list(PARAMETERS),
        ["f", "lower", "upper", "lb", "ub"],
    )
    shape = QPShape(H=_constant(H), A=_constant(A).reshape(g.numel(), z.numel()))
    return shape, function


def _constant(expr: ca.SX) -> np.ndarray:
    return np.array(ca.evalf(ca.densify(expr)), dtype=float)


def unconstrained_gain(shape: QPShape, function: ca.Function, wrt: str) -> np.ndarray:
    """d z*/d p[wrt] of the unconstrained minimiser z* = -H^-1 f(p) (f is affine in p)."""
    sym = {k: ca.SX.sym(k, function.size1_in(k)) for k in PARAMETERS}
    f = function.call(sym)["f"]
    df = _constant(ca.jacobian(f, sym[wrt]))
    return -np.linalg.solve(shape.H, df)


def tile(v: ca.SX, times: int) -> ca.SX:
    return ca.repmat(v, times, 1)
