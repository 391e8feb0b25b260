"""Replay every exported run's QP sequence warm started, as mpcbench's closed loop does.

    python replay.py [--solver NAME ...] [--run SUBSTRING]

For each run (problems/<run>.npz) and each installed mpcbench backend (or those named;
HPIPM, which needs the sparse formulation's stages, is left out), the backend is set up
once with the run's constant H and A, then solves the steps in order, warm started from
its previous answer when the run's backend was, exactly as the closed loop calls it:
the run's own backend with the run's solver options, the others with their defaults.
Printed per run and backend: the median and largest solve time (the backend's own solve
call, µs), the steps whose answer fails mpcbench's check_solution, and the largest
difference from the run's recorded answer over every step (inf where one of the two
has no finite answer). The row of the run's own backend reproduces the closed loop's
per-step answers, failed ones included, and its `solve median µs` within timing noise.
Needs mpcbench installed.
"""

from __future__ import annotations

import argparse
import gc
import json
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from mpcbench import solvers
from mpcbench.errors import MpcBenchError
from mpcbench.qp import QPShape, QPStep, check_solution

HERE = Path(__file__).resolve().parent


def replay(run: dict, arrays: dict[str, np.ndarray], name: str) -> dict[str, object]:
    """Solve the run's steps in order with backend `name`."""
    shape = QPShape(arrays["H"], arrays["A"])
    steps = [
        QPStep(**{key: arrays[key][k] for key in QPStep.BUFFER_ORDER}) for k in range(run["steps"])
    ]
    own = run["backend_options"] if name == run["backend"] else {}
    backend = solvers.make_backend(name, warm_start=run["warm_start"], options=own)
    backend.setup(shape, steps[0])
    with threadpool_limits(limits=1):  # as the closed loop times: BLAS on one thread,
        gc.disable()  # no garbage collection inside the solves
        try:
            answers = [backend.solve(step) for step in steps]
        finally:
            gc.enable()
    times, failed, gap = [], 0, 0.0
    for k, (step, solution) in enumerate(zip(steps, answers, strict=True)):
        times.append(solution.solve_s * 1e6)
        failed += not check_solution(shape, step, solution).ok
        difference = np.abs(solution.x - arrays["x"][k])
        gap = max(gap, float(np.max(np.nan_to_num(difference, nan=np.inf), initial=0.0)))
    return {
        "median_us": float(np.median(times)),
        "max_us": float(np.max(times)),
        "failed": failed,
        "gap": gap,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--solver",
        action="append",
        default=[],
        choices=sorted(solvers.REGISTRY),
        help="backend (repeat it)",
    )
    parser.add_argument("--run", default="", help="only runs whose name contains this")
    args = parser.parse_args()
    index = json.loads((HERE / "index.json").read_text())
    names = args.solver or solvers.installed()
    runs = [run for run in index["runs"] if args.run in run["name"]]
    if not runs:
        parser.error(f"--run {args.run!r}: no run of index.json has it in its name")
    print(f"{'run':60s} {'backend':15s} {'median µs':>10s} {'max µs':>10s} failed  max |dx|")
    for run in runs:
        arrays = dict(np.load(HERE / "problems" / f"{run['name']}.npz"))
        for name in names:
            if solvers.REGISTRY[name].needs_stages:
                print(f"{run['name']:60s} {name:15s} skipped: needs the sparse stages")
                continue
            try:
                row = replay(run, arrays, name)
            except MpcBenchError as exc:
                print(f"{run['name']:60s} {name:15s} skipped: {exc}")
                continue
            own = " (the run's own)" if name == run["backend"] else ""
            print(
                f"{run['name']:60s} {name:15s} {row['median_us']:10.3g} {row['max_us']:10.3g} "
                f"{row['failed']:3d}/{run['steps']:<4d} {row['gap']:.2e}{own}"
            )


if __name__ == "__main__":
    main()
