"""The one runner: a run store that survives SIGKILL, Ctrl-C that keeps finished runs,
bad input refused before any run, failing backends recorded, exit codes."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mpcbench import solvers
from mpcbench.cli import main
from mpcbench.errors import InputError
from mpcbench.model import MAX_HORIZON
from mpcbench.qp import Solution
from mpcbench.run import environment_key, execute, study_items
from mpcbench.store import RunStore
from mpcbench.studyfile import load_study, study_from_dict

pytestmark = pytest.mark.slow  # whole closed loops or studies: `-m "not slow"` skips them

BOUNDS = "{t = 0.0, ymin = [-1.0, -0.2], ymax = [4.0, 0.4], umin = [-1.0, -0.1], umax = [2.0, 0.6]}"
SMALL = f"""
name = "small"
plant = "tape_transport"
[[controllers]]
type = "relaxed"
N = 10
alpha = 3.7
reading = "bounded"
[[controllers]]
type = "unconstrained"
N = 10
q = [10.0, 100.0]
r = [1.0, 1.0]
[[controllers]]
type = "alamir"
N = 10
q = [10.0, 100.0]
r = [1.0, 1.0]
solvers = ["quadprog", "osqp", "daqp", "proxsuite"]
[timing]
warmup_steps = 0
[[scenarios]]
name = "step"
duration_s = 1.5
reference = [{{t = 0.0, w = [0.0, 0.0]}}, {{t = 0.2, w = [1.0, 0.3]}}]
bounds = [{BOUNDS}]
[[scenarios]]
name = "ceiling"
duration_s = 1.5
reference = [{{t = 0.0, w = [0.0, 0.0]}}, {{t = 0.2, w = [2.0, 0.35]}}]
bounds = [{BOUNDS}, {{t = 0.6, ymax = [4.0, 0.3]}}]
"""
TIMING_COLUMNS = {"compute_s", "total_s", "compute_pct"}


def _non_timing(frame: pd.DataFrame) -> pd.DataFrame:
    """The columns that do not depend on how fast the machine was."""
    return frame[[c for c in frame.columns if "_us" not in c and c not in TIMING_COLUMNS]]


def _child_env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


def _restore_sigint() -> None:
    """A child started from a non-interactive shell may inherit SIGINT ignored."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _run_study(study: Path, results: Path, *extra: str) -> subprocess.Popen[str]:
    command = [sys.executable, "-m", "mpcbench", str(study), "--results-dir", str(results)]
    return subprocess.Popen(
        [*command, *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_child_env(),
        preexec_fn=_restore_sigint,
        process_group=0,  # its own group, so `_ctrl_c` reaches its workers as a terminal would
    )


def _threads_with_sigint_unblocked(pid: int) -> list[str]:
    """Threads of `pid` whose signal mask lets SIGINT (signal 2: bit 1 of SigBlk) in,
    from /proc (Linux); empty where /proc does not exist. The watcher thread waiting in
    sigwait is not one: the kernel lifts its block while it waits, and no handler runs."""
    unblocked = []
    for status in Path(f"/proc/{pid}/task").glob("*/status"):
        fields = dict(line.split(":\t", 1) for line in status.read_text().splitlines())
        waiting = "sigtimedwait" in (status.parent / "wchan").read_text()
        if not int(fields["SigBlk"], 16) & (1 << (signal.SIGINT - 1)) and not waiting:
            unblocked.append(f"{fields['Name'].strip()} ({status.parent.name})")
    return unblocked


CTRL_C_S = 2.0
"""How soon after Ctrl-C the command must have ended: it ends within GRACE_S (0.5 s) of
the signal wherever it is; the rest is slack for a loaded machine."""


def _ctrl_c(process: subprocess.Popen[str]) -> tuple[float, list[str]]:
    """SIGINT to the process group, as a terminal's Ctrl-C sends it: the seconds until the
    command ended and its stderr lines; what the group has left is killed."""
    start = time.monotonic()
    os.killpg(process.pid, signal.SIGINT)
    try:
        _, stderr = process.communicate(timeout=60)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
    return time.monotonic() - start, stderr.splitlines()


def _assert_ctrl_c_took(seconds: float, lines: list[str], process: subprocess.Popen) -> None:
    assert process.returncode == 130, lines
    assert seconds < CTRL_C_S, f"ended {seconds:.2f} s after Ctrl-C"
    messages = [line for line in lines if "warning" not in line]
    assert len(messages) == 1 and "run the same command again" in messages[0], lines
    assert "interrupted" in messages[0], lines


def _stored(results: Path, name: str) -> int:
    return len(list((results / name / "runs").glob("*.pkl")))


def _wait_for_runs(results: Path, name: str, count: int, process: subprocess.Popen) -> None:
    deadline = time.monotonic() + 240
    while _stored(results, name) < count:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "the study did not get that far"
        time.sleep(0.02)


def test_sigkill_at_a_random_run_then_resume_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    """kill -9 after a random number of finished runs; the same command again skips the
    stored runs, redoes the rest, and metrics.csv equals an uninterrupted run's in every
    non-timing column."""
    study = tmp_path / "small.toml"
    study.write_text(SMALL)
    total = 2 * 6
    kill_after = int(np.random.default_rng(7).integers(1, total - 1))
    interrupted = tmp_path / "interrupted"
    process = _run_study(study, interrupted)
    _wait_for_runs(interrupted, "small", kill_after, process)
    process.kill()
    process.wait()
    assert not (interrupted / "small" / "metrics.csv").exists()  # no half table
    kept = _stored(interrupted, "small")
    assert kill_after <= kept < total
    resumed = subprocess.run(
        [sys.executable, "-m", "mpcbench", str(study), "--results-dir", str(interrupted)]
        + ["-v"],  # -v logs one line per computed run
        capture_output=True,
        text=True,
        env=_child_env(),
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"{kept} of {total} runs taken from the store" in resumed.stderr
    assert resumed.stderr.count("run-study: [") == total - kept
    assert main([str(study), "--results-dir", str(tmp_path / "whole"), "--quiet"]) == 0
    after = pd.read_csv(interrupted / "small" / "metrics.csv")
    whole = pd.read_csv(tmp_path / "whole" / "small" / "metrics.csv")
    # To the last bit, but for backends declared non-deterministic (tests/test_determinism.py)
    kept = ~whole["solver"].isin(list(solvers.nondeterministic()))
    pd.testing.assert_frame_equal(
        _non_timing(after)[kept], _non_timing(whole)[kept], check_exact=True
    )


# Loading casadi's qpOASES plugin starts a thread. That happens while the study is
# planned (its backends checked), before any run, and that thread must block SIGINT too.
SOLVERS = '["osqp", "qpoases"]'
LONG_SOLVE = f"""
name = "long_solve"
plant = "tape_transport"
[[controllers]]
type = "unconstrained"
N = 10
q = [10.0, 100.0]
r = [1.0, 1.0]
[[controllers]]
type = "alamir"
N = 10
q = [10.0, 100.0]
r = [1.0, 1.0]
solvers = {SOLVERS}
[controllers.solver_options.osqp]   # no termination check: every solve is max_iter long
eps_abs = 1e-300
eps_rel = 0.0
check_termination = 0
max_iter = 1500000
[timing]
warmup_steps = 0
[[scenarios]]
name = "short"
duration_s = 0.5
reference = [{{t = 0.0, w = [1.0, 0.1]}}]
bounds = [{BOUNDS}]
"""


@pytest.mark.skipif(not solvers.is_installed("osqp"), reason="needs OSQP, which catches SIGINT")
def test_sigint_during_a_long_osqp_solve_keeps_finished_runs_and_exits_130(
    tmp_path: Path,
) -> None:
    """Ctrl-C while OSQP (which installs its own SIGINT handler and returns early) solves
    steps of over a second: the solve is not cut, so its interrupted answer never becomes
    a result; the command ends within the grace period anyway, the finished run stays
    stored, a one-line message says how to resume, exit code 130; the store is free for
    the same command again."""
    study = tmp_path / "long.toml"
    study.write_text(LONG_SOLVE)
    process = _run_study(study, tmp_path)
    _wait_for_runs(tmp_path, "long_solve", 1, process)  # unconstrained done, OSQP solving
    time.sleep(0.5)
    # A signal sent to the process goes to any thread that does not block it, where
    # OSQP's own handler would take it: during a run, every thread must block SIGINT.
    unblocked = _threads_with_sigint_unblocked(process.pid)
    seconds, lines = _ctrl_c(process)
    assert unblocked == [], f"threads with SIGINT unblocked during a run: {unblocked}"
    _assert_ctrl_c_took(seconds, lines, process)
    runs = tmp_path / "long_solve" / "runs"
    assert _stored(tmp_path, "long_solve") == 1 and not list(runs.glob("*.tmp"))
    assert not (tmp_path / "long_solve" / "metrics.csv").exists()
    again = subprocess.run(
        [sys.executable, "-m", "mpcbench", str(study), "--results-dir", str(tmp_path)]
        + ["--dry-run"],
        capture_output=True,
        text=True,
    )
    assert again.returncode == 0 and again.stdout.count(" stored ") == 1, again.stdout


def _wait_for_file(path: Path, process: subprocess.Popen) -> None:
    deadline = time.monotonic() + 120
    while not path.exists():
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.02)


@pytest.mark.parametrize("wait", ["pass", "time.sleep(1.0)"], ids=["busy", "sleeping"])
def test_ctrl_c_stops_a_plant_file_that_never_returns(tmp_path: Path, wait: str) -> None:
    """A `.py` plant whose plant() never returns, busy or asleep, while the study loads:
    Ctrl-C ends the command at once with exit code 130 and one line; nothing is written."""
    (tmp_path / "looping.py").write_text(
        "import time\nfrom pathlib import Path\n\n\ndef plant():\n"
        '    Path(__file__).with_name("plant.started").touch()\n'
        f"    while True:\n        {wait}\n"
    )
    study = _study(tmp_path, SMALL.replace('plant = "tape_transport"', 'plant = "looping.py"'))
    process = _run_study(study, tmp_path / "results")
    _wait_for_file(tmp_path / "plant.started", process)
    seconds, lines = _ctrl_c(process)
    _assert_ctrl_c_took(seconds, lines, process)
    assert not (tmp_path / "results").exists()


JET_BOUNDS = (
    "{t = 0.0, ymin = [-0.5, -1.0], ymax = [0.5, 1.0], umin = [-2.0, -2.0], umax = [2.0, 2.0]}"
)
LONG_BUILD = f"""
name = "long_build"
plant = "boeing747_lateral"
[[controllers]]
type = "unconstrained"
N = 10
q = [10.0, 10.0]
r = [1.0, 1.0]
[[controllers]]   # N = 100: CasADi takes seconds over the Hessian of the condensed QP
type = "alamir"
N = 100
q = [10.0, 10.0]
r = [1.0, 1.0]
solvers = ["quadprog"]
[timing]
warmup_steps = 0
[[scenarios]]
name = "short"
duration_s = 1.0
reference = [{{t = 0.0, w = [0.0, 0.0]}}]
bounds = [{JET_BOUNDS}]
"""


def test_ctrl_c_during_a_long_build_keeps_the_finished_run(tmp_path: Path) -> None:
    """Ctrl-C while a controller is built (a CasADi call that does not return for
    seconds): exit code 130 within the grace period, one line, the finished run stored,
    and the same command takes it from the store."""
    study = _study(tmp_path, LONG_BUILD)
    process = _run_study(study, tmp_path)
    _wait_for_runs(tmp_path, "long_build", 1, process)  # unconstrained done, alamir building
    time.sleep(0.5)
    seconds, lines = _ctrl_c(process)
    _assert_ctrl_c_took(seconds, lines, process)
    assert _stored(tmp_path, "long_build") == 1
    again = subprocess.run(
        [sys.executable, "-m", "mpcbench", str(study), "--results-dir", str(tmp_path)]
        + ["--only", "controller=unconstrained", "-v"],
        capture_output=True,
        text=True,
    )
    assert again.returncode == 0, again.stderr
    assert "1 of 1 runs taken from the store" in again.stderr


# -- bad input: one clear error before any run starts -------------------------------------


def _study(tmp_path: Path, text: str = SMALL, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_an_unwritable_results_directory_fails_before_running(tmp_path, capsys) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main([str(_study(tmp_path)), "--results-dir", str(blocker / "results")]) == 2
    err = capsys.readouterr().err
    assert "results directory" in err and "not writable" in err and " ... " not in err


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("def plant(:\n    pass\n", r"bad_plant.py:1: syntax error"),
        (
            "import math\n\n\ndef plant():\n    return math.sqrt(-1)\n",
            r"bad_plant.py:5: ValueError",
        ),
        ("import sys\n\nsys.exit(0)\n", r"bad_plant.py:3: SystemExit\(0\) would end run-study"),
        ("import sys\n\n\ndef plant():\n    sys.exit(3)\n", r"bad_plant.py:5: SystemExit\(3\)"),
        ("def plant():\n    raise SystemExit\n", r"bad_plant.py:2: SystemExit\(\)"),
        (
            "class Stop(BaseException):\n    pass\n\n\ndef plant():\n    raise Stop('now')\n",
            r"bad_plant.py:6: Stop\('now'\) would end run-study",
        ),
    ],
    ids=["syntax-error", "raises", "exits-0", "exits-3-in-plant", "system-exit", "base-exception"],
)
def test_a_broken_plant_file_names_the_file_and_line(tmp_path, source, expected) -> None:
    (tmp_path / "bad_plant.py").write_text(source)
    text = SMALL.replace('plant = "tape_transport"', 'plant = "bad_plant.py"')
    with pytest.raises(InputError, match=expected):
        load_study(_study(tmp_path, text))


@pytest.mark.parametrize(
    ("source", "code", "expected"),
    [
        ("import sys\n\nsys.exit(0)\n", 2, "bad_plant.py:3: SystemExit(0) would end run-study"),
        ("def plant():\n    raise KeyboardInterrupt\n", 130, "interrupted"),
    ],
    ids=["exits", "ctrl-c"],
)
def test_a_plant_file_that_exits_is_bad_input_before_any_run(
    tmp_path: Path, capsys, source: str, code: int, expected: str
) -> None:
    """sys.exit(0) in a plant file would end run-study as a silent success: it is one line
    of bad input instead, exit code 2, nothing written. A Ctrl-C there stays a Ctrl-C."""
    (tmp_path / "bad_plant.py").write_text(source)
    study = _study(tmp_path, SMALL.replace('plant = "tape_transport"', 'plant = "bad_plant.py"'))
    assert main([str(study), "--results-dir", str(tmp_path / "results")]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0], err
    assert not (tmp_path / "results").exists()


def test_a_change_after_the_end_of_the_run_is_refused(tmp_path: Path) -> None:
    text = SMALL.replace("{t = 0.2, w = [1.0, 0.3]}", "{t = 2.0, w = [1.0, 0.3]}")
    with pytest.raises(InputError, match=r"scenario step: reference\[1\]\.t: .*never act"):
        load_study(_study(tmp_path, text))
    text = SMALL.replace("{t = 0.6, ymax = [4.0, 0.3]}", "{t = 9.0, ymax = [4.0, 0.3]}")
    with pytest.raises(InputError, match=r"scenario ceiling: bounds\[1\]\.t: .*never act"):
        load_study(_study(tmp_path, text))


def test_a_horizon_above_the_maximum_is_refused_at_load(tmp_path: Path) -> None:
    text = SMALL.replace("N = 10\nq", "N = 5000\nq", 1)
    with pytest.raises(InputError, match=rf"controller unconstrained\.N: .*maximum {MAX_HORIZON}"):
        load_study(_study(tmp_path, text))


def test_a_directory_given_as_the_study_file(tmp_path: Path, capsys) -> None:
    assert main([str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_infinite_bounds_say_how_to_write_no_bound(tmp_path: Path) -> None:
    text = SMALL.replace("ymax = [4.0, 0.4]", "ymax = [inf, 0.4]")
    with pytest.raises(InputError, match=r"bounds\[0\]\.ymax: contains NaN or inf; .*1e6"):
        load_study(_study(tmp_path, text))


ALAMIR_WEIGHTS = "q = [10.0, 100.0]\nr = [1.0, 1.0]\nsolvers"


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        (ALAMIR_WEIGHTS, "q = [1.0]\nr = [1.0, 1.0]\nsolvers", r"controller alamir/quadprog\.q: "),
        ("alpha = 3.7", "alpha = -1.0", r"controller relaxed\.alpha: expected a positive"),
        ('reading = "bounded"', 'reading = "nope"', r"controller relaxed: reading"),
        ("[timing]", 'fallback = "pray"\n[timing]', r"controller alamir/quadprog\.fallback"),
    ],
    ids=["q-length", "alpha", "reading", "fallback"],
)
def test_messages_name_the_controller(tmp_path: Path, old: str, new: str, expected: str) -> None:
    assert old in SMALL
    with pytest.raises(InputError, match=expected):
        load_study(_study(tmp_path, SMALL.replace(old, new, 1)))


def test_loading_builds_nothing(tmp_path: Path, monkeypatch) -> None:
    """A compiled path compiles at its run, not when the study is loaded: loading leaves
    the compiled-code cache empty, building the controller fills it."""
    monkeypatch.setenv("MPCBENCH_CACHE", str(tmp_path / "cache"))
    text = SMALL.replace('reading = "bounded"', 'reading = "bounded"\npath = "compiled"')
    study = load_study(_study(tmp_path, text))
    assert not (tmp_path / "cache").exists()
    relaxed = next(s for s in study.controllers if s.type == "relaxed")
    controller = relaxed.build(study.plant)
    if controller.solver == "closed-form-compiled":  # a C compiler is present
        assert list((tmp_path / "cache").rglob("*.so"))


# -- failing backends: recorded, the study completes --------------------------------------


class FailingOn:
    """A real backend whose answers are replaced on chosen steps: `found=False` (the
    controller's fallback applies) or an exception (the run is recorded as an error)."""

    def __init__(self, backend: solvers.Backend, fail: set[int], raise_on: set[int]) -> None:
        self._backend, self._fail, self._raise, self._k = backend, fail, raise_on, -1
        self.name, self.warm_start = backend.name, backend.warm_start

    def setup(self, shape, first) -> None:  # type: ignore[no-untyped-def]
        self._backend.setup(shape, first)

    def solve(self, step) -> Solution:  # type: ignore[no-untyped-def]
        self._k += 1
        solution = self._backend.solve(step)
        if self._k in self._raise:
            raise RuntimeError(f"injected crash at solve {self._k}")
        if self._k in self._fail:
            return Solution(False, np.full_like(solution.x, np.nan), status="injected failure")
        return solution

    def settings(self) -> dict[str, object]:
        return self._backend.settings()


def test_injected_solver_failures_are_recorded_and_the_study_completes(
    tmp_path: Path, monkeypatch
) -> None:
    real = solvers.make_backend

    def make_backend(name, warm_start=True, options=None):  # type: ignore[no-untyped-def]
        backend = real(name, warm_start, options)
        if name == "osqp":
            return FailingOn(backend, fail={3, 4}, raise_on=set())
        if name == "daqp":
            return FailingOn(backend, fail=set(), raise_on={6})
        return backend

    monkeypatch.setattr(solvers, "make_backend", make_backend)
    study = study_from_dict(tomllib.loads(SMALL))
    executed = execute(study_items(study), RunStore(tmp_path / "runs"), log=False)
    assert len(executed.results) == 12 and not executed.interrupted
    by_solver = {}
    for result in executed.results:
        by_solver.setdefault(result.row["solver"], []).append(result)
    for result in by_solver["osqp"]:
        statuses = result.trajectory.status
        assert [k for k, s in enumerate(statuses) if s != "ok"] == [3, 4]  # the fallback steps
        assert result.row["status"] == "solver-failed" and result.row["failed_steps"] == 2
    for result in by_solver["daqp"]:
        assert result.row["status"] == "error" and "injected crash at solve 6" in result.error
    assert [r.row["status"] for r in executed.failed] == ["error", "error"]
    assert all(r.row["status"] != "error" for r in by_solver["quadprog"])


STUDIES = Path(__file__).resolve().parent.parent / "studies"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('"relaxed.alpah" = [2.0]', r"grids\[1\]\.relaxed\.alpah: no swept controller has"),
        ('"*.N" = [500]', r"controller relaxed\.N: .*maximum"),
        ("noise_std = [-0.1]", r"grids\[1\]\.noise_std: expected non-negative numbers"),
        ("mismatch_draw = [1.5]", r"grids\[1\]\.mismatch_draw: expected non-negative int"),
        ('"scenario.same_instant" = ["yes"]', r"same_instant: expected true or false"),
    ],
    ids=["misspelt-setting", "horizon-too-long", "negative-noise", "draw", "same-instant"],
)
def test_robustness_sweeps_are_checked_before_running(tmp_path, capsys, text, expected) -> None:
    path = tmp_path / "robust.toml"
    path.write_text(
        f'name = "r"\nkind = "sweep"\nstudy = "{STUDIES / "paper_tape.toml"}"\n'
        f'controllers = ["relaxed", "alamir/quadprog"]\n[[grids]]\n{text}\n'
    )
    assert main([str(path), "--results-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert re.search(expected, err), err
    assert " ... " not in err


CONTROLLER = '[[controllers]]\ntype = "unconstrained"\nN = 5\nq = [1, 1]\nr = [1, 1]\n'


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('name = "s"\nkind = "suite"\n', r"suite\.suite: expected a non-empty list"),
        (
            'name = "s"\nplant = "tape_transport"\nscenarios_from = "bad.toml"\n' + CONTROLLER,
            "not valid TOML",
        ),
    ],
    ids=["suite-without-list", "scenarios-from-invalid"],
)
def test_malformed_files_are_input_errors(tmp_path: Path, capsys, text, expected) -> None:
    (tmp_path / "bad.toml").write_text("this is = = not toml")
    path = tmp_path / "file.toml"
    path.write_text(text)
    assert main([str(path), "--results-dir", str(tmp_path)]) == 2
    assert re.search(expected, capsys.readouterr().err)


ONE_INPUT = """
name = "one_input"
plant = {A = [[0.5, 0.0], [0.0, 0.5]], B = [[1.0], [0.5]], C = [[1.0, 0.0], [0.0, 1.0]], Ts = 0.1}
[[controllers]]
type = "relaxed"
N = 5
alpha = 3.0
reading = {base = "bounded", c_rule = "paired"}
[[scenarios]]
name = "hold"
duration_s = 1.0
reference = [{t = 0.0, w = [0.0, 0.0]}]
bounds = [{t = 0.0, ymin = [-1.0, -1.0], ymax = [1.0, 1.0], umin = [-1.0], umax = [1.0]}]
"""


def test_settings_the_plant_cannot_take_are_refused_at_load(tmp_path: Path) -> None:
    """A paired reading on a plant with more outputs than inputs, and a flag given as a
    string, fail at load, naming the controller."""
    with pytest.raises(InputError, match=r"controller relaxed: reading\.c_rule: 'paired'"):
        load_study(_study(tmp_path, ONE_INPUT))
    weights = "q = [10.0, 100.0]\nr = [1.0, 1.0]\n[[controllers]]"
    flag = SMALL.replace(weights, weights.replace("[[", 'preview = "no"\n[['), 1)
    with pytest.raises(InputError, match=r"controller unconstrained\.preview: expected true"):
        load_study(_study(tmp_path, flag))


def test_a_run_that_raised_is_tried_again_next_time(tmp_path: Path, monkeypatch) -> None:
    """A run that raised is recorded, not stored: the next invocation computes it again
    while the finished runs come from the store."""
    real = solvers.make_backend
    crash = {"on": True}

    def make_backend(name, warm_start=True, options=None):  # type: ignore[no-untyped-def]
        backend = real(name, warm_start, options)
        return FailingOn(backend, set(), {2}) if name == "osqp" and crash["on"] else backend

    monkeypatch.setattr(solvers, "make_backend", make_backend)
    study = study_from_dict(tomllib.loads(SMALL))
    store = RunStore(tmp_path / "runs")
    first = execute(study_items(study), store, log=False)
    assert len(first.failed) == 2 and first.reused == 0
    crash["on"] = False
    second = execute(study_items(study), store, log=False)
    assert second.reused == 10 and second.failed == []


def test_one_results_folder_for_one_process(tmp_path: Path) -> None:
    """Two stores on one folder: the second is refused (a lock), as are two files of
    one command line that would write the same folder."""
    first = RunStore(tmp_path / "small" / "runs")
    first.prepare()
    with pytest.raises(InputError, match="in use by another run-study"):
        RunStore(tmp_path / "small" / "runs").prepare()
    first.close()
    RunStore(tmp_path / "small" / "runs").prepare()  # free again
    study = _study(tmp_path, SMALL, "a.toml")
    other = _study(tmp_path, SMALL, "b.toml")
    assert main([str(study), str(other), "--results-dir", str(tmp_path / "r")]) == 2


def test_the_run_key_changes_with_what_decides_the_run_only(tmp_path: Path) -> None:
    """Another backend's options, the list of backends and a default written out leave
    a run's key alone; its own options and its settings change it."""

    def keys(text: str) -> dict[str, str]:
        study = study_from_dict(tomllib.loads(text))
        env = environment_key()
        return {item.label: item.key(env) for item in study_items(study)}

    base = keys(SMALL)
    same = SMALL.replace(
        'solvers = ["quadprog", "osqp", "daqp", "proxsuite"]',
        'solvers = ["quadprog", "osqp", "daqp"]\nwarm_start = true\n'
        "[controllers.solver_options.osqp]\nmax_iter = 3999",
    )
    changed = keys(same)
    assert changed["small: step / alamir/quadprog"] == base["small: step / alamir/quadprog"]
    assert changed["small: step / alamir/osqp"] != base["small: step / alamir/osqp"]
    alpha = keys(SMALL.replace("alpha = 3.7", "alpha = 3.8"))
    assert alpha["small: step / relaxed"] != base["small: step / relaxed"]
    assert alpha["small: step / unconstrained"] == base["small: step / unconstrained"]


SCALAR = """
name = "scalar"
plant = {{A = [[0.5]], B = [[1.0]], C = [[1.0]], Ts = 0.1{extra}}}
[[controllers]]
type = "unconstrained"
N = 5
q = [1.0]
r = [1.0]
[[scenarios]]
name = "hold"
duration_s = 1.0
reference = [{{t = 0.0, w = [0.0]}}]
bounds = [{{t = 0.0, ymin = [-1.0], ymax = [1.0], umin = [-1.0], umax = [1.0]}}]
"""


@pytest.mark.parametrize(
    ("extra", "expected"),
    [
        (", state_name = ['x']", r"study\.plant: unknown fields \['state_name'\]"),
        (", D = [[5.0]]", r"study\.plant\.D: a direct feedthrough"),
        (", D = [[0.0]]", None),
    ],
    ids=["typo", "feedthrough", "zero-feedthrough"],
)
def test_an_inline_plant_with_unknown_fields_or_a_feedthrough_is_refused(
    tmp_path: Path, extra: str, expected: str | None
) -> None:
    path = _study(tmp_path, SCALAR.format(extra=extra))
    if expected is None:
        assert load_study(path).plant.n == 1
        return
    with pytest.raises(InputError, match=expected):
        load_study(path)


def test_a_py_plant_name_follows_the_name_rule(tmp_path: Path) -> None:
    (tmp_path / "slash.py").write_text(
        "from mpcbench.plants import get_plant\nfrom dataclasses import replace\n\n\n"
        "def plant():\n    return replace(get_plant('tape_transport'), name='x/y')\n"
    )
    text = SMALL.replace('plant = "tape_transport"', 'plant = "slash.py"')
    with pytest.raises(InputError, match=r"study\.plant \(slash\.py\): Plant\.name"):
        load_study(_study(tmp_path, text))
