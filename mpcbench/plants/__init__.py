"""Bundled plants by name, and loading of user plant files.

Every bundled plant is one module with the same two names:

- `PARAMETERS: dict[str, float]`, its physical parameters (SI units, commented);
- `plant(parameters: dict[str, float] | None = None) -> Plant`, the model, with any of
  the parameters overridden by name (an unknown name is an InputError).

Adding a plant is one module here and one line in BUNDLED. Model mismatch
(`with_parameters`) works for every plant of BUNDLED alike. A user plant is a TOML
plant file (`plant_file.py`), a Python file with a function
`plant() -> mpcbench.model.Plant`, or an inline table in a study file (docs/studies.md).
"""

from __future__ import annotations

import importlib.util
import traceback
from pathlib import Path
from types import ModuleType

from mpcbench.errors import InputError
from mpcbench.model import Plant

from . import boeing747_lateral, dc_servo, inverted_pendulum, tape_transport
from .plant_file import load_toml

BUNDLED: dict[str, ModuleType] = {
    "tape_transport": tape_transport,
    "boeing747_lateral": boeing747_lateral,
    "dc_servo": dc_servo,
    "inverted_pendulum": inverted_pendulum,
}


def get_plant(name: str) -> Plant:
    """A bundled plant by name, or a user plant from a `.toml` or `.py` file path."""
    if name in BUNDLED:
        return BUNDLED[name].plant()
    if name.endswith(".toml"):
        return load_toml(Path(name))
    if name.endswith(".py"):
        return load_plant_file(Path(name))
    raise InputError(
        f"plant: unknown plant {name!r}; expected one of {sorted(BUNDLED)} or a path to a "
        ".toml or .py file"
    )


def has_parameters(plant: Plant) -> bool:
    """Whether `with_parameters` can rebuild this plant from its physical parameters."""
    return plant.name in BUNDLED and bool(plant.parameters)


def with_parameters(plant: Plant, parameters: dict[str, float]) -> Plant:
    """The bundled plant of the same name rebuilt with `parameters` (model mismatch)."""
    if not has_parameters(plant):
        raise InputError(f"plant {plant.name}: not a bundled plant with physical parameters")
    return BUNDLED[plant.name].plant(parameters)


def load_plant_file(path: Path) -> Plant:
    """The Plant returned by `plant()` of the Python file at `path`. A file that does
    not compile, raises or exits (sys.exit: it would end run-study as a success with
    nothing run) is an InputError naming the file and the line; Ctrl-C stays Ctrl-C."""
    if path.is_dir():
        raise InputError(f"plant: {path} is a directory, expected a .py file")
    if not path.is_file():
        raise InputError(f"plant: file {path} does not exist")
    spec = importlib.util.spec_from_file_location(f"user_plant_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise InputError(f"plant: {path} cannot be loaded as a Python module")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
        factory = getattr(module, "plant", None)
        if not callable(factory):
            raise InputError(f"plant: {path} must define a function plant() returning a Plant")
        result = factory()
    except InputError:
        raise
    except SyntaxError as exc:
        raise InputError(f"plant: {path}:{exc.lineno}: syntax error: {exc.msg}") from exc
    except Exception as exc:
        raise InputError(
            f"plant: {path}:{_line_in(path, exc)}: {type(exc).__name__}: {exc}"
        ) from exc
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # SystemExit, or another that is not an error
        raise InputError(
            f"plant: {path}:{_line_in(path, exc)}: {exc!r} would end run-study; a plant "
            "file must define plant() returning a Plant"
        ) from exc
    if not isinstance(result, Plant):
        raise InputError(f"plant: {path}: plant() returned {type(result).__name__}, not a Plant")
    return result


def _line_in(path: Path, exc: BaseException) -> int | str:
    """The line of `path` where `exc` was raised (the innermost frame in that file)."""
    target = path.resolve()
    frames = [
        f for f in traceback.extract_tb(exc.__traceback__) if Path(f.filename).resolve() == target
    ]
    return frames[-1].lineno if frames and frames[-1].lineno else "?"
