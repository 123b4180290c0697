"""The one exception class of the data side, and the exit statuses of every command.

Every message names the file (or setting) at fault, what was wrong, the value seen,
and what to do about it. ``exit_status`` says what kind of failure it is: ``EXIT_USAGE`` (a bad
flag, setting, input file or output path: the user must change the command) or
``EXIT_RUNTIME`` (the command was right but could not finish: a full disk, a busy output).
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class GemNavDataError(Exception):
    """A problem with input data, a setting or an output path; the message says what to do."""

    def __init__(self, message: str, *, exit_status: int = EXIT_USAGE) -> None:
        super().__init__(message)
        self.exit_status = exit_status


def write_failure(path: object, exc: OSError) -> GemNavDataError:
    """The one-line error of a failed write (ENOSPC, EFBIG from ``ulimit -f``, EACCES ...)."""
    cause = exc.strerror or str(exc)
    return GemNavDataError(
        f"{path}: cannot write ({cause}); free disk space or raise the file size limit "
        "(ulimit -f), then rerun the same command: finished parts are kept",
        exit_status=EXIT_RUNTIME,
    )
