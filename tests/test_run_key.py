"""The run key (mpcbench.run.RunItem.key, mpcbench.store.run_key) changes with every
input a run depends on, for the runs that depend on it only, and with nothing else.

A stored run is reused when its key matches, so a key that misses an input silently
reuses a stale result (a bound edited in the study file, and the old run comes back);
a key that changes with something the run does not depend on recomputes for nothing.
Each test below edits one input of a small study at a time and compares every run's key
with the unedited study's: the runs that depend on the edit get a new key, every other
run keeps its own.
"""

from __future__ import annotations

import copy
import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import mpcbench
from mpcbench.controllers.types import TYPES
from mpcbench.provenance import code_hash
from mpcbench.run import RunItem, environment_key, execute, study_items
from mpcbench.store import RunStore
from mpcbench.studyfile import load_study, study_from_dict

BOUNDS = {"t": 0.0, "ymin": [-1.0], "ymax": [1.2], "umin": [-2.0], "umax": [2.0]}
BASE: dict[str, Any] = {
    "name": "keys",
    "description": "Every input a run depends on, one at a time.",
    "plant": {"A": [[1.0, 0.1], [0.0, 0.9]], "B": [[0.0], [0.1]], "C": [[1.0, 0.0]], "Ts": 0.1},
    "timing": {"warmup_steps": 0, "repeat": 1},
    "controllers": [
        {"type": "relaxed", "name": "relaxed", "N": 6, "alpha": 3.0, "reading": "bounded"},
        {"type": "unconstrained", "name": "unconstrained", "N": 6, "q": [10.0], "r": [1.0]},
        {
            "type": "alamir",
            "name": "alamir",
            "N": 6,
            "q": [10.0],
            "r": [1.0],
            "solvers": ["quadprog", "osqp"],
        },
        {
            "type": "wang",
            "name": "wang",
            "N": 6,
            "Nc": 6,
            "q": [10.0],
            "r": [1.0],
            "solvers": ["quadprog"],
        },
    ],
    "scenarios": [
        {
            "name": "step",
            "duration_s": 1.0,
            "x0": [0.0, 0.0],
            "u0": [0.0],
            "reference": [{"t": 0.0, "w": [0.0]}, {"t": 0.2, "w": [1.0]}],
            "bounds": [dict(BOUNDS), {"t": 0.5, "ymax": [1.1]}],
        },
        {
            "name": "hold",
            "duration_s": 1.0,
            "reference": [{"t": 0.0, "w": [0.5]}],
            "bounds": [dict(BOUNDS)],
        },
    ],
}
RUNS_OF = {
    "relaxed": ["relaxed"],
    "unconstrained": ["unconstrained"],
    "alamir": ["alamir/quadprog", "alamir/osqp"],
    "wang": ["wang/quadprog"],
}
"""Controller name -> the labels of its runs."""
ALTERNATIVE: dict[str, object] = {
    "N": 7,
    "alpha": 3.5,
    "reading": "bounded-max-c",
    "path": "riccati",
    "on_law_failure": "stop",
    "preview": True,
    "q": [11.0],
    "r": [2.0],
    "soft_outputs": True,
    "slack_l1": 2e4,
    "slack_l2": 2e5,
    "warm_start": False,
    "fallback": "hold",
    "on_inaccurate": "apply",
    "Nc": 4,
    "dumin": [-0.5],
    "dumax": [0.5],
}
"""Per setting, a valid value other than the study's or the type's default."""
ALTERNATIVE_FOR: dict[tuple[str, str], object] = {("unconstrained", "path"): "compiled"}
"""Where a type takes other values for a setting: (controller, setting) -> value."""
NOT_A_SETTING = {"solvers", "solver_options"}
"""Fields that select backends (their runs), tested on their own below."""


@pytest.fixture(scope="module")
def environment() -> dict[str, object]:
    return environment_key()


def _items(data: dict[str, Any]) -> dict[str, RunItem]:
    study = study_from_dict(copy.deepcopy(data))
    return {f"{item.scenario.name} / {item.controller.label}": item for item in study_items(study)}


def _keys(data: dict[str, Any], environment: dict[str, object]) -> dict[str, str]:
    return {label: item.key(environment) for label, item in _items(data).items()}


def _edited(edit: Callable[[dict[str, Any]], None]) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    edit(data)
    return data


def _changed(base: dict[str, str], edited: dict[str, str]) -> set[str]:
    """Labels whose key changed; the edit must keep the set of runs."""
    assert set(base) == set(edited)
    return {label for label in base if base[label] != edited[label]}


def _runs(
    scenarios: tuple[str, ...] = ("step", "hold"), controllers: tuple[str, ...] = ()
) -> set[str]:
    """Labels of the runs of these scenarios and controllers (default every controller)."""
    names = controllers or tuple(RUNS_OF)
    return {f"{s} / {label}" for s in scenarios for name in names for label in RUNS_OF[name]}


def test_every_run_has_its_own_key(environment: dict[str, object]) -> None:
    keys = _keys(BASE, environment)
    assert set(keys) == _runs()
    assert len(set(keys.values())) == len(keys) == 10


def _set_plant(field: str, value: object) -> Callable[[dict[str, Any]], None]:
    return lambda data: data["plant"].__setitem__(field, value)


@pytest.mark.parametrize(
    "edit",
    [
        _set_plant("A", [[1.0, 0.1], [0.0, 0.8]]),
        _set_plant("B", [[0.0], [0.2]]),
        _set_plant("C", [[1.0, 0.1]]),
        _set_plant("Ts", 0.05),
    ],
    ids=["A", "B", "C", "Ts"],
)
def test_the_plant_matrices_decide_every_run(edit, environment: dict[str, object]) -> None:
    assert _changed(_keys(BASE, environment), _keys(_edited(edit), environment)) == _runs()


def test_the_sampling_period_decides_every_run_with_the_same_schedules(
    environment: dict[str, object],
) -> None:
    # Ts halved with every time halved: the same A, B, C and the same schedules step by
    # step, so only Ts itself tells the runs apart (IAE, the times, the timing budget).
    def edit(data: dict[str, Any]) -> None:
        data["plant"]["Ts"] = 0.05
        for scenario in data["scenarios"]:
            scenario["duration_s"] /= 2
            for entry in scenario["reference"] + scenario["bounds"]:
                entry["t"] /= 2

    base, edited = _items(BASE), _items(_edited(edit))
    for label, item in base.items():
        np.testing.assert_array_equal(item.scenario.reference, edited[label].scenario.reference)
        np.testing.assert_array_equal(item.scenario.ymax, edited[label].scenario.ymax)
    keys = {label: item.key(environment) for label, item in edited.items()}
    assert _changed(_keys(BASE, environment), keys) == _runs()


def _set_step(*path: object, value: object) -> Callable[[dict[str, Any]], None]:
    """Set scenarios[0][path...] = value."""

    def edit(data: dict[str, Any]) -> None:
        node = data["scenarios"][0]
        for part in path[:-1]:
            node = node[part]
        node[path[-1]] = value

    return edit


@pytest.mark.parametrize(
    "edit",
    [
        _set_step("reference", 1, "w", value=[0.9]),
        _set_step("reference", 1, "t", value=0.3),
        _set_step("bounds", 0, "ymin", value=[-0.9]),
        _set_step("bounds", 0, "ymax", value=[1.3]),
        _set_step("bounds", 0, "umin", value=[-1.5]),
        _set_step("bounds", 0, "umax", value=[1.5]),
        _set_step("bounds", 1, "ymax", value=[1.0]),
        _set_step("bounds", 1, "t", value=0.6),
        _set_step("duration_s", value=1.2),
        _set_step("x0", value=[0.1, 0.0]),
        _set_step("u0", value=[0.1]),
    ],
    ids=[
        "reference.w",
        "reference.t",
        "ymin",
        "ymax",
        "umin",
        "umax",
        "bound-change.ymax",
        "bound-change.t",
        "duration_s",
        "x0",
        "u0",
    ],
)
def test_each_scenario_field_decides_its_own_runs(edit, environment: dict[str, object]) -> None:
    changed = _changed(_keys(BASE, environment), _keys(_edited(edit), environment))
    assert changed == _runs(("step",))


def test_measurement_noise_and_the_simulated_plant_decide_their_run(
    environment: dict[str, object],
) -> None:
    item = _items(BASE)["step / alamir/quadprog"]
    base = item.key(environment)
    mismatched = replace(item.plant, A=item.plant.A * 1.01)
    variants = [
        replace(item, noise_std=0.01),
        replace(item, noise_std=0.01, noise_seed=1),
        replace(item, simulated=mismatched),
    ]
    keys = [v.key(environment) for v in variants]
    assert base not in keys and len(set(keys)) == 3
    assert replace(item, noise_std=0.0, noise_seed=0).key(environment) == base


def _setting_cases() -> list[tuple[str, str]]:
    """(controller, setting) for every setting each controller's type accepts."""
    types = {c["name"]: c["type"] for c in BASE["controllers"]}
    return [
        (name, field)
        for name, ctype in types.items()
        for field in sorted((TYPES[ctype].fields | {"N"}) - NOT_A_SETTING)
    ]


@pytest.mark.parametrize(("controller", "field"), _setting_cases())
def test_each_controller_setting_decides_that_controllers_runs_only(
    controller: str, field: str, environment: dict[str, object]
) -> None:
    def edit(data: dict[str, Any]) -> None:
        spec = next(c for c in data["controllers"] if c["name"] == controller)
        value = ALTERNATIVE_FOR.get((controller, field), ALTERNATIVE[field])
        assert spec.get(field) != value
        spec[field] = value

    base, edited = _keys(BASE, environment), _keys(_edited(edit), environment)
    assert _changed(base, edited) == _runs(controllers=(controller,))


@pytest.mark.parametrize(
    "reading",
    [
        {"base": "bounded", "guard_eps": 2e-3},
        {"base": "bounded", "arithmetic": "double"},
        {"base": "bounded", "saturate_input": False},
        {"base": "bounded", "c_rule": "max"},
    ],
    ids=["guard_eps", "arithmetic", "saturate_input", "c_rule"],
)
def test_each_field_of_a_reading_decides_the_relaxed_runs(
    reading: dict[str, object], environment: dict[str, object]
) -> None:
    def edit(data: dict[str, Any]) -> None:
        data["controllers"][0]["reading"] = reading

    changed = _changed(_keys(BASE, environment), _keys(_edited(edit), environment))
    assert changed == _runs(controllers=("relaxed",))


def test_a_backends_options_decide_its_runs_only(environment: dict[str, object]) -> None:
    def edit(data: dict[str, Any]) -> None:
        data["controllers"][2]["solver_options"] = {"osqp": {"max_iter": 3999}}

    # alamir/quadprog, the same controller on another backend, keeps its key.
    changed = _changed(_keys(BASE, environment), _keys(_edited(edit), environment))
    assert changed == {"step / alamir/osqp", "hold / alamir/osqp"}


@pytest.mark.parametrize("field", ["warmup_steps", "repeat"])
def test_the_timing_protocol_decides_every_run(field: str, environment: dict[str, object]) -> None:
    def edit(data: dict[str, Any]) -> None:
        data["timing"][field] += 1

    assert _changed(_keys(BASE, environment), _keys(_edited(edit), environment)) == _runs()


@pytest.mark.parametrize("part", ["code", "packages"])
def test_the_code_and_the_package_versions_decide_every_run(
    part: str, environment: dict[str, object]
) -> None:
    other = {**environment, part: {"edited": True}}
    assert _changed(_keys(BASE, environment), _keys(BASE, other)) == _runs()


@pytest.mark.parametrize(
    "edit",
    [
        lambda data: data.__setitem__("description", "Another description."),
        lambda data: data.__setitem__("name", "renamed"),
        lambda data: data["controllers"][2].__setitem__("warm_start", True),  # the default
        lambda data: data["scenarios"].reverse(),
        lambda data: data["controllers"].reverse(),
    ],
    ids=[
        "description",
        "study-name",
        "a-default-written-out",
        "scenario-order",
        "controller-order",
    ],
)
def test_what_does_not_decide_a_run_keeps_its_key(edit, environment: dict[str, object]) -> None:
    assert _changed(_keys(BASE, environment), _keys(_edited(edit), environment)) == set()


def test_a_comment_in_the_study_file_keeps_every_key(
    tmp_path: Path, environment: dict[str, object]
) -> None:
    text = (
        'name = "c"\nplant = "tape_transport"\n[[controllers]]\ntype = "unconstrained"\n'
        'N = 5\nq = [10.0, 100.0]\nr = [1.0, 1.0]\n[[scenarios]]\nname = "s"\n'
        "duration_s = 0.5\nreference = [{t = 0.0, w = [0.0, 0.0]}]\n"
        "bounds = [{t = 0.0, ymin = [-1.0, -1.0], ymax = [1.0, 1.0], "
        "umin = [-1.0, -1.0], umax = [1.0, 1.0]}]\n"
    )
    keys = []
    for body in (text, "# A comment, and a blank line.\n\n" + text.replace("N = 5", "N = 5  # N")):
        path = tmp_path / "c.toml"
        path.write_text(body)
        keys.append([item.key(environment) for item in study_items(load_study(path))])
    assert keys[0] == keys[1] and len(keys[0]) == 1


def test_an_edited_bound_recomputes_its_runs_and_reuses_the_others(tmp_path: Path) -> None:
    """The same through the store: after ymax of `step` is edited, a resumed study takes
    the `hold` run from the store and computes the `step` run again, under the new bound."""
    data = copy.deepcopy(BASE)
    data["controllers"] = [data["controllers"][1]]  # unconstrained: no solver needed
    store = RunStore(tmp_path / "runs")
    first = execute(study_items(study_from_dict(copy.deepcopy(data))), store, log=False)
    assert (first.total, first.reused) == (2, 0)
    data["scenarios"][0]["bounds"][0]["ymax"] = [1.3]
    second = execute(study_items(study_from_dict(copy.deepcopy(data))), store, log=False)
    assert second.reused == 1
    step = next(r for r in second.results if r.scenario == "step")
    assert not step.from_store and step.trajectory is not None
    assert step.trajectory.ymax[0, 0] == 1.3
    store.close()


@pytest.mark.parametrize(
    ("edited", "recomputes"),
    [
        ("simulate.py", True),
        ("solvers/daqp_.py", True),
        ("formulations/alamir.py", True),
        ("controllers/types.py", True),
        ("run.py", True),
        ("output/tables.py", False),
        ("output/figures.py", False),
        ("cli.py", False),
        ("usage.py", False),
        ("verdict.py", False),
        ("qp_export.py", False),
        ("qp_export_files/replay.py", False),
    ],
)
def test_the_code_hash_counts_the_numerics_not_the_rendering(
    edited: str, recomputes: bool, tmp_path: Path
) -> None:
    """A comment added to one source file of a copy of the package: the numerics change
    the hash that goes into every run key, the tables, figures, command line, verdict
    and export do not (they read stored runs)."""
    package = tmp_path / "mpcbench"
    shutil.copytree(
        Path(mpcbench.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__")
    )
    before = code_hash(package)
    with (package / edited).open("a") as file:
        file.write("\n# edited\n")
    assert (code_hash(package) != before) is recomputes
