"""`run-study` and `python -m mpcbench`: SIGINT is blocked here, before the first import
creates a thread (BLAS, OpenMP pools), so every thread of the process inherits the block
and no C solver's own handler (OSQP installs one while it solves) can take a Ctrl-C, stop
early and hand back an answer that the benchmark would record.

`main` answers `--help`, `--version` and a bad option from mpcbench.usage alone, before
the runner, CasADi and the solvers are imported (seconds). Every other command runs
under the watcher of mpcbench.signals, which takes SIGINT: a Ctrl-C stops the command
within a second wherever it is (loading a plant file, building, running, writing), with
exit code 130, one line on stderr, and every finished run kept in the run store.
"""

import signal

if hasattr(signal, "pthread_sigmask"):
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

import sys  # noqa: E402

from mpcbench.signals import watching  # noqa: E402
from mpcbench.usage import EXIT_INTERRUPTED, EXIT_OK, INTERRUPTED, parse, version_line  # noqa: E402


def main() -> int:
    argv = sys.argv[1:]
    args, command = parse(argv)
    if command == "run" and args.version:
        print(version_line())
        return EXIT_OK
    with watching(f"run-study: {INTERRUPTED}", EXIT_INTERRUPTED):
        from mpcbench import cli  # the runner: imported only for a command that needs it

        return cli.run(args, command)


if __name__ == "__main__":
    raise SystemExit(main())
