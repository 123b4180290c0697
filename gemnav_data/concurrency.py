"""Runs at once and interrupts: one writer per output, quiet worker processes.

``store_lock`` holds an exclusive ``flock`` on a lock file inside the output for the whole run;
a second run into the same output exits at once with a message saying so (status 1), instead
of deleting the first run's temporary files. The lock goes with the process (kill -9
included), so a crashed run never leaves a stale lock behind.

``quiet_worker`` is the initializer of worker processes: on SIGINT (Ctrl-C reaches the whole
process group) a worker exits without printing a traceback; the main process alone reports
the interrupt and exits with status 130.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
from collections.abc import Iterator
from pathlib import Path

from gemnav_data.errors import EXIT_INTERRUPTED, EXIT_RUNTIME, GemNavDataError, write_failure


@contextlib.contextmanager
def store_lock(path: Path, command: str) -> Iterator[None]:
    """Hold the lock file ``path`` (created if absent, never written) for the ``with`` body."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise write_failure(path, exc) from exc
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise GemNavDataError(
                f"{path.parent}: another {command} is writing into this output (it holds "
                f"{path.name}); wait for it to finish, then rerun: completed parts are kept",
                exit_status=EXIT_RUNTIME,
            ) from None
        # The lock file is never written, so a rerun that has nothing to do rewrites nothing.
        yield
    finally:
        os.close(fd)  # releases the lock


def quiet_worker() -> None:
    """Worker-process initializer: SIGINT ends the worker without a traceback."""
    signal.signal(signal.SIGINT, _interrupted)


def _interrupted(signum: int, frame: object) -> None:
    # SystemExit, not KeyboardInterrupt: a worker waiting for work exits silently, a busy one
    # unwinds through its job's cleanup (finally blocks remove its temporary files).
    raise SystemExit(EXIT_INTERRUPTED)
