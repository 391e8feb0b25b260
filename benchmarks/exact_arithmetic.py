"""What exact arithmetic costs the relaxed law: timed windows of each numeric path in
`exact` and in `double` arithmetic, back to back in one process, and the compiled path's
window against its C call alone.

    python benchmarks/exact_arithmetic.py [--repeat 5]

The paper studies' `relaxed` controller (reading `bounded`) on every scenario, each path
in both arithmetics, each run `--repeat` times after 10 untimed warm-up steps (as
studies/bench_paper.toml times them); the statistic is the median timed window over the
steps and repeats. Printed per scenario and path: the two medians and exact / double.
For the compiled path also: the median window over the steps its fast method answered
(status ok), the median of its `solve_us` there (the path's own call: the data copied in,
the C code, the history shifted, the check of its answer) and the median time of the C
call alone (`CompiledPath.call`: no Python
around it, 2000 calls at the scenario's first step), and their ratio. Timings from
another process or machine are not comparable: compare the ratios.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import threadpoolctl

from mpcbench.controllers.relaxed import RelaxedMPC
from mpcbench.fastpaths.compiled import CompiledPath
from mpcbench.formulations.relaxed import reading_from_spec
from mpcbench.simulate import simulate
from mpcbench.studyfile import load_study

ROOT = Path(__file__).resolve().parent.parent
PATHS = ("dense", "riccati", "compiled")


def _runs(study, scenario, path: str, arithmetic: str, repeat: int):
    spec = next(c for c in study.controllers if c.name == "relaxed")
    reading = replace(reading_from_spec(spec.settings["reading"]), arithmetic=arithmetic)
    N, alpha = spec.settings["N"], spec.settings["alpha"]
    runs = []
    for _ in range(repeat):
        law = RelaxedMPC(study.plant, N, alpha, reading, path=path)
        runs.append((law, simulate(study.plant, scenario, law, warmup_steps=10)))
    return runs


def _c_call_us(library: CompiledPath, calls: int = 2000) -> float:
    """Median of the C call alone (CompiledPath.call), in blocks of 100."""
    trigger = library.call
    blocks = []
    for _ in range(calls // 100):
        start = time.perf_counter_ns()
        for _ in range(100):
            trigger()
        blocks.append((time.perf_counter_ns() - start) / 100)
    return float(np.median(blocks)) / 1e3


def _library(study, scenario) -> CompiledPath:
    """The compiled step of the study's relaxed law, loaded with the first step's data."""
    spec = next(c for c in study.controllers if c.name == "relaxed")
    reading = reading_from_spec(spec.settings["reading"])
    library = CompiledPath(study.plant, spec.settings["N"], reading)
    library.reset(scenario.x0, scenario.u0, spec.settings["alpha"])
    w_tilde = scenario.preview(0, spec.settings["N"], reading.preview)
    bounds = (scenario.ymin[0], scenario.ymax[0], scenario.umin[0], scenario.umax[0])
    library.compute(scenario.x0, w_tilde, *bounds)
    return library


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    blas = {k: os.environ.get(k) for k in ("OPENBLAS_CORETYPE", "OPENBLAS_NUM_THREADS")}
    print(f"BLAS environment: {blas}; threads: {threadpoolctl.threadpool_info()[0]['num_threads']}")
    print(
        f"{'scenario':<24} {'path':<9} {'exact us':>9} {'double us':>9} {'exact/dbl':>9} "
        f"{'ok-step us':>10} {'solve us':>9} {'win/solve':>8} {'C call us':>9} {'window/C':>8}"
    )
    for name in ("paper_jet", "paper_tape"):
        study = load_study(ROOT / "studies" / f"{name}.toml")
        for scenario in study.scenarios:
            for path in PATHS:
                medians = {}
                for arithmetic in ("exact", "double"):
                    runs = _runs(study, scenario, path, arithmetic, args.repeat)
                    medians[arithmetic] = np.median(np.concatenate([t.step_ns for _, t in runs]))
                    if arithmetic == "exact":
                        exact_runs = runs
                line = (
                    f"{name + '/' + scenario.name:<24} {path:<9} {medians['exact'] / 1e3:>9.2f} "
                    f"{medians['double'] / 1e3:>9.2f} {medians['exact'] / medians['double']:>9.2f}"
                )
                if path == "compiled":
                    ok = [np.array(t.status) == "ok" for _, t in exact_runs]
                    steps = np.concatenate(
                        [t.step_ns[m] for (_, t), m in zip(exact_runs, ok, strict=True)]
                    )
                    solve = np.concatenate(
                        [t.extras["solve_us"][m] for (_, t), m in zip(exact_runs, ok, strict=True)]
                    )
                    window, solve_us = float(np.median(steps)) / 1e3, float(np.median(solve))
                    c_call = _c_call_us(_library(study, scenario))
                    line += (
                        f" {window:>10.2f} {solve_us:>9.2f} {window / solve_us:>8.2f}"
                        f" {c_call:>9.2f} {window / c_call:>8.2f}"
                    )
                print(line, flush=True)


if __name__ == "__main__":
    main()
