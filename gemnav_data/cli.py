"""``gemnav-data``: one sub-command per pipeline stage.

Each command lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int`` (the exit status). Modules are imported only when their command runs,
so ``gemnav-data --help`` is instant and needs nothing heavy.

Exit status of every command: 0 done, 1 runtime failure (a write failed, the output is busy,
some recordings were skipped), 2 usage error (a bad flag, setting, input or output path),
130 interrupted. Errors are one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from gemnav_data.cliopts import HelpFormatter, add_version
from gemnav_data.errors import EXIT_INTERRUPTED, EXIT_RUNTIME, GemNavDataError

# command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": (
        "gemnav_data.synthetic.synth",
        "write synthetic SCAND-/TokenWalker-like recordings",
    ),
    "extract": ("gemnav_data.extract", "recordings -> frame store of synced images and poses"),
    "split": ("gemnav_data.splitlist", "write a stratified val list (pins a split)"),
    "build": ("gemnav_data.build", "frame store -> Parquet manifest"),
    "inspect": ("gemnav_data.inspection", "summarise (and plot) a manifest"),
    "validate": ("gemnav_data.validation", "recompute every manifest row from the frame store"),
    "audit": ("gemnav_data.audit", "leak report: shared routes, near-duplicate and copied frames"),
    "export": ("gemnav_data.export", "frame store -> GNM/ViNT/NoMaD layout or HF dataset"),
}


def _parser(selected: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="gemnav-data", description=__doc__.splitlines()[0],
                                     formatter_class=HelpFormatter)
    add_version(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=HelpFormatter)
        add_version(p, f"gemnav-data {name}")
        if name == selected:
            importlib.import_module(module).add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in argv if not a.startswith("-")), None)
    if selected not in COMMANDS:
        selected = None
    args = _parser(selected).parse_args(argv)
    module = importlib.import_module(COMMANDS[args.command][0])
    try:
        return int(module.run(args))
    except GemNavDataError as exc:
        print(f"gemnav-data {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except OSError as exc:  # an I/O failure no module turned into a message: still one line
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"gemnav-data {args.command}: error: {where}{exc.strerror or exc}",
              file=sys.stderr)
        return EXIT_RUNTIME
    except KeyboardInterrupt:
        print(f"gemnav-data {args.command}: interrupted; rerun the same command to finish "
              "(completed parts are kept)", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
