"""``gemnav-data validate MANIFEST --frames FRAMES/<corpus> [--json]``.

Recomputes every row from the frame store's poses and the build config stored in the manifest,
and reports one [PASS]/[FAIL] line per check; exit status 0 only when all pass. Vectorised over
all rows. What is checked, exactly:

- schema, frame_store, sample_id, references: columns and types, version, fingerprint, unique
  ids, known trajectories, frames in range, known enum values.
- waypoints: equal (1e-4 m) to the body-frame poses at t + k*sigma (mirrored on flip rows);
  null exactly where those frames do not exist, and then only on stop rows.
- goal_geometry: goal_xy, goal_dist_m, goal_dyaw_rad equal the poses at goal_t (mirrored on
  flip rows); for negatives (whose replaced goal frame is not stored) goal_dist_m = |goal_xy|
  and goal_xy is the body-frame position (1e-3 m) of a frame after t (a frame t + k*sigma for
  the frame sampler).
- goal_ahead: goal_t > t on trajectory rows, goal_t >= t on stop rows.
- distance_rule: with D(j) = |p_j - p_t|, a distance-sampler goal t_g was the first frame beyond
  some d in [d_min, d_max) iff max(max_{t<j<t_g} D(j), d_min) < min(D(t_g), d_max)
  (compared as squares, as the build does).
- frame_rule: t_g - t = offset * sigma with offset in 1..8.
- stop_rule: every frame in (t, t_g] is within the goal radius of p_t (D < radius).
- filters: goal body x >= behind_x_m on every row; |goal_dyaw| <= rotation_max on stop rows.
- splits: each source_group in one split, equal to the seeded split of the config.
- negatives: goal from another trajectory only on goal_unreachable rows, and then from another
  source_group of the same split, on an image-bearing row.
- history: exactly h indices t - k*delta (k = h..1), clamped at 0.
- flip_twins: with flip on, each (traj_id, t) has one original and one mirrored twin equal in
  everything else; with flip off, no flip rows.
- eval_subset: only val rows, with the (modality, target) counts of the rule in splits.py.
- modality: the originals' modalities equal the build's seeded draw with the recorded mix
  (recomputed from the seed: a hand-edited modality fails), so zero-weight modalities are absent.
- frames_exist: every frame a row names (t, its history, its goal frame) has its image file.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from gemnav_data import augment, sampling, splits
from gemnav_data.build import RNG_MODALITY, check_config_values, load_poses, stage_rng
from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import FRAMES_DIR, FrameStore, find_store, open_store
from gemnav_data.geometry import wrap_angle
from gemnav_data.inspection import check_manifest
from gemnav_data.manifest import (
    IMAGE_MODALITIES,
    MODALITIES,
    N_WAYPOINTS,
    TARGETS,
    conform,
)

WP_TOL_M = 1e-4
ANGLE_TOL_RAD = 1e-5
GOAL_MATCH_TOL_M = 1e-3
T_TRAJ, T_REACHED, T_UNREACHABLE = 0, 1, 2
Mask = NDArray[np.bool_]


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    bad_rows: int
    detail: str


def _codes(col: pa.ChunkedArray, names: list[str] | tuple[str, ...]) -> NDArray[np.int64]:
    """Position of each string in ``names``; -1 where unknown."""
    enc = col.combine_chunks().dictionary_encode()
    lookup = {n: i for i, n in enumerate(names)}
    table = np.array([lookup.get(s, -1) for s in enc.dictionary.to_pylist()] + [-1], np.int64)
    idx = enc.indices.to_numpy(zero_copy_only=False)
    return table[np.where(np.isnan(idx.astype(float)), -1, idx).astype(np.int64)]


def _fixed(col: pa.ChunkedArray, width: int) -> tuple[NDArray[np.float64], Mask]:
    """(n, width) values of a fixed-size-list column (null rows hold zeros) and validity."""
    arr = col.combine_chunks()
    valid = arr.is_valid().to_numpy(zero_copy_only=False)
    values = arr.values.slice(arr.offset * width, len(arr) * width)
    return values.to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, width), valid


def _check(name: str, bad: Mask | int, what: str, checks: list[Check]) -> None:
    n_bad = int(bad if isinstance(bad, int) else np.count_nonzero(bad))
    checks.append(Check(name, n_bad == 0, n_bad, "ok" if n_bad == 0 else f"{n_bad} {what}"))


def run_checks(manifest: Path, frames: Path, images: bool = True) -> list[Check]:
    """Every check on ``manifest``; ``images=False`` skips frames_exist (a poses-only store)."""
    checks: list[Check] = []
    meta = check_manifest(manifest)
    recorded = recorded_config(manifest, meta)
    tab, schema_bad = conform(pq.read_table(manifest))  # representation changes are fine
    _check("schema", len(schema_bad), "column differences from the manifest schema: "
           + "; ".join(schema_bad), checks)
    if schema_bad:
        return checks
    cfg = recorded
    store = open_store(find_store(frames, str(meta.get("frame_store", {}).get("corpus", ""))))
    poses = load_poses(store)
    fp_bad = int(meta.get("frame_store", {}).get("fingerprint") != store.fingerprint())
    n = tab.num_rows
    corpus_bad = _codes(tab.column("corpus"), [store.corpus]) < 0
    _check("frame_store", corpus_bad | bool(fp_bad),
           "rows of another corpus / fingerprint differs from the store", checks)
    sid = tab.column("sample_id").to_numpy()
    _check("sample_id", n - np.unique(sid).size, "duplicate sample_id values", checks)

    traj = _codes(tab.column("traj_id"), poses.traj_ids)
    gtraj = _codes(tab.column("goal_traj_id"), poses.traj_ids)
    t = tab.column("t").to_numpy().astype(np.int64)
    gt = tab.column("goal_t").to_numpy().astype(np.int64)
    target = _codes(tab.column("target"), TARGETS)
    split = _codes(tab.column("split"), splits.SPLITS)
    modality = tab.column("modality").to_numpy().astype(np.int64)
    sampler = _codes(tab.column("sampler"), [str(cfg.get("sampler"))])
    nf = poses.n_frames
    ref_bad = ((traj < 0) | (gtraj < 0) | (target < 0) | (split < 0) | (sampler < 0)
               | ~np.isin(modality, MODALITIES))
    ref_bad |= ((t < 0) | (t >= nf[np.maximum(traj, 0)]) | (gt < 0)
                | (gt >= nf[np.maximum(gtraj, 0)]))
    _check("references", ref_bad, "rows with unknown ids/values or frames out of range", checks)
    ok = ~ref_bad
    traj, gtraj, t, gt = (np.where(ok, a, 0) for a in (traj, gtraj, t, gt))

    sigma, rate = int(cfg["sigma_frames"]), float(cfg["rate_hz"])
    flip = tab.column("flip").to_numpy(zero_copy_only=False).astype(bool)
    sgn = np.where(flip, -1.0, 1.0)
    wp, wp_valid = _fixed(tab.column("waypoints"), 2 * N_WAYPOINTS)
    exp_wp = sampling.waypoints_body(poses, traj, t, sigma, rate)
    exp_wp[:, 1::2] *= sgn[:, None]
    full = sampling.has_waypoints(poses, traj, t, sigma, rate)
    wp_err = np.abs(wp.astype(np.float32) - exp_wp.astype(np.float32)).max(axis=1, initial=0)
    bad = ok & ((wp_valid != full) | (wp_valid & ~(wp_err <= WP_TOL_M))
                | (~wp_valid & (target != T_REACHED)))
    _check("waypoints", bad, "rows whose waypoints differ from the poses at the exact "
           "waypoint times", checks)

    # The positive goal: goal_t itself, or for a negative the replaced goal pos_goal_t.
    pgt = tab.column("pos_goal_t").to_numpy().astype(np.int64)
    neg = target == T_UNREACHABLE
    pos_bad = ok & ((pgt < 0) | (pgt >= nf[traj]) | (~neg & (pgt != gt)))
    _check("pos_goal_t", pos_bad, "rows whose pos_goal_t is out of range or differs from "
           "goal_t on a positive row", checks)
    ok &= ~pos_bad
    pgt = np.where(ok, pgt, 0)
    xy, _ = _fixed(tab.column("goal_xy"), 2)
    dist = tab.column("goal_dist_m").to_numpy().astype(np.float64)
    dyaw = tab.column("goal_dyaw_rad").to_numpy().astype(np.float64)
    e_xy, e_dist, e_dyaw = sampling.goal_geometry(poses, traj, t, traj, pgt)
    e_xy[:, 1] *= sgn
    e_dyaw = wrap_angle(sgn * e_dyaw)
    geo_bad = ok & ((np.abs(xy - e_xy.astype(np.float32)).max(axis=1) > WP_TOL_M)
                    | (np.abs(dist - e_dist) > WP_TOL_M)
                    | (np.abs(wrap_angle(dyaw - e_dyaw)) > ANGLE_TOL_RAD))
    _check("goal_geometry", geo_bad, "rows whose goal_xy/dist/dyaw differ from the poses at "
           "(pos_)goal_t", checks)

    base = poses.starts[traj] + t
    pos_flat = poses.starts[traj] + pgt
    stop_rows = ok & (target == T_REACHED)
    plan_rows = ok & (target != T_REACHED)          # trajectory rows and negatives
    _check("goal_ahead", ok & (pgt <= t), "rows whose goal frame is not strictly after t "
           "(stop rows included: t_g > t)", checks)
    radius = float(cfg["goal_radius_m"])
    d2_goal = sampling.displacement_sq_m2(poses, base, pos_flat)
    _check("goal_outside_radius", plan_rows & (d2_goal <= radius ** 2),
           "trajectory/negative rows whose goal lies inside the goal radius", checks)

    if cfg.get("sampler") == "distance":
        rows = np.flatnonzero(plan_rows & (pgt > t))
        b, g = base[rows], pos_flat[rows]
        d2_tg = d2_goal[rows]
        thr2 = np.minimum(d2_tg, float(cfg["d_max_m"]) ** 2)
        earlier = sampling.first_exceeding(poses, b, b + 1, g - 1, thr2, inclusive=True)
        bad_rule = np.zeros(n, dtype=bool)
        bad_rule[rows] = (earlier >= 0) | ~(d2_tg > float(cfg["d_min_m"]) ** 2)
        _check("distance_rule", bad_rule, "goals that are not the first frame beyond a d", checks)
    else:
        off = pgt - t
        _check("frame_rule", plan_rows & ((off % sigma != 0) | (off < sigma)
                                          | (off > N_WAYPOINTS * sigma)),
               "goals not at t + k*sigma, k in 1..8", checks)

    rows = np.flatnonzero(stop_rows & (gt > t))
    b = base[rows]
    left = sampling.first_exceeding(poses, b, b + 1, b + gt[rows] - t[rows],
                                    np.full(rows.size, radius**2), inclusive=True)
    stop_bad = np.zeros(n, dtype=bool)
    stop_bad[rows] = left >= 0
    _check("stop_rule", stop_bad, "stop rows whose goal leaves the goal radius", checks)

    behind = ok & (xy[:, 0] < float(cfg["behind_x_m"]))
    rot = stop_rows & (np.abs(dyaw) > np.deg2rad(float(cfg["rotation_max_deg"])) + ANGLE_TOL_RAD)
    _check("filters", behind | rot, "rows the behind/rotation filters should have dropped", checks)
    stand = plan_rows & sampling.standing(np.where(wp_valid[:, None], wp, np.nan),
                                          float(cfg["standing_max_m"]))
    stand_bad = stand if float(cfg["standing_keep"]) == 0 else np.zeros(n, dtype=bool)
    _check("standing", stand_bad, "standing trajectory rows with standing_keep = 0", checks)

    checks.append(_stop_share_check(meta, split, target, flip, float(cfg["stop_frac"])))

    group_names, group_of_traj = np.unique(np.asarray(poses.groups, dtype=object),
                                           return_inverse=True)
    checks.append(_split_check(meta, cfg, poses, group_names, group_of_traj, traj, split, ok))
    exp_split = split_codes(meta, cfg, poses, group_names)
    rg = group_of_traj[traj]
    kind_names, kind_of_traj = np.unique(np.asarray(poses.kinds, dtype=object),
                                         return_inverse=True)
    del kind_names
    other = gtraj != traj
    n_bad = ok & ((other != neg) | (neg & ((group_of_traj[gtraj] == rg)
                                           | (split != exp_split[group_of_traj[gtraj]])
                                           | ~np.isin(modality, IMAGE_MODALITIES))))
    _check("negatives", n_bad, "rows with a bad negative / foreign goal", checks)
    checks.append(_negative_kind_check(meta, neg & ok & ~flip, traj, gtraj, kind_of_traj,
                                       group_of_traj, exp_split))

    h, delta = int(cfg["history"]), int(cfg["history_stride"])
    hist = tab.column("history").combine_chunks()
    lens = np.diff(hist.offsets.to_numpy())
    hv = hist.values.to_numpy().astype(np.int64)
    h_bad = lens != h
    if h and not h_bad.any():
        h_bad = (hv.reshape(n, h) != sampling.history_indices(t, h, delta)).any(axis=1)
    _check("history", h_bad, f"rows whose history is not the {h} clamped past frames", checks)

    checks.append(_flip_check(bool(cfg["flip"]), traj, t, flip, gtraj, gt, modality, target,
                              split, wp, wp_valid, xy, dist, dyaw, h_bad))

    orig = np.flatnonzero(~flip)
    w_pose, w_ego_pose, w_ego = (float(w) for w in cfg["mix"])
    mix = (w_pose, w_ego_pose, w_ego)
    drawn = augment.assign_modalities(orig.size, mix, stage_rng(int(cfg["seed"]), RNG_MODALITY))
    mod_bad = np.zeros(n, dtype=bool)
    mod_bad[orig] = modality[orig] != drawn
    _check("modality", mod_bad, f"rows whose modality is not the seeded draw of mix {mix}",
           checks)

    present = _present_frames(store, poses) if images else np.ones(poses.x_m.size, dtype=bool)
    hist_idx = np.repeat(np.flatnonzero(lens == h), h) if h and not h_bad.any() else None
    missing = ok & (~present[base] | ~present[poses.starts[gtraj] + gt])
    if hist_idx is not None:
        hist_missing = ~present[poses.starts[traj[hist_idx]] + hv]
        missing[hist_idx[hist_missing]] = True
    if images:
        _check("frames_exist", missing, "rows naming a frame whose image file is missing",
               checks)

    ev = tab.column("eval_subset").to_numpy(zero_copy_only=False).astype(bool)
    checks.append(_eval_check(ev, split == splits.VAL, traj, t, flip, modality,
                              kind_of_traj[traj], target, int(cfg["eval_size"])))
    return checks


def split_codes(meta: dict[str, Any], cfg: dict[str, Any], poses: sampling.Poses,
                group_names: NDArray[Any]) -> NDArray[np.int64]:
    """The split code each group must have, from the recorded rule (hash rule recomputed)."""
    block = meta.get("split", {})
    rule = block.get("rule", "hash")
    val_list = block.get("val_groups") if rule == "list" else None
    group_of, _ = splits.split_groups(poses.groups, str(cfg.get("split_by", "bag")),
                                      str(block.get("group_pattern", "")))
    expected = splits.assign_groups(group_of.values(), int(cfg["split_seed"]),
                                    float(cfg["val_frac"]), bool(cfg["val_only"]), val_list)
    return np.array([expected[group_of[g]] for g in group_names], dtype=np.int64)


def _split_check(meta: dict[str, Any], cfg: dict[str, Any], poses: sampling.Poses,
                 group_names: NDArray[Any], group_of_traj: NDArray[np.int64],
                 traj: NDArray[np.int64], split: NDArray[np.int64], ok: Mask) -> Check:
    """Each group in one split, the split of the recorded rule, metadata consistent with it."""
    exp_split = split_codes(meta, cfg, poses, group_names)
    rg = group_of_traj[traj]
    per_group = np.zeros((len(group_names), 2), dtype=np.int64)
    np.add.at(per_group, (rg[ok], np.maximum(split[ok], 0)), 1)
    straddle = np.asarray((per_group > 0).all(axis=1))
    bad = int(np.count_nonzero(ok & (straddle[rg] | (split != exp_split[rg]))))
    block = meta.get("split", {})
    group_of, _ = splits.split_groups(poses.groups, str(cfg.get("split_by", "bag")),
                                      str(block.get("group_pattern", "")))
    val = sorted({group_of[str(g)] for g, c in zip(group_names, exp_split, strict=True)
                  if c == splits.VAL})
    meta_bad = int(block.get("val_groups") != val
                   or block.get("fingerprint") != splits.split_fingerprint(val))
    detail = "ok" if not (bad or meta_bad) else (
        f"{bad} rows in a split their source_group does not belong to ({int(straddle.sum())} "
        f"groups straddle splits)" + ("; metadata split block disagrees with the rule"
                                      if meta_bad else ""))
    return Check("splits", not (bad or meta_bad), bad + meta_bad, detail)


def _stop_share_check(meta: dict[str, Any], split: NDArray[np.int64], target: NDArray[np.int64],
                      flip: Mask, frac: float) -> Check:
    """Per split, stop rows among the originals within half a row of stop_frac (unless the
    build recorded the split as short of stop candidates)."""
    short = meta.get("counts", {}).get("stop_short", {})
    bad = []
    for i, name in enumerate(splits.SPLITS):
        m = (split == i) & ~flip
        rows, stops = int(m.sum()), int((m & (target == T_REACHED)).sum())
        if rows and abs(stops - frac * rows) > 0.5 + 1e-9 and not (
                name in short and stops < frac * rows):
            bad.append(f"{name}: {stops} stop rows in {rows} ({stops / rows:.2%}, want "
                       f"{frac:.0%})")
    return Check("stop_share", not bad, len(bad), "ok" if not bad else "; ".join(bad))


def _negative_kind_check(meta: dict[str, Any], neg: Mask, traj: NDArray[np.int64],
                         gtraj: NDArray[np.int64], kind: NDArray[np.int64],
                         group: NDArray[np.int64], exp_split: NDArray[np.int64]) -> Check:
    """A negative's goal is from the row's own robot/camera kind unless its split holds no
    other group of that kind; the fallbacks equal the recorded count."""
    tsplit = exp_split[group]
    n_kinds = int(kind.max(initial=0)) + 1
    others = np.zeros((2, n_kinds), dtype=np.int64)          # distinct groups per split, kind
    for s_, k_ in {(int(a), int(b)) for a, b, in zip(tsplit, kind, strict=True)}:
        others[s_, k_] = np.unique(group[(tsplit == s_) & (kind == k_)]).size
    rows = np.flatnonzero(neg)
    cross = kind[gtraj[rows]] != kind[traj[rows]]
    allowed = others[tsplit[traj[rows]], kind[traj[rows]]] < 2
    bad = int(np.count_nonzero(cross & ~allowed))
    recorded = meta.get("counts", {}).get("negatives_fallback")
    n_cross = int(np.count_nonzero(cross))
    count_bad = recorded is not None and int(recorded) != n_cross
    detail = "ok" if not (bad or count_bad) else (
        f"{bad} negatives take another robot/camera's goal although their split has another "
        f"bag of theirs; {n_cross} cross-kind negatives, metadata says {recorded}")
    return Check("negative_kind", not (bad or count_bad), bad + int(count_bad), detail)


def _eval_check(ev: Mask, val: Mask, traj: NDArray[np.int64], t: NDArray[np.int64], flip: Mask,
                modality: NDArray[np.int64], kind: NDArray[np.int64], target: NDArray[np.int64],
                size: int) -> Check:
    """Only val rows, at most one row per (traj_id, t), cell counts of the rule in splits.py."""
    key = traj * (int(t.max(initial=0)) + 1) + t
    _, n_per = np.unique(key[ev], return_counts=True)
    twins = int((n_per > 1).sum())
    rep = val & ~flip
    quotas = splits.eval_cell_quotas(modality[rep], kind[rep], target[rep], size)
    cells_bad = sum(abs(int((ev & val & (modality == m) & (kind == r) & (target == k)).sum())
                        - q) for (m, r, k), q in quotas.items())
    outside = int((ev & ~val).sum())
    bad = outside + twins + cells_bad
    return Check("eval_subset", bad == 0, bad, "ok" if not bad else
                 f"{outside} rows outside val, {twins} samples with both flip twins, "
                 f"{cells_bad} rows off the (modality, robot, target) quotas")
# The build settings the checks recompute rows from.
RECORDED_KEYS = ("sampler", "sigma_frames", "rate_hz", "d_min_m", "d_max_m", "goal_radius_m",
                 "behind_x_m", "rotation_max_deg", "standing_max_m", "standing_keep", "stop_frac",
                 "seed", "split_seed", "val_frac", "val_only", "history", "history_stride", "flip",
                 "mix", "eval_size")


def recorded_config(manifest: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """The build config in a manifest's metadata, every key present and of the right type."""
    cfg = meta.get("config", {})
    missing = [k for k in RECORDED_KEYS if k not in cfg]
    if missing:
        raise GemNavDataError(f"{manifest}: metadata lacks build setting(s) {missing}; "
                              "rebuild it with `gemnav-data build`")
    checked = check_config_values({k: cfg[k] for k in RECORDED_KEYS}, f"{manifest} metadata")
    return {**cfg, **checked}  # the rest (split_by, ...) as recorded; .get() with a default


def _present_frames(store: FrameStore, poses: sampling.Poses) -> Mask:
    """Over the flat frame axis: whether its image file exists (one scandir per trajectory)."""
    present = np.zeros(poses.x_m.size, dtype=bool)
    for i, traj_id in enumerate(poses.traj_ids):
        folder = store.root / traj_id / FRAMES_DIR
        try:
            names = [e.name for e in os.scandir(folder) if e.name.endswith(".jpg")]
        except FileNotFoundError:
            continue
        frames = np.array([int(nm[:-4]) for nm in names if nm[:-4].isdigit()], dtype=np.int64)
        frames = frames[frames < poses.n_frames[i]]
        present[poses.starts[i] + frames] = True
    return present


def _flip_check(flip_on: bool, traj: NDArray[np.int64], t: NDArray[np.int64], flip: Mask,
                *fields: NDArray[Any]) -> Check:
    """Pairs (traj, t) sorted by flip: original, twin; fields equal or mirrored."""
    gtraj, gt, modality, target, split, wp, wp_valid, xy, dist, dyaw, h_bad = fields
    order = np.lexsort((flip, t, traj))
    key = traj[order] * (int(t.max(initial=0)) + 1) + t[order]
    _, first, count = np.unique(key, return_index=True, return_counts=True)
    if not flip_on:
        bad = int(flip.sum()) + int((count != 1).sum())
        return Check("flip_twins", bad == 0, bad, "ok" if not bad else
                     f"{bad} flip rows or repeated (traj_id, t) with flip off")
    pair = first[count == 2]
    a, b = order[pair], order[pair + 1]
    mirrored = wp.copy()
    mirrored[:, 1::2] *= -1
    same = ((gtraj[a] == gtraj[b]) & (gt[a] == gt[b]) & (modality[a] == modality[b])
            & (target[a] == target[b]) & (split[a] == split[b]) & ~flip[a] & flip[b]
            & (wp_valid[a] == wp_valid[b]) & ~h_bad[a] & ~h_bad[b]
            & (~wp_valid[a] | (np.abs(wp[a] - mirrored[b]).max(axis=1) <= WP_TOL_M))
            & (np.abs(xy[a, 0] - xy[b, 0]) <= WP_TOL_M) & (np.abs(xy[a, 1] + xy[b, 1]) <= WP_TOL_M)
            & (np.abs(dist[a] - dist[b]) <= WP_TOL_M)
            & (np.abs(wrap_angle(dyaw[a] + dyaw[b])) <= ANGLE_TOL_RAD))
    bad = int((count != 2).sum()) + int((~same).sum())
    return Check("flip_twins", bad == 0, bad, "ok" if not bad else
                 f"{bad} (traj_id, t) without exactly one matching mirrored twin")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("manifest", help="manifest .parquet to check")
    p.add_argument("--frames", required=True,
                   help="the frame store it was built from: FRAMES/<corpus> or FRAMES")
    p.add_argument("--json", action="store_true", help="print the checks as JSON")
    p.add_argument("--poses-only", action="store_true",
                   help="the store has poses but no images (benchmarks): skip frames_exist")


def run(args: argparse.Namespace) -> int:
    manifest = Path(args.manifest)
    try:
        checks = run_checks(manifest, Path(args.frames), images=not args.poses_only)
    except KeyError as exc:
        raise GemNavDataError(f"{manifest}: metadata lacks build setting {exc}; rebuild it") \
            from exc
    failed = [c for c in checks if not c.ok]
    if args.json:
        print(json.dumps({"manifest": str(manifest), "ok": not failed,
                          "checks": [asdict(c) for c in checks]}, indent=2))
    else:
        for c in checks:
            print(f"[{'PASS' if c.ok else 'FAIL'}] {c.name}: {c.detail}")
        print(f"{len(checks) - len(failed)}/{len(checks)} checks passed"
              + (f"; failed: {', '.join(c.name for c in failed)}" if failed else ""))
    return 0 if not failed else 1
