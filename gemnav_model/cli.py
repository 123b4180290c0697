"""Console scripts ``gemnav-train`` and ``gemnav-model``.

    gemnav-train --recipe recipes/train/chain/A.toml --history 0 --model MODEL_DIR \\
        --frames FRAMES --manifest-dir manifests --out runs/chain_h0/A [--steps N] [--resume]
    gemnav-model make-tiny DIR [--seed 0] [--overwrite]
    gemnav-model show-prompt --manifest M --frames F --row N [--model DIR] [--crop stretch]

Every ``TrainConfig`` field is a flag (``--lora-rank``, ``--init-adapter``, ...); flags override
the recipe. Errors print as ``gemnav-train: error: ...`` (one line, no traceback) and exit with
status 2 (usage) or 1 (runtime failure); an interrupt exits with 130.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, get_origin

from gemnav_data.cliopts import HelpFormatter, add_version, device_arg, dtype_arg
from gemnav_data.errors import GemNavDataError
from gemnav_data.manifest import MODALITY_NAMES

# Flag spellings that differ from the field name.
ALIASES = {"manifests": "--manifest", "mix_weights": "--mix"}
# Fields whose flag values are checked (and aliases resolved) by the shared vocabulary.
PARSERS: dict[str, Callable[[str], Any]] = {"dtype": dtype_arg, "device": device_arg}


def _train_parser() -> argparse.ArgumentParser:
    from gemnav_model.config import FIELD_TYPES, field_help

    p = argparse.ArgumentParser(
        prog="gemnav-train",
        description="Train one LoRA phase on a manifest mix.",
        formatter_class=HelpFormatter,
    )
    add_version(p)
    p.add_argument(
        "--recipe", help="training recipe TOML, keys: the flags below with _ (default: none)"
    )
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    p.add_argument("--overwrite", action="store_true", help="replace a run already in --out")
    helps = field_help()
    for name, typ in FIELD_TYPES.items():
        flag = ALIASES.get(name, "--" + name.replace("_", "-"))
        if get_origin(typ) is tuple:
            text = re.sub(
                r" \((default|required)", r"; repeat or comma-separate (\1", helps[name], count=1
            )
            p.add_argument(flag, dest=name, action="append", default=None, help=text)
        elif typ is bool:  # --x / --no-x: a string such as "no" is never taken as true
            p.add_argument(
                flag, dest=name, action=argparse.BooleanOptionalAction, default=None,
                help=helps[name],
            )
        else:
            conv: Callable[[str], Any] = PARSERS.get(name, typ)
            p.add_argument(flag, dest=name, type=conv, default=None, help=helps[name])
    return p


def train_main(argv: list[str] | None = None) -> int:
    args = _train_parser().parse_args(argv)
    try:
        from gemnav_model import config as configmod
        from gemnav_model.train import train

        recipe = configmod.read_recipe(args.recipe) if args.recipe else None
        flags = {k: v for k, v in vars(args).items() if k in configmod.FIELD_TYPES}
        for key in ("manifests", "mix_weights"):
            if flags.get(key) is not None:
                flags[key] = [x for item in flags[key] for x in item.split(",") if x]
        cfg = configmod.resolve(recipe, flags, source=args.recipe or "recipe")
        reads = [("recipe", args.recipe)] if args.recipe else []
        train(cfg, resume=args.resume, overwrite=args.overwrite, reads=reads)
    except GemNavDataError as exc:
        print(f"gemnav-train: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print("gemnav-train: interrupted; continue with --resume", file=sys.stderr)
        return 130
    return 0


def _model_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gemnav-model", description="Model utilities.", formatter_class=HelpFormatter
    )
    add_version(p)
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    t = sub.add_parser(
        "make-tiny",
        help="write a tiny random Gemma 4 checkpoint folder (tests, defaults)",
        formatter_class=HelpFormatter,
    )
    add_version(t, "gemnav-model make-tiny")
    t.add_argument("dir", type=Path, help="folder to write (config, weights, tokenizer)")
    t.add_argument("--seed", type=int, default=0, help="seed of the random weights")
    t.add_argument("--overwrite", action="store_true", help="replace a checkpoint already in DIR")
    s = sub.add_parser(
        "show-prompt",
        help="print what the model sees for one manifest row, and its target",
        formatter_class=HelpFormatter,
    )
    add_version(s, "gemnav-model show-prompt")
    s.add_argument("--manifest", required=True, type=Path, help="manifest .parquet file")
    s.add_argument(
        "--frames", required=True, type=Path, help="frame store: FRAMES/<corpus> or FRAMES"
    )
    s.add_argument(
        "--row", required=True, type=int, help="row number in the manifest file, 0-based"
    )
    s.add_argument(
        "--model", type=Path, help="Gemma 4 folder whose tokenizer to use (default: the tiny one)"
    )
    s.add_argument(
        "--crop", default="stretch", choices=("stretch", "top", "center"), help="crop mode"
    )
    s.add_argument(
        "--max-soft-tokens",
        type=int,
        default=None,
        help="image-token budget 70|140|280|560|1120 (default: the model folder's)",
    )
    return p


def show_prompt(args: argparse.Namespace) -> str:
    from gemnav_model.dataset import ManifestDataset
    from gemnav_model.loading import load_processor
    from gemnav_model.prompt import display, encode
    from gemnav_model.tiny import make_tiny
    from gemnav_model.tokens import BIN_CENTRES_M, TokenMap

    with tempfile.TemporaryDirectory() as tmp:
        model_dir = args.model or make_tiny(Path(tmp) / "tiny")
        processor = load_processor(model_dir, max_soft_tokens=args.max_soft_tokens)
    tm = TokenMap.from_tokenizer(processor.tokenizer)
    ds = ManifestDataset(args.manifest, args.frames, processor, tm, crop=args.crop, split=None)
    i = args.row
    if not 0 <= i < len(ds):
        raise GemNavDataError(f"{args.manifest}: row {i} out of range (0..{len(ds) - 1})")
    ids = ds.target_ids(i)
    ex = encode(ds.prompt_inputs(i), tm, processor, ids)
    m = int(ds.modality[i])
    n_all = int(ex["input_ids"].numel())
    lines = [
        f"manifest {args.manifest} row {i}: sample_id {ds.sample_id[i]}, "
        f"{ds.corpus[i]}/{ds.traj[i]} t={ds.t[i]}, history {ds.hist[i].tolist()}, "
        f"modality {m} ({MODALITY_NAMES[m]}), goal {ds.goal_traj[i]} t={ds.goal_t[i]}, "
        f"target {ds.target[i]}, flip {bool(ds.flip[i])}, crop {args.crop}",
        f"{n_all} tokens ({n_all - len(ids)} prompt, {len(ids)} target), "
        f"{ex['pixel_values'].shape[0]} images",
        "=" * 72,
        display(ex["input_ids"], processor.tokenizer, ex["labels"]),
    ]
    lookup = tm.bin_of_id()
    names = {
        tm.role_id(n): f"<{n}>"
        for n in ("bot_traj", "eot_traj", "goal_reached", "goal_unreachable")
    }
    readable = [
        names.get(int(t), f"{BIN_CENTRES_M[lookup[int(t)]]:+.3f}m" if int(t) in lookup else "?")
        for t in ids
    ]
    lines.append("as values: " + " ".join(readable))
    return "\n".join(lines)


def model_main(argv: list[str] | None = None) -> int:
    args = _model_parser().parse_args(argv)
    try:
        if args.verb == "make-tiny":
            from gemnav_model.tiny import make_tiny

            out = make_tiny(args.dir, seed=args.seed, overwrite=args.overwrite)
            print(f"gemnav-model: wrote tiny Gemma 4 checkpoint to {out}")
        else:
            print(show_prompt(args))
    except GemNavDataError as exc:
        print(f"gemnav-model {args.verb}: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print(f"gemnav-model {args.verb}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(model_main())
