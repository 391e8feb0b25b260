"""`run-study export-qp`: the closed-loop QP sequences as a qpbenchmark test set
(mpcbench/qp_export.py, docs/results.md).

References: each exported problem is read back with pandas alone (not the package's
reader) and solved by quadprog through qpsolvers, an independent path from the
backend that solved it in the loop; its first move must equal the recorded one. The
test set runs under qpbenchmark itself, and the replay runner is run as a user would.
"""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpcbench.cli import main

qpsolvers = pytest.importorskip("qpsolvers")
pytest.importorskip("qpbenchmark")

pytestmark = pytest.mark.slow  # whole closed loops or studies: `-m "not slow"` skips them

TAPE = """
name = "export_tape"
plant = "tape_transport"

[[controllers]]
type = "alamir"
name = "alamir"
N = 8
q = [10.0, 100.0]
r = [1.0, 1.0]
solvers = ["quadprog", "daqp"]

[[controllers]]
type = "wang"
name = "wang"
N = 8
Nc = 8
q = [10.0, 100.0]
r = [1.0, 1.0]
solvers = ["daqp"]

# Hildreth cut at 38 sweeps, its answers applied as they are (Wang's book code): some
# steps are inaccurate, and the replay must reproduce them with the run's options.
[[controllers]]
type = "wang"
name = "wang-book"
N = 8
Nc = 8
q = [10.0, 100.0]
r = [1.0, 1.0]
solvers = ["hildreth"]
warm_start = false
on_inaccurate = "apply"
solver_options.hildreth = { max_sweeps = 38, tol = 1e-7 }

[[controllers]]
type = "relaxed"
name = "relaxed"
N = 8
alpha = 3.7
reading = "bounded"

# The tension floor of the bundled tension_floor scenario, cut to 4 s: it binds from
# the first speed-up at 2 s.
[[scenarios]]
name = "tension_floor"
duration_s = 4.0
x0 = [0.0, 0.0, 0.0]
u0 = [0.0, 0.0]
reference = [
    { t = 0.0, w = [0.0, 0.0] },
    { t = 0.5, w = [1.0, 0.1] },
    { t = 2.0, w = [2.0, 0.1] },
    { t = 3.5, w = [3.0, 0.1] },
]
bounds = [
    { t = 0.0, ymin = [-1.0, -0.2], ymax = [4.0, 0.4], umin = [-1.0, -0.1], umax = [2.0, 0.53] },
    { t = 1.5, ymin = [-1.0, 0.09] },
]
"""

JET = """
name = "export_jet"
plant = "boeing747_lateral"

[[controllers]]
type = "alamir"
name = "alamir"
N = 10
q = [10.0, 10.0]
r = [1.0, 1.0]
solvers = ["quadprog"]

# The bundled yaw_window scenario cut to 6 s: the yaw rate rides on its window.
[[scenarios]]
name = "yaw_window"
duration_s = 6.0
x0 = [0.0, 0.0, 0.0, 0.0]
u0 = [0.0, 0.0]
reference = [{ t = 0.0, w = [0.0, 0.0] }, { t = 2.0, w = [0.02, 0.5] }]
bounds = [
    { t = 0.0, ymin = [-0.01, -1.0], ymax = [0.03, 1.0], umin = [-2.0, -2.0], umax = [2.0, 2.0] },
]
"""


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Both studies run, and each results folder exported; (results dir, export dir)."""
    root = tmp_path_factory.mktemp("export")
    for name, text in (("export_tape", TAPE), ("export_jet", JET)):
        (root / f"{name}.toml").write_text(text)
        assert main([str(root / f"{name}.toml"), "--results-dir", str(root), "-q"]) == 0
    for name in ("export_tape", "export_jet"):
        assert main(["export-qp", str(root / name), "--to", str(root / f"qp_{name}")]) == 0
    return root, root / "qp_export_tape"


def _index(out: Path) -> dict:
    return json.loads((out / "index.json").read_text())


def _problems(path: Path) -> list[dict[str, object]]:
    """A ProblemList parquet file read back with pandas: matrices reshaped to n columns."""
    problems = []
    for _, row in pd.read_parquet(path).iterrows():
        n = row["q"].size
        data = {}
        for key in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
            value = row[key]
            if isinstance(value, np.ndarray) and key in ("P", "G", "A"):
                value = value.reshape(-1, n)
            data[key] = None if value is None else np.array(value, dtype=float)
        problems.append(data)
    return problems


def test_every_qp_run_is_exported_and_the_others_are_named(exported: tuple[Path, Path]) -> None:
    _, out = exported
    index = _index(out)
    names = [run["name"] for run in index["runs"]]
    assert names == [
        "tape_transport__tension_floor__alamir__quadprog",
        "tape_transport__tension_floor__alamir__daqp",
        "tape_transport__tension_floor__wang__daqp",
        "tape_transport__tension_floor__wang-book__hildreth",
    ]
    assert index["skipped"] == [
        "tape_transport__tension_floor__relaxed__closed-form: type 'relaxed' hands no QP "
        "to an mpcbench backend"
    ]
    for run in index["runs"]:
        assert run["steps"] == 40 and run["replay_input_gap"] <= 1e-9 and run["run_key"]
        frame = pd.read_parquet(out / "problems" / f"{run['name']}.parquet")
        assert list(frame.columns) == ["P", "q", "G", "h", "A", "b", "lb", "ub", "name"]
        assert frame["name"].tolist() == [f"{run['name']}__k{k:04d}" for k in range(40)]
    assert index["tolerances"] == {"primal": 1e-6, "dual": 1e-5, "complementarity": 1e-6}


@pytest.mark.parametrize("study", ["export_tape", "export_jet"])
def test_round_trip_quadprog_gives_the_recorded_first_move(
    exported: tuple[Path, Path], study: str
) -> None:
    """Each step's problem, reloaded and solved by quadprog (qpsolvers), gives the first
    move the loop's backend found, within 1e-8, wherever that answer passed its checks
    (wang-book's truncated Hildreth answers do not, and are no reference); where the
    loop applied its answer (step status ok) that move is the input applied (alamir:
    u(k) = z[:nu])."""
    root, _ = exported
    out = root / f"qp_{study}"
    binding = 0
    for run in _index(out)["runs"]:
        recorded = np.load(out / "problems" / f"{run['name']}.npz")
        nu = recorded["u_applied"].shape[1]
        for k, problem in enumerate(_problems(out / "problems" / f"{run['name']}.parquet")):
            x = qpsolvers.solve_qp(**problem, solver="quadprog")
            assert x is not None, (run["name"], k)
            if recorded["passed"][k]:
                assert np.abs(x[:nu] - recorded["x"][k, :nu]).max() <= 1e-8, (run["name"], k)
            G, h = problem["G"], problem["h"]
            binding += bool(np.any(np.abs(G @ x - h) <= 1e-9 * (1 + np.abs(h))))
            if run["formulation"] == "alamir" and recorded["step_status"][k] == "ok":
                assert np.array_equal(recorded["x"][k, :nu], recorded["u_applied"][k])
    assert binding > 0  # some constraint is active: the sequences exercise active sets


def test_qpbenchmark_runs_on_the_export(exported: tuple[Path, Path]) -> None:
    _, out = exported
    command = [sys.executable, str(out / "mpcbench_closed_loop.py"), "run", "--solver", "daqp"]
    done = subprocess.run(
        [*command, "--author", "mpcbench-tests"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    results = pd.read_csv(out / "results" / "mpcbench_closed_loop.csv")
    ours = results[results["settings"] == "mpcbench"]  # check_solution's tolerances
    assert len(ours) == 4 * 40 and ours["found"].all()
    assert (ours["primal_residual"] <= 1e-6).all()
    assert (out / "results" / "mpcbench_closed_loop.md").is_file()  # qpbenchmark's report


def test_the_replay_reproduces_each_runs_answers(exported: tuple[Path, Path]) -> None:
    _, out = exported
    done = subprocess.run(
        [sys.executable, str(out / "replay.py"), "--solver", "daqp", "--solver", "quadprog"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    again = subprocess.run(
        [sys.executable, str(out / "replay.py"), "--solver", "hildreth", "--run", "wang-book"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = done.stdout.splitlines() + again.stdout.splitlines()
    own = {line.split()[0]: line for line in lines if "(the run's own)" in line}
    assert len(own) == 4  # every run's own backend, warm started and set as in the loop
    for run in _index(out)["runs"]:
        recorded = np.load(out / "problems" / f"{run['name']}.npz")
        failed, gap = own[run["name"]].split()[-5], float(own[run["name"]].split()[-4])
        assert failed == f"{int((~recorded['passed']).sum())}/40" and gap == 0.0
    assert run["inaccurate_steps"] > 0  # wang-book: the failures are reproduced too


def test_a_tampered_run_is_not_exported(
    exported: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The export replays each run and refuses one whose stored inputs it does not
    reproduce: the sequence would not be that run's."""
    root, _ = exported
    folder = tmp_path / "export_jet"
    subprocess.run(["cp", "-r", str(root / "export_jet"), str(folder)], check=True)
    (entry,) = [p for p in (folder / "runs").glob("*.pkl") if p.stem != "report"]
    stored = pickle.loads(entry.read_bytes())
    stored["result"].trajectory.u[5, 0] += 1e-6
    entry.write_bytes(pickle.dumps(stored))
    assert main(["export-qp", str(folder), "--to", str(tmp_path / "qp")]) == 2
    assert not (tmp_path / "qp").exists()
    err = capsys.readouterr().err
    assert "the replay applied other inputs than the stored run (gap 1e-06)" in err


@pytest.mark.parametrize(
    "where", ["the results folder", "its run store", "above it", "a file", "other files"]
)
def test_out_never_replaces_anything_but_an_earlier_export(
    exported: tuple[Path, Path], tmp_path: Path, where: str, capsys: pytest.CaptureFixture[str]
) -> None:
    root, out = exported
    folder = root / "export_tape"
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep me")
    (tmp_path / "file.txt").write_text("keep me")
    target = {
        "the results folder": folder,
        "its run store": folder / "runs",
        "above it": root,
        "a file": tmp_path / "file.txt",
        "other files": other,
    }[where]
    before = sorted(p.name for p in target.iterdir()) if target.is_dir() else None
    assert main(["export-qp", str(folder), "--to", str(target)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "export-qp --to" in err
    if before is not None:
        assert sorted(p.name for p in target.iterdir()) == before
    assert (folder / "runs").is_dir() and (folder / "summary.md").is_file()
    # An earlier export is replaced whole.
    assert main(["export-qp", str(folder), "--to", str(out), "-q"]) == 0


def test_a_folder_without_qp_runs_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["export-qp", str(tmp_path / "nothing"), "--to", str(tmp_path / "qp")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no such results folder" in err
