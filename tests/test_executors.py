"""Executors: serial, local processes and Dask give the same answers, timing runs stay
alone, and a study resumes across executors.

A small real sweep (kind = "sweep": the tape under seeded noise and model-mismatch draws,
14 runs) is run through the command line under each executor.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import threadpoolctl

from mpcbench.cli import main
from mpcbench.executors import LocalPool

pytestmark = pytest.mark.slow  # whole closed loops or studies: `-m "not slow"` skips them

STUDY = """
name = "tiny"
plant = "tape_transport"

[[controllers]]
type = "relaxed"
name = "relaxed"
N = 8
alpha = 3.7
reading = "bounded"

[[controllers]]
type = "alamir"
name = "alamir"
N = 8
q = [10.0, 100.0]
r = [1.0, 1.0]
solvers = ["quadprog"]

[[scenarios]]
name = "step"
duration_s = 1.5
x0 = [0.0, 0.0, 0.0]
u0 = [0.0, 0.0]
reference = [{ t = 0.0, w = [0.0, 0.0] }, { t = 0.2, w = [1.0, 0.05] }]
bounds = [
    { t = 0.0, ymin = [-1.0, -0.2], ymax = [4.0, 0.4], umin = [-1.0, -0.1], umax = [2.0, 0.6] },
]
"""

SWEEP = """
name = "sweep"
kind = "sweep"
study = "tiny.toml"

[[grids]]
noise_std = [0.01]
noise_seed = [0, 1, 2]

[[grids]]
mismatch_draw = [0, 1, 2]
"""
RUNS = 2 * (1 + 3 + 3)  # two controllers on the nominal case, 3 noise seeds, 3 draws


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path]:
    (tmp_path / "tiny.toml").write_text(STUDY)
    (tmp_path / "sweep.toml").write_text(SWEEP)
    return tmp_path / "tiny.toml", tmp_path / "sweep.toml"


def _run(sweep: Path, out: Path, *extra: str) -> pd.DataFrame:
    assert main([str(sweep), "--results-dir", str(out), "-q", *extra]) == 0
    return pd.read_csv(out / "sweep" / "runs.csv")


def _manifest(out: Path, name: str) -> dict:
    return json.loads((out / name / "manifest.json").read_text())


def test_three_executors_give_the_same_answers(files: tuple[Path, Path], tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    _, sweep = files
    serial = _run(sweep, tmp_path / "serial")
    local = _run(sweep, tmp_path / "local", "--executor", "local", "--workers", "2")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        dask = _run(
            sweep, tmp_path / "dask", "--executor", "dask", "--scheduler", cluster.scheduler_address
        )
    assert len(serial) == RUNS
    # runs.csv holds no timing column: every column must agree, to the last digit.
    pd.testing.assert_frame_equal(local, serial)
    pd.testing.assert_frame_equal(dask, serial)
    assert _manifest(tmp_path / "serial", "sweep")["execution"] == {"serial, 1 at once": RUNS}
    assert _manifest(tmp_path / "local", "sweep")["execution"] == {"local, 2 at once": RUNS}
    assert _manifest(tmp_path / "dask", "sweep")["execution"] == {"dask, 2 at once": RUNS}


def test_timing_runs_stay_alone_under_a_pool(files: tuple[Path, Path], tmp_path: Path) -> None:
    study, sweep = files
    args = [str(study), str(sweep), "--results-dir", str(tmp_path), "-q"]
    assert main([*args, "--executor", "local", "--workers", "2"]) == 0
    # The study's runs are timing runs: run here, one at a time, nothing beside them.
    runs = _manifest(tmp_path, "tiny")["runs"]
    assert {(r["executor"], r["concurrent_runs"]) for r in runs} == {("serial", 1)}
    # The sweep's are not: they went to the two workers.
    assert _manifest(tmp_path, "sweep")["execution"] == {"local, 2 at once": RUNS}


def _child_env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1"}


def _stored(folder: Path) -> int:
    return len([p for p in (folder / "sweep" / "runs").glob("*.pkl") if p.name != "report.pkl"])


def test_resume_across_executors(files: tuple[Path, Path], tmp_path: Path) -> None:
    # Start with `local`, kill it (and its workers) after some runs are stored, finish
    # with `serial`: the stored runs are reused and the table equals an uninterrupted one.
    _, sweep = files
    out = tmp_path / "resumed"
    command = [sys.executable, "-m", "mpcbench", str(sweep), "--results-dir", str(out), "-q"]
    process = subprocess.Popen(
        [*command, "--executor", "local", "--workers", "2"],
        env=_child_env(),
        start_new_session=True,  # its own process group: the workers die with it
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 120
    while not (out / "sweep" / "runs").is_dir() or _stored(out) < 3:
        assert process.poll() is None, process.communicate()[1]
        assert time.monotonic() < deadline, "the sweep did not get that far"
        time.sleep(0.02)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    kept = _stored(out)
    assert 3 <= kept < RUNS and not (out / "sweep" / "runs.csv").exists()
    resumed = subprocess.run(
        [*command[:-1], "-v"], env=_child_env(), capture_output=True, text=True
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"{kept} of {RUNS} runs taken from the store" in resumed.stderr
    whole = _run(sweep, tmp_path / "whole")
    pd.testing.assert_frame_equal(pd.read_csv(out / "sweep" / "runs.csv"), whole)


CTRL_C_S = 2.0
"""How soon after Ctrl-C the command must have ended (tests/test_runner.py)."""


def test_ctrl_c_under_a_pool_keeps_what_came_back(files: tuple[Path, Path], tmp_path: Path) -> None:
    """Ctrl-C from a terminal reaches the workers too: they leave it to the parent, which
    stops them and ends at once with one line (no worker's traceback) and exit code 130;
    no process is left, and the same command takes the finished runs from the store."""
    _, sweep = files
    out = tmp_path / "interrupted"
    command = [sys.executable, "-m", "mpcbench", str(sweep), "--results-dir", str(out)]
    process = subprocess.Popen(
        [*command, "--executor", "local", "--workers", "2"],
        env=_child_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        process_group=0,
    )
    deadline = time.monotonic() + 120
    while not (out / "sweep" / "runs").is_dir() or _stored(out) < 1:
        assert process.poll() is None, process.communicate()[1]
        assert time.monotonic() < deadline
        time.sleep(0.02)
    start = time.monotonic()
    os.killpg(process.pid, signal.SIGINT)  # the whole group, as a terminal's Ctrl-C
    _, stderr = process.communicate(timeout=60)
    seconds = time.monotonic() - start
    time.sleep(0.5)  # the workers' SIGTERM takes effect
    left = _group_alive(process.pid)
    if process.returncode == 0:  # it finished before the signal arrived: nothing to test
        pytest.skip("the sweep finished before Ctrl-C")
    assert process.returncode == 130, stderr
    assert seconds < CTRL_C_S, f"ended {seconds:.2f} s after Ctrl-C"
    assert len(stderr.splitlines()) == 1 and "interrupted" in stderr, stderr
    assert not left, f"processes outlived the command: {left}"
    kept = _stored(out)
    resumed = subprocess.run([*command, "-v"], env=_child_env(), capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{kept} of {RUNS} runs taken from the store" in resumed.stderr


def _group_alive(group: int) -> list[int]:
    """Processes of the group still running (not zombies waiting for init), from /proc
    (Linux; none found elsewhere); they are killed."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            state, _, pgrp = stat.read_text().rpartition(")")[2].split()[:3]
            if int(pgrp) == group and state != "Z":
                alive.append(int(stat.parent.name))
    for pid in alive:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return alive


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--workers", "2"], "--workers: only with --executor local or dask"),
        (["--executor", "local", "--workers", "0"], "--workers: expected an integer >= 1"),
        (["--executor", "local", "--scheduler", "tcp://x:1"], "--scheduler: only with"),
    ],
)
def test_bad_executor_options_are_refused(
    files: tuple[Path, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    extra: list[str],
    message: str,
) -> None:
    _, sweep = files
    assert main([str(sweep), "--results-dir", str(tmp_path / "x"), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_dry_run_lists_every_run_with_its_key_and_runs_nothing(
    files: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, sweep = files
    assert main([str(sweep), "--results-dir", str(tmp_path), "--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"sweep ({sweep}): {RUNS} runs")
    runs = [line.split() for line in lines[1:]]
    assert len(runs) == RUNS and len({r[0] for r in runs}) == RUNS  # distinct keys
    assert all(r[1:4] == ["to", "run", "shared"] for r in runs)
    assert not (tmp_path / "sweep").exists()
    _run(sweep, tmp_path)
    capsys.readouterr()
    assert main([str(sweep), "--results-dir", str(tmp_path), "--dry-run"]) == 0
    assert all(" stored " in line for line in capsys.readouterr().out.splitlines()[1:])


def _blas_threads(_: object) -> list[int]:
    """The thread counts of the BLAS libraries loaded in this process."""
    return [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]


def test_local_workers_share_out_the_blas_threads() -> None:
    # An idle OpenBLAS thread spins: K workers with a thread per CPU each would take the
    # CPUs from each other. Each worker gets cpu_count // K threads (at least 1); the
    # runner's own process keeps its threads for the timing runs.
    before = _blas_threads(None)
    pool = LocalPool(2)
    try:
        limits = pool.result(pool.submit(_blas_threads, None))
    finally:
        pool.close(cancel=False)
    expected = max(1, (os.cpu_count() or 1) // 2)
    assert limits and all(n == expected for n in limits), limits
    assert _blas_threads(None) == before
