"""A fixed linear feedback u = G [x; w~; u(k-1)] as one native call (the compiled tier).

The constant-weight law is such a feedback (mpcbench.controllers.relaxed.
ConstantWeightMPC): its gain G is computed once at setup, so its compiled step is one
product in C and the history update u(k-1) <- u. The C code (GAIN_SOURCE) takes G at
setup and knows nothing of the plant, so one library serves every plant and horizon:
it is compiled once per machine with the toolchain's IEEE flags (mpcbench.toolchain),
cached by a hash of the source, the flags and the compiler, and loaded with ctypes.

The window is one `np.concatenate` of x and w~ into the buffer p = [x | w~ | u(k-1)]
that the C code reads, and one ctypes call; the input is the library's buffer (a
read-only view, valid until the next step). The product sums in column order, one
rounding per term (no FMA contraction), the order of numpy's naive product; the
interpreted law's `np.dot` uses BLAS and may round differently in the last bits.
Without a compiler, `GainStep` raises CompilerUnavailable and the caller falls back.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
from functools import cache

import numpy as np

from mpcbench.toolchain import cached_library, compile_shared, default_flags, find_compiler

GAIN_SOURCE = r"""
#include <stdlib.h>
/* u = G p (G row-major, nu x np), then p's last nu entries (u(k-1)) <- u. */
typedef struct { int nu, np; const double *G; double *p, *u; } gain_t;

void *gain_new(int nu, int np, const double *G, double *p, double *u) {
    gain_t *s = malloc(sizeof(gain_t));
    if (s == NULL) return NULL;
    s->nu = nu; s->np = np; s->G = G; s->p = p; s->u = u;
    return s;
}

int gain_step(void *handle) {
    const gain_t *s = handle;
    const int nu = s->nu, np = s->np;
    int i, j;
    for (i = 0; i < nu; i++) {
        const double *row = s->G + (long)i * np;
        double acc = 0.0;
        for (j = 0; j < np; j++) acc += row[j] * s->p[j];
        s->u[i] = acc;
    }
    for (i = 0; i < nu; i++) s->p[np - nu + i] = s->u[i];
    return 0;
}

void gain_free(void *handle) { free(handle); }
"""


@cache
def library() -> ctypes.CDLL:
    """The gain library, compiled once per machine (then loaded from the cache)."""
    flags = default_flags()
    meta = json.dumps({"flags": flags, "compiler": find_compiler()}, sort_keys=True)
    key = hashlib.sha256((GAIN_SOURCE + meta).encode()).hexdigest()
    lib, _ = cached_library(
        "gain_step", key, lambda path: compile_shared(GAIN_SOURCE, path, flags)
    )
    lib.gain_new.restype = ctypes.c_void_p
    lib.gain_new.argtypes = [ctypes.c_int, ctypes.c_int, *[ctypes.c_void_p] * 3]
    lib.gain_step.restype = ctypes.c_int
    lib.gain_step.argtypes = [ctypes.c_void_p]
    lib.gain_free.restype = None
    lib.gain_free.argtypes = [ctypes.c_void_p]
    return lib


class GainStep:
    """u = G [x; w~; u(k-1)] in C, with the history u(k-1) kept where the C code reads it.

    `head` is the step's data in p (x, then w~ stacked row by row), `u_prev` the history,
    `u` the input of the last step (the library's buffer); `native_step(handle)` runs
    one step."""

    def __init__(self, G: np.ndarray, nu: int) -> None:
        lib = library()
        self._G = np.ascontiguousarray(G, dtype=float)
        np_ = self._G.shape[1]
        self._p = np.zeros(np_)
        self.head = self._p[: np_ - nu]
        self.u_prev = self._p[np_ - nu :]
        self.u = np.zeros(nu)
        pointers = (a.ctypes.data for a in (self._G, self._p, self.u))
        handle = lib.gain_new(nu, np_, *pointers)
        if not handle:
            raise MemoryError("compiled gain: cannot allocate its state")
        self.handle = ctypes.c_void_p(handle)
        self.native_step = lib.gain_step
        self._free = lib.gain_free

    def __del__(self) -> None:
        handle = getattr(self, "handle", None)
        if handle is not None and handle.value:
            self._free(handle)
