"""The one exception class of the data side.

Every message names the file (or setting) at fault, what was wrong, the value seen,
and what to do about it.
"""

from __future__ import annotations


class GemNavDataError(Exception):
    """A problem with input data, a setting or an output path; the message says what to do."""
