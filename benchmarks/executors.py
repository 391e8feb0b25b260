"""Wall time of a 201-run sweep (studies/sweep_jet.toml) under `--executor serial` and
`--executor local --workers 2`, back to back on this machine, and the ratio.

    python benchmarks/executors.py [--workers K] [--study FILE]

Both runs recompute everything (`--rerun`) into temporary folders, and their runs.csv
must be equal (the executors give the same answers). Prints the two wall times, the
ratio local / serial, the CPU count, the BLAS settings of the environment and the BLAS
threads of the serial process and of each local worker.
"""

from __future__ import annotations

import argparse
import filecmp
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy  # noqa: F401  (loads the BLAS that threadpoolctl reports)
import threadpoolctl

from mpcbench.executors import blas_threads_per_worker

ROOT = Path(__file__).resolve().parent.parent


def timed(study: Path, out: Path, *extra: str) -> float:
    command = [sys.executable, "-m", "mpcbench", str(study), "--results-dir", str(out)]
    start = time.perf_counter()
    subprocess.run([*command, "--rerun", "-q", *extra], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--study", type=Path, default=ROOT / "studies" / "sweep_jet.toml")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        serial = timed(args.study, Path(scratch) / "serial")
        pool = ("--executor", "local", "--workers", str(args.workers))
        local = timed(args.study, Path(scratch) / "local", *pool)
        name = next((Path(scratch) / "serial").iterdir()).name
        same = filecmp.cmp(
            Path(scratch) / "serial" / name / "runs.csv",
            Path(scratch) / "local" / name / "runs.csv",
            shallow=False,
        )
    blas = {k: os.environ.get(k) for k in ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS")}
    threads = [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]
    print(f"study {args.study.name}, {os.cpu_count()} CPUs, BLAS env {blas}")
    per_worker = blas_threads_per_worker(args.workers)
    print(f"BLAS threads: serial {threads}, per local worker {per_worker}")
    print(f"serial              {serial:8.1f} s")
    print(f"local, {args.workers} workers    {local:8.1f} s")
    print(f"ratio local/serial  {local / serial:8.2f}  (target <= 0.65)")
    print(f"runs.csv identical  {same}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
