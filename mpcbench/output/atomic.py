"""All-or-nothing writing of a results folder.

`write` fills a staging folder beside the target; the staging folder then replaces the
target with two renames, so a reader never sees a half-written folder and a failure
leaves the previous results as they were. Subfolders named in `keep` (the run store,
`runs/`) are carried over from the previous folder, so finished runs survive. A write
that fails (a full disk) is an OutputError naming the folder, after the same clean-up.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from functools import partial
from pathlib import Path

from mpcbench.errors import OutputError
from mpcbench.signals import critical, on_forced_exit


def write_atomically(
    out_dir: Path, write: Callable[[Path], None], keep: tuple[str, ...] = ("runs",)
) -> Path:
    """Let `write` fill a staging folder beside out_dir, then swap it into place in one
    rename; on any failure the staging folder is removed and out_dir is untouched."""
    out_dir = Path(out_dir)
    staging = out_dir.parent / f".{out_dir.name}.{os.getpid()}.tmp"
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(staging, ignore_errors=True)
        # A Ctrl-C stops `write` (the except below cleans up); a forced exit needs this.
        with on_forced_exit(partial(shutil.rmtree, staging, ignore_errors=True)):
            try:
                staging.mkdir()
                write(staging)
            except BaseException:
                shutil.rmtree(staging, ignore_errors=True)
                raise
            _swap_into_place(staging, out_dir, keep)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise OutputError(
            f"{out_dir}: cannot write the results ({reason}); the folder is as it was"
        ) from exc
    return out_dir


@critical()  # never cut while the run store is inside staging (mpcbench.signals)
def _swap_into_place(staging: Path, out_dir: Path, keep: tuple[str, ...]) -> None:
    """Move the kept subfolders into staging and staging into place; a rename that fails
    puts back what was moved, so out_dir and its run store stay as they were."""
    previous = out_dir.parent / f".{out_dir.name}.{os.getpid()}.old"
    shutil.rmtree(previous, ignore_errors=True)
    kept = [n for n in keep if (out_dir / n).is_dir() and not (staging / n).exists()]
    try:
        for name in kept:
            os.replace(out_dir / name, staging / name)
        if out_dir.exists():
            os.replace(out_dir, previous)
        os.replace(staging, out_dir)
    except OSError:
        if previous.exists() and not out_dir.exists():
            os.replace(previous, out_dir)
        for name in kept:
            if (staging / name).exists():
                os.replace(staging / name, out_dir / name)
        shutil.rmtree(staging, ignore_errors=True)
        raise
    shutil.rmtree(previous, ignore_errors=True)
