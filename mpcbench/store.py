"""The run store: one file per finished run, keyed by a hash of everything that decides
its result, so a study that was killed (SIGKILL, Ctrl-C, a power cut) resumes where it
stopped.

    results/<study>/runs/<key>.pkl

The key (`run_key`) hashes the plant matrices (nominal and simulated), the scenario's
arrays, the controller's type, name, settings and backend, the timing protocol, the
noise, the package versions and a hash of the package's source (mpcbench.provenance);
change any of them and the run is computed again. A file is written to a temporary name
and renamed into place, so a killed writer leaves no half-file under a key; a file
damaged anyway (a file system that lost its tail) is computed again, with a warning
naming it, and a write that fails (a full disk) leaves nothing. A lock file
keeps a second process out of the same results folder. The store holds pickles the
runner wrote itself; do not load stores from elsewhere.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import pickle
from pathlib import Path
from typing import IO, Any

import numpy as np

from mpcbench.errors import InputError, OutputError, UnreadableStoreFile
from mpcbench.signals import critical

try:
    import fcntl
except ImportError:  # Windows: no lock; one process per results folder is then the user's care
    fcntl = None  # type: ignore[assignment]

FORMAT = 1
"""Bumped when what a stored run holds changes; older files are then recomputed."""
LOG = logging.getLogger("mpcbench")


def fingerprint(value: Any) -> Any:
    """A JSON-able, order-stable stand-in for `value`: arrays by shape, dtype and hash."""
    if isinstance(value, np.ndarray):
        data = np.ascontiguousarray(value)
        digest = hashlib.sha256(data.tobytes()).hexdigest()
        return {"shape": list(data.shape), "dtype": str(data.dtype), "sha256": digest}
    if isinstance(value, dict):
        return {str(k): fingerprint(v) for k, v in sorted(value.items(), key=lambda i: str(i[0]))}
    if isinstance(value, list | tuple):
        return [fingerprint(v) for v in value]
    if isinstance(value, float | int | str | bool) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"run key: cannot fingerprint {type(value).__name__}")


def run_key(parts: dict[str, Any]) -> str:
    text = json.dumps(fingerprint({"format": FORMAT, **parts}), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


class RunStore:
    """Finished runs of one results folder. `RunStore(None)` keeps nothing."""

    def __init__(self, folder: Path | None) -> None:
        self.folder = folder
        self._lock: IO[bytes] | None = None

    def prepare(self) -> None:
        """Create the folder, prove it writable and take its lock, before any run starts:
        two processes never write one results folder (the second gets an InputError)."""
        if self.folder is None or self._lock is not None:
            return
        probe = self.folder / ".write-probe"
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            probe.write_bytes(b"")
            probe.unlink()
            lock = (self.folder / ".lock").open("wb")
        except OSError as exc:
            raise InputError(
                f"results directory {self.folder.parent}: not writable ({exc.strerror})"
            ) from exc
        if fcntl is not None:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                lock.close()
                raise InputError(
                    f"results directory {self.folder.parent}: in use by another run-study"
                ) from exc
        self._lock = lock

    def close(self) -> None:
        """Release the folder's lock and remove what killed writers left."""
        if self.folder is None:
            return
        # While the lock is held, every *.tmp is a writer of this folder killed mid-write
        # (after it is released, one may be another process's file being written).
        for stale in self.folder.glob("*.tmp"):
            stale.unlink(missing_ok=True)
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def get(self, key: str) -> Any | None:
        """The result stored under `key`, or None: none stored, or its file unreadable,
        which a warning names; either way the run is computed again."""
        try:
            return self.read(key)
        except UnreadableStoreFile as exc:
            LOG.warning("warning: %s; its run is computed again", exc)
            return None

    def read(self, key: str) -> Any | None:
        """As `get`, but a file that exists and does not load (truncated by a full disk
        or a crash, edited, or from another version) raises UnreadableStoreFile."""
        if self.folder is None:
            return None
        path = self.folder / f"{key}.pkl"
        try:
            with path.open("rb") as file:
                stored = pickle.load(file)
        except FileNotFoundError:
            return None
        except Exception as exc:  # a damaged pickle can raise almost any exception
            raise UnreadableStoreFile(
                f"{path}: unreadable (truncated, corrupt or from another version: "
                f"{type(exc).__name__})"
            ) from exc
        if not isinstance(stored, dict) or stored.get("key") != key:
            return None  # renamed from another key: not this run
        return stored["result"]

    @critical()  # a Ctrl-C waits for the file to be whole or gone (mpcbench.signals)
    def put(self, key: str, result: Any) -> None:
        """Store `result` under `key`: all of it or, when the write fails (a full disk),
        nothing, with an OutputError naming the file."""
        if self.folder is None:
            return
        path = self.folder / f"{key}.pkl"
        temporary = path.with_suffix(f".{os.getpid()}.tmp")
        try:
            with temporary.open("wb") as file:
                pickle.dump({"key": key, "result": result}, file, protocol=pickle.HIGHEST_PROTOCOL)
                file.flush()
                os.fsync(file.fileno())
            os.replace(temporary, path)
        except OSError as exc:
            with contextlib.suppress(OSError):
                temporary.unlink(missing_ok=True)
            raise OutputError(
                f"run store {self.folder}: cannot write {path.name} ({exc.strerror or exc})"
            ) from exc
