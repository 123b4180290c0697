"""Reading recipe files: corpus profiles, manifest recipes and training phases are TOML.

One reader, so every recipe kind fails the same way: the file, what was wrong, what to do.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from gemnav_data.errors import GemNavDataError

RECIPES_DIR = Path(__file__).resolve().parent.parent / "recipes"


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """The table of a TOML file; ``what`` names the kind of file in the error messages."""
    path = Path(path)
    if not path.is_file():
        raise GemNavDataError(f"{path}: {what} not found (shipped ones are under {RECIPES_DIR})")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise GemNavDataError(f"{path}: {what} is not valid TOML: {exc}") from exc
