"""The paper's relaxed-cost MPC, built symbolically in CasADi (the paper's eqs. 8-21).

`cost_function` writes J of eqs. 8-12 as a sum over the horizon; `qp_terms`
differentiates it to obtain H, F1, F2, F3 (eq. 13) so the closed forms are
derived, not transcribed. `weights_function` is eqs. 18-21 under a `Reading`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Literal

import casadi as ca

from mpcbench.errors import InputError
from mpcbench.model import Plant, is_finite_number

QForm = Literal["exp-product", "exp-times-c"]
Distance = Literal["literal", "guarded"]
PreviousIncrement = Literal["previous-increment", "same-increment"]
CRule = Literal["paired", "max"]
Arithmetic = Literal["exact", "double"]


@dataclass(frozen=True)
class Reading:
    """One interpretation of the points the paper's section 3 leaves open.

    Defaults are the literal text."""

    q_form: QForm = "exp-product"
    """'exp-product': q = e^(sigma c) (literal eq. 20); 'exp-times-c': q = e^sigma * c."""
    distance: Distance = "literal"
    """'literal': min(|v - vmax|, |v - vmin|) (zero on a bound, grows again outside);
    'guarded': signed distance to [vmin, vmax], floored at `guard_eps`."""
    guard_eps: float = 1e-3
    """Floor of the guarded distance, in the variable's units."""
    previous_increment: PreviousIncrement = "previous-increment"
    """du^p of eq. 21: 'previous-increment' = u(k-2) - u(k-3) (r has a second difference);
    'same-increment' = du^ itself (the term vanishes, r = c)."""
    c_rule: CRule = "paired"
    """How output p picks its input distance c: 'paired' uses input p (needs nr == nu);
    'max' uses the input nearest to a bound (max over all c)."""
    saturate_input: bool = False
    """Clip the applied input to [umin, umax]; the paper claims no clipping is needed."""
    preview: bool = False
    """w~ previews the scheduled reference over the horizon; otherwise w(k) is repeated."""
    arithmetic: Arithmetic = "exact"
    """How the law is computed, not what it is. 'exact' (default): weights kept as
    natural logarithms (no exponential that can overflow) and the minimiser of eq. 14
    solved to double accuracy for any finite weights (stiff steps by sorted, pivoted QR,
    docs/method.md section 6); 'double': the text executed in IEEE double, q = e^(...)
    may overflow and the normal equations lose accuracy when the weights span > ~1e8."""

    def __post_init__(self) -> None:
        allowed = {
            "q_form": QForm.__args__,
            "distance": Distance.__args__,
            "previous_increment": PreviousIncrement.__args__,
            "c_rule": CRule.__args__,
            "arithmetic": Arithmetic.__args__,
        }
        for name, options in allowed.items():
            if getattr(self, name) not in options:
                raise InputError(
                    f"reading.{name}: expected one of {list(options)}, got {getattr(self, name)!r}"
                )
        if not is_finite_number(self.guard_eps) or not self.guard_eps > 0:  # nan, inf, "1e-3"
            raise InputError(f"reading.guard_eps: expected a positive number, got {self.guard_eps}")
        for name in ("saturate_input", "preview"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(
                    f"reading.{name}: expected true or false, got {getattr(self, name)!r}"
                )

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


PAPER_LITERAL = Reading()
_BOUNDED = replace(PAPER_LITERAL, q_form="exp-times-c", distance="guarded", saturate_input=True)
READINGS: dict[str, tuple[Reading, str]] = {
    "paper-literal": (PAPER_LITERAL, "eq. 20 as printed: q = e^(sigma c), unguarded distances"),
    "literal-saturated": (
        replace(PAPER_LITERAL, saturate_input=True),
        "the literal text with the applied input clipped to its bounds",
    ),
    "literal-guarded": (
        replace(PAPER_LITERAL, distance="guarded"),
        "q = e^(sigma c) with distances to the feasible interval floored at guard_eps",
    ),
    "exp-times-c": (replace(PAPER_LITERAL, q_form="exp-times-c"), "q = e^sigma * c, unguarded"),
    "guarded": (
        replace(PAPER_LITERAL, q_form="exp-times-c", distance="guarded"),
        "q = e^sigma * c, distances to the feasible interval floored at guard_eps",
    ),
    "bounded": (
        _BOUNDED,
        "guarded, and the applied input clipped to its bounds",
    ),
    "bounded-preview": (
        replace(_BOUNDED, preview=True),
        "bounded, with the scheduled reference previewed over the horizon",
    ),
    "bounded-same-increment": (
        replace(_BOUNDED, previous_increment="same-increment"),
        "bounded, with du^p the same increment as du^ (eq. 21's second term vanishes)",
    ),
    "bounded-max-c": (
        replace(_BOUNDED, c_rule="max"),
        "bounded, each output using the input nearest its bound (the rule for nr != nu)",
    ),
}


def reading_from_spec(spec: str | dict[str, object]) -> Reading:
    """A named reading, or a table `{base = "name", field = value, ...}` overriding one."""
    if isinstance(spec, str):
        if spec not in READINGS:
            raise InputError(f"reading: unknown reading {spec!r}; expected one of {list(READINGS)}")
        return READINGS[spec][0]
    if not isinstance(spec, dict):
        raise InputError(f"reading: expected a reading name or a table, got {spec!r}")
    overrides = dict(spec)
    base = reading_from_spec(str(overrides.pop("base", "paper-literal")))
    known = {f.name for f in fields(Reading)}
    unknown = set(overrides) - known
    if unknown:
        raise InputError(
            f"reading: unknown fields {sorted(unknown)}; expected some of {sorted(known)}"
        )
    return replace(base, **overrides)


def _cost_expression(plant: Plant, N: int) -> tuple[list[ca.SX], ca.SX]:
    """Symbols [u~, x, w~, u_p, q, r] and J of eqs. 8-12, written as the sum over the
    horizon with the model's recursion (not with Phi/Psi), so differentiating it checks
    eq. 13 independently."""
    n, nu, nr = plant.n, plant.nu, plant.nr
    U = ca.SX.sym("u_tilde", N * nu)
    x = ca.SX.sym("x", n)
    W = ca.SX.sym("w_tilde", N * nr)
    u_p = ca.SX.sym("u_p", nu)
    q = ca.SX.sym("q", nr)
    r = ca.SX.sym("r", nu)
    A, B, C = ca.DM(plant.A), ca.DM(plant.B), ca.DM(plant.C)
    J = 0
    state = x
    previous = u_p
    for i in range(N):
        u_i = U[i * nu : (i + 1) * nu]
        state = A @ state + B @ u_i
        error = C @ state - W[i * nr : (i + 1) * nr]
        move = u_i - previous
        J += ca.dot(q * error, error) + ca.dot(r * move, move)
        previous = u_i
    return [U, x, W, u_p, q, r], J


def cost_function(plant: Plant, N: int) -> ca.Function:
    """J(u~; x, w~, u_p, q, r) of eqs. 8-12 as a CasADi SX Function."""
    symbols, J = _cost_expression(plant, N)
    names = ["u_tilde", "x", "w_tilde", "u_p", "q", "r"]
    return ca.Function("J", symbols, [J], names, ["J"])


def qp_terms(plant: Plant, N: int) -> ca.Function:
    """(q, r) -> (H, F1, F2, F3) with J = 1/2 u~'H u~ + (F1 x + F2 w~ + F3 u_p)'u~ + const."""
    (U, x, W, u_p, q, r), J = _cost_expression(plant, N)
    H, gradient = ca.hessian(J, U)
    F1 = ca.jacobian(gradient, x)
    F2 = ca.jacobian(gradient, W)
    F3 = ca.jacobian(gradient, u_p)
    outputs = [ca.densify(M) for M in (H, F1, F2, F3)]
    return ca.Function("qp_terms", [q, r], outputs, ["q", "r"], ["H", "F1", "F2", "F3"])


def _distance(v: ca.SX, vmin: ca.SX, vmax: ca.SX, reading: Reading) -> ca.SX:
    if reading.distance == "literal":
        return ca.fmin(ca.fabs(v - vmax), ca.fabs(v - vmin))
    return ca.fmax(ca.fmin(v - vmin, vmax - v), reading.guard_eps)


def _weight_terms(nr: int, nu: int, reading: Reading) -> tuple[list[ca.SX], ca.SX, ca.SX, ca.SX]:
    """Symbols (WEIGHT_INPUTS order) and the terms c_out (per output), sigma, r of eqs.
    18-21 in causal indexing (reading `previous_increment`)."""
    if reading.c_rule == "paired" and nr != nu:
        raise InputError(
            f"reading.c_rule: 'paired' pairs output p with input p and needs nr == nu "
            f"(got nr={nr}, nu={nu}); use c_rule = 'max'"
        )
    y, y_prev, w, ymin, ymax = (ca.SX.sym(s, nr) for s in ("y", "y_prev", "w", "ymin", "ymax"))
    u1, u2, u3, umin, umax = (ca.SX.sym(s, nu) for s in ("u_km1", "u_km2", "u_km3", "umin", "umax"))
    alpha = ca.SX.sym("alpha")
    y_hat = 2 * y - y_prev
    u_hat = 2 * u1 - u2
    du_hat = u1 - u2
    du_prev = u2 - u3 if reading.previous_increment == "previous-increment" else du_hat
    c = 1 / _distance(u_hat, umin, umax, reading)
    sigma = alpha + ca.fabs(y_hat - w) / _distance(y_hat, ymin, ymax, reading)
    c_out = c if reading.c_rule == "paired" else ca.repmat(ca.mmax(c), nr, 1)
    r = c + ca.fabs(du_hat - du_prev)
    inputs = [y, y_prev, u1, u2, u3, w, ymin, ymax, umin, umax, alpha]
    return inputs, c_out, sigma, r


WEIGHT_INPUTS = [
    *("y", "y_prev", "u_km1", "u_km2", "u_km3", "w", "ymin", "ymax", "umin", "umax", "alpha")
]


def weights_function(nr: int, nu: int, reading: Reading) -> ca.Function:
    """Eqs. 18-21 in causal indexing (reading `previous_increment`), in IEEE double.

    At instant k the controller knows y(k), y(k-1) and the applied u(k-1), u(k-2),
    u(k-3). Then y^ = 2 y(k) - y(k-1), u^ = 2 u(k-1) - u(k-2), du^ = u(k-1) - u(k-2).
    """
    inputs, c_out, sigma, r = _weight_terms(nr, nu, reading)
    q = ca.exp(sigma * c_out) if reading.q_form == "exp-product" else ca.exp(sigma) * c_out
    return ca.Function("relaxed_weights", inputs, [q, r], WEIGHT_INPUTS, ["q", "r"])


def log_weights_function(nr: int, nu: int, reading: Reading) -> ca.Function:
    """The same weights as natural logarithms, with no exponential that can overflow:
    log q = sigma c ('exp-product') or sigma + log c ('exp-times-c'), log r = log(c + |...|).

    +inf where the law itself is undefined (a literal distance of zero: c or sigma is
    1/0); the minimiser depends only on differences of these logarithms."""
    inputs, c_out, sigma, r = _weight_terms(nr, nu, reading)
    log_q = sigma * c_out if reading.q_form == "exp-product" else sigma + ca.log(c_out)
    return ca.Function(
        "relaxed_log_weights", inputs, [log_q, ca.log(r)], WEIGHT_INPUTS, ["log_q", "log_r"]
    )
