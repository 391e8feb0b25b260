"""`run-study` and `python -m mpcbench`: SIGINT is blocked here, before the first import
creates a thread (BLAS, OpenMP pools), so every thread of the process inherits the block.

`main` keeps it blocked for the whole command and takes a Ctrl-C at safe points
(mpcbench.signals). Without this, a thread created at import would keep SIGINT
unblocked, and a C solver's own handler (OSQP installs one while it solves) could take
a Ctrl-C there, stop early and hand back an answer that the benchmark would record.
"""

import signal

if hasattr(signal, "pthread_sigmask"):
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})

from mpcbench.cli import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
