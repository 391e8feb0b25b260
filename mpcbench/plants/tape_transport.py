"""Tape transport system (the paper's section 5.1, eq. 22 and Table 1).

Table 1 lost its decimal points in extraction; every value has two or three
readings. We use the one whose steady-state inputs for tape speeds of 1-3 m/s and
tensions of 0.05-0.15 N lie inside the voltage ranges of the paper's Figure 2
(u1 about -1..2 V, u2 about -0.1..0.5 V). At equilibrium r1 w1 = r2 w2 = v and
    u1 = (b v / r1 - r1 T) / Kt,   u2 = (b v / r2 + r2 T) / Kt,
so only r1, r2, Kt and b decide reachability. The reading r1 = 2.12 mm needs
u1 > 19 V for v = 1 m/s and Kt = 2.48e-3 needs ten times the Figure 2 voltages;
the chosen values keep (v, T) = (2 m/s, 0.1 N) at (0.31 V, 0.48 V). Inertias take
the reading that grows with the reel radius (J2 > J1 for r2 > r1). The other
readings are kept in TABLE1_READINGS for the record.
"""

from __future__ import annotations

import numpy as np

from mpcbench.errors import InputError
from mpcbench.model import Plant

TS = 0.1  # s, the paper's sampling time

# The chosen Table 1 reading, SI units.
PARAMETERS: dict[str, float] = {
    "K": 2.0e3,  # N/m, tape stiffness
    "D": 2.0,  # N s/m, tape damping
    "r1": 21.2e-3,  # m, supply reel radius
    "r2": 97.5e-3,  # m, take-up reel radius
    "J1": 14.2e-6,  # kg m^2, supply reel inertia
    "J2": 103.5e-6,  # kg m^2, take-up reel inertia
    "Kt": 24.8e-3,  # N m/V, motor torque constant (both motors)
    "b": 1.03e-4,  # N m s/rad, viscous friction (both reels)
}

# Every reading the extracted text of Table 1 admits, for reference.
TABLE1_READINGS: dict[str, tuple[float, ...]] = {
    "r1": (2.12e-3, 21.2e-3),
    "r2": (9.75e-3, 97.5e-3),
    "J1": (1.42e-6, 14.2e-6),
    "J2": (1.035e-6, 10.35e-6, 103.5e-6),
    "Kt": (2.48e-3, 24.8e-3),
    "b": (1.03e-4, 10.3e-4),
}


def continuous_matrices(p: dict[str, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 22 with x = [T, w1, w2], u = [u1, u2], y = [tape speed, tension]."""
    K, D, r1, r2, J1, J2, Kt, b = (p[k] for k in ("K", "D", "r1", "r2", "J1", "J2", "Kt", "b"))
    Ac = np.array(
        [
            [-D * (r1**2 / J1 + r2**2 / J2), D * b * r1 / J1 - K * r1, K * r2 - D * b * r2 / J2],
            [r1 / J1, -b / J1, 0.0],
            [-r2 / J2, 0.0, -b / J2],
        ]
    )
    Bc = np.array([[-D * Kt * r1 / J1, D * Kt * r2 / J2], [Kt / J1, 0.0], [0.0, Kt / J2]])
    Cc = np.array([[0.0, r1 / 2, r2 / 2], [1.0, 0.0, 0.0]])
    return Ac, Bc, Cc


def plant(parameters: dict[str, float] | None = None) -> Plant:
    """The chosen Table 1 reading; `parameters` overrides values by name (mismatch)."""
    p = {**PARAMETERS, **(parameters or {})}
    unknown = sorted(set(p) - set(PARAMETERS))
    if unknown:
        raise InputError(f"plant tape_transport: unknown parameters {unknown}")
    Ac, Bc, Cc = continuous_matrices(p)
    return Plant.from_continuous(
        "tape_transport",
        Ac,
        Bc,
        Cc,
        TS,
        state_names=("T", "w1", "w2"),
        state_units=("N", "rad/s", "rad/s"),
        input_names=("u1", "u2"),
        input_units=("V", "V"),
        output_names=("tape_speed", "tension"),
        output_units=("m/s", "N"),
        description="Tape transport system, Sotelo et al. 2020 eq. 22 / Table 1",
        parameters=p,
    )
