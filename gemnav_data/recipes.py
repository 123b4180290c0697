"""Reading recipe files: corpus profiles, manifest recipes and training phases are TOML.

One reader, so every recipe kind fails the same way: the file, what was wrong, what to do;
and one checker of settings (``check_settings``), driven by a config dataclass's annotations,
so that a wrong type, a string taken for a bool, NaN, infinity or an absurd value is an error
naming the key before any work starts.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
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


# A range (inclusive bounds; None = unbounded) a numeric setting must lie in.
Range = tuple[float | None, float | None]


def check_settings(cls: type, values: dict[str, Any],
                   ranges: dict[str, Range] | None = None) -> tuple[dict[str, Any], list[str]]:
    """Type- and range-check ``values`` against the fields of dataclass ``cls``.

    Driven by the field annotations: ``int`` (a bool is no int), ``float`` (an int is accepted;
    NaN and infinities never are), ``bool`` (true/false only: the string "no" is not false),
    ``str``, ``Literal[...]``, ``X | None``, ``tuple[T, ...]`` and ``tuple[T1, T2, ...]``
    (a TOML list is accepted and made a tuple). ``ranges`` bounds numbers (each element of a
    tuple). Returns the values that passed (lists made tuples, ints made floats where a float is
    meant; failing keys removed, so the caller can still check the rest) and every problem at
    once; keys that are not fields and annotations of other types are left alone (the caller
    reports unknown keys).
    """
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    ranges = ranges or {}
    out = dict(values)
    problems: list[str] = []
    for key, value in values.items():
        if key not in names:
            continue
        ok, clean, why = _check_value(value, hints[key], ranges.get(key))
        if ok:
            out[key] = clean
        else:
            del out[key]
            problems.append(f"{key} = {value!r}: {why}")
    return out, problems


def _check_value(value: Any, typ: Any, bounds: Range | None) -> tuple[bool, Any, str]:
    """(ok, value, why not) for one value of annotation ``typ``."""
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if origin in (types.UnionType, typing.Union):
        if value is None and type(None) in args:
            return True, None, ""
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _check_value(value, inner[0], bounds)
        return True, value, ""  # other unions: not checked here
    if origin is typing.Literal:
        if any(value == a and type(value) is type(a) for a in args):
            return True, value, ""
        return False, value, f"must be one of {list(args)}"
    if origin is tuple:
        if not isinstance(value, list | tuple):
            return False, value, f"must be a list ({_type_name(typ)})"
        elems = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else list(args)
        if len(elems) != len(value):
            return False, value, f"must have {len(elems)} values, got {len(value)}"
        clean = []
        for i, (v, t) in enumerate(zip(value, elems, strict=True)):
            ok, c, why = _check_value(v, t, bounds)
            if not ok:
                return False, value, f"element {i} ({v!r}) {why}"
            clean.append(c)
        return True, tuple(clean), ""
    if typ is bool:
        if isinstance(value, bool):
            return True, value, ""
        return False, value, "must be true or false (a string such as \"no\" is not false)"
    if typ is int or typ is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return False, value, f"must be a{'n integer' if typ is int else ' number'}"
        if typ is int and not isinstance(value, int):
            return False, value, "must be an integer"
        if not math.isfinite(value):
            return False, value, "must be a finite number (not NaN or infinite)"
        lo, hi = bounds or (None, None)
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            return False, value, f"must lie in [{_bound(lo, '-inf')}, {_bound(hi, 'inf')}]"
        return True, float(value) if typ is float else value, ""
    if typ is str:
        if isinstance(value, str):
            return True, value, ""
        return False, value, "must be a string"
    return True, value, ""


def _bound(x: float | None, unbounded: str) -> str:
    if x is None:
        return unbounded
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def _type_name(typ: Any) -> str:
    return str(typ).replace("typing.", "")
