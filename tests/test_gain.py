"""fastpaths/gain.py: the constant-weight law's gain product as one native call.

References: the product G p written out by hand in numpy (the C code's column order),
and the law's interpreted path (numpy's np.dot on the same gain) over every paper
closed loop, to 1e-12; the gain itself is checked against the unconstrained QP's
minimiser in test_core_units.py / test_lqr.py.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from mpcbench.controllers.types import ControllerSpec
from mpcbench.errors import InputError
from mpcbench.fastpaths import gain
from mpcbench.simulate import simulate
from mpcbench.studyfile import load_study, suite_from_dict
from mpcbench.toolchain import find_compiler

try:
    find_compiler()
    HAS_COMPILER = True
except Exception:  # noqa: BLE001 - CompilerUnavailable: the compiled path cannot run here
    HAS_COMPILER = False
needs_compiler = pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler")
STUDIES = Path(__file__).resolve().parent.parent / "studies"
PAPER = {"tape": "paper_tape.toml", "jet": "paper_jet.toml"}


def _spec(case: str, path: str) -> tuple[ControllerSpec, object]:
    study = load_study(STUDIES / PAPER[case])
    table = next(c for c in study.controllers if c.type == "unconstrained")
    return ControllerSpec("unconstrained", "unconstrained", {**table.settings, "path": path}), study


@needs_compiler
def test_the_native_product_is_the_gain_times_the_stacked_data_by_hand() -> None:
    rng = np.random.default_rng(0)
    G = rng.standard_normal((3, 11))
    step = gain.GainStep(G, 3)
    step.u_prev[:] = rng.standard_normal(3)
    for _ in range(4):
        data = rng.standard_normal(8)
        p = np.concatenate([data, step.u_prev])
        expected = np.zeros(3)
        for j in range(p.size):  # the C code's order: column by column, one rounding each
            expected = expected + G[:, j] * p[j]
        step.head[:] = data
        step.native_step(step.handle)
        assert np.array_equal(step.u, expected)
        assert np.array_equal(step.u_prev, expected)  # the history moved on


@needs_compiler
@pytest.mark.parametrize(
    ("case", "scenario_index"), [("tape", 0), ("tape", 1), ("tape", 2), ("jet", 0), ("jet", 1)]
)
def test_compiled_closed_loop_equals_the_interpreted_one(case: str, scenario_index: int) -> None:
    runs = {}
    for path in ("dense", "compiled"):
        spec, study = _spec(case, path)
        controller = spec.build(study.plant)
        assert controller.tier == ("compiled" if path == "compiled" else "interpreted")
        runs[path] = simulate(study.plant, study.scenarios[scenario_index], controller)
    scale = 1.0 + np.max(np.abs(runs["dense"].u))
    assert np.max(np.abs(runs["compiled"].u - runs["dense"].u)) <= 1e-12 * scale
    assert runs["compiled"].status == runs["dense"].status


@needs_compiler
def test_use_input_replaces_the_native_history() -> None:
    spec, study = _spec("tape", "compiled")
    law = spec.build(study.plant).law
    plant = study.plant
    law.reset(np.zeros(plant.n), np.zeros(plant.nu))
    dense = ControllerSpec("u", "unconstrained", {**spec.settings, "path": "dense"})
    reference = dense.build(plant).law
    reference.reset(np.zeros(plant.n), np.zeros(plant.nu))
    w = np.ones((law.N, plant.nr))
    for k in range(4):
        x = np.full(plant.n, 0.1 * k)
        u = law.compute(x, w, None).copy()
        law.answer(x, w, None)
        u_ref = reference.compute(x, w, None).copy()
        reference.answer(x, w, None)
        assert np.allclose(u, u_ref, rtol=1e-13, atol=1e-13)
        if k == 1:
            applied = np.array([0.3, -0.02])
            law.use_input(applied.copy())
            reference.use_input(applied.copy())


def test_without_a_compiler_the_law_runs_in_numpy_with_a_message(
    monkeypatch, tmp_path, caplog
) -> None:
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("MPCBENCH_CACHE", str(tmp_path))
    gain.library.cache_clear()
    # the package's logger only goes to caplog's handler here, whatever an earlier test
    # (the command line's setup) did to it
    monkeypatch.setattr(logging.getLogger("mpcbench"), "handlers", [caplog.handler])
    try:
        spec, study = _spec("tape", "compiled")
        with caplog.at_level(logging.WARNING, logger="mpcbench"):
            law = spec.build(study.plant).law
        assert law.tier == "interpreted" and law.solver == "closed-form"
        assert any("numpy instead" in r.getMessage() for r in caplog.records)
    finally:
        gain.library.cache_clear()


def test_a_path_the_law_does_not_have_is_refused() -> None:
    spec, study = _spec("tape", "riccati")
    with pytest.raises(InputError, match=r"controller unconstrained\.path: expected one of"):
        spec.check(study.plant)


def test_a_suite_runs_each_law_on_the_paths_it_has() -> None:
    suite = suite_from_dict(
        {
            "name": "b",
            "suite": ["paper_tape.toml"],
            "relaxed_paths": ["dense", "riccati", "compiled"],
        },
        STUDIES / "bench.toml",
        "",
    )
    study = suite.studies[0]
    paths = {(c.name, c.settings["path"]) for c in study.controllers if c.type == "unconstrained"}
    assert paths == {("unconstrained", "dense"), ("unconstrained", "compiled")}
    relaxed = {c.settings["path"] for c in study.controllers if c.type == "relaxed"}
    assert relaxed == {"dense", "riccati", "compiled"}
    with pytest.raises(InputError, match="relaxed_paths"):
        suite_from_dict(
            {"name": "b", "suite": ["paper_tape.toml"], "relaxed_paths": ["fast"]},
            STUDIES / "bench.toml",
            "",
        )
