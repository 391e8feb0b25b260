"""`run-study [STUDY.toml ...]`: run studies and write results/<name>/;
`run-study report RESULTS_DIR`: re-render a results folder from its run store.

Exit codes (docs/cli.md): 0 every run produced its result (whatever the law did: ok,
violated, law-failed, diverged); 1 some runs raised (status error), results written;
2 bad input, nothing run; 130 interrupted (Ctrl-C), finished runs kept in the run store.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass, replace
from importlib import metadata
from pathlib import Path
from types import ModuleType
from typing import Any

from mpcbench import solvers
from mpcbench.controllers.types import DEFAULT_READING, TYPES
from mpcbench.errors import InputError
from mpcbench.executors import EXECUTORS, Executor
from mpcbench.formulations.relaxed import READINGS
from mpcbench.kinds import KINDS
from mpcbench.plants import BUNDLED
from mpcbench.progress import Progress
from mpcbench.run import (
    ONLY_KEYS,
    RunItem,
    RunOptions,
    RunResult,
    environment_key,
    execute,
    item_names,
    parse_only,
    recorded_environment,
    select,
)
from mpcbench.signals import raise_if_interrupted, sigint_held
from mpcbench.store import RunStore
from mpcbench.studyfile import kind_of, read_file

STUDIES_DIR = Path(__file__).resolve().parent.parent / "studies"
PAPER_STUDIES = ("paper_tape.toml", "paper_jet.toml")
EXIT_OK, EXIT_FAILED_RUNS, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
REPORT_RECORD = "report"
"""The run store entry that lets `run-study report` re-render a folder: the kind, its
spec, the options, the environment the runs were made in, and every run's key in order
(runs that raised, which the store does not keep, inline)."""
EXIT_CODES = (
    "exit codes: 0 every run gave its result (ok, violated, law-failed or diverged); "
    "1 some runs raised (status error; results written); 2 bad input (nothing run); "
    "130 interrupted (finished runs kept; run the same command again to resume)"
)
LOG = logging.getLogger("mpcbench")


@dataclass(frozen=True)
class Loaded:
    path: Path
    kind: ModuleType
    spec: Any


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    report = bool(argv) and argv[0] == "report"
    args = (_report_parser() if report else _parser()).parse_args(argv[1:] if report else argv)
    _configure_logging(args)
    try:
        # Held for the whole command: a thread a backend starts while files are planned
        # inherits the block (mpcbench.signals); a Ctrl-C waits for the next safe point.
        with sigint_held():
            try:
                return _report(args) if report else _main(args)
            except InputError as exc:
                LOG.error("error: %s", exc)
                return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # outside a run: loading, or writing the tables
        LOG.error(
            "interrupted; finished runs are kept in the run store, run the same command "
            "again to resume"
        )
        return EXIT_INTERRUPTED


def _configure_logging(args: argparse.Namespace) -> None:
    """Messages on stderr as `run-study: ...`; --quiet: warnings and errors only; -v: every
    run's outcome and the tracebacks of runs that raised."""
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("run-study: %(message)s"))
    LOG.handlers[:] = [handler]
    LOG.setLevel(level)
    LOG.propagate = False


def _main(args: argparse.Namespace) -> int:
    if args.version:
        print(f"run-study (mpcbench) {metadata.version('mpcbench')}")
        return EXIT_OK
    if args.list or args.list_readings:
        if args.studies:
            raise InputError("--list and --list-readings take no study file")
        print(listing(readings_only=args.list_readings and not args.list))
        return EXIT_OK
    options = RunOptions(repeat=args.repeat, warmup=args.warmup, only=tuple(args.only))
    only = parse_only(args.only)
    executor = Executor(args.executor, args.workers, args.scheduler)
    paths = args.studies or [STUDIES_DIR / name for name in PAPER_STUDIES]
    stores: list[RunStore] = []
    try:
        loaded = []
        for path in paths:
            loaded.append(_load(path))
            raise_if_interrupted()
        _unique_folders(args, loaded)
        plans = _selected(
            [(item, item.kind.items(item.spec, options)) for item in loaded], only, args.only
        )
        raise_if_interrupted()
        if args.check:
            return _check(plans)
        if args.dry_run:
            print(dry_run(plans, [_out_dir(args, item) / "runs" for item, _ in plans]))
            return EXIT_OK
        stores = [RunStore(_out_dir(args, item) / "runs") for item, _ in plans]
        for store in stores:
            store.prepare()  # an unwritable results folder fails here, not after the runs
        return _run(args, options, plans, stores, executor)
    finally:
        for store in stores:
            store.close()


def _selected(
    plans: list[tuple[Loaded, list[RunItem]]], only: dict[str, set[str]], terms: list[str]
) -> list[tuple[Loaded, list[RunItem]]]:
    """The runs `--only` keeps; a study it leaves empty is skipped, and a filter that
    keeps nothing at all is an error naming what the studies have."""
    if not only:
        return plans
    kept = [(item, select(items, only)) for item, items in plans]
    if not any(items for _, items in kept):
        present = {
            key: sorted({str(n) for _, items in plans for i in items if (n := item_names(i)[key])})
            for key in only
        }
        names = "; ".join(f"{key}: {', '.join(values)}" for key, values in present.items())
        raise InputError(f"--only {' '.join(terms)}: selects no run ({names})")
    for item, items in kept:
        if not items:
            LOG.warning("%s: --only selects none of its runs; skipped", item.path)
    return [(item, items) for item, items in kept if items]


def _run(
    args: argparse.Namespace,
    options: RunOptions,
    plans: list[tuple[Loaded, list[RunItem]]],
    stores: list[RunStore],
    executor: Executor,
) -> int:
    _log_warnings(plans)
    environment = recorded_environment()
    failed = False
    for (item, items), store in zip(plans, stores, strict=True):
        name = item.kind.name(item.spec)
        progress = Progress(len(items), _bars(args), name)
        try:
            executed = execute(items, store, args.verbose, args.rerun, progress, executor)
        finally:
            progress.close()
        if executed.interrupted:
            LOG.error(
                "interrupted: %d of %d runs of %s are kept in %s; run the same command "
                "again to resume",
                len(executed.results),
                executed.total,
                name,
                store.folder,
            )
            return EXIT_INTERRUPTED
        entries = [
            r if r.row.get("status") == "error" else key
            for r, key in zip(executed.results, executed.keys, strict=True)
        ]
        record = {"kind": _kind_name(item.kind), "spec": item.spec, "options": options}
        store.put(REPORT_RECORD, record | {"environment": environment, "entries": entries})
        raise_if_interrupted()  # the runs are stored: a resume rewrites the folder
        out = _out_dir(args, item)
        summary = item.kind.write(item.spec, executed.results, out, options, environment)
        print(f"{name} -> {out}")
        print(summary)
        failed = failed or bool(executed.failed)
    return EXIT_FAILED_RUNS if failed else EXIT_OK


def _log_warnings(plans: list[tuple[Loaded, list[RunItem]]]) -> None:
    for item, _ in plans:
        for warning in item.kind.warnings(item.spec):
            LOG.warning("warning: %s", warning)


def _check(plans: list[tuple[Loaded, list[RunItem]]]) -> int:
    """`--check`: every file read, validated and planned as for a run (its plant file
    loaded), its warnings logged and one line printed; nothing built, run or written."""
    _log_warnings(plans)
    for item, items in plans:
        print(f"{item.path}: ok ({_kind_name(item.kind)}, {len(items)} runs)")
    return EXIT_OK


def _report(args: argparse.Namespace) -> int:
    """Re-render RESULTS_DIR's tables, figures and manifest from its run store."""
    folder: Path = args.results
    store = RunStore(folder / "runs")
    if not (folder / "runs").is_dir():
        inside = sorted(p.parent.name for p in folder.glob("*/runs"))
        hint = f" (did you mean one of its study folders: {', '.join(inside)}?)" if inside else ""
        raise InputError(f"{folder}: no run store (runs/); run the study into it first{hint}")
    store.prepare()
    try:
        record = store.get(REPORT_RECORD)
        if not isinstance(record, dict) or record.get("kind") not in KINDS:
            raise InputError(
                f"{folder}: its run store has no report record; run the study again with "
                "this version of run-study (stored runs are reused)"
            )
        results = _stored_results(store, record["entries"], folder)
        only = parse_only(args.only)
        if only:
            results = [r for r in results if r.item is not None and select([r.item], only)]
            if not results:
                raise InputError(f"--only {' '.join(args.only)}: selects no run of {folder}")
        kind = KINDS[record["kind"]]
        options = replace(record["options"], only=record["options"].only + tuple(args.only))
        summary = kind.write(record["spec"], results, folder, options, record["environment"])
        LOG.info("%s: re-rendered from %d stored runs", folder, len(results))
        print(summary)
        return EXIT_OK
    finally:
        store.close()


def _stored_results(store: RunStore, entries: list[object], folder: Path) -> list[RunResult]:
    results, missing = [], 0
    for entry in entries:
        result = store.get(entry) if isinstance(entry, str) else entry
        if result is None:
            missing += 1
            continue
        result.from_store = isinstance(entry, str)
        results.append(result)
    if missing:
        raise InputError(
            f"{folder}: {missing} of {len(entries)} runs are missing from its run store "
            "(written by another version?); run the study again to recompute them"
        )
    return results


def dry_run(plans: list[tuple[Loaded, list[RunItem]]], folders: list[Path]) -> str:
    """`--dry-run`: every run the command would make, with its key, whether the run store
    has it already, and whether it runs alone (a timing run); nothing is created."""
    environment = environment_key()
    lines = []
    for (item, items), folder in zip(plans, folders, strict=True):
        lines.append(f"{item.kind.name(item.spec)} ({item.path}): {len(items)} runs")
        for run in items:
            key = run.key(environment)
            stored = "stored" if (folder / f"{key}.pkl").is_file() else "to run"
            alone = "alone" if run.exclusive else "shared"
            lines.append(f"  {key}  {stored:6s}  {alone:6s}  {run.label}")
    return "\n".join(lines)


def _kind_name(kind: ModuleType) -> str:
    return next(name for name, module in KINDS.items() if module is kind)


def _bars(args: argparse.Namespace) -> bool:
    return not args.quiet and sys.stderr.isatty()


def listing(readings_only: bool = False) -> str:
    """What `run-study --list` prints: what there is to run, and with what."""
    readings = [
        f"  {name:24s} {description}{' (default)' if name == DEFAULT_READING else ''}"
        for name, (_, description) in READINGS.items()
    ]
    if readings_only:
        return "\n".join(line.strip() for line in readings)
    studies = []
    for path in sorted(STUDIES_DIR.glob("*.toml")):
        data, _ = read_file(path)
        text = " ".join(str(data.get("description", "")).split())
        text = text if len(text) <= 70 else text[:67] + "..."
        studies.append(f"  {path.name:28s} {kind_of(data, path):10s} {text}")
    plants = [f"  {name:24s} {module.plant().description}" for name, module in BUNDLED.items()]
    types = [f"  {name:24s} {kind.description}" for name, kind in TYPES.items()]
    missing = solvers.missing()
    backends = [
        f"  {name:24s} "
        + (f"missing: {missing[name]}" if name in missing else f"installed  {info.description}")
        for name, info in solvers.REGISTRY.items()
    ]
    executors = [f"  {name:24s} {text}" for name, text in EXECUTORS.items()]
    sections = (
        (f"Bundled studies ({STUDIES_DIR}):", studies),
        ("Bundled plants:", plants),
        ("Controller types:", types),
        ("QP backends:", backends),
        ("Readings of the relaxed weights (controller setting `reading`):", readings),
        ("Executors:", executors),
    )
    return "\n\n".join("\n".join([title, *lines]) for title, lines in sections)


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="KEY=NAME",
        help=f"keep only runs with this {'/'.join(ONLY_KEYS)}; repeat it (same key: any of "
        "the names; different keys: all must hold)",
    )
    noise = parser.add_mutually_exclusive_group()
    noise.add_argument(
        "-q", "--quiet", action="store_true", help="no progress bars, warnings and errors only"
    )
    noise.add_argument(
        "-v", "--verbose", action="store_true", help="log every run's outcome and tracebacks"
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="run-study",
        description="Run mpcbench studies. With no study file, runs the bundled paper studies "
        f"({', '.join(PAPER_STUDIES)}). `run-study report RESULTS_DIR` re-renders a "
        "results folder from its run store without running anything.",
        epilog=EXIT_CODES,
        allow_abbrev=False,
    )
    parser.add_argument("studies", nargs="*", type=Path, help="study TOML files")
    parser.add_argument(
        "--results-dir",
        type=Path,
        default=Path("results"),
        help="folder that receives <study-name>/ (default: ./results)",
    )
    _common(parser)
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
    parser.add_argument(
        "--executor",
        choices=list(EXECUTORS),
        default="serial",
        help="where runs execute: "
        + "; ".join(f"{name}: {text}" for name, text in EXECUTORS.items())
        + ". Timing runs always run alone, one at a time",
    )
    parser.add_argument(
        "--workers", type=int, metavar="K", help="worker processes for --executor local/dask"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (--executor dask)",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="validate the files (their plants, controllers, scenarios and warnings) and "
        "print one line each; build, run and write nothing",
    )
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="list the runs with their keys and whether they are stored, run nothing",
    )
    parser.add_argument(
        "--list",
        action="store_true",
        help="list bundled studies, plants, controller types, QP backends (installed or "
        "missing), readings and executors, and exit",
    )
    parser.add_argument(
        "--list-readings",
        action="store_true",
        help="list the named readings of the relaxed weights and exit",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    return parser


def _report_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="run-study report",
        description="Re-render the tables, figures and manifest of a results folder from "
        "its run store (results/<study>/runs/), running nothing. The tables come out "
        "byte-identical to those the run wrote.",
        epilog=EXIT_CODES,
        allow_abbrev=False,
    )
    parser.add_argument("results", type=Path, metavar="RESULTS_DIR", help="e.g. results/paper_tape")
    _common(parser)
    return parser


def _load(path: Path) -> Loaded:
    """The file read once, its kind picked once, its spec validated (nothing built); an
    error names the file."""
    try:
        data, sha256 = read_file(path)
        name = kind_of(data, path)
        if name not in KINDS:
            raise InputError(f"{path}: kind: expected one of {list(KINDS)}, got {name!r}")
        kind = KINDS[name]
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
