"""Plants as named discrete LTI systems, and the stacked prediction matrices (eqs. 8-12)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np

from mpcbench.errors import InputError


def is_finite_number(value: object) -> bool:
    """A finite int or float; true and false are not numbers here."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _numbers(value: object) -> np.ndarray | None:
    """`value` as a float array if it holds numbers only, else None: a string such as
    "2.0" or true/false in a study file is an error, not converted."""
    try:
        data = np.array(value)
    except ValueError:  # ragged nesting
        return None
    if data.dtype.kind == "O" and all(map(_is_real, data.flat)):  # an object array of floats
        return data.astype(float)
    return data.astype(float) if data.dtype.kind in "iuf" else None


def _is_real(value: object) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def as_matrix(value: object, field_name: str, shape: tuple[int | None, int | None]) -> np.ndarray:
    """Return `value` as a finite float matrix of `shape` (None = any), or raise InputError."""
    matrix = _numbers(value)
    if matrix is None:
        raise InputError(f"{field_name}: expected a numeric matrix, got {value!r}")
    if matrix.ndim != 2:
        raise InputError(f"{field_name}: expected a 2-D matrix, got {matrix.ndim}-D data")
    for axis, expected in enumerate(shape):
        if expected is not None and matrix.shape[axis] != expected:
            want = tuple("any" if s is None else s for s in shape)
            raise InputError(f"{field_name}: expected shape {want}, got {matrix.shape}")
    if not np.all(np.isfinite(matrix)):
        raise InputError(f"{field_name}: contains NaN or inf")
    return matrix


def as_vector(value: object, field_name: str, length: int) -> np.ndarray:
    """Return `value` as a finite float vector of `length`, or raise InputError; a number
    where a list is expected, or a nested list, is refused rather than reshaped."""
    vector = _numbers(value)
    if vector is None or vector.ndim != 1:
        raise InputError(f"{field_name}: expected {length} numbers, got {value!r}")
    if vector.size != length:
        raise InputError(f"{field_name}: expected {length} numbers, got {vector.size}")
    if not np.all(np.isfinite(vector)):
        raise InputError(f"{field_name}: contains NaN or inf")
    return vector


def bound_sizes(nr: int, nu: int) -> dict[str, int]:
    """The length of each bound vector: one entry per output (y) or input (u)."""
    return {"ymin": nr, "ymax": nr, "umin": nu, "umax": nu}


MAX_HORIZON = 200
"""Largest prediction horizon accepted. The symbolic build of the condensed QP grows
about as N^3: on the 747 (2 inputs) here it takes 0.8 s at N = 50, 5.3 s at N = 100 and
45 s at N = 200, so N = 5000 would not finish in a day. Larger horizons are refused
before any run starts instead of hanging."""


def check_horizon(N: object, where: str = "controller.N") -> int:
    """N as a positive integer horizon no larger than MAX_HORIZON, or an InputError."""
    if isinstance(N, bool) or not isinstance(N, int) or N < 1:
        raise InputError(f"{where}: expected a positive integer horizon, got {N!r}")
    if N > MAX_HORIZON:
        raise InputError(
            f"{where}: horizon {N} is above the supported maximum {MAX_HORIZON} "
            "(mpcbench.model.MAX_HORIZON)"
        )
    return N


def diagonal_weights(plant: Plant, q: object, r: object) -> tuple[np.ndarray, np.ndarray]:
    """Constant diagonal Q (one entry per output) and R (per input): q >= 0, r > 0 so
    that the Hessian is positive definite."""
    q_v = as_vector(q, "controller.q", plant.nr)
    r_v = as_vector(r, "controller.r", plant.nu)
    if np.any(q_v < 0) or np.any(r_v <= 0):
        raise InputError("controller.q, controller.r: expected q >= 0 and r > 0")
    return q_v, r_v


@dataclass(frozen=True)
class Plant:
    """A discrete LTI plant x+ = A x + B u, y = C x with names and units.

    `Ac, Bc, Cc` keep the continuous model when the plant was discretised, so the
    manifest can show both and tests can check the discretisation.
    """

    name: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Ts: float
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_units: tuple[str, ...]
    output_units: tuple[str, ...]
    description: str = ""
    Ac: np.ndarray | None = None
    Bc: np.ndarray | None = None
    Cc: np.ndarray | None = None
    parameters: dict[str, float] = field(default_factory=dict)
    default_bounds: dict[str, tuple[float, ...]] = field(default_factory=dict)
    """Bounds among ymin, ymax, umin, umax that a scenario giving none takes at t = 0."""

    def __post_init__(self) -> None:
        n = self.A.shape[0]
        as_matrix(self.A, f"plant {self.name}: A", (n, n))
        as_matrix(self.B, f"plant {self.name}: B", (n, None))
        as_matrix(self.C, f"plant {self.name}: C", (None, n))
        if not (np.isfinite(self.Ts) and self.Ts > 0):
            raise InputError(f"plant {self.name}: Ts must be a positive number, got {self.Ts}")
        for label, names, size in (
            ("state", self.state_names, n),
            ("input", self.input_names, self.nu),
            ("output", self.output_names, self.nr),
        ):
            units = getattr(self, f"{label}_units")
            if len(names) != size or len(units) != size:
                raise InputError(
                    f"plant {self.name}: expected {size} {label} names and units, "
                    f"got {len(names)} names and {len(units)} units"
                )
        sizes = bound_sizes(self.nr, self.nu)
        unknown = sorted(set(self.default_bounds) - set(sizes))
        if unknown:
            raise InputError(
                f"plant {self.name}: default_bounds: unknown fields {unknown}; "
                f"expected some of {list(sizes)}"
            )
        for key, value in self.default_bounds.items():
            as_vector(value, f"plant {self.name}: default_bounds.{key}", sizes[key])

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def nu(self) -> int:
        return self.B.shape[1]

    @property
    def nr(self) -> int:
        return self.C.shape[0]

    @classmethod
    def from_continuous(
        cls, name: str, Ac: object, Bc: object, Cc: object, Ts: float, **names_and_units: object
    ) -> Plant:
        """Discretise a continuous model by zero-order hold (python-control's c2d)."""
        Ac = as_matrix(Ac, f"plant {name}: Ac", (None, None))
        n = Ac.shape[0]
        Ac = as_matrix(Ac, f"plant {name}: Ac", (n, n))
        Bc = as_matrix(Bc, f"plant {name}: Bc", (n, None))
        Cc = as_matrix(Cc, f"plant {name}: Cc", (None, n))
        A, B, C = zoh(Ac, Bc, Cc, Ts)
        return cls(name=name, A=A, B=B, C=C, Ts=float(Ts), Ac=Ac, Bc=Bc, Cc=Cc, **names_and_units)

    def steady_state(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State and input that hold y = w at equilibrium (least-norm when not unique).

        Solves [A - I, B; C, 0] [x; u] = [0; w].
        """
        n, nu = self.n, self.nu
        M = np.block([[self.A - np.eye(n), self.B], [self.C, np.zeros((self.nr, nu))]])
        rhs = np.concatenate([np.zeros(n), np.asarray(w, dtype=float)])
        xu, *_ = np.linalg.lstsq(M, rhs, rcond=None)
        return xu[:n], xu[n:]


def zoh(Ac: np.ndarray, Bc: np.ndarray, Cc: np.ndarray, Ts: float) -> tuple[np.ndarray, ...]:
    """Zero-order-hold discretisation through python-control."""
    Dc = np.zeros((Cc.shape[0], Bc.shape[1]))
    sysd = control.c2d(control.ss(Ac, Bc, Cc, Dc), Ts, method="zoh")
    return np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.C)


@dataclass(frozen=True)
class Prediction:
    """Stacked predictions over k+1..k+N (the paper's eqs. 8-12): x~ = Phi x + Psi u~.

    `CPhi`, `CPsi` are the output predictions, `D` the move-difference matrix with
    D u~ = [u(k); u(k+1) - u(k); ...]. All are constant for a plant and horizon.
    """

    N: int
    Phi: np.ndarray
    Psi: np.ndarray
    CPhi: np.ndarray
    CPsi: np.ndarray
    D: np.ndarray


def prediction_matrices(plant: Plant, N: int) -> Prediction:
    if not (isinstance(N, int | np.integer) and N >= 1):
        raise InputError(f"horizon N: expected a positive integer, got {N!r}")
    A, B, C = plant.A, plant.B, plant.C
    n, nu = plant.n, plant.nu
    Phi = np.zeros((N * n, n))
    Psi = np.zeros((N * n, N * nu))
    power = np.eye(n)
    for i in range(N):
        power = A @ power if i else A.copy()
        Phi[i * n : (i + 1) * n] = power
    for i in range(N):
        for j in range(i + 1):
            Psi[i * n : (i + 1) * n, j * nu : (j + 1) * nu] = np.linalg.matrix_power(A, i - j) @ B
    C_blk = np.kron(np.eye(N), C)
    D = np.eye(N * nu) - np.eye(N * nu, k=-nu)
    return Prediction(N=N, Phi=Phi, Psi=Psi, CPhi=C_blk @ Phi, CPsi=C_blk @ Psi, D=D)
