"""``gemnav-data inspect MANIFEST``: a summary a person reads in ten seconds.

Rows by split x modality x target, the split (rule, fingerprint, val groups and robots), what
each rule dropped (per reason) and the stop-candidate pool, standing rows and negative
fallbacks, the goal-distance histogram, frame timing (sigma and history stride in seconds),
goal-distance and waypoint-extent statistics, trajectories per split, the build config.
``--json`` prints the same facts for machines; ``--plot PNG`` draws a goal-distance histogram,
a body-frame waypoint scatter and a few sample cards (current image, goal image, waypoints
from above).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import write_atomic
from gemnav_data.manifest import (
    COLUMNS,
    MANIFEST_SCHEMA,
    MODALITIES,
    MODALITY_NAMES,
    TARGETS,
    read_manifest,
    read_meta,
)
from gemnav_data.paths import refuse_output_over_inputs

SPLITS = ("train", "val")
CONFIG_KEYS = ("sampler", "far_goal", "history", "history_stride", "mix", "seed", "split_seed",
               "val_frac", "val_groups", "flip", "neg_frac", "stop_frac", "stride",
               "sigma_frames", "rate_hz", "d_min_m", "d_max_m", "goal_radius_m",
               "standing_keep", "val_only")


# The columns inspect reads, and the metadata entries it reads (each a JSON object).
INSPECT_COLUMNS = ("corpus", "traj_id", "split", "modality", "target", "waypoints",
                   "goal_dist_m", "flip", "eval_subset")
META_OBJECTS = ("config", "counts", "frame_store")


def _kind(t: pa.DataType) -> str:
    """What a column holds, whatever its representation (large_string, dictionary, list)."""
    if pa.types.is_dictionary(t):
        return _kind(t.value_type)
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        return "string"
    if pa.types.is_integer(t):
        return "integer"
    if pa.types.is_floating(t):
        return "float"
    if pa.types.is_boolean(t):
        return "bool"
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        return f"list of {_kind(t.value_type)}"
    return str(t)


def check_manifest(path: str | Path, columns: tuple[str, ...] = COLUMNS) -> dict[str, Any]:
    """The metadata of a manifest whose ``columns`` exist and hold the right kind of values.

    Run by every reader before it touches a row: a missing column, a column of the wrong type
    or a damaged metadata blob is one GemNavDataError naming the file and the column.
    """
    meta = read_meta(path)
    schema = pq.read_schema(path)
    problems = []
    for name in columns:
        want = _kind(MANIFEST_SCHEMA.field(name).type)
        if name not in schema.names:
            problems.append(f"column {name!r} is missing")
        elif (have := _kind(schema.field(name).type)) != want:
            problems.append(f"column {name!r} holds {have}, not {want}")
    for key in META_OBJECTS:
        if key in meta and not isinstance(meta[key], dict):
            problems.append(f"metadata entry {key!r} is {type(meta[key]).__name__}, not an object")
    if problems:
        raise GemNavDataError(f"{path}: not a usable GemNav manifest ({'; '.join(problems)}); "
                              "rebuild it with `gemnav-data build`")
    return meta


def _stats(values: np.ndarray) -> dict[str, float | int]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {"n": 0}
    q = np.quantile(v, [0.0, 0.05, 0.5, 0.95, 1.0])
    return {"n": int(v.size), "min": float(q[0]), "p5": float(q[1]), "median": float(q[2]),
            "mean": float(v.mean()), "p95": float(q[3]), "max": float(q[4])}


def waypoint_array(df: pd.DataFrame, source: str | Path = "manifest") -> np.ndarray:
    """Waypoints as a float array (rows, 8, 2); NaN where a row has none."""
    out = np.full((len(df), 8, 2), np.nan, dtype=np.float64)
    has = df["waypoints"].notna().to_numpy()
    if has.any():
        values = list(df.loc[has, "waypoints"])
        rows = np.flatnonzero(has)
        for row, v in zip(rows, values, strict=True):
            if len(v) != 16:
                raise GemNavDataError(f"{source}: column 'waypoints' row {row} holds {len(v)} "
                                      "values, not 16 (8 waypoints x, y); rebuild the manifest")
        out[has] = np.stack(values).reshape(-1, 8, 2)
    return out


def summarize(path: str | Path) -> dict[str, Any]:
    """Every fact the text summary shows, as plain JSON-able data."""
    check_manifest(path, INSPECT_COLUMNS)
    df, meta = read_manifest(path)
    table: dict[str, dict[str, dict[str, int]]] = {}
    for split in SPLITS:
        s = df[df["split"] == split]
        table[split] = {
            MODALITY_NAMES[m]: {t: int(((s["modality"] == m) & (s["target"] == t)).sum())
                                for t in TARGETS}
            for m in MODALITIES
        }
    wp = waypoint_array(df, path)
    traj = df["target"].to_numpy() == "trajectory"
    final = wp[traj, -1, :]
    per_split = {
        split: {
            "rows": int((df["split"] == split).sum()),
            "trajectories": int(df.loc[df["split"] == split, "traj_id"].nunique()),
            "eval_subset": int((df["eval_subset"] & (df["split"] == split)).sum()),
            "flipped": int((df["flip"] & (df["split"] == split)).sum()),
        }
        for split in SPLITS
    }
    counts = meta.get("counts", {})
    dropped = {k.removeprefix("dropped_"): v for k, v in counts.items()
               if k.startswith("dropped_") and isinstance(v, int)}
    config = meta.get("config", {})
    return {
        "file": str(path),
        "schema_version": meta.get("schema_version"),
        "rows": len(df),
        "corpus": sorted(df["corpus"].unique().tolist()),
        "frame_store": meta.get("frame_store", {}),
        "config": {k: config[k] for k in CONFIG_KEYS if k in config},
        "rows_by_split_modality_target": table,
        "per_split": per_split,
        "dropped": dropped,
        "counts": {k: counts[k] for k in ("candidates", "stop_rows", "negatives", "flips",
                                           "redraws", "standing_rows", "negatives_fallback",
                                           "negatives_impossible") if k in counts},
        "stop_pool": counts.get("stop_pool", {}),
        "stop_short": counts.get("stop_short", {}),
        "split": meta.get("split", {}),
        "timing": meta.get("timing", {}),
        "goal_dist_hist_m": counts.get("goal_dist_hist_m", {}),
        "goal_dist_m": {t: _stats(df.loc[df["target"] == t, "goal_dist_m"].to_numpy(np.float64))
                        for t in TARGETS},
        "waypoint_extent_m": {
            "final_x": _stats(final[:, 0]), "final_y": _stats(final[:, 1]),
            "max_abs_y": float(np.nanmax(np.abs(wp[..., 1]))) if np.isfinite(wp).any() else None,
        },
    }


def _fmt_stats(s: dict[str, Any]) -> str:
    if not s.get("n"):
        return "n=0"
    return (f"n={s['n']:<7} min {s['min']:6.2f}  median {s['median']:6.2f}  "
            f"mean {s['mean']:6.2f}  p95 {s['p95']:6.2f}  max {s['max']:6.2f}")


def render_text(info: dict[str, Any]) -> str:
    fingerprint = info["frame_store"].get("fingerprint", "?")
    lines = [f"{info['file']}  (schema v{info['schema_version']}, corpus "
             f"{', '.join(info['corpus'])}, frame store {fingerprint})"]
    cfg = info["config"]
    lines.append("config: " + "  ".join(f"{k}={cfg[k]}" for k in cfg))
    lines.append("")
    head = f"{'split':<6} {'modality':<9}" + "".join(f"{t:>18}" for t in TARGETS) + f"{'total':>9}"
    lines.append(head)
    for split, mods in info["rows_by_split_modality_target"].items():
        for mod, by_t in mods.items():
            total = sum(by_t.values())
            lines.append(f"{split:<6} {mod:<9}" + "".join(f"{by_t[t]:>18}" for t in TARGETS)
                         + f"{total:>9}")
    lines.append(f"{'all':<16}" + " " * 54 + f"{info['rows']:>9}")
    lines.append("")
    for split, d in info["per_split"].items():
        lines.append(f"{split:<6} {d['rows']:>8} rows  {d['trajectories']:>5} trajectories  "
                     f"{d['eval_subset']:>4} in eval_subset  {d['flipped']:>8} flipped")
    if info["dropped"]:
        lines.append("dropped: " + ", ".join(f"{k} {v}" for k, v in info["dropped"].items()))
    if info["counts"]:
        lines.append("counts:  " + ", ".join(f"{k} {v}" for k, v in info["counts"].items()))
    if info["stop_pool"]:
        lines.append("stop candidates: " + ", ".join(f"{k} {v}" for k, v in
                                                     info["stop_pool"].items())
                     + (f"; short of stop_frac: {info['stop_short']}" if info["stop_short"]
                        else ""))
    sp = info["split"]
    if sp:
        lines.append(f"split: rule {sp.get('rule')}, by {sp.get('split_by', 'bag')}"
                     + (f" ({sp['unmatched_bags']} bags without a route)"
                        if sp.get("unmatched_bags") else "")
                     + f", fingerprint {sp.get('fingerprint')}, "
                     f"split_seed {sp.get('split_seed')}, {len(sp.get('val_groups', []))} val "
                     f"groups (robots {', '.join(sp.get('val_robots', [])) or '-'}): "
                     + " ".join(sp.get("val_groups", [])[:8])
                     + (" ..." if len(sp.get("val_groups", [])) > 8 else ""))
    tm = info["timing"]
    if tm:
        lines.append(f"timing: rate {tm.get('rate_hz')} Hz, sigma {tm.get('sigma_frames')} "
                     f"frames = {tm.get('sigma_s')} s (waypoints at {tm.get('waypoint_times')}), "
                     f"history stride {tm.get('history_stride_frames')} frames = "
                     f"{tm.get('history_stride_s')} s (median in the store "
                     f"{tm.get('history_stride_s_median')}), "
                     f"{tm.get('rate_mismatch_trajectories')} trajectories off the rate by > 5%")
    hist = info["goal_dist_hist_m"]
    if hist:
        edges = hist["edges"]
        for target in ("trajectory", "goal_reached"):
            counts_t = hist.get(target, [])
            total = max(sum(counts_t), 1)
            lines.append(f"goal distance histogram, {target} rows (1 m bins from "
                         f"{edges[0]:g} m): " + " ".join(str(c) for c in counts_t)
                         + f"  (0-2 m: {sum(counts_t[:2]) / total:.1%})")
    lines.append("")
    lines.append("goal distance (m)")
    for t, s in info["goal_dist_m"].items():
        lines.append(f"  {t:<17} {_fmt_stats(s)}")
    ext = info["waypoint_extent_m"]
    lines.append("final waypoint, trajectory rows (m, body frame)")
    lines.append(f"  {'x (forward)':<17} {_fmt_stats(ext['final_x'])}")
    lines.append(f"  {'y (left)':<17} {_fmt_stats(ext['final_y'])}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("manifest", help="manifest .parquet file")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--plot", metavar="PNG",
                   help="write a PNG: overview panels, sample cards (default: none)")
    p.add_argument("--frames", help="frame store for the card images: FRAMES/<corpus> or FRAMES "
                   "(default: none; needed by --plot)")
    p.add_argument("--cards", type=int, default=5, help="number of sample cards in --plot")
    p.add_argument("--seed", type=int, default=0, help="which rows the cards show")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --plot file")


def _plot_inputs(args: argparse.Namespace) -> tuple[Path, Path]:
    """The PNG path and the corpus folder, checked before any work (like validate)."""
    from gemnav_data.framestore import find_store, open_store
    from gemnav_data.manifest import read_meta

    out = Path(args.plot)
    if out.exists() and not args.overwrite:
        raise GemNavDataError(f"{out}: already exists; pass --overwrite to replace it")
    if not out.parent.is_dir():
        raise GemNavDataError(f"{out.parent}: folder for --plot does not exist; create it first")
    if out.suffix.lower() != ".png":
        raise GemNavDataError(f"{out}: --plot writes a PNG; name it *.png")
    if not args.frames:
        raise GemNavDataError(
            "--plot draws each card's images: give --frames, the frame store the manifest was "
            "built from (FRAMES/<corpus> or FRAMES)"
        )
    corpus = str(read_meta(args.manifest).get("frame_store", {}).get("corpus", ""))
    store = open_store(find_store(args.frames, corpus))  # a clear error if it is not one
    return out, store.root


def run(args: argparse.Namespace) -> int:
    if args.plot:  # before any work: the figure must never replace what is read
        refuse_output_over_inputs(args.plot, [("manifest", args.manifest),
                                              ("frame store", args.frames)], flag="--plot")
    plot = _plot_inputs(args) if args.plot else None
    info = summarize(args.manifest)
    if plot is not None:
        out, frames = plot
        from gemnav_data.manifest import read_meta
        from gemnav_data.plots import manifest_figure  # matplotlib only when plotting

        df, _ = read_manifest(args.manifest)
        fig = manifest_figure(df, frames=frames, n_cards=args.cards, seed=args.seed,
                              title=Path(args.manifest).name,
                              counts=read_meta(args.manifest).get("counts", {}))
        write_atomic(out, lambda tmp: fig.savefig(tmp, format="png"))
        w, h = (round(v) for v in fig.get_size_inches() * fig.dpi)
        print(f"wrote {out} ({w}x{h} px, {args.cards} cards, images from {frames})",
              file=sys.stderr if args.json else sys.stdout, flush=True)
        if not args.json:
            print()
    if args.json:
        json.dump(info, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(render_text(info))
    return 0
