"""Boeing 747 lateral dynamics at Mach 0.8, 40,000 ft (the paper's section 5.2, eq. 24).

The same matrices appear in Franklin, Powell and Emami-Naeini's yaw-damper
example. States: sideslip beta (rad), yaw rate r (rad/s), roll rate p (rad/s),
bank angle phi (rad); inputs: rudder and aileron deflection (rad).
"""

from __future__ import annotations

import numpy as np

from mpcbench.errors import InputError
from mpcbench.model import Plant

TS = 0.2  # s, the paper's sampling time

AC = np.array(
    [
        [-0.0558, -0.9968, 0.0802, 0.0415],
        [0.598, -0.115, -0.0318, 0.0],
        [-3.05, 0.388, -0.465, 0.0],
        [0.0, 0.0805, 1.0, 0.0],
    ]
)
BC = np.array([[0.00729, 0.0], [-0.475, 0.00775], [0.153, 0.143], [0.0, 0.0]])
CC = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])

# The physical parameters are the stability and control derivatives: the nonzero
# entries of Ac and Bc, named by matrix and 1-based row and column ("Ac12" = Ac[0, 1]).
PARAMETERS: dict[str, float] = {
    f"{label}{i + 1}{j + 1}": float(matrix[i, j])
    for label, matrix in (("Ac", AC), ("Bc", BC))
    for i, j in zip(*np.nonzero(matrix), strict=True)
}


def plant(parameters: dict[str, float] | None = None) -> Plant:
    """The paper's model; `parameters` overrides derivatives by name (mismatch studies)."""
    p = {**PARAMETERS, **(parameters or {})}
    unknown = sorted(set(p) - set(PARAMETERS))
    if unknown:
        raise InputError(f"plant boeing747_lateral: unknown parameters {unknown}")
    Ac, Bc = np.zeros_like(AC), np.zeros_like(BC)
    for key, value in p.items():
        matrix = Ac if key.startswith("Ac") else Bc
        matrix[int(key[2]) - 1, int(key[3]) - 1] = value
    return Plant.from_continuous(
        "boeing747_lateral",
        Ac,
        Bc,
        CC,
        TS,
        state_names=("beta", "yaw_rate", "roll_rate", "phi"),
        state_units=("rad", "rad/s", "rad/s", "rad"),
        input_names=("rudder", "aileron"),
        input_units=("rad", "rad"),
        output_names=("yaw_rate", "bank_angle"),
        output_units=("rad/s", "rad"),
        description="Boeing 747 lateral dynamics, Mach 0.8, 40,000 ft (Sotelo et al. 2020 eq. 24)",
        parameters=p,
    )
