"""Fast repeated calls of a CasADi Function from Python.

A plain call converts every argument (~50-100 us for a small Function);
`Function.buffer()` binds numpy arrays once, so a call costs the compute time.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class BufferedFunction:
    """Call `function` with numpy inputs; outputs are views valid until the next call."""

    def __init__(self, function: ca.Function) -> None:
        self._inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        self._buffer, self._trigger = function.buffer()
        for i, array in enumerate(self._inputs):
            self._buffer.set_arg(i, memoryview(array))
        for i, array in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(array))

    def __call__(self, *args: np.ndarray | float) -> list[np.ndarray]:
        for target, value in zip(self._inputs, args, strict=True):
            target[:] = value
        self._trigger()
        return self._outputs
