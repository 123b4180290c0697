"""``gemnav-eval``: offline validation of an adapter (or the untrained base) on manifest rows.

    gemnav-eval --adapter RUN --manifest M --frames F --out DIR [--model DIR] [--split val]
                [--limit N] [--history H] [--decode continuous|snapped|both] [--plot]
                [--manifest-ood M2 --frames-ood F2]
    gemnav-eval matrix --runs RUN ... --frames F --out DIR   # the paper's tables (tables.py)

Rows: the manifest's ``eval_subset`` (the fixed modality-balanced subset of its val split), or
with ``--split S`` every row of split S; ``--limit N`` draws a seeded sample of N of them
(``--seed``) balanced across goal modalities and robots: the rows are grouped by (modality,
robot), each group shuffled, and groups take turns, so a 24-row eval of a three-modality split
holds 8 of each. ``selection`` in metrics.json says what was evaluated. Each row is one greedy
generation through ``Policy.predict`` (the robot's code path, views loaded as in training by
``ManifestDataset``), read back in both decode modes at once. ``--history H`` evaluates with
an H-frame window whatever the adapter was trained with (the unmatched-window runs): history
indices become ``t - k*delta`` (k = H..1, clamped at 0, delta the manifest's history stride).
With ``--model`` and no ``--adapter`` the untrained base model is evaluated (its decode rate
is expected near zero; it is reported like any other).

Writes into ``--out`` (a new or empty folder; one holding anything, earlier results or a
user's files, only with ``--overwrite``): ``metrics.json``
(per set, decode mode and group: see ``metrics.py``), ``metrics.md`` (the paper's Table 1
layout), ``predictions.parquet`` (one row per evaluated manifest row and decode mode) and with
``--plot`` ``predictions_<set>.png`` (sample cards: view, true and predicted waypoints).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from gemnav_data.cliopts import HelpFormatter, add_dtype_device, add_version
from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import find_store, open_store, write_atomic
from gemnav_data.manifest import MODALITY_NAMES, N_WAYPOINTS, read_meta
from gemnav_data.progress import Progress
from gemnav_model.dataset import ManifestDataset, check_manifest
from gemnav_model.errors import GemNavModelError
from gemnav_model.generation import DECODE_MODES, Prediction
from gemnav_model.loading import model_fingerprint
from gemnav_model.metrics import COMBINED, evaluate_predictions, markdown_table
from gemnav_model.policy import Policy
from gemnav_model.run import refuse_out_inside_inputs

SET_ID, SET_OOD = "in_distribution", "ood"
SET_TITLES = {SET_ID: "In-distribution", SET_OOD: "Out-of-distribution"}
METRICS_JSON, METRICS_MD, PREDICTIONS = "metrics.json", "metrics.md", "predictions.parquet"
N_PLOT_CARDS = 12

PREDICTION_SCHEMA = pa.schema(
    [
        ("set", pa.string()),
        ("sample_id", pa.int64()),
        ("modality", pa.int8()),
        ("target", pa.string()),
        ("decode", pa.string()),
        ("pred_target", pa.string()),
        ("pred_waypoints", pa.list_(pa.float32(), 2 * N_WAYPOINTS)),
        ("raw_tokens", pa.list_(pa.int64())),
        ("raw_text", pa.string()),
    ]
)


@dataclass(frozen=True)
class EvalSet:
    name: str
    manifest: Path
    frames: Path


@dataclass
class SetResult:
    name: str
    dataset: ManifestDataset
    rows: np.ndarray  # dataset indices evaluated, in order
    predictions: list[Prediction]
    selection: str


def balanced_sample(strata: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Positions of ``n`` items drawn round-robin over the groups of ``strata`` (each group
    shuffled with ``seed``, groups in sorted order), returned sorted; all of them if fewer."""
    keys = np.asarray(strata, dtype=object)
    if n >= keys.size:
        return np.arange(keys.size)
    rng = np.random.default_rng([seed, 0xE7A1])
    groups = [rng.permutation(np.flatnonzero(keys == k)) for k in sorted(set(keys.tolist()))]
    picked: list[int] = []
    depth = 0
    while len(picked) < n:
        for g in groups:
            if depth < g.size and len(picked) < n:
                picked.append(int(g[depth]))
        depth += 1
    return np.sort(np.asarray(picked, np.int64))


def select_rows(
    df_split: np.ndarray,
    eval_subset: np.ndarray,
    split: str | None,
    limit: int | None,
    source: Path,
    modality: np.ndarray | None = None,
    robot: np.ndarray | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, str]:
    """Dataset indices to evaluate: the eval subset (default) or a whole split; with ``limit``
    a seeded sample balanced across (modality, robot) groups (``balanced_sample``)."""
    if split is None:
        rows, what = np.flatnonzero(eval_subset), "eval_subset"
    else:
        rows, what = np.flatnonzero(df_split == split), f"split={split}"
    if rows.size == 0:
        hint = "pass --split val for the whole val split" if split is None else "check --split"
        raise GemNavModelError(f"{source}: no rows in {what}; {hint}")
    if limit is not None and limit < rows.size:
        mod = np.zeros(len(df_split), np.int64) if modality is None else np.asarray(modality)
        rob = np.full(len(df_split), "", object) if robot is None else np.asarray(robot)
        strata = np.array([f"{mod[i]}|{rob[i]}" for i in rows], dtype=object)
        rows = rows[balanced_sample(strata, limit, seed)]
        counts: dict[str, int] = {}
        for i in rows:
            label = f"{MODALITY_NAMES.get(int(mod[i]), mod[i])}" + (f"/{rob[i]}" if rob[i] else "")
            counts[label] = counts.get(label, 0) + 1
        shown = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
        what += (
            f", seeded sample of {rows.size} balanced across modalities and robots "
            f"(--limit {limit}, seed {seed}: {shown})"
        )
    return rows, what


def run_set(
    policy: Policy,
    es: EvalSet,
    split: str | None,
    limit: int | None,
    history: int,
    progress: bool = True,
    seed: int = 0,
) -> SetResult:
    ds = ManifestDataset(
        es.manifest,
        es.frames,
        policy.processor,
        policy.token_map,
        crop=policy.crop,
        image_size=policy.image_size,
        split=None,
        history=None,
    )
    df = pd.read_parquet(es.manifest, columns=["split", "eval_subset"])
    rows, what = select_rows(
        df["split"].to_numpy(object),
        df["eval_subset"].to_numpy(bool),
        split,
        limit,
        es.manifest,
        ds.modality,
        ds.robot,
        seed,
    )
    if ds.history != history:
        if progress:
            print(
                f"gemnav-eval: {es.manifest.name} has h={ds.history}; evaluating with an "
                f"h={history} window "
                "(history indices recomputed)",
                file=sys.stderr,
            )
        ds.use_history_window(history)
    preds = []
    with Progress(len(rows), f"gemnav-eval {es.name}", "row", quiet=not progress) as bar:
        for i in rows:
            preds.append(policy.predict(ds.prompt_inputs(int(i))))
            bar.update(1)
    return SetResult(es.name, ds, rows, preds, what)


def set_metrics(res: SetResult, modes: Sequence[str]) -> dict[str, dict[str, Any]]:
    ds, rows = res.dataset, res.rows
    true = np.where(ds.has_wp[rows, None], ds.waypoints[rows], np.nan)
    kinds = np.array([p.kind for p in res.predictions], dtype=object)
    out = {}
    for mode in modes:
        pred = np.stack(
            [
                np.full(2 * N_WAYPOINTS, np.nan) if (w := p.waypoints(mode)) is None else w
                for p in res.predictions
            ]
        )
        out[mode] = evaluate_predictions(ds.modality[rows], ds.target[rows], true, kinds, pred)
    return out


def prediction_table(
    results: Sequence[SetResult], modes: Sequence[str], policy: Policy
) -> pa.Table:
    cols: dict[str, list[Any]] = {name: [] for name in PREDICTION_SCHEMA.names}
    for res in results:
        ds = res.dataset
        for i, p in zip(res.rows, res.predictions, strict=True):
            text = policy.token_text(p.tokens)
            for mode in modes:
                w = p.waypoints(mode)
                for k, v in (
                    ("set", res.name),
                    ("sample_id", int(ds.sample_id[i])),
                    ("modality", int(ds.modality[i])),
                    ("target", str(ds.target[i])),
                    ("decode", mode),
                    ("pred_target", p.kind),
                    ("pred_waypoints", None if w is None else [float(x) for x in w]),
                    ("raw_tokens", list(p.tokens)),
                    ("raw_text", text),
                ):
                    cols[k].append(v)
    return pa.Table.from_pydict(cols, schema=PREDICTION_SCHEMA)


def plot_cards(res: SetResult, path: Path, decode: str) -> None:
    """Sample cards: the current view as the model saw it, and the body-frame waypoints from
    above (x forward up, y left to the left): truth, continuous and snapped predictions, goal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds = res.dataset
    n = min(N_PLOT_CARDS, res.rows.size)
    cols = 3
    nrows = -(-n // cols)
    fig, axes = plt.subplots(
        nrows,
        2 * cols,
        figsize=(4.2 * cols, 2.4 * nrows),
        squeeze=False,
        gridspec_kw={"width_ratios": [1, 1.1] * cols},
    )
    for ax in axes.ravel():
        ax.set_axis_off()
    for k in range(n):
        i, p = int(res.rows[k]), res.predictions[k]
        ax_img, ax = axes[k // cols, 2 * (k % cols)], axes[k // cols, 2 * (k % cols) + 1]
        inputs = ds.prompt_inputs(i)
        ax_img.imshow(inputs.current_view)
        mod = MODALITY_NAMES[int(ds.modality[i])]
        ax_img.set_title(
            f"#{int(ds.sample_id[i])} {mod}{' flip' if ds.flip[i] else ''}", fontsize=7
        )
        ax.set_axis_on()
        ax.tick_params(labelsize=6)
        if ds.has_wp[i]:
            t = ds.waypoints[i].reshape(N_WAYPOINTS, 2)
            ax.plot(-t[:, 1], t[:, 0], "o-", color="tab:green", ms=3, lw=1, label="true")
        for w, style, label in (
            (p.continuous_m, "s-", "continuous"),
            (p.snapped_m, "x--", "snapped"),
        ):
            if w is not None:
                q = w.reshape(N_WAYPOINTS, 2)
                ax.plot(-q[:, 1], q[:, 0], style, ms=3, lw=1, label=label)
        if int(ds.modality[i]) in (4, 5):
            ax.plot(-ds.goal_xy[i, 1], ds.goal_xy[i, 0], "*", color="tab:red", ms=8, label="goal")
        ax.plot(0, 0, "^", color="k", ms=5)
        ax.set_title(f"{ds.target[i]} -> {p.kind}", fontsize=7)
        ax.set_xlabel("-y (m, right)", fontsize=6)
        ax.set_ylabel("x (m, forward)", fontsize=6)
        ax.set_aspect("equal", adjustable="datalim")
        if k == 0:
            ax.legend(fontsize=5, loc="best")
    fig.suptitle(
        f"{SET_TITLES.get(res.name, res.name)}: {res.selection} (waypoints decode: {decode})",
        fontsize=9,
    )
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


# --- command line ----------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--adapter", type=Path, help="RUN_DIR of gemnav-train (default: none: the untrained base)"
    )
    p.add_argument(
        "--model",
        type=Path,
        help="base checkpoint folder (default: the adapter's recorded one); "
        "without --adapter the untrained base is evaluated",
    )
    p.add_argument(
        "--manifest", type=Path, required=True, help="in-distribution manifest (e.g. SCAND)"
    )
    p.add_argument(
        "--frames", type=Path, required=True, help="its frame store: FRAMES/<corpus> or FRAMES"
    )
    p.add_argument(
        "--manifest-ood",
        type=Path,
        help="out-of-distribution manifest, e.g. TokenWalker (default: none)",
    )
    p.add_argument(
        "--frames-ood", type=Path, help="its frame store: FRAMES/<corpus> or FRAMES (default: none)"
    )
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument(
        "--split", help="evaluate every row of this split (default: the eval_subset rows)"
    )
    p.add_argument(
        "--limit",
        type=int,
        help="evaluate a seeded sample of N of the selected rows, balanced across goal "
        "modalities and robots (default: all)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the --limit sample")
    p.add_argument("--history", type=int, help="history window override (default: the adapter's h)")
    p.add_argument(
        "--decode",
        choices=(*DECODE_MODES, "both"),
        default="both",
        help="waypoint decoding: continuous (soft), snapped (bin centres) or both",
    )
    p.add_argument("--plot", action="store_true", help="write predictions_<set>.png sample cards")
    add_dtype_device(p)
    p.add_argument(
        "--baseline", action="store_true", help="no static cache / feature reuse (same tokens)"
    )
    p.add_argument(
        "--compile",
        choices=("auto", "on", "off"),
        default="auto",
        help="compile the decode step (auto: on CUDA only)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace results already in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _validate(args: argparse.Namespace) -> list[str]:
    problems = []
    if args.adapter is None and args.model is None:
        problems.append(
            "give --adapter RUN (and optionally --model DIR), "
            "or --model DIR alone for the untrained base"
        )
    if (args.manifest_ood is None) != (args.frames_ood is None):
        problems.append("--manifest-ood and --frames-ood go together")
    if args.limit is not None and args.limit < 1:
        problems.append(f"--limit must be >= 1, got {args.limit}")
    if args.history is not None and args.history < 0:
        problems.append(f"--history must be >= 0, got {args.history}")
    out = args.out
    named = (
        ("manifest", args.manifest),
        ("frame store", args.frames),
        ("OOD manifest", args.manifest_ood),
        ("OOD frame store", args.frames_ood),
        ("adapter run folder", args.adapter),
        ("model folder", args.model),
    )
    reads = [(what, path) for what, path in named if path is not None]
    try:
        refuse_out_inside_inputs(out, reads)
    except GemNavModelError as exc:
        problems.append(str(exc))
        return problems
    if out.exists() and not out.is_dir():
        problems.append(f"--out {out} exists and is not a folder")
    elif out.is_dir() and not args.overwrite and (entries := sorted(os.listdir(out))):
        if METRICS_JSON in entries:
            problems.append(
                f"--out {out} already holds {METRICS_JSON}; pass --overwrite to replace it"
            )
        else:
            shown = ", ".join(entries[:5]) + (f", ... ({len(entries)})" if entries[5:] else "")
            problems.append(
                f"--out {out} is not empty and is not a gemnav-eval folder (it holds {shown}); "
                f"gemnav-eval writes {METRICS_JSON}, {METRICS_MD}, {PREDICTIONS} and "
                "predictions_*.png there, replacing files of those names: pick a new or empty "
                "folder, or pass --overwrite to write into it anyway"
            )
    return problems


def run(args: argparse.Namespace) -> int:
    problems = _validate(args)
    if problems:
        raise GemNavModelError("; ".join(problems))
    for manifest, frames in ((args.manifest, args.frames), (args.manifest_ood, args.frames_ood)):
        if manifest is not None:  # the inputs before the model: a wrong path costs no load
            corpus = read_meta(manifest).get("frame_store", {}).get("corpus") or str(
                pq.read_table(manifest, columns=["corpus"]).column(0)[0]
            )
            open_store(find_store(frames, corpus))
    compile_flag = {"auto": None, "on": True, "off": False}[args.compile]
    for manifest in (args.manifest, args.manifest_ood):
        if manifest is not None:
            check_manifest(manifest)  # before the model is loaded
    policy = Policy.load(
        args.model,
        args.adapter,
        device=args.device,
        dtype=args.dtype,
        optimized=not args.baseline,
        compile=compile_flag,
        history=args.history,
    )
    sets = [EvalSet(SET_ID, args.manifest, args.frames)]
    if args.manifest_ood is not None:
        sets.append(EvalSet(SET_OOD, args.manifest_ood, args.frames_ood))
    modes = list(DECODE_MODES) if args.decode == "both" else [args.decode]
    if args.adapter is not None and args.model is None and policy.run_info is not None:
        base_path = Path(policy.run_info["base_model"]["path"])
        refuse_out_inside_inputs(args.out, [("adapter's base model folder", base_path)])
    results = [
        run_set(
            policy,
            es,
            args.split,
            args.limit,
            policy.history,
            progress=not args.quiet,
            seed=args.seed,
        )
        for es in sets
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    model_dir = Path(args.model) if args.model else Path(policy.run_info["base_model"]["path"])  # type: ignore[index]
    metrics: dict[str, Any] = {
        "adapter": None if args.adapter is None else str(args.adapter),
        "model": str(model_dir),
        "model_fingerprint": model_fingerprint(model_dir),
        "untrained_baseline": args.adapter is None,
        "history": policy.history,
        "trained_history": policy.trained_history,
        "crop": policy.crop,
        "image_size": policy.image_size,
        "decode_modes": modes,
        "device": str(policy.model.device),
        "optimized": policy.optimized,
        "sets": {},
    }
    table_in: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
    for res in results:
        per_mode = set_metrics(res, modes)
        corpora = sorted({str(c) for c in res.dataset.corpus[res.rows]})
        metrics["sets"][res.name] = {
            "manifest": str(sets[results.index(res)].manifest),
            "corpus": corpora,
            "selection": res.selection,
            "n_rows": int(res.rows.size),
            "decode": per_mode,
        }
        table_in[f"{SET_TITLES[res.name]} ({', '.join(corpora)})"] = per_mode
    what = f"untrained base {model_dir}" if args.adapter is None else str(args.adapter)
    title = (
        f"# gemnav-eval: {what}\n\n"
        f"history window h={policy.history} (trained h={policy.trained_history}), "
        f"crop {policy.crop}\n\n"
    )
    write_atomic(
        args.out / METRICS_JSON, lambda tmp: tmp.write_text(json.dumps(metrics, indent=1) + "\n")
    )
    markdown = title + markdown_table(table_in)
    write_atomic(args.out / METRICS_MD, lambda tmp: tmp.write_text(markdown))
    table = prediction_table(results, modes, policy)
    write_atomic(args.out / PREDICTIONS, lambda tmp: pq.write_table(table, tmp))
    if args.plot:
        for res in results:
            plot_cards(res, args.out / f"predictions_{res.name}.png", modes[0])
    print(title + markdown_table(table_in), end="")
    for line in decode_warnings(metrics, args.adapter is None):
        print(line, file=sys.stderr)
    return 0


# Below this fraction of rows decoded, an adapter is reported as not working.
LOW_DECODE_RATE = 0.5


def decode_warnings(metrics: dict[str, Any], untrained: bool) -> list[str]:
    """A warning per set whose outputs mostly do not parse (a table of n/a says nothing)."""
    out = []
    for name, s in metrics["sets"].items():
        c = next(iter(s["decode"].values()))[COMBINED]
        rate = c["decode_rate"] or 0.0
        if rate >= LOW_DECODE_RATE:
            continue
        hint = (
            "expected for the untrained base model"
            if untrained
            else "the adapter has not learned the output format: too few steps or too low a "
            "learning rate (check metrics.jsonl's loss), or a run trained with other tokens "
            "than this model's (check gemnav.json's token_map)"
        )
        out.append(
            f"gemnav-eval: WARNING: {name}: only {c['n_decoded']}/{c['n']} outputs "
            f"({100 * rate:.0f}%) decode to a trajectory or stop token, so ADE/FDE cover "
            f"{c['n_ade']} rows; {hint}"
        )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["matrix"]:  # gemnav-eval matrix: the paper's tables (tables.py)
        from gemnav_model.tables import matrix_main

        return matrix_main(argv[1:])
    parser = argparse.ArgumentParser(
        prog="gemnav-eval",
        description=__doc__.split("\n\n")[0],
        formatter_class=HelpFormatter,
    )
    add_version(parser)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except GemNavDataError as exc:  # GemNavModelError included
        print(f"gemnav-eval: error: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        print("gemnav-eval: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
