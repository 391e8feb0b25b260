"""`run-study [STUDY.toml ...]`: run studies and write results/<name>/."""

from __future__ import annotations

import argparse
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

from mpcbench import robustness, scaling
from mpcbench.errors import InputError
from mpcbench.formulations.relaxed import DEFAULT_STUDY_READING, READINGS
from mpcbench.report import metrics_frame, write_suite_results
from mpcbench.robustness import Robustness
from mpcbench.run import run_study
from mpcbench.scaling import Scaling
from mpcbench.study import Study, Suite, Timing, check_timing, load_study_or_suite

STUDIES_DIR = Path(__file__).resolve().parent.parent / "studies"
PAPER_STUDIES = ("paper_tape.toml", "paper_jet.toml")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="run-study",
        description="Run mpcbench studies. With no study file, runs the bundled paper studies "
        f"({', '.join(PAPER_STUDIES)}).",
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
    args = parser.parse_args(argv)

    if args.list_readings:
        for name, (_, description) in READINGS.items():
            marker = " (bundled studies' default)" if name == DEFAULT_STUDY_READING else ""
            print(f"{name:24s} {description}{marker}")
        return 0
    paths = args.studies or [STUDIES_DIR / name for name in PAPER_STUDIES]
    try:
        loaded = [_load(path) for path in paths]
    except InputError as exc:
        print(f"run-study: error: {exc}", file=sys.stderr)
        return 2
    for item in loaded:
        if isinstance(item, Scaling):
            _run_scaling(item, args)
            continue
        if isinstance(item, Robustness):
            frame = robustness.run_robustness(item, log=not args.quiet)
            out = robustness.write_robustness(item, frame, args.results_dir / item.name)
            print(f"\n{item.name} -> {out}")
            print(robustness.summary_markdown(item, frame))
            continue
        timing = _timing(item.timing, args.repeat, args.warmup)
        if timing is None:
            return 2
        suite = item if isinstance(item, Suite) else None
        parts = []
        for study in item.studies if isinstance(item, Suite) else (item,):
            for warning in study.warnings:
                print(f"run-study: warning: {warning}", file=sys.stderr)
            results = run_study(study, log=not args.quiet, timing=timing)
            parts.append((replace(study, timing=timing), results))
        if suite is not None:
            suite = replace(suite, timing=timing)
        out = write_suite_results(suite, parts, args.results_dir / item.name)
        results = [r for _, rs in parts for r in rs]
        frame = metrics_frame(results)
        columns = [
            c
            for c in (
                "plant",
                "scenario",
                "controller",
                "solver",
                "status",
                "iae_y1",
                "iae_y2",
                "max_viol_y",
                "max_viol_u",
                "step_us_median",
            )
            if c in frame
        ]
        print(f"\n{item.name} -> {out}")
        print(frame[columns].to_string(index=False))
    return 0


def _load(path: Path) -> Study | Suite | Scaling | Robustness:
    """A study, a suite of studies, a scaling benchmark (`kind = "scaling"`) or a
    robustness audit (`kind = "robustness"`)."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        data = {}  # load_study_or_suite gives the precise error
    if scaling.is_scaling_file(data):
        return scaling.load_scaling(path)
    if robustness.is_robustness_file(data):
        return robustness.load_robustness(path)
    return load_study_or_suite(path)


def _run_scaling(spec: Scaling, args: argparse.Namespace) -> None:
    timing = {**spec.timing}
    if args.repeat is not None:
        timing["repeat"] = args.repeat
    if args.warmup is not None:
        timing["warmup_steps"] = args.warmup
    spec = replace(spec, timing=timing)
    frame, _ = scaling.run_scaling(spec, log=not args.quiet)
    out = scaling.write_scaling(spec, frame, args.results_dir / spec.name)
    print(f"\n{spec.name} -> {out}")
    print(scaling.growth_exponents(frame).to_string(index=False))


def _timing(default: Timing, repeat: int | None, warmup: int | None) -> Timing | None:
    timing = Timing(
        warmup_steps=default.warmup_steps if warmup is None else warmup,
        repeat=default.repeat if repeat is None else repeat,
    )
    try:
        check_timing(timing, "run-study --repeat/--warmup")
    except InputError as exc:
        print(f"run-study: error: {exc}", file=sys.stderr)
        return None
    return timing


if __name__ == "__main__":
    raise SystemExit(main())
