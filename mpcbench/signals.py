"""Ctrl-C that no solver can swallow, and that still stops `run-study` at once.

OSQP (and any C solver with a SIGINT listener) catches Ctrl-C during a solve and
returns early with an "interrupted" answer, which would then pass for a result (through
cvxpy it is a failed step that the fallback covers). A signal sent to the process goes
to any thread that does not block it, C solvers install process-wide handlers, and a
thread inherits the mask of the thread that creates it. So SIGINT stays blocked in every
thread: `run-study` blocks it before the first import starts one (mpcbench.__main__),
and `sigint_blocked` blocks it where the package is used from Python (the command, the
runner), so the threads that backends start inherit the block.

Who takes it, in `run-study`: a watcher thread (`watching`) consumes SIGINT with
`sigwait`, so no handler of a C library ever runs, and wakes the main thread with a
signal of its own (SIGUSR1, sent to that thread alone). Its Python handler raises
`Interrupted` there at once, also out of a sleep or a wait: in a plant file's loop,
between the calls of a build, in the wait for workers or a compiler, while a results
folder is written. Two kinds of section defer it:

- `sigint_held`, a closed loop's solves: the wake signal is blocked there and the
  handler does nothing, so no solve is disturbed; the Ctrl-C is taken at the next safe
  point (`raise_if_interrupted`: after every step, outside the timed window) or at the
  section's end. A run interrupted mid-way is not stored;
- `critical`, a run store write or the swap of a results folder (milliseconds): held,
  and a forced exit waits for its end too, so no half-written file or folder is left.

If the command has not taken the Ctrl-C and said so (`announce_interrupted`) within
GRACE_S (a step that solves for longer, one C call that takes long, as CasADi's
Hessian of a long horizon, code that swallowed the exception), the watcher ends the
process itself: it waits for a critical
section to end, runs the clean-ups registered with `on_forced_exit`, terminates the
worker processes, writes the one line and exits. Every finished run is in the store
already (each written whole) and the store's lock goes with the process. A C call that
keeps Python's global lock delays even this until it returns.

Without the watcher (the package used from Python, the tests) a Ctrl-C stays pending and
is taken at the safe points and at the end of a blocked or held section. Worker
processes (`leave_to_parent`) never take it: their parent stops them. Where signal masks
do not exist (Windows) all of this is a no-op and Ctrl-C is Python's KeyboardInterrupt.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from types import FrameType
from typing import NoReturn

from mpcbench.errors import Interrupted

_MASKS = hasattr(signal, "pthread_sigmask") and hasattr(signal, "sigpending")
GRACE_S = 0.5
"""How long the command has to take a Ctrl-C and report it before the watcher ends the
process: well under a second, and far more than unwinding takes."""


class _Watch:
    """The watcher of this process, while the command runs."""

    def __init__(self, line: str, code: int) -> None:
        self.line, self.code = line, code
        self.lock = threading.RLock()
        self.caught = False
        """A Ctrl-C came that the main thread has not taken yet."""
        self.over = threading.Event()
        """The line is out, or the command ended: the watcher stands down."""
        self.announced = False
        """The command's line about a Ctrl-C is out: the process ends with `code`."""


class _State:
    """This process's Ctrl-C bookkeeping (the main thread's sections, its clean-ups)."""

    def __init__(self) -> None:
        self.watch: _Watch | None = None
        self.held = 0
        self.worker = False
        self.critical = threading.RLock()
        self.cleanups: list[Callable[[], None]] = []


_STATE = _State()


def _can_mask() -> bool:
    """Signal masks exist, and this is the main thread (the one that takes Ctrl-C)."""
    return _MASKS and threading.current_thread() is threading.main_thread()


@contextmanager
def watching(line: str, code: int) -> Iterator[None]:
    """`run-study`'s watcher for the body (SIGINT already blocked in every thread,
    mpcbench.__main__). A Ctrl-C that escapes the body unreported is reported here
    (`line` on stderr). After a Ctrl-C the process ends with `code` as soon as the body
    is out: the command has cleaned up, and the interpreter's own teardown (CasADi,
    numba and the rest: half a second) is not waited for. The thread and the wake
    signal's handler stay, idle, until the process ends."""
    if not _can_mask() or _STATE.watch is not None:
        yield
        return
    watch = _Watch(line, code)
    signal.signal(signal.SIGUSR1, _on_wake)
    _STATE.watch = watch
    main = threading.main_thread().ident
    threading.Thread(target=_watch, args=(watch, main), name="sigint", daemon=True).start()
    try:
        yield
    except KeyboardInterrupt:
        announce_interrupted(lambda: _write(line))
        _exit(code)
    finally:
        with watch.lock:
            watch.over.set()
        if watch.announced:
            _exit(code)


def _watch(watch: _Watch, main: int) -> None:
    """Take each SIGINT, wake the main thread, and end the process if the command has
    not reported it within GRACE_S."""
    while True:
        signal.sigwait({signal.SIGINT})
        with watch.lock:
            if watch.over.is_set():
                return
            watch.caught = True
            signal.pthread_kill(main, signal.SIGUSR1)
        if watch.over.wait(GRACE_S):
            return
        # The main thread takes the two locks in this order too (critical sections end
        # with a safe point).
        with _STATE.critical, watch.lock:
            if not watch.over.is_set():
                _force(watch)


def _force(watch: _Watch) -> NoReturn:
    """End the process now (no critical section in progress): the clean-ups, the worker
    processes terminated, the one line."""
    for cleanup in list(_STATE.cleanups):
        with suppress(Exception):
            cleanup()
    for child in multiprocessing.active_children():
        child.terminate()
    _write(watch.line)
    _exit(watch.code)


def _write(line: str) -> None:
    """Straight to stderr's file: no lock the main thread may hold (logging's) is needed."""
    os.write(2, f"{line}\n".encode())


def _exit(code: int) -> NoReturn:
    """Flush what was printed and end now, without the interpreter's teardown."""
    for stream in (sys.stdout, sys.stderr):
        with suppress(Exception):
            stream.flush()
    os._exit(code)


def _on_wake(signum: int, frame: FrameType | None) -> None:
    """The wake signal's handler, in the main thread: raise the Ctrl-C here, unless a
    section defers it."""
    if _STATE.held == 0:
        raise_if_interrupted()


def raise_if_interrupted() -> None:
    """Raise Interrupted if a Ctrl-C came that was not taken yet (taking it)."""
    if _taken():
        raise Interrupted("interrupted by SIGINT")


def _taken() -> bool:
    """Whether a Ctrl-C is here to take (taking it): the watcher's, else a pending one."""
    if _STATE.worker:
        return False
    watch = _STATE.watch
    if watch is not None:
        if not watch.caught:
            return False
        with watch.lock:
            taken, watch.caught = watch.caught and not watch.over.is_set(), False
        return taken
    if _MASKS and signal.SIGINT in signal.sigpending():
        signal.sigwait({signal.SIGINT})
        return True
    return False


def announce_interrupted(say: Callable[[], None]) -> None:
    """`say` the command's one line about a Ctrl-C; the watcher then stands down (and
    while it is ending the process, which says it itself, this waits for the end)."""
    watch = _STATE.watch
    if watch is None:
        say()
        return
    with watch.lock:
        if not watch.over.is_set():
            say()
            watch.announced = True
        watch.over.set()


@contextmanager
def sigint_blocked() -> Iterator[None]:
    """SIGINT blocked (kept pending) in the main thread for the duration, so every
    thread started inside inherits the block; a Ctrl-C not taken by the end is raised
    there as Interrupted."""
    if not _can_mask():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
        raise_if_interrupted()
    finally:
        if signal.SIGINT not in previous:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextmanager
def sigint_held() -> Iterator[None]:
    """A closed loop's solves: blocked as `sigint_blocked`, and no Ctrl-C raised inside
    but at its safe points (`raise_if_interrupted`) and at the end."""
    if not _can_mask():
        yield
        return
    held = {signal.SIGINT, signal.SIGUSR1}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    _STATE.held += 1
    try:
        yield
        raise_if_interrupted()
    finally:
        _STATE.held -= 1
        signal.pthread_sigmask(signal.SIG_UNBLOCK, held - previous)


@contextmanager
def critical() -> Iterator[None]:
    """Milliseconds that must finish whole (a run store write, a folder swap): held, and
    a forced exit waits for the end."""
    with _STATE.critical, sigint_held():
        yield


@contextmanager
def on_forced_exit(cleanup: Callable[[], None]) -> Iterator[None]:
    """Run `cleanup` (remove a staging folder) if the watcher ends the process while the
    body runs; the body's own error handling covers every other way out."""
    _STATE.cleanups.append(cleanup)
    try:
        yield
    finally:
        _STATE.cleanups.remove(cleanup)


def leave_to_parent() -> None:
    """In a worker process: Ctrl-C is the parent's, which stops the workers; SIGINT
    stays blocked and pending here and no safe point raises it."""
    _STATE.worker = True
