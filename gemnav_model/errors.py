"""The one exception class of the model side.

It derives from the data side's ``GemNavDataError`` so that a command catching either prints the
same kind of message; every message names the file or setting at fault, the value seen and what
to do about it.
"""

from __future__ import annotations

from gemnav_data.errors import GemNavDataError


class GemNavModelError(GemNavDataError):
    """A problem with a model folder, tokenizer, adapter, recipe or run folder."""
