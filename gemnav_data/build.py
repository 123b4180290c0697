"""``gemnav-data build``: frame store -> Parquet manifest.

    gemnav-data build --frames FRAMES/scand --recipe recipes/manifests/scand_d_h0_m111.toml \\
        --out manifests/scand_d_h0_m111.parquet

Stages (each counted in the manifest metadata): splits by source_group (splits.py) ->
candidates on a stride grid, each with a trajectory and a stop outcome, stop rows chosen per
split after the filters (selection.py) -> modality mix -> cross-trajectory negatives -> flip
twins -> eval subset -> sort and number. Every random draw comes from a generator seeded by
``(seed, stage)``, so changing one stage's settings leaves the other stages' draws alone, and
the same inputs and seed give the same bytes. The split never depends on ``seed``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gemnav_data import augment, sampling, selection, splitlist, splits
from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import POSES_FILE, FrameStore, open_store
from gemnav_data.manifest import (
    MODALITY_NAMES,
    N_WAYPOINTS,
    TARGET_REACHED,
    TARGET_TRAJECTORY,
    TARGET_UNREACHABLE,
    TARGETS,
    write_manifest,
)
from gemnav_data.paths import refuse_output_over_inputs
from gemnav_data.profiles import load_profile
from gemnav_data.recipes import Range, check_settings, read_toml

SAMPLERS = ("distance", "frame")
# The rows of a manifest in the making: one array per field, aligned.
Rows = dict[str, np.ndarray]
T_TRAJ, T_REACHED, T_UNREACHABLE = (TARGETS.index(k) for k in
                                    (TARGET_TRAJECTORY, TARGET_REACHED, TARGET_UNREACHABLE))
# Each stage draws from its own generator, seeded by (seed, stage) (selection.RNG_*): validate
# recomputes the modality draw from these, and a change to one stage never moves another's.
RNG_MODALITY, RNG_NEG, RNG_EVAL = selection.RNG_MODALITY, selection.RNG_NEG, selection.RNG_EVAL
stage_rng = selection.stage_rng
# build warns when a trajectory's mean frame rate differs from rate_hz by more than this share.
RATE_MISMATCH = 0.05


# Goal coordinates are tokenized in value bins on [-15, 15] m (paper, Eq. 1): a goal further
# away than this could not be expressed.
GOAL_RANGE_M = 15.0


@dataclass(frozen=True)
class BuildConfig:
    """Every build setting. Defaults are the paper's headline configuration."""

    corpus: str = ""                 # frame-store folder it reads ("" = the --frames folder)
    profile: str = ""                # corpus profile name or path ("" = the corpus name)
    sampler: str = "distance"        # distance (deployed) | frame (legacy ablation)
    d_min_m: float = 0.5             # distance sampler: d ~ U[d_min_m, d_max_m)
    d_max_m: float = 14.0
    # No frame beyond d before the trajectory ends: drop the row (the paper's literal reading),
    # redraw d (up to max_redraws times, then drop) or truncate d to the trajectory's reach.
    far_goal: str = "drop"
    max_redraws: int = 10            # far_goal = redraw: redraws of d before the row is dropped
    sigma_frames: int = 0            # waypoint spacing (0 = the profile's sigma_frames)
    rate_hz: float = 0.0             # frame rate waypoint times use (0 = the profile's rate_hz)
    history: int = 0                 # h past frames per row
    history_stride: int = 1          # delta between past frames
    mix: tuple[float, float, float] = (1.0, 1.0, 1.0)   # weights of pose, ego+pose, ego
    seed: int = 0                    # sampling seed (never moves the split)
    split_seed: int = 0              # the split's seed (hash rule; see splits.py)
    val_frac: float = 0.1
    val_groups: str = ""             # val list file (`gemnav-data split`); "" = the hash rule
    split_by: str = "bag"            # split groups: bag | route (the profile's split_group)
    val_only: bool | None = None     # None = the profile's val_only
    flip: bool = True
    neg_frac: float = 0.1            # share of image-bearing rows turned into negatives
    # Share of stop rows among each split's rows, after every filter. 0.1: the paper's SCAND
    # eval subset held 50 stop rows in 500 (10%).
    stop_frac: float = 0.1
    stride: int = 0                  # candidate current frames every `stride` (0 = sigma)
    goal_radius_m: float = 0.5       # stop rows: goal within; trajectory rows: goal beyond
    behind_x_m: float = -0.3         # drop goals with body x below this
    rotation_max_deg: float = 30.0   # drop stop rows turning more than this
    standing_max_m: float = 0.2      # a trajectory row whose waypoints stay within: standing
    standing_keep: float = 1.0       # share of standing trajectory rows kept (1 = the paper)
    eval_size: int = 500             # rows in the val split's eval subset

    def validate(self) -> list[str]:
        """Every problem with the settings (empty when valid)."""
        p: list[str] = []
        if self.sampler not in SAMPLERS:
            p.append(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if self.far_goal not in sampling.FAR_GOAL:
            p.append(f"far_goal must be one of {sampling.FAR_GOAL}, got {self.far_goal!r}")
        if not 0 < self.d_min_m < self.d_max_m:
            p.append(f"need 0 < d_min_m < d_max_m, got {self.d_min_m!r}, {self.d_max_m!r}")
        elif self.d_max_m > GOAL_RANGE_M:
            p.append(f"d_max_m {self.d_max_m!r} exceeds {GOAL_RANGE_M} m, the value-bin range "
                     "goal coordinates are tokenized in (they would be clamped); lower --d-max")
        for name in ("val_frac", "neg_frac", "stop_frac", "standing_keep"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= 1.0):
                p.append(f"{name} must be in [0, 1], got {v!r}")
        if self.stop_frac >= 1.0:
            p.append("stop_frac must be below 1 (some rows must be trajectory rows)")
        if len(self.mix) != 3 or any(not isinstance(w, int | float) or w < 0 for w in self.mix):
            p.append("mix must be three non-negative weights (pose, ego+pose, ego), "
                     f"got {self.mix!r}")
        elif sum(self.mix) <= 0:
            p.append(f"mix {self.mix!r} is all zero; give at least one modality a weight")
        for name, low in (("max_redraws", 0), ("sigma_frames", 0), ("history", 0),
                          ("history_stride", 1), ("stride", 0), ("eval_size", 0), ("seed", 0),
                          ("split_seed", 0)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= low):
                p.append(f"{name} must be an integer >= {low}, got {v!r}")
        for name in ("goal_radius_m", "standing_max_m"):
            if not getattr(self, name) > 0:
                p.append(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not self.rate_hz >= 0:
            p.append(f"rate_hz must be >= 0 (0 = the profile's), got {self.rate_hz!r}")
        if self.split_by not in splits.SPLIT_BY:
            p.append(f"split_by must be one of {splits.SPLIT_BY}, got {self.split_by!r}")
        if not isinstance(self.val_groups, str):
            p.append(f"val_groups must be a file path (string), got {self.val_groups!r}")
        if not 0 <= self.rotation_max_deg <= 180:
            p.append(f"rotation_max_deg must be in [0, 180], got {self.rotation_max_deg!r}")
        return p


CONFIG_KEYS = tuple(f.name for f in fields(BuildConfig))
# Bounds of the numeric settings, checked with their types before any work (check_settings):
# past these a value is a typo (--history 1000000 would allocate 8 GiB of indices).
# Each prompt image costs 256 visual tokens; the paper trains h in {0, 2, 4}.
BUILD_RANGES: dict[str, Range] = {
    "d_min_m": (0.0, GOAL_RANGE_M), "d_max_m": (0.0, 1e6), "max_redraws": (0, 1000),
    "sigma_frames": (0, 1000), "history": (0, 32), "history_stride": (1, 1000),
    "mix": (0.0, 1e6), "seed": (0, 2**63 - 1), "val_frac": (0.0, 1.0), "neg_frac": (0.0, 1.0),
    "stop_frac": (0.0, 1.0), "stride": (1, 1_000_000), "goal_radius_m": (0.0, GOAL_RANGE_M),
    "behind_x_m": (-GOAL_RANGE_M, GOAL_RANGE_M), "rotation_max_deg": (0.0, 180.0),
    "eval_size": (0, 100_000_000),
}


def check_config_values(values: dict[str, Any], source: str) -> dict[str, Any]:
    """Types and ranges of every setting given (recipe, flags or a manifest's metadata)."""
    out, problems = check_settings(BuildConfig, values, BUILD_RANGES)
    if problems:
        raise GemNavDataError(f"{source}: invalid build config: " + "; ".join(problems))
    return out


def config_from_dict(raw: dict[str, Any], source: str) -> dict[str, Any]:
    """Recipe mapping -> BuildConfig keyword arguments; unknown keys are an error."""
    unknown = sorted(set(raw) - set(CONFIG_KEYS))
    if unknown:
        raise GemNavDataError(
            f"{source}: unknown key(s) {unknown}; valid keys: {list(CONFIG_KEYS)}")
    return check_config_values(raw, source)


def load_recipe(path: str | Path) -> dict[str, Any]:
    return config_from_dict(read_toml(path, "manifest recipe"), str(path))


def resolve_config(cfg: BuildConfig, store: FrameStore) -> BuildConfig:
    """Fill the settings that default to the corpus profile; check the recipe's corpus."""
    problems = cfg.validate()
    if cfg.corpus and cfg.corpus != store.corpus:
        problems.append(f"the recipe is for corpus {cfg.corpus!r} but --frames is {store.root} "
                        f"(corpus {store.corpus!r}); pass --frames FRAMES/{cfg.corpus}")
    if problems:
        raise GemNavDataError("invalid build config: " + "; ".join(problems))
    profile = load_profile(cfg.profile or store.corpus)
    splitlist.route_pattern(profile, cfg.split_by)
    sigma = cfg.sigma_frames or profile.sigma_frames
    return replace(
        cfg, corpus=store.corpus, profile=cfg.profile or profile.name, sigma_frames=sigma,
        rate_hz=cfg.rate_hz or float(profile.rate_hz), stride=cfg.stride or sigma,
        val_only=profile.val_only if cfg.val_only is None else cfg.val_only,
    )


def load_poses(store: FrameStore) -> sampling.Poses:
    """Read x, y, yaw of every trajectory (sorted by traj_id) into flat arrays."""
    index = store.index.sort_values("traj_id")
    xs, ys, yaws, stamps = [], [], [], []
    for traj_id in index["traj_id"]:
        path = store.root / traj_id / POSES_FILE
        try:
            tab = pq.read_table(path, columns=["frame", "stamp_ns", "x_m", "y_m", "yaw_rad"])
        except Exception as exc:
            raise GemNavDataError(f"{path}: unreadable ({exc}); rerun extract with --overwrite") \
                from exc
        frame = tab.column("frame").to_numpy()
        if not np.array_equal(frame, np.arange(len(frame))):
            raise GemNavDataError(f"{path}: frames are not 0..n-1; the store is damaged")
        xs.append(tab.column("x_m").to_numpy())
        ys.append(tab.column("y_m").to_numpy())
        yaws.append(tab.column("yaw_rad").to_numpy())
        stamp = tab.column("stamp_ns").to_numpy()
        if stamp.size > 1 and not (np.diff(stamp) > 0).all():
            raise GemNavDataError(f"{path}: stamp_ns not strictly increasing; the store is "
                                  "damaged, rerun extract with --overwrite")
        stamps.append(stamp)
    topic = index["image_topic"] if "image_topic" in index.columns else [""] * len(index)
    kinds = [f"{r}|{tp}" for r, tp in zip(index["robot"], topic, strict=True)]
    return sampling.make_poses(list(index["traj_id"]), [str(g) for g in index["source_group"]],
                               xs, ys, yaws, stamps, kinds)


def _interleave(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a[0], b[0], a[1], b[1], ... along the first axis."""
    out = np.empty((2 * len(a), *a.shape[1:]), dtype=a.dtype)
    out[0::2], out[1::2] = a, b
    return out


def augment_rows(poses: sampling.Poses, rows: dict[str, np.ndarray], cfg: BuildConfig,
                 counts: dict[str, Any], traj_split: np.ndarray) -> dict[str, np.ndarray]:
    """Modalities, negatives, flip twins, eval subset; rows sorted and numbered."""
    n = rows["t"].size
    rows["modality"] = augment.assign_modalities(n, cfg.mix, stage_rng(cfg.seed, RNG_MODALITY))
    rows["pos_goal_t"] = rows["goal_t"]
    neg = augment.cross_trajectory_negatives(poses, rows["traj"], rows["goal_t"],
                                             rows["modality"], rows["target"] == T_TRAJ,
                                             traj_split, cfg.neg_frac,
                                             stage_rng(cfg.seed, RNG_NEG))
    rows["goal_traj"], rows["goal_t"] = neg.goal_traj, neg.goal_t
    rows["target"] = np.where(neg.is_negative, T_UNREACHABLE, rows["target"]).astype(np.int8)
    counts["negatives_impossible"] = neg.impossible
    counts["negatives_fallback"] = neg.fallback
    counts["_negatives_impossible_splits"] = [splits.SPLITS[s] for s in neg.impossible_splits]
    rows["flip"] = np.zeros(n, dtype=bool)
    rows["pair"] = np.arange(n, dtype=np.int64)
    # Rows sorted by (traj_id, t), each flip twin right after its original. (traj, t) is unique
    # before flipping, so sorting the originals and interleaving the twins gives that order
    # without sorting and gathering twice as many rows.
    order = np.lexsort((rows["t"], rows["traj"]))
    if not np.array_equal(order, np.arange(n)):
        rows = {k: v[order] for k, v in rows.items()}
    if cfg.flip:
        mirrored = dict(zip(("wp", "xy", "dyaw"),
                            augment.mirror(rows["wp"], rows["xy"], rows["dyaw"]), strict=True))
        mirrored["flip"] = np.ones(n, dtype=bool)
        rows = {k: _interleave(v, mirrored.get(k, v)) for k, v in rows.items()}
    rows["split"] = traj_split[rows["traj"]]
    _, kind_of_traj = np.unique(np.asarray(poses.kinds, dtype=object), return_inverse=True)
    rows["eval"] = splits.eval_subset(rows["pair"], rows["modality"], kind_of_traj[rows["traj"]],
                                      rows["target"], rows["split"] == splits.VAL,
                                      cfg.eval_size, stage_rng(cfg.seed, RNG_EVAL))
    counts["flips"] = int(rows["flip"].sum())
    counts["rows"] = int(rows["t"].size)
    counts["stop_rows"] = int((rows["target"] == T_REACHED).sum())
    counts["negatives"] = int((rows["target"] == T_UNREACHABLE).sum())
    counts["source_groups"] = {s: sorted({g for g, c in zip(poses.groups, traj_split,
                                                            strict=True) if c == i})
                               for i, s in enumerate(splits.SPLITS)}
    per: dict[str, Any] = {}
    for i, s in enumerate(splits.SPLITS):
        m = rows["split"] == i
        per[s] = {"rows": int(m.sum()), "eval_subset": int((m & rows["eval"]).sum()),
                  **{MODALITY_NAMES[k]: int((m & (rows["modality"] == k)).sum())
                     for k in MODALITY_NAMES},
                  **{name: int((m & (rows["target"] == j)).sum())
                     for j, name in enumerate(TARGETS)},
                  "standing_trajectory_rows": int((m & rows["standing"]
                                                   & (rows["target"] == T_TRAJ)).sum())}
    counts["per_split"] = per
    return rows


def _strings(codes: np.ndarray, names: list[str] | tuple[str, ...]) -> pa.Array:
    return pa.DictionaryArray.from_arrays(pa.array(codes.astype(np.int32)),
                                          pa.array(list(names), pa.string())).cast(pa.string())


def to_table(poses: sampling.Poses, rows: dict[str, np.ndarray], cfg: BuildConfig) -> pa.Table:
    """The manifest table, built from the column arrays (no per-row Python objects)."""
    n = rows["t"].size
    h = cfg.history
    hist = sampling.history_indices(rows["t"], h, cfg.history_stride).reshape(-1)
    wp = rows["wp"]
    wp_null = np.isnan(wp).any(axis=1)
    wp_values = pa.array(np.nan_to_num(wp.astype(np.float32)).reshape(-1))
    cols = {
        "sample_id": pa.array(np.arange(n, dtype=np.int64)),
        "corpus": _strings(np.zeros(n, np.int32), [cfg.corpus]),
        "traj_id": _strings(rows["traj"], poses.traj_ids),
        "split": _strings(rows["split"], splits.SPLITS),
        "t": pa.array(rows["t"].astype(np.int32)),
        "history": pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32) * h),
                                            pa.array(hist, pa.int32())),
        "goal_traj_id": _strings(rows["goal_traj"], poses.traj_ids),
        "goal_t": pa.array(rows["goal_t"].astype(np.int32)),
        "pos_goal_t": pa.array(rows["pos_goal_t"].astype(np.int32)),
        "modality": pa.array(rows["modality"].astype(np.int8)),
        "target": _strings(rows["target"], TARGETS),
        "waypoints": pa.FixedSizeListArray.from_arrays(wp_values, 2 * N_WAYPOINTS,
                                                       mask=pa.array(wp_null)),
        "goal_xy": pa.FixedSizeListArray.from_arrays(
            pa.array(rows["xy"].astype(np.float32).reshape(-1)), 2),
        "goal_dist_m": pa.array(rows["dist"].astype(np.float32)),
        "goal_dyaw_rad": pa.array(rows["dyaw"].astype(np.float32)),
        "flip": pa.array(rows["flip"]),
        "sampler": _strings(np.zeros(n, np.int32), [cfg.sampler]),
        "eval_subset": pa.array(rows["eval"]),
    }
    return pa.table(cols)


def build(store: FrameStore, cfg: BuildConfig) -> tuple[pa.Table, dict[str, Any]]:
    """Resolved config in, manifest table and its metadata out (no file written)."""
    poses = load_poses(store)
    pattern = splitlist.route_pattern(load_profile(cfg.profile or store.corpus), cfg.split_by)
    traj_split, split_block, split_warnings = splitlist.assign_splits(
        poses, store, cfg.val_groups, cfg.split_seed, cfg.val_frac, bool(cfg.val_only),
        cfg.split_by, pattern)
    rows, counts = selection.sample_rows(poses, cfg, traj_split)
    if rows["t"].size == 0:
        raise GemNavDataError(
            f"{store.root}: no samples: {counts['trajectories']} trajectories, "
            f"{counts['candidates']} candidates, {counts['dropped_short_horizon']} too close to "
            f"their trajectory's end for 8 waypoints at sigma={cfg.sigma_frames}, "
            f"{counts.get('dropped_far_goal', 0)} with no frame beyond d, "
            f"{counts['dropped_behind']} behind; "
            "record longer trajectories or lower --sigma / --d-max"
        )
    rows = augment_rows(poses, rows, cfg, counts, traj_split)
    time_facts = sampling.timing_facts(poses, cfg.rate_hz, cfg.sigma_frames, cfg.history_stride,
                                       RATE_MISMATCH)
    counts["_split_warnings"] = split_warnings
    counts["_timing"] = time_facts
    meta = {"config": asdict(cfg), "frame_store": {"corpus": store.corpus,
                                                   "fingerprint": store.fingerprint()},
            "split": split_block,
            "timing": {k: v for k, v in time_facts.items() if not k.startswith("_")},
            "counts": {k: v for k, v in counts.items() if not k.startswith("_")}}
    return to_table(poses, rows, cfg), {"meta": meta, "notes": counts}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", required=True, help="frame store: FRAMES/<corpus> or FRAMES")
    p.add_argument("--out", required=True, help="manifest file to write (.parquet)")
    p.add_argument("--recipe", help="recipe TOML, recipes/manifests/*.toml (default: none)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    flag = p.add_argument
    flag("--profile", help="corpus profile name or path (default: the corpus name)")
    flag("--sampler", choices=SAMPLERS, help="goal sampler (default distance)")
    flag("--d-min", dest="d_min_m", type=float, help="distance sampler minimum d (m)")
    flag("--d-max", dest="d_max_m", type=float, help="distance sampler maximum d (m)")
    flag("--far-goal", choices=sampling.FAR_GOAL,
         help="no frame beyond d: drop the row (default), redraw d, or truncate d")
    flag("--max-redraws", type=int, help="far_goal redraw: redraws of d before a drop")
    flag("--sigma", dest="sigma_frames", type=int, help="waypoint spacing in frames")
    flag("--history", type=int, help="past frames per row (h)")
    flag("--history-stride", type=int, help="frames between past frames (delta)")
    flag("--mix", help="modality weights P,EP,E for pose, ego+pose, ego (e.g. 1,1,1)")
    flag("--seed", type=int, help="sampling seed (never changes the split)")
    flag("--split-seed", type=int, help="seed of the hash split rule (default 0)")
    flag("--val-frac", type=float, help="share of source groups held out for val")
    flag("--split-by", choices=splits.SPLIT_BY,
         help="split groups: bag, or route from the profile's split_group (default bag)")
    flag("--val-groups", help="val list file (`gemnav-data split`): exactly these groups in val")
    flag("--val-only", action=argparse.BooleanOptionalAction, help="everything in val")
    flag("--flip", action=argparse.BooleanOptionalAction, help="add mirrored twins")
    flag("--neg-frac", type=float, help="share of image-bearing rows made negatives")
    flag("--stop-frac", type=float, help="share of stop rows in each split, after filtering")
    flag("--stride", type=int, help="candidate current frames every N frames (0 = sigma)")
    flag("--rate", dest="rate_hz", type=float, help="frame rate of waypoint times (Hz)")
    flag("--standing-max", dest="standing_max_m", type=float,
         help="trajectory rows whose waypoints stay within this (m) are standing")
    flag("--standing-keep", type=float, help="share of standing trajectory rows kept (0..1)")
    flag("--goal-radius", dest="goal_radius_m", type=float, help="stop radius (m)")
    flag("--behind-x", dest="behind_x_m", type=float, help="drop goals with body x below (m)")
    flag("--rotation-max-deg", type=float, help="drop stop rows turning more than (deg)")
    flag("--eval-size", type=int, help="rows in the val eval subset")
    _help_defaults(p)


def _help_defaults(p: argparse.ArgumentParser) -> None:
    """End each config flag's help with BuildConfig's default (flags default to None, so that
    a flag not given leaves the recipe's value)."""
    defaults = asdict(BuildConfig())
    special = {"sigma_frames": "the profile's", "val_only": "the profile's"}
    for action in p._actions:
        if action.dest in defaults and "default" not in (action.help or ""):
            value = defaults[action.dest]
            shown = special.get(action.dest) or (
                ",".join(map(str, value)) if isinstance(value, tuple) else value)
            action.help = f"{action.help} (default: {shown}, or the recipe's value)"


def config_from_args(args: argparse.Namespace) -> BuildConfig:
    """Recipe first, flags over it; every problem reported at once."""
    values: dict[str, Any] = load_recipe(args.recipe) if args.recipe else {}
    for key in CONFIG_KEYS:
        v = getattr(args, key, None)
        if v is not None:
            values[key] = v
    problems: list[str] = []
    if isinstance(values.get("mix"), str):
        try:
            values["mix"] = tuple(float(w) for w in values["mix"].split(","))
        except ValueError:
            problems.append(f"--mix must be three comma-separated numbers, got {values['mix']!r}")
            values.pop("mix")
    values, bad = check_settings(BuildConfig, values, BUILD_RANGES)
    cfg = BuildConfig(**values)  # the settings that passed; validate() checks how they combine
    problems += bad + cfg.validate()
    if problems:
        raise GemNavDataError("invalid build config: " + "; ".join(problems))
    return cfg


def _summary(out: Path, counts: dict[str, Any], seconds: float) -> str:
    per = counts["per_split"]
    lines = [f"wrote {out}: {counts['rows']} rows in {seconds:.1f} s "
             f"({counts['trajectories']} trajectories, {counts['candidates']} candidates)"]
    for s in splits.SPLITS:
        d = per[s]
        lines.append(f"  {s:5s} {d['rows']:8d} rows  pose {d['pose']}  ego+pose {d['ego+pose']}  "
                     f"ego {d['ego']}  stop {d[TARGET_REACHED]}  neg {d[TARGET_UNREACHABLE]}  "
                     f"eval {d['eval_subset']}  groups {len(counts['source_groups'][s])}")
    drops = {k.removeprefix("dropped_"): v for k, v in counts.items()
             if k.startswith("dropped_")}
    lines.append("  dropped: " + ", ".join(f"{k} {v}" for k, v in drops.items())
                 + f"; standing rows kept {counts['standing_rows']}; flips {counts['flips']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    cfg = config_from_args(args)
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise GemNavDataError(f"{out}: already exists; pass --overwrite to replace it")
    frames = Path(args.frames)
    if cfg.corpus and frames.name != cfg.corpus and (frames / cfg.corpus).is_dir():
        frames = frames / cfg.corpus
    store = open_store(frames)
    cfg = resolve_config(cfg, store)
    refuse_output_over_inputs(out, [("frame store", store.root), ("recipe", args.recipe),
                                    ("corpus profile", load_profile(cfg.profile).source_file)])
    table, info = build(store, cfg)
    notes = info["notes"]
    if notes["trajectories_without_samples"]:
        print(f"gemnav-data build: warning: {notes['trajectories_without_samples']} trajectories "
              f"gave no sample (too short; e.g. {notes['_empty_examples']})", file=sys.stderr)
    if notes["negatives_impossible"]:
        print(f"gemnav-data build: warning: split(s) {notes['_negatives_impossible_splits']} hold "
              f"a single source_group: {notes['negatives_impossible']} rows could not become "
              "negatives", file=sys.stderr)
    for w in notes["_split_warnings"]:
        print(f"gemnav-data build: warning: {w}", file=sys.stderr)
    if notes["negatives_fallback"]:
        print(f"gemnav-data build: warning: {notes['negatives_fallback']} negatives took their "
              "goal from another robot/camera (their split holds no other bag of theirs)",
              file=sys.stderr)
    if notes["stop_short"]:
        print(f"gemnav-data build: warning: too few stop candidates for stop_frac "
              f"{cfg.stop_frac}: short by {notes['stop_short']} rows", file=sys.stderr)
    tm = notes["_timing"]
    if tm["rate_mismatch_trajectories"]:
        print(f"gemnav-data build: warning: {tm['rate_mismatch_trajectories']} trajectories' "
              f"mean frame rate differs from rate_hz {cfg.rate_hz} by more than "
              f"{RATE_MISMATCH:.0%} (e.g. {tm['_rate_mismatch_examples']}); waypoints use exact "
              "times, but history and frame-sampler offsets count frames", file=sys.stderr)
    write_manifest(table, info["meta"], out, overwrite=args.overwrite)
    if not args.quiet:
        print(_summary(out, notes, time.perf_counter() - started))
    return 0
