"""All-or-nothing writing of a results folder.

`write` fills a staging folder beside the target; the staging folder then replaces the
target with two renames, so a reader never sees a half-written folder and a failure
leaves the previous results as they were. Subfolders named in `keep` (the run store,
`runs/`) are carried over from the previous folder, so finished runs survive.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path


def write_atomically(
    out_dir: Path, write: Callable[[Path], None], keep: tuple[str, ...] = ("runs",)
) -> Path:
    """Let `write` fill a staging folder beside out_dir, then swap it into place in one
    rename; on any failure the staging folder is removed and out_dir is untouched."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = out_dir.parent / f".{out_dir.name}.{os.getpid()}.tmp"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        staging.mkdir()
        write(staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    for name in keep:
        if (out_dir / name).is_dir() and not (staging / name).exists():
            os.replace(out_dir / name, staging / name)
    _swap_into_place(staging, out_dir)
    return out_dir


def _swap_into_place(staging: Path, out_dir: Path) -> None:
    previous = out_dir.parent / f".{out_dir.name}.{os.getpid()}.old"
    shutil.rmtree(previous, ignore_errors=True)
    if out_dir.exists():
        os.replace(out_dir, previous)
    os.replace(staging, out_dir)
    shutil.rmtree(previous, ignore_errors=True)
