"""Output paths never destroy inputs; input paths never escape their folder.

Every command that writes calls ``refuse_output_over_inputs`` with what it reads before any work
starts: an output that is an input (the same file, through a symlink or a hard link too) or lies
inside an input folder is refused, ``--overwrite`` or not. ``extract`` also refuses recordings
that lie inside its own output (``refuse_inputs_inside_output``).

``file_inside`` resolves a path named by a data file (the ``image`` column of a pose table)
inside the folder holding it, symlinks included, so a table can never read ``../x`` or
``/etc/shadow``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from gemnav_data.errors import GemNavDataError

# (what it is, path): e.g. ("frame store", "data/frames/scand"); a None path is skipped.
Inputs = Iterable[tuple[str, str | os.PathLike[str] | None]]


def _real(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.realpath(os.path.abspath(path)))


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def refuse_output_over_inputs(out: str | os.PathLike[str], inputs: Inputs,
                              flag: str = "--out") -> None:
    """Raise if ``out`` is one of ``inputs`` or lies inside one of them (a folder).

    Paths are compared after resolving symlinks; existing files are also compared by inode,
    so a hard link to an input is refused too.
    """
    real_out = _real(out)
    for what, given in inputs:
        if given is None or str(given) == "":
            continue
        real_in = _real(given)
        same = real_out == real_in or _same_file(Path(out), Path(given))
        if same or real_out.is_relative_to(real_in):
            where = "is" if same else "lies inside"
            raise GemNavDataError(
                f"{flag} {out} {where} the {what} {given}, which this command reads: writing "
                f"there would destroy it (--overwrite does not change this); choose a {flag} "
                "outside every input"
            )


def refuse_inputs_inside_output(out: str | os.PathLike[str], inputs: Inputs,
                                flag: str = "--out") -> None:
    """Raise if one of ``inputs`` is ``out`` or lies inside it (an output read as an input)."""
    real_out = _real(out)
    for what, given in inputs:
        if given is None:
            continue
        real_in = _real(given)
        if real_in == real_out or real_in.is_relative_to(real_out):
            raise GemNavDataError(
                f"{what} {given} lies inside {flag} {out}: the command would read what it "
                f"writes; move the input out of {out} or choose another {flag}"
            )


def file_inside(root: Path, name: str) -> Path:
    """``root / name`` resolved, symlinks included; ValueError unless it stays inside ``root``.

    ``name`` must be a relative path; the resolved file may lie anywhere under ``root``.
    """
    if not name or os.path.isabs(name) or "\x00" in name:
        raise ValueError(f"{name!r} is not a relative path inside the folder")
    real_root = _real(root)
    real = _real(real_root / name)
    if not real.is_relative_to(real_root) or real == real_root:
        raise ValueError(f"{name!r} resolves to {real}, outside the folder {real_root}")
    return real
