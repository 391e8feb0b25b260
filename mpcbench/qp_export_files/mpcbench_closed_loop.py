"""mpcbench's closed-loop QP sequences as a qpbenchmark test set.

    python mpcbench_closed_loop.py run --solver daqp --author NAME   (results/ beside this)
    qpbenchmark mpcbench_closed_loop.py run --solver daqp --author NAME --results-path r.csv

(qpbenchmark asks for the report's author when --author is not given.)

Every problem is one step of a closed loop run by mpcbench (`run-study export-qp`): the
QP a constrained MPC solved at that step, in the run's order, named
`<plant>__<scenario>__<controller>__<backend>__k<step>`. The runs, their keys and the
reference answers are in index.json and problems/*.npz beside this file. qpbenchmark
times cold starts; replay.py solves the same sequences warm started.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
from qpbenchmark import Problem, ProblemList, TestSet
from qpbenchmark.benchmark import main as benchmark_main
from qpbenchmark.tolerance import Tolerance

HERE = Path(__file__).resolve().parent
INDEX = json.loads((HERE / "index.json").read_text())


class MpcbenchClosedLoop(TestSet):
    """Every exported run's steps, run by run, each run's steps in their order."""

    @property
    def description(self) -> str:
        cases = sorted({f"{r['plant']} / {r['scenario']}" for r in INDEX["runs"]})
        return (
            "Closed-loop MPC QP sequences recorded by mpcbench, one problem per step: "
            + "; ".join(cases)
        )

    @property
    def title(self) -> str:
        return "mpcbench closed-loop MPC test set"

    @property
    def sparse_only(self) -> bool:
        return False

    def define_tolerances(self, runtime: float = 10.0) -> None:
        """qpbenchmark's tolerances, and `mpcbench`: those of mpcbench's check_solution
        (primal, dual; its complementarity bound stands for the duality gap)."""
        super().define_tolerances(runtime)
        tol = INDEX["tolerances"]
        self.tolerances["mpcbench"] = Tolerance(
            primal=tol["primal"], dual=tol["dual"], gap=tol["complementarity"], runtime=runtime
        )

    def define_solver_settings(self) -> None:
        super().define_solver_settings()
        self.solver_settings["mpcbench"] = self.solver_settings["mid_accuracy"]

    def __iter__(self) -> Iterator[Problem]:
        for run in INDEX["runs"]:
            yield from read_problems(HERE / "problems" / f"{run['name']}.parquet")


def read_problems(path: Path) -> Iterator[Problem]:
    """The rows of a ProblemList parquet file, matrices reshaped to n columns (what
    qpbenchmark.ParquetTestSet does, whose class is abstract in some versions)."""
    for _, row in pd.read_parquet(path, engine="pyarrow").iterrows():
        n = row["q"].size
        data = {}
        for key in ProblemList.KEYS:
            value = row[key]
            if isinstance(value, np.ndarray):
                value = value.copy()  # DAQP does not take read-only arrays
                if key in ("P", "G", "A"):
                    value = value.reshape((value.size // n, n))
            data[key] = value
        yield Problem(**data)


if __name__ == "__main__":
    (HERE / "results").mkdir(exist_ok=True)
    benchmark_main(
        test_set_path=Path(__file__).resolve(),
        results_path=HERE / "results" / "mpcbench_closed_loop.csv",
    )
