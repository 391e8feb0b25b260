"""Where runs execute: in this process one at a time (`serial`, the default), in local
worker processes (`local`), or on a Dask cluster (`dask`).

Every executor gives the same non-timing answers: a run is the same closed loop
(mpcbench.run.run_one, handed to the pool as its task) wherever it executes, and its
result goes into the run store (mpcbench.store) as soon as it comes back, keyed the same
way, so a study started under one executor resumes under another.

Timing runs stay alone. A run whose item is `exclusive` (every run of a study, suite or
scaling file: their purpose is timing) is never timed while another run shares the
machine: the runner sends the executor only the non-exclusive runs (a sweep's), waits
until they are all back, and then runs the exclusive ones in this process, one at a
time. Each result records the executor and how many runs executed at
once while it was measured (`RunResult.executor`, `RunResult.concurrency`); the
manifest lists both per run.

Local workers are forked where the platform can fork (they start in milliseconds with
every module already imported; each builds its own formulations at its first run) and
spawned elsewhere. They inherit the parent's blocked SIGINT and leave Ctrl-C to the
parent (mpcbench.signals.leave_to_parent; a Ctrl-C on a terminal reaches them too): the
parent stops waiting, terminates the workers and keeps what already came back.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import threadpoolctl

from mpcbench.errors import InputError
from mpcbench.signals import leave_to_parent

EXECUTORS = {
    "serial": "one run at a time in this process (the default)",
    "local": "worker processes on this machine (--workers K, default the CPU count)",
    "dask": "a Dask cluster (--scheduler ADDRESS; without it a LocalCluster); needs the dask extra",
}
POLL_S = 0.2
"""How often the runner looks for finished runs (and for a pending Ctrl-C)."""
SCHEDULER_TIMEOUT_S = 5
"""How long `--scheduler ADDRESS` may take to answer (Dask's own default is 30 s): a
scheduler on a reachable network answers within a second, and one that does not is bad
input, found before any run starts."""


Task = Callable[[Any], Any]
"""A module-level function of one argument (spawned workers import it by name)."""


class Pool(Protocol):
    """What the runner needs of a pool of workers."""

    name: str
    workers: int

    def submit(self, task: Task, item: Any) -> Any: ...

    def finished(self, handles: list[Any], timeout: float) -> list[Any]: ...

    def result(self, handle: Any) -> Any: ...

    def close(self, cancel: bool) -> None: ...


@dataclass(frozen=True)
class Executor:
    """An executor by name, with its options; `open()` starts its pool (None: serial)."""

    name: str = "serial"
    workers: int | None = None
    scheduler: str | None = None

    def __post_init__(self) -> None:
        if self.name not in EXECUTORS:
            raise InputError(f"--executor: expected one of {list(EXECUTORS)}, got {self.name!r}")
        if self.workers is not None and (self.workers < 1 or self.name == "serial"):
            raise InputError(
                "--workers: expected an integer >= 1 with --executor local or dask"
                if self.workers < 1
                else "--workers: only with --executor local or dask"
            )
        if self.scheduler is not None and self.name != "dask":
            raise InputError("--scheduler: only with --executor dask")
        if self.name == "dask":
            _dask()  # a missing extra is bad input, found before any run

    @property
    def label(self) -> str:
        return self.name if self.name == "serial" else f"{self.name} ({self.size} workers)"

    @property
    def size(self) -> int:
        return 1 if self.name == "serial" else self.workers or os.cpu_count() or 1

    def check(self) -> None:
        """Connect once to `--scheduler`, so an address that does not answer is bad
        input (within SCHEDULER_TIMEOUT_S) before any run starts."""
        if self.name == "dask" and self.scheduler is not None:
            connect(_dask(), self.scheduler).close()

    def open(self) -> Pool | None:
        if self.name == "local":
            return LocalPool(self.size)
        if self.name == "dask":
            return DaskPool(self.size, self.scheduler)
        return None


START_METHOD = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"


def blas_threads_per_worker(workers: int) -> int:
    """BLAS and OpenMP threads a local worker may use: the CPUs shared out, at least 1.

    An idle OpenBLAS thread spins for a while after each call: with the default of one
    thread per CPU in every worker, the workers' spinning threads take the CPUs the
    other workers compute on (on 2 CPUs the 201-run sweep_jet went from 0.78 x to
    0.52 x the serial execution time with 1 thread per worker). The problems of a sweep
    are far below the sizes where BLAS splits work across threads."""
    return max(1, (os.cpu_count() or 1) // workers)


def _start_worker(threads: int) -> None:
    """Pool initializer: at most `threads` BLAS/OpenMP threads in this worker, and
    Ctrl-C left to the parent (no traceback of an interrupted worker)."""
    threadpoolctl.threadpool_limits(limits=threads)
    leave_to_parent()


class LocalPool:
    """multiprocessing's pool (START_METHOD): `terminate()` really stops a worker mid-run.
    Each worker gets `blas_threads_per_worker` BLAS threads."""

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        context = multiprocessing.get_context(START_METHOD)
        threads = blas_threads_per_worker(workers)
        self._pool = context.Pool(workers, _start_worker, (threads,))

    def submit(self, task: Task, item: Any) -> Any:
        return self._pool.apply_async(task, (item,))

    def finished(self, handles: list[Any], timeout: float) -> list[Any]:
        done = [h for h in handles if h.ready()]
        if not done and handles:
            handles[0].wait(timeout)
            done = [h for h in handles if h.ready()]
        return done

    def result(self, handle: Any) -> Any:
        return handle.get()

    def close(self, cancel: bool) -> None:
        if cancel:
            self._pool.terminate()
        else:
            self._pool.close()
        self._pool.join()


class DaskPool:
    """A Dask distributed client: an existing scheduler, or a LocalCluster of `workers`
    single-threaded worker processes started (and stopped) here. Dask's nanny starts
    each worker with OMP_NUM_THREADS = OPENBLAS_NUM_THREADS = MKL_NUM_THREADS = 1 (its
    `distributed.nanny.pre-spawn-environ` default), as `LocalPool` limits its own."""

    name = "dask"

    def __init__(self, workers: int, scheduler: str | None) -> None:
        distributed = _dask()
        self._distributed = distributed
        self._cluster = None
        if scheduler is None:
            self._cluster = distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
            )
            self._client = distributed.Client(self._cluster)
        else:
            self._client = connect(distributed, scheduler)
        self.workers = len(self._client.scheduler_info().get("workers", {})) or workers

    def submit(self, task: Task, item: Any) -> Any:
        return self._client.submit(task, item, pure=False)

    def finished(self, handles: list[Any], timeout: float) -> list[Any]:
        if not handles:
            return []
        with contextlib.suppress(TimeoutError):  # nothing finished yet: look again later
            self._distributed.wait(handles, timeout=timeout, return_when="FIRST_COMPLETED")
        return [h for h in handles if h.done()]

    def result(self, handle: Any) -> Any:
        return handle.result()

    def close(self, cancel: bool) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


def connect(distributed: Any, address: str) -> Any:
    """A Dask client of the scheduler at `address`; one that does not answer within
    SCHEDULER_TIMEOUT_S, or a malformed address, is an InputError naming it."""
    try:
        return distributed.Client(address, timeout=SCHEDULER_TIMEOUT_S)
    except ValueError as exc:
        raise InputError(
            f"--scheduler {address}: not a scheduler address ({exc}); expected e.g. "
            "tcp://10.0.0.5:8786"
        ) from exc
    except (OSError, TimeoutError) as exc:
        raise InputError(
            f"--scheduler {address}: no Dask scheduler answered within {SCHEDULER_TIMEOUT_S} s "
            "(mpcbench.executors.SCHEDULER_TIMEOUT_S)"
        ) from exc


def _dask() -> Any:
    """dask.distributed, imported only when asked for (an optional extra)."""
    try:
        return importlib.import_module("distributed")
    except ImportError as exc:
        raise InputError(
            f"--executor dask: dask.distributed is not installed ({exc}); "
            'pip install "mpcbench[dask]"'
        ) from exc
