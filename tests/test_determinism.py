"""Results identical bit for bit: every backend of both paper studies gives the same bytes
in every non-timing column of metrics.csv and of the trajectories, in two fresh processes
and after a resume, except the backends declared non-deterministic (their module's
`DETERMINISTIC = False`, with the spread it measured in `SPREAD`)."""

from __future__ import annotations

import importlib
import io
import subprocess
import sys
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from mpcbench import solvers
from mpcbench.cli import STUDIES_DIR, listing

TIMING_COLUMNS = {"compute_s", "total_s", "compute_pct"}
"""With every column whose name holds `_us`, the columns that measure time (docs/metrics.md)."""

# Each paper study with all its controllers and backends, on two of its scenarios cut
# short (25 steps each; output and input constraints active in each), with a 2-step
# warm-up: two scenarios, so that a run computed after a resume has other runs before it
# in its process than in an uninterrupted one.
REDUCED = {
    "paper_tape": {"tension_floor": 2.5, "tension_ceiling": 2.5},
    "paper_jet": {"bank_overshoot": 5.0, "yaw_window": 5.0},
}
FIRST = ("tension_floor", "bank_overshoot")

# A fresh process per invocation: run the (reduced) studies through the run store, as
# run-study does, and write metrics.csv and the trajectories as its report does, every
# float at 17 digits (figures and tables, which take most of run-study's time, are not
# drawn). Prints how many runs came from the store.
DRIVER = """
import sys
from pathlib import Path
from mpcbench.output.report import metrics_frame, trajectory_frame
from mpcbench.run import execute, parse_only, select, study_items
from mpcbench.store import RunStore
from mpcbench.studyfile import load_study
folder, studies, only = Path(sys.argv[1]), sys.argv[2].split(","), parse_only(sys.argv[3:])
items = [i for path in studies for i in select(study_items(load_study(Path(path))), only)]
store = RunStore(folder / "runs")
try:
    executed = execute(items, store, log=False)
finally:
    store.close()
assert not executed.failed, [r.row for r in executed.failed]
metrics_frame(executed.results).to_csv(folder / "metrics.csv", index=False)
(folder / "trajectories").mkdir(exist_ok=True)
for r in executed.results:
    t = r.trajectory
    name = f"{t.plant.name}__{r.scenario}__{r.controller.name}__{t.solver}.csv"
    trajectory_frame(t).to_csv(folder / "trajectories" / name, index=False, float_format="%.17g")
print(executed.reused)
"""


def _reduced_study(name: str, folder: Path) -> Path:
    """The bundled study's controllers as they are, its scenarios cut to REDUCED[name]
    (schedule entries at or after the new end dropped)."""
    text = (STUDIES_DIR / f"{name}.toml").read_text()
    keep = REDUCED[name]
    parts = [text[: text.index("[[scenarios]]")], "[timing]\nwarmup_steps = 2\n\n"]
    for scenario in tomllib.loads(text)["scenarios"]:
        if scenario["name"] in keep:
            end = keep[scenario["name"]]
            scenario = (
                scenario
                | {"duration_s": end}
                | {
                    key: [entry for entry in scenario[key] if entry["t"] < end]
                    for key in ("reference", "bounds")
                }
            )
            lines = "".join(f"{key} = {_toml(value)}\n" for key, value in scenario.items())
            parts.append(f"[[scenarios]]\n{lines}\n")
    path = folder / f"{name}.toml"
    path.write_text("".join(parts))
    return path


def _toml(value: object) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    return repr(float(value))


def _start(folder: Path, studies: list[Path], *only: str) -> subprocess.Popen[str]:
    """One fresh process over `studies` (the runs `only` selects) into `folder`."""
    folder.mkdir(exist_ok=True)
    command = [sys.executable, "-c", DRIVER, str(folder), ",".join(map(str, studies)), *only]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stored(process: subprocess.Popen[str]) -> int:
    """How many runs the finished process took from the store."""
    out, err = process.communicate(timeout=600)
    assert process.returncode == 0, err
    return int(out.split()[-1])


def _kept(metrics: pd.DataFrame) -> pd.Series:
    """Rows of backends declared deterministic (cvxpy-mpc's solvers are its own)."""
    declared = set(solvers.nondeterministic())
    return (metrics["controller_type"] == "cvxpy-mpc") | ~metrics["solver"].isin(declared)


def _text(path: Path) -> pd.DataFrame:
    """A CSV file's cells as the bytes written, timing columns left out."""
    frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    return frame[[c for c in frame.columns if "_us" not in c and c not in TIMING_COLUMNS]]


def _differences(frame: pd.DataFrame, expected: pd.DataFrame, label: str) -> list[str]:
    if list(frame.columns) != list(expected.columns) or len(frame) != len(expected):
        return [f"{label}: other columns or rows"]
    cells = (frame != expected).to_numpy().nonzero()
    return [f"{label} row {i} {frame.columns[j]}" for i, j in zip(*cells, strict=True)]


def _assert_same_bytes(folder: Path, reference: Path) -> None:
    metrics, expected = _text(folder / "metrics.csv"), _text(reference / "metrics.csv")
    kept = _kept(metrics)
    assert kept.sum() < len(metrics) or not solvers.nondeterministic()
    names = metrics[["plant", "scenario", "controller", "solver"]].agg("__".join, axis=1)
    differ = []
    for row in metrics.index[kept]:
        differ += _differences(metrics.loc[[row]], expected.loc[[row]], names[row])
        path = Path("trajectories") / f"{names[row]}.csv"
        differ += _differences(_text(folder / path), _text(reference / path), str(path))
    assert not differ, f"{len(differ)} cells differ: {differ[:20]}"


@pytest.mark.slow
def test_paper_studies_give_the_same_bytes_in_fresh_processes_and_after_a_resume(
    tmp_path: Path,
) -> None:
    """Both paper studies (reduced: REDUCED) run into two fresh folders: into the first
    in one process; into the second in two, one after the other, the first scenario of
    each plant stored by the first process, the rest computed by the second, which takes
    the stored runs from the store (a resume). So every run is computed in two fresh
    processes, after other runs. Every non-timing cell of metrics.csv and of every
    trajectory is the same bytes in both folders, except the runs of backends declared
    non-deterministic. About 25 s on 2 cores."""
    studies = [_reduced_study(name, tmp_path) for name in REDUCED]
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    processes = [
        _start(whole, studies),
        _start(resumed, studies, *(f"scenario={s}" for s in FIRST)),
    ]
    assert [_stored(p) for p in processes] == [0, 0]
    first = pd.read_csv(whole / "metrics.csv")["scenario"].isin(FIRST).sum()
    assert _stored(_start(resumed, studies)) == first > 0
    _assert_same_bytes(resumed, whole)


def test_every_backend_module_declares_whether_it_is_deterministic() -> None:
    """DETERMINISTIC in each backend module, the measured SPREAD where it is False, and
    both in the backend's settings (the manifest)."""
    for name in solvers.installed():
        module = importlib.import_module(f"mpcbench.solvers.{solvers.REGISTRY[name].module}")
        assert isinstance(module.DETERMINISTIC, bool), name
        settings = solvers.make_backend(name).settings()
        assert settings["deterministic"] is module.DETERMINISTIC, name
        if not module.DETERMINISTIC:
            assert settings["spread"] == module.SPREAD and "relative" in module.SPREAD
    assert set(solvers.nondeterministic()) <= {"proxsuite"}


@pytest.mark.skipif(not solvers.is_installed("proxsuite"), reason="needs proxsuite")
def test_the_list_shows_a_nondeterministic_backend_with_its_spread() -> None:
    lines = io.StringIO(listing()).readlines()
    at = next(i for i, line in enumerate(lines) if line.split()[:1] == ["proxsuite"])
    assert "not deterministic run to run" in lines[at + 1]
    assert solvers.nondeterministic()["proxsuite"] in lines[at + 1]
