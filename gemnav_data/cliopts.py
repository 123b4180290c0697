"""One vocabulary for every command line: ``--version``, ``--dtype``, ``--device``, help layout.

Every console script (``gemnav-data``, ``gemnav-train``, ``gemnav-eval``, ``gemnav-model``,
``gemnav-bench``) builds its parsers with :class:`HelpFormatter` and :func:`add_version`, and
takes ``--dtype`` / ``--device`` through :func:`add_dtype_device` (or the parsers below), so a
flag means the same thing, with the same spellings, everywhere. Imports nothing heavy: the data
side must run without torch.
"""

from __future__ import annotations

import argparse
import re
import sys
from importlib import metadata

DTYPES = ("auto", "float32", "bfloat16")
DTYPE_ALIASES = {"fp32": "float32", "bf16": "bfloat16"}
DTYPE_HELP = "auto (bfloat16 on a GPU, float32 on the CPU) | float32 (fp32) | bfloat16 (bf16)"
DEVICE_HELP = "auto (cuda when torch sees a GPU, else cpu) | cpu | cuda | cuda:N"


def package_version() -> str:
    """The installed ``gemnav`` distribution's version (the source tree's when not installed)."""
    try:
        return metadata.version("gemnav")
    except metadata.PackageNotFoundError:
        from gemnav_data import __version__

        return __version__


def version_text(prog: str) -> str:
    """What ``--version`` prints: the package version and the manifest schema version."""
    from gemnav_data.manifest import READABLE_VERSIONS, SCHEMA_VERSION

    older = [v for v in READABLE_VERSIONS if v != SCHEMA_VERSION]
    reads = f", reads v{', v'.join(map(str, older))}" if older else ""
    return f"{prog} {package_version()} (manifest schema v{SCHEMA_VERSION}{reads})"


class _Version(argparse.Action):
    """``--version``, its text computed only when asked for (``--help`` stays light)."""

    def __init__(self, option_strings: list[str], dest: str, prog: str = "", **kw: object) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="print the package and manifest schema versions, then exit")
        self.prog = prog

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        parser._print_message(version_text(self.prog or parser.prog) + "\n", sys.stdout)
        parser.exit()


def add_version(parser: argparse.ArgumentParser, prog: str | None = None) -> None:
    parser.add_argument("--version", action=_Version, prog=prog or "")


def plain(text: str) -> str:
    """Help text without reStructuredText literals (the docstrings' ``name`` is name)."""
    return re.sub(r"``([^`]+)``", r"\1", text)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions kept as written; every option's help ends with its default.

    A help text that already names its default ("default ...") is left alone; flags
    (store_true) and required options have none to show. reST literals are shown plain.
    """

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return super()._fill_text(plain(text), width, indent)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = plain(action.help or "")
        if (
            action.option_strings
            and not action.required
            and action.default is not None
            and action.default is not False
            and action.default != argparse.SUPPRESS
            and "default" not in text
            and not isinstance(action, _Version | argparse._HelpAction)
        ):
            shown = action.default
            if isinstance(shown, list | tuple):
                shown = ",".join(map(str, shown))
            text = f"{text} (default: {shown})".strip()
        return text


def dtype_arg(text: str) -> str:
    """``--dtype`` value: auto, float32 or bfloat16; fp32 and bf16 are the same names."""
    value = DTYPE_ALIASES.get(text, text)
    if value not in DTYPES:
        raise argparse.ArgumentTypeError(
            f"{text!r}: use auto, float32 (fp32) or bfloat16 (bf16)"
        )
    return value


def device_arg(text: str) -> str:
    """``--device`` value: auto, cpu, cuda or cuda:N."""
    if text in ("auto", "cpu", "cuda") or re.fullmatch(r"cuda:\d+", text):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: use auto, cpu, cuda or cuda:N")


def add_dtype_device(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    parser.add_argument(
        "--device", type=device_arg, default="auto", metavar="DEVICE",
        help=f"{DEVICE_HELP} (default: auto)",
    )
    parser.add_argument(
        "--dtype", type=dtype_arg, default="auto", metavar="DTYPE",
        help=f"{DTYPE_HELP} (default: auto)",
    )

