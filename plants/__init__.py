"""Bundled plants by name, and loading of user plant files.

A user plant is a Python file with a function `plant() -> mpcbench.model.Plant`,
or an inline table in a study file (see mpcbench.study).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from pathlib import Path

from mpcbench.model import InputError, Plant

from . import boeing747_lateral, tape_transport

BUNDLED: dict[str, Callable[[], Plant]] = {
    "tape_transport": tape_transport.plant,
    "boeing747_lateral": boeing747_lateral.plant,
}


def get_plant(name: str) -> Plant:
    """A bundled plant by name, or a user plant from a `.py` file path."""
    if name in BUNDLED:
        return BUNDLED[name]()
    if name.endswith(".py"):
        return load_plant_file(Path(name))
    raise InputError(
        f"plant: unknown plant {name!r}; expected one of {sorted(BUNDLED)} or a path to a .py file"
    )


def load_plant_file(path: Path) -> Plant:
    if not path.is_file():
        raise InputError(f"plant: file {path} does not exist")
    spec = importlib.util.spec_from_file_location(f"user_plant_{path.stem}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    factory = getattr(module, "plant", None)
    if not callable(factory):
        raise InputError(f"plant: {path} must define a function plant() returning a Plant")
    result = factory()
    if not isinstance(result, Plant):
        raise InputError(f"plant: {path}: plant() returned {type(result).__name__}, not a Plant")
    return result
