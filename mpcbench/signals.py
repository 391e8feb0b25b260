"""Ctrl-C that no solver can swallow.

OSQP (and any C solver with a SIGINT listener) catches Ctrl-C during a solve and
returns early with an "interrupted" answer, which would then pass for a result (through
cvxpy it is a failed step that the fallback covers). The runner therefore blocks SIGINT
while a run executes (`sigint_held`): a Ctrl-C stays pending, the solve finishes
normally, and the closed loop asks `raise_if_interrupted` after every step, outside the
timed window, which consumes the pending signal and raises `Interrupted`. Where signal
masks do not exist (Windows) both are no-ops and Ctrl-C is Python's KeyboardInterrupt.

The mask of one thread is not enough: a signal sent to the process goes to any thread
that does not block it, C solvers install process-wide handlers, and a thread inherits
the mask of the thread that creates it. Backends start threads when they are imported,
which happens while files are planned (casadi's qpOASES plugin starts one when a
study's backends are checked), not only during runs. The
command-line entry point (mpcbench.__main__) therefore blocks SIGINT before any thread
is created, and `run-study` keeps it blocked in the main thread for the whole command
(cli.main holds it): no thread ever has it unblocked. A Ctrl-C outside a run is taken at
the next safe point (`raise_if_interrupted`: after loading each file, after planning,
before writing each results folder) or when the command ends.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from mpcbench.errors import Interrupted

_MASKS = hasattr(signal, "pthread_sigmask") and hasattr(signal, "sigpending")


@contextmanager
def sigint_held() -> Iterator[None]:
    """SIGINT blocked (kept pending) in the main thread for the duration; a signal left
    pending at the end is raised as Interrupted."""
    if not _MASKS or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
        raise_if_interrupted()
    finally:
        if signal.SIGINT not in previous:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def raise_if_interrupted() -> None:
    """Raise Interrupted if a SIGINT is pending (consuming it)."""
    if _MASKS and signal.SIGINT in signal.sigpending():
        signal.sigwait({signal.SIGINT})
        raise Interrupted("interrupted by SIGINT")
