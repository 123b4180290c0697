"""``gemnav-eval matrix``: the evaluation matrix of a chain's endpoints and the paper's tables.

    gemnav-eval matrix --runs runs/chain_h0_stretch/C2 runs/chain_h2_stretch/C2 ... \\
        --manifest-dir manifests --frames FRAMES [--frames-ood FRAMES_OOD] --out DIR \\
        [--manifest 'scand_d_h{h}_m111.parquet'] [--manifest-ood 'tokenwalker_d_h{h}_m111.parquet']
        [--windows 0,2,4] [--limit N] [--seed 0] [--split S] [--overwrite]

Every run is evaluated on the in-distribution and the out-of-distribution manifest of its own
history depth (``{h}`` in the names is the run's trained h), in both decode modes, with its
matched history window and with each other window of ``--windows`` (the unmatched-window runs:
history indices recomputed, ``ManifestDataset.use_history_window``); rows are selected as
``gemnav-eval`` selects them (``--limit N``: the seeded modality- and robot-balanced sample).
It writes into ``--out``:

- ``matrix.json``: one cell per (run, window, set) with its selection and the full metrics
  blocks of ``metrics.py`` (both decode modes, per modality and combined);
- ``tables.md``: Table 1 (per-modality ADE and stop accuracy, matched window, continuous
  decoding) for each run, the history-depth table (combined ADE in-distribution and OOD per
  trained h, matched window) with the matched/unmatched window grid, and the decode-mode table
  (pose, ego+pose, ego and combined ADE and pose FDE, in-distribution, matched window), then the
  FDE and output-count table of ``gemnav-eval`` for every matched cell;
- ``tables.json``: the numbers of those tables.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import write_atomic
from gemnav_model.dataset import check_manifest
from gemnav_model.errors import GemNavModelError
from gemnav_model.evaluate import (
    LOW_DECODE_RATE,
    SET_ID,
    SET_OOD,
    SET_TITLES,
    EvalSet,
    run_set,
    set_metrics,
)
from gemnav_model.generation import DECODE_MODES
from gemnav_model.metrics import COMBINED, GROUPS, markdown_table
from gemnav_model.run import read_run_info, refuse_out_inside_inputs

MATRIX_JSON, TABLES_MD, TABLES_JSON = "matrix.json", "tables.md", "tables.json"
DEFAULT_ID = "scand_d_h{h}_m111.parquet"
DEFAULT_OOD = "tokenwalker_d_h{h}_m111.parquet"
GROUP_TITLES = {"pose": "Pose", "ego+pose": "Ego+Pose", "ego": "Ego", COMBINED: "Combined"}


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def run_matrix(args: argparse.Namespace) -> dict[str, Any]:
    from gemnav_model.policy import Policy

    cells: list[dict[str, Any]] = []
    depths = {run: int(read_run_info(run)["history"]) for run in args.runs}
    for h in depths.values():  # every manifest is checked before a model is loaded
        check_manifest(args.manifest_dir / args.manifest.format(h=h))
        if args.frames_ood is not None:
            check_manifest(args.manifest_dir / args.manifest_ood.format(h=h))
    for run in args.runs:
        trained_h = depths[run]
        base = Policy.load(
            args.model, run, device=args.device, dtype=args.dtype, compile=False, history=None
        )
        name = f"{Path(run).parent.name}/{Path(run).name}"
        sets = [EvalSet(SET_ID, args.manifest_dir / args.manifest.format(h=trained_h), args.frames)]
        if args.frames_ood is not None:
            ood = args.manifest_dir / args.manifest_ood.format(h=trained_h)
            sets.append(EvalSet(SET_OOD, ood, args.frames_ood))
        windows = [trained_h, *(w for w in args.windows if w != trained_h)]
        for w in windows:
            policy = base.variant(optimized=True, compile=False, history=w)
            for es in sets:
                if not args.quiet:
                    print(
                        f"gemnav-eval matrix: {name} (h={trained_h}) window {w} "
                        f"{es.name}: {es.manifest.name}",
                        file=sys.stderr,
                        flush=True,
                    )
                res = run_set(policy, es, args.split, args.limit, w, progress=False, seed=args.seed)
                cells.append(
                    {
                        "run": str(run),
                        "run_name": name,
                        "trained_history": trained_h,
                        "window": w,
                        "matched": w == trained_h,
                        "set": es.name,
                        "manifest": str(es.manifest),
                        "selection": res.selection,
                        "n_rows": int(res.rows.size),
                        "decode": set_metrics(res, DECODE_MODES),
                    }
                )
    return {
        "runs": [str(r) for r in args.runs],
        "windows": sorted({c["window"] for c in cells}),
        "limit": args.limit,
        "seed": args.seed,
        "cells": cells,
    }


def _cell(
    cells: list[dict[str, Any]], run: str, window: int, set_name: str
) -> dict[str, Any] | None:
    for c in cells:
        if c["run"] == run and c["window"] == window and c["set"] == set_name:
            return c
    return None


def tables(matrix: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """The markdown of ``tables.md`` and the numbers of ``tables.json``."""
    cells = matrix["cells"]
    runs = matrix["runs"]
    trained = {c["run"]: c["trained_history"] for c in cells}
    names = {c["run"]: c["run_name"] for c in cells}
    md: list[str] = ["# GemNav evaluation tables", ""]
    md.append(
        f"Rows per cell: {'all selected' if matrix['limit'] is None else matrix['limit']} "
        f"(seed {matrix['seed']}); see matrix.json for each cell's selection."
    )
    out: dict[str, Any] = {"table1": [], "history_depth": [], "windows": [], "decode_mode": []}

    md += ["", "## Table 1: per-modality ADE (m), matched window, continuous decoding", ""]
    md += ["| Checkpoint | Split | Pose | Ego+Pose | Ego | Combined | Stop Accuracy |"]
    md += ["|---|---|---|---|---|---|---|"]
    for run in runs:
        for set_name in (SET_ID, SET_OOD):
            c = _cell(cells, run, trained[run], set_name)
            if c is None:
                continue
            g = c["decode"]["continuous"]
            comb = g[COMBINED]
            stop = f"{comb['stop_correct']}/{comb['stop_n']}"
            md.append(
                f"| {names[run]} (h={trained[run]}) | {SET_TITLES[set_name]} | "
                + " | ".join(_fmt(g[k]["ade_m"]) for k in GROUPS)
                + f" | {stop} |"
            )
            out["table1"].append(
                {
                    "run": run,
                    "history": trained[run],
                    "set": set_name,
                    **{f"ade_{k}": g[k]["ade_m"] for k in GROUPS},
                    "stop_correct": comb["stop_correct"],
                    "stop_n": comb["stop_n"],
                }
            )

    md += ["", "## History depth: combined ADE (m) at the chain endpoint, matched window", ""]
    md += ["| Checkpoint | In-distribution ADE | OOD ADE |", "|---|---|---|"]
    for run in runs:
        ade = {}
        for set_name in (SET_ID, SET_OOD):
            c = _cell(cells, run, trained[run], set_name)
            ade[set_name] = None if c is None else c["decode"]["continuous"][COMBINED]["ade_m"]
        md.append(
            f"| h = {trained[run]} ({names[run]}) | {_fmt(ade[SET_ID])} | {_fmt(ade[SET_OOD])} |"
        )
        out["history_depth"].append(
            {"run": run, "history": trained[run], "ade_id": ade[SET_ID], "ade_ood": ade[SET_OOD]}
        )

    windows = matrix["windows"]
    md += ["", "## Matched and unmatched history windows: combined ADE (m), in-dist / OOD", ""]
    md += ["| Trained h | " + " | ".join(f"window {w}" for w in windows) + " |"]
    md += ["|---|" + "---|" * len(windows)]
    for run in runs:
        row = []
        for w in windows:
            pair = []
            for set_name in (SET_ID, SET_OOD):
                c = _cell(cells, run, w, set_name)
                v = None if c is None else c["decode"]["continuous"][COMBINED]["ade_m"]
                pair.append(v)
                if c is not None:
                    out["windows"].append(
                        {
                            "run": run,
                            "history": trained[run],
                            "window": w,
                            "set": set_name,
                            "matched": w == trained[run],
                            "ade_combined": v,
                        }
                    )
            mark = " (matched)" if w == trained[run] else ""
            row.append(f"{_fmt(pair[0])} / {_fmt(pair[1])}{mark}")
        md.append(f"| h = {trained[run]} ({names[run]}) | " + " | ".join(row) + " |")

    md += ["", "## Decode mode: in-distribution, matched window", ""]
    md += [
        "| Checkpoint | Decode mode | Pose ADE | Ego+Pose ADE | Ego ADE | Combined ADE | Pose FDE |"
    ]
    md += ["|---|---|---|---|---|---|---|"]
    for run in runs:
        c = _cell(cells, run, trained[run], SET_ID)
        if c is None:
            continue
        for mode in DECODE_MODES:
            g = c["decode"][mode]
            label = "bin-snapped (greedy)" if mode == "snapped" else "continuous (expectation)"
            md.append(
                f"| {names[run]} (h={trained[run]}) | {label} | "
                + " | ".join(_fmt(g[k]["ade_m"]) for k in GROUPS)
                + f" | {_fmt(g['pose']['fde_m'])} |"
            )
            out["decode_mode"].append(
                {
                    "run": run,
                    "history": trained[run],
                    "decode": mode,
                    **{f"ade_{k}": g[k]["ade_m"] for k in GROUPS},
                    "fde_pose": g["pose"]["fde_m"],
                }
            )

    md += ["", "## Every matched cell: FDE and output counts (both decode modes)", ""]
    detail = {}
    for run in runs:
        for set_name in (SET_ID, SET_OOD):
            c = _cell(cells, run, trained[run], set_name)
            if c is not None:
                detail[f"{names[run]} {SET_TITLES[set_name]}"] = c["decode"]
    md.append(markdown_table(detail) if detail else "(no cells)")
    return "\n".join(md).rstrip() + "\n", out


def add_matrix_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="chain endpoint run folders")
    p.add_argument("--manifest-dir", type=Path, default=Path("manifests"))
    p.add_argument("--manifest", default=DEFAULT_ID, help="in-distribution manifest, {h}: run's h")
    p.add_argument("--manifest-ood", default=DEFAULT_OOD, help="OOD manifest, {h}: the run's h")
    p.add_argument("--frames", type=Path, required=True, help="in-distribution frame store")
    p.add_argument("--frames-ood", type=Path, help="OOD frame store (without it: no OOD set)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--model", type=Path, help="base model folder (default: each run's recorded)")
    p.add_argument(
        "--windows",
        type=lambda s: [int(x) for x in s.split(",") if x.strip()],
        default=[0, 2, 4],
        help="history windows each run is also evaluated with (its own h is always included)",
    )
    p.add_argument("--split", help="evaluate every row of this split instead of the eval_subset")
    p.add_argument("--limit", type=int, help="seeded balanced sample of N rows per cell")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--dtype", default="auto")
    p.add_argument("--overwrite", action="store_true", help="replace tables already in --out")
    p.add_argument("--quiet", action="store_true")


def _check(args: argparse.Namespace) -> None:
    problems = []
    if args.limit is not None and args.limit < 1:
        problems.append(f"--limit must be >= 1, got {args.limit}")
    if any(w < 0 or w > 64 for w in args.windows):
        problems.append(f"--windows must be depths 0..64, got {args.windows}")
    for pattern in (args.manifest, args.manifest_ood):
        try:
            pattern.format(h=0)
        except (KeyError, IndexError, ValueError):
            problems.append(f"manifest name {pattern!r}: only {{h}} may be used in it")
    if problems:
        raise GemNavModelError("; ".join(problems))
    reads: list[tuple[str, Path]] = [("run folder", r) for r in args.runs]
    reads += [("manifest folder", args.manifest_dir), ("frame store", args.frames)]
    if args.frames_ood is not None:
        reads.append(("OOD frame store", args.frames_ood))
    if args.model is not None:
        reads.append(("model folder", args.model))
    refuse_out_inside_inputs(args.out, reads)
    out = args.out
    if out.exists() and not out.is_dir():
        raise GemNavModelError(f"--out {out} exists and is not a folder")
    if out.is_dir() and not args.overwrite and os.listdir(out):
        raise GemNavModelError(
            f"--out {out} is not empty; gemnav-eval matrix writes {MATRIX_JSON}, {TABLES_MD} and "
            f"{TABLES_JSON} there: pick a new or empty folder, or pass --overwrite"
        )


def _write_text(path: Path, text: str) -> None:
    write_atomic(path, lambda tmp: tmp.write_text(text))


def matrix_main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="gemnav-eval matrix",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_matrix_arguments(p)
    args = p.parse_args(argv)
    try:
        _check(args)
        matrix = run_matrix(args)
        text, numbers = tables(matrix)
        args.out.mkdir(parents=True, exist_ok=True)
        for name, content in (
            (MATRIX_JSON, json.dumps(matrix, indent=1) + "\n"),
            (TABLES_JSON, json.dumps(numbers, indent=1) + "\n"),
            (TABLES_MD, text),
        ):
            _write_text(args.out / name, content)
    except GemNavDataError as exc:
        print(f"gemnav-eval matrix: error: {exc}", file=sys.stderr)
        return 2
    print(text, end="")
    low = [
        c
        for c in matrix["cells"]
        if (c["decode"]["continuous"][COMBINED]["decode_rate"] or 0.0) < LOW_DECODE_RATE
    ]
    if low:
        first = low[0]
        print(
            f"gemnav-eval matrix: WARNING: {len(low)} of {len(matrix['cells'])} cells decode under "
            f"{LOW_DECODE_RATE:.0%} of their rows (first: {first['run_name']} window "
            f"{first['window']} {first['set']}, "
            f"{first['decode']['continuous'][COMBINED]['n_decoded']}/{first['n_rows']}); their "
            "ADE is n/a or over few rows: the adapters need more steps (check metrics.jsonl)",
            file=sys.stderr,
        )
    print(
        f"gemnav-eval matrix: wrote {TABLES_MD}, {TABLES_JSON}, {MATRIX_JSON} to {args.out}",
        file=sys.stderr,
    )
    return 0
