"""`run-study [STUDY.toml ...]`: run studies and write results/<name>/.

Exit codes (docs/cli.md): 0 every run produced its result (whatever the law did: ok,
violated, law-failed, diverged); 1 some runs raised (status error), results written;
2 bad input, nothing run; 130 interrupted (Ctrl-C), finished runs kept in the run store.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from mpcbench.controllers.types import DEFAULT_READING
from mpcbench.errors import InputError
from mpcbench.formulations.relaxed import READINGS
from mpcbench.kinds import KINDS
from mpcbench.run import RunItem, RunOptions, execute
from mpcbench.store import RunStore
from mpcbench.studyfile import kind_of, read_file

STUDIES_DIR = Path(__file__).resolve().parent.parent / "studies"
PAPER_STUDIES = ("paper_tape.toml", "paper_jet.toml")
EXIT_OK, EXIT_FAILED_RUNS, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


@dataclass(frozen=True)
class Loaded:
    path: Path
    kind: ModuleType
    spec: Any


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _main(args)
    except KeyboardInterrupt:  # outside a run: loading, or writing the tables
        print(
            "run-study: interrupted; finished runs are kept in the run store, run the same "
            "command again to resume",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED


def _main(args: argparse.Namespace) -> int:
    if args.list_readings:
        for name, (_, description) in READINGS.items():
            marker = " (default)" if name == DEFAULT_READING else ""
            print(f"{name:24s} {description}{marker}")
        return EXIT_OK
    options = RunOptions(repeat=args.repeat, warmup=args.warmup)
    paths = args.studies or [STUDIES_DIR / name for name in PAPER_STUDIES]
    stores: list[RunStore] = []
    try:
        try:
            loaded = [_load(path) for path in paths]
            _unique_folders(args, loaded)
            plans = [(item, item.kind.items(item.spec, options)) for item in loaded]
            stores = [RunStore(_out_dir(args, item) / "runs") for item in loaded]
            for store in stores:
                store.prepare()  # an unwritable results folder fails here, not after the runs
        except InputError as exc:
            print(f"run-study: error: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        return _run(args, options, loaded, plans, stores)
    finally:
        for store in stores:
            store.close()


def _run(
    args: argparse.Namespace,
    options: RunOptions,
    loaded: list[Loaded],
    plans: list[tuple[Loaded, list[RunItem]]],
    stores: list[RunStore],
) -> int:
    for item in loaded:
        for warning in item.kind.warnings(item.spec):
            print(f"run-study: warning: {warning}", file=sys.stderr)
    failed = False
    for (item, items), store in zip(plans, stores, strict=True):
        executed = execute(items, store, log=not args.quiet, rerun=args.rerun)
        if executed.interrupted:
            done = len(executed.results)
            print(
                f"run-study: interrupted: {done} of {executed.total} runs of "
                f"{item.kind.name(item.spec)} are kept in {store.folder}; run the same "
                "command again to resume",
                file=sys.stderr,
            )
            return EXIT_INTERRUPTED
        out = _out_dir(args, item)
        summary = item.kind.write(item.spec, executed.results, out, options)
        print(f"\n{item.kind.name(item.spec)} -> {out}")
        print(summary)
        failed = failed or bool(executed.failed)
    return EXIT_FAILED_RUNS if failed else EXIT_OK


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="run-study",
        description="Run mpcbench studies. With no study file, runs the bundled paper studies "
        f"({', '.join(PAPER_STUDIES)}).",
        epilog="Exit codes: 0 every run gave its result, 1 some runs raised (status error; "
        "results written), "
        "2 bad input (nothing run), 130 interrupted (finished runs kept; run again to resume).",
        allow_abbrev=False,
    )
    parser.add_argument("studies", nargs="*", type=Path, help="study TOML files")
    parser.add_argument(
        "--results-dir",
        type=Path,
        default=Path("results"),
        help="folder that receives <study-name>/ (default: ./results)",
    )
    parser.add_argument(
        "--list-readings",
        action="store_true",
        help="list the named readings of the relaxed weights and exit",
    )
    parser.add_argument("--quiet", action="store_true", help="no per-run progress lines")
    parser.add_argument(
        "--rerun",
        action="store_true",
        help="recompute every run, also those already in the run store",
    )
    parser.add_argument(
        "--repeat",
        type=int,
        metavar="K",
        help="record every run K times and report the spread (default: the study's, 1)",
    )
    parser.add_argument(
        "--warmup",
        type=int,
        metavar="W",
        help="untimed warm-up steps before each recorded run (default: the study's, 5)",
    )
    return parser


def _load(path: Path) -> Loaded:
    """The file read once, its kind picked once, its spec validated (nothing built); an
    error names the file."""
    try:
        data, sha256 = read_file(path)
        kind = KINDS[kind_of(data, path)]
        return Loaded(Path(path), kind, kind.load(Path(path), data, sha256))
    except InputError as exc:
        if str(path) in str(exc):
            raise
        raise type(exc)(f"{path}: {exc}") from exc


def _unique_folders(args: argparse.Namespace, loaded: list[Loaded]) -> None:
    folders = [_out_dir(args, item) for item in loaded]
    for item, folder in zip(loaded, folders, strict=True):
        if folders.count(folder) > 1:
            raise InputError(
                f"{item.path}: its results folder {folder} is also another file's "
                "(give the studies different names)"
            )


def _out_dir(args: argparse.Namespace, item: Loaded) -> Path:
    return args.results_dir / item.kind.name(item.spec)


if __name__ == "__main__":
    raise SystemExit(main())
