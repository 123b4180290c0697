"""``gemnav-data audit``: a leak report for one manifest, or the manifests of one chain.

    gemnav-data audit manifests/scand_d_h2_m111.parquet --frames frames [--json] [--plot P.png]

Over the trajectories the manifests use (a trajectory is in each split some manifest puts
it in), per corpus:

- source groups (bags) in both splits, and routes in both splits (the route of a bag from
  the corpus profile's ``split_group`` regex, whatever ``split_by`` the build used);
- val frames with a near-duplicate train frame: Hamming distance of 64-bit DCT perceptual
  hashes (phash.py) at most ``--max-distance`` (default ``NEAR_DISTANCE``, measured in
  docs/DESIGN.md), over one frame per ``--hash-every`` seconds of each trajectory, their share
  of the hashed val frames, per val bag, and the closest pairs;
- exact duplicate JPEGs across bags (the same bytes in two bags: a BLAKE2b digest of the file);
- bags whose pose streams are identical (the bytes of x, y, yaw of a trajectory).

A leak is any of these (near-duplicates: a share above ``--max-near-share``, default 0); the
verdict line says which, and the exit status is 1, so a CI job can gate on it.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from gemnav_data import phash, splits
from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import POSES_FILE, FrameStore, frame_name, open_store, write_atomic
from gemnav_data.manifest import read_meta
from gemnav_data.profiles import load_profile

# Hamming distance (of 64 bits) at or below which two frames are near-duplicates; the
# measurement behind it is in docs/DESIGN.md (bench/phash_threshold.py prints it again).
NEAR_DISTANCE = 4
TOP_PAIRS = 8
# Frames perceptually hashed: one every this many seconds of each trajectory (every 4th frame
# at 20 Hz, every frame at 2 Hz). Decoding bounds the audit (a 1280x720 JPEG costs ~5 ms even
# reduced: the entropy decode is not reduced); frames 0.2 s apart are near-duplicates of each
# other anyway. Every frame is byte-hashed.
HASH_EVERY_S = 0.2


@dataclass
class Chain:
    """The trajectories of one corpus the manifests use, with the splits they are in."""

    store: FrameStore
    splits_of: dict[str, set[str]]            # traj_id -> splits
    pattern: str                              # the profile's split_group ("" = none)
    manifests: list[str]


def load_chains(manifests: list[str], frames: str) -> list[Chain]:
    """One Chain per corpus; every missing frame store or trajectory is a one-line error."""
    chains: dict[str, Chain] = {}
    for m in manifests:
        meta = read_meta(m)
        corpus = str(meta.get("frame_store", {}).get("corpus", ""))
        root = Path(frames)
        if root.name != corpus and (root / corpus).is_dir():
            root = root / corpus
        if corpus not in chains:
            store = open_store(root)
            profile = load_profile(meta.get("config", {}).get("profile") or store.corpus)
            chains[corpus] = Chain(store, {}, profile.split_group, [])
        chain = chains[corpus]
        if chain.store.corpus != corpus:
            raise GemNavDataError(f"{m}: built from corpus {corpus!r} but --frames {frames} is "
                                  f"corpus {chain.store.corpus!r}; pass its frame store")
        tab = pq.read_table(m, columns=["traj_id", "split"])
        pairs = tab.group_by(["traj_id", "split"]).aggregate([]).to_pylist()
        known = set(chain.store.index["traj_id"])
        lost = sorted({p["traj_id"] for p in pairs} - known)
        if lost:
            raise GemNavDataError(
                f"{m}: {len(lost)} trajectories (first: {lost[0]}) are not in the frame store "
                f"{chain.store.root}; pass the --frames the manifest was built from")
        for p in pairs:
            chain.splits_of.setdefault(str(p["traj_id"]), set()).add(str(p["split"]))
        chain.manifests.append(str(m))
    return list(chains.values())


def _in_both(splits_of: dict[str, set[str]]) -> list[str]:
    return sorted(k for k, s in splits_of.items() if len(s) > 1)


def duplicate_bags(digest: np.ndarray, bag: np.ndarray, names: list[str]) -> list[dict[str, Any]]:
    """Pairs of bags sharing byte-identical frames, with how many digests they share."""
    ids, inv = np.unique(digest, return_inverse=True)
    pairs = np.unique(np.stack([inv, bag], axis=1), axis=0)   # (digest, bag), distinct
    n_bags = np.bincount(pairs[:, 0], minlength=ids.size)
    shared: dict[tuple[str, str], int] = defaultdict(int)
    multi = pairs[n_bags[pairs[:, 0]] > 1]
    for d in np.unique(multi[:, 0]):
        bs = sorted(names[b] for b in multi[multi[:, 0] == d, 1])
        for i, a in enumerate(bs):
            for b in bs[i + 1:]:
                shared[(a, b)] += 1
    return [{"bags": list(k), "frames": v} for k, v in sorted(shared.items())]


def identical_poses(store: FrameStore, trajs: list[str]) -> list[dict[str, Any]]:
    """Sets of bags holding trajectories whose x, y, yaw streams are identical, with how many
    such trajectories."""
    by_hash: dict[str, list[str]] = defaultdict(list)
    for t in trajs:
        tab = pq.read_table(store.root / t / POSES_FILE, columns=["x_m", "y_m", "yaw_rad"])
        h = hashlib.blake2b(digest_size=16)
        for c in ("x_m", "y_m", "yaw_rad"):
            h.update(np.ascontiguousarray(tab.column(c).to_numpy(), np.float64).tobytes())
        by_hash[h.hexdigest()].append(t)
    bag = dict(zip(store.index["traj_id"], map(str, store.index["source_group"]), strict=True))
    shared: dict[tuple[str, ...], int] = defaultdict(int)
    for ts in by_hash.values():
        bags = tuple(sorted({bag[t] for t in ts}))
        if len(bags) > 1:
            shared[bags] += 1
    return [{"bags": list(k), "trajectories": v} for k, v in sorted(shared.items())]


def _frame_list(store: FrameStore, trajs: list[str]) -> tuple[list[Path], list[int],
                                                               np.ndarray, np.ndarray]:
    paths: list[Path] = []
    flags: list[int] = []
    traj_of, frame_of = [], []
    for i, t in enumerate(trajs):
        tab = pq.read_table(store.root / t / POSES_FILE, columns=["frame", "width", "height"])
        n = tab.num_rows
        if not n:
            continue
        flag = phash.reduce_flag(int(tab.column("width")[0].as_py()),
                                 int(tab.column("height")[0].as_py()))
        paths += [store.root / t / frame_name(f) for f in range(n)]
        flags += [flag] * n
        traj_of.append(np.full(n, i, np.int64))
        frame_of.append(np.arange(n, dtype=np.int64))
    if not traj_of:
        return paths, flags, np.zeros(0, np.int64), np.zeros(0, np.int64)
    return paths, flags, np.concatenate(traj_of), np.concatenate(frame_of)


def audit_chain(chain: Chain, max_distance: int, max_near_share: float, workers: int,
                hash_every_s: float = HASH_EVERY_S, top: int = TOP_PAIRS) -> dict[str, Any]:
    """The report of one corpus (plain data: JSON-ready)."""
    store = chain.store
    trajs = sorted(chain.splits_of)
    bag_of = dict(zip(store.index["traj_id"], map(str, store.index["source_group"]),
                      strict=True))
    bag_splits: dict[str, set[str]] = defaultdict(set)
    for t in trajs:
        bag_splits[bag_of[t]] |= chain.splits_of[t]
    routes: dict[str, set[str]] = defaultdict(set)
    unmatched: list[str] = []
    if chain.pattern:
        group_of, unmatched = splits.split_groups(bag_splits, "route", chain.pattern)
        for b, s in bag_splits.items():
            if b not in unmatched:
                routes[group_of[b]] |= s
    paths, flags, traj_of, frame_of = _frame_list(store, trajs)
    rate = dict(zip(store.index["traj_id"], store.index["rate_hz"], strict=True))
    every = np.array([max(1, round(float(rate[t]) * hash_every_s)) for t in trajs])
    fh = phash.hash_files(paths, flags, workers, decode=frame_of % every[traj_of] == 0)
    if not fh.ok.all():
        bad = np.flatnonzero(~fh.ok)
        raise GemNavDataError(
            f"{paths[bad[0]]}: missing or not a JPEG ({bad.size} of {len(paths)} frames); the "
            "frame store is incomplete: pass the --frames the manifests were built from, or "
            "rerun extract with --overwrite")
    bag_names = sorted(bag_splits)
    bag_idx = {b: i for i, b in enumerate(bag_names)}
    bag_of_frame = np.array([bag_idx[bag_of[t]] for t in trajs], np.int64)[traj_of]
    in_val = np.array(["val" in chain.splits_of[t] for t in trajs])[traj_of]
    in_train = np.array(["train" in chain.splits_of[t] for t in trajs])[traj_of]
    usable = fh.hashed & ~fh.flat
    q, tr = np.flatnonzero(in_val & usable), np.flatnonzero(in_train & usable)
    dist, nn = phash.nearest(fh.code[q], fh.code[tr], workers)
    near = dist <= max_distance
    # The closest pairs, one per (val trajectory, train trajectory): a standing robot's
    # frames would otherwise fill the list with one place.
    order, seen = [], set()
    for k in np.lexsort((q, dist)) if tr.size else []:
        key = (int(traj_of[q[k]]), int(traj_of[tr[nn[k]]]))
        if key not in seen:
            seen.add(key)
            order.append(k)
            if len(order) == top:
                break
    pairs = [{"distance": int(dist[k]),
              "val": {"traj_id": trajs[traj_of[q[k]]], "frame": int(frame_of[q[k]])},
              "train": {"traj_id": trajs[traj_of[tr[nn[k]]]],
                        "frame": int(frame_of[tr[nn[k]]])}}
             for k in order]
    near_bags: dict[str, int] = defaultdict(int)
    for k in np.flatnonzero(near):
        near_bags[bag_names[bag_of_frame[q[k]]]] += 1
    share = float(near.mean()) if near.size else 0.0
    report: dict[str, Any] = {
        "corpus": store.corpus, "frame_store": str(store.root), "manifests": chain.manifests,
        "trajectories": len(trajs), "frames": len(paths), "hash_every_s": hash_every_s,
        "hashed_frames": int(fh.hashed.sum()), "flat_frames": int(fh.flat.sum()),
        "bags_in_both_splits": _in_both(bag_splits),
        "routes_in_both_splits": _in_both(routes) if chain.pattern else None,
        "bags_without_route": unmatched,
        "near_duplicates": {
            "max_distance": max_distance, "val_frames": int(q.size),
            "train_frames": int(tr.size), "val_frames_near": int(near.sum()), "share": share,
            "distance_histogram": np.bincount(dist, minlength=65)[:65].tolist(),
            "val_bags": dict(sorted(near_bags.items())), "worst": pairs},
        "duplicate_jpegs": duplicate_bags(fh.digest, bag_of_frame, bag_names),
        "identical_poses": identical_poses(store, trajs)}
    reasons = []
    if report["bags_in_both_splits"]:
        reasons.append(f"{len(report['bags_in_both_splits'])} bags in both splits")
    if report["routes_in_both_splits"]:
        reasons.append(f"{len(report['routes_in_both_splits'])} routes in both splits")
    if near.any() and share > max_near_share:
        reasons.append(f"{share:.2%} of val frames have a near-duplicate train frame")
    if report["duplicate_jpegs"]:
        reasons.append(f"{len(report['duplicate_jpegs'])} bag pairs share identical JPEGs")
    if report["identical_poses"]:
        reasons.append(f"{len(report['identical_poses'])} sets of bags with identical poses")
    report["leak"] = bool(reasons)
    report["verdict"] = ("LEAK: " + "; ".join(reasons)) if reasons else "clean"
    return report


def render(reports: list[dict[str, Any]]) -> str:
    lines = []
    for r in reports:
        nd = r["near_duplicates"]
        lines.append(f"corpus {r['corpus']} ({r['frame_store']}): {r['trajectories']} "
                     f"trajectories, {r['frames']} frames byte-hashed, {r['hashed_frames']} "
                     f"perceptually (one per {r['hash_every_s']} s; {r['flat_frames']} flat)")
        lines.append(f"  bags in both splits: {len(r['bags_in_both_splits'])} "
                     f"{r['bags_in_both_splits'][:5]}")
        if r["routes_in_both_splits"] is None:
            lines.append("  routes: the profile defines no split_group")
        else:
            lines.append(f"  routes in both splits: {len(r['routes_in_both_splits'])} "
                         f"{r['routes_in_both_splits'][:5]}; bags without a route: "
                         f"{len(r['bags_without_route'])}")
        lines.append(f"  near-duplicates (Hamming <= {nd['max_distance']} of 64): "
                     f"{nd['val_frames_near']} of {nd['val_frames']} val frames "
                     f"({nd['share']:.2%}) against {nd['train_frames']} train frames; by val "
                     f"bag: {dict(list(nd['val_bags'].items())[:5])}")
        for p in nd["worst"]:
            lines.append(f"    d={p['distance']:2d}  val {p['val']['traj_id']}:{p['val']['frame']}"
                         f"  train {p['train']['traj_id']}:{p['train']['frame']}")
        lines.append(f"  identical JPEGs across bags: {len(r['duplicate_jpegs'])} bag pairs "
                     + ", ".join(f"{d['bags'][0]} = {d['bags'][1]} ({d['frames']} frames)"
                                 for d in r["duplicate_jpegs"][:5]))
        lines.append(f"  identical pose streams across bags: {len(r['identical_poses'])} "
                     + ", ".join(" = ".join(d["bags"]) + f" ({d['trajectories']} trajectories)"
                                 for d in r["identical_poses"][:5]))
        lines.append(f"  verdict {r['corpus']}: {r['verdict']}")
    leak = any(r["leak"] for r in reports)
    lines.append("verdict: " + ("LEAK (exit 1)" if leak else "clean"))
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("manifests", nargs="+", help="manifest(s) of one chain (.parquet)")
    p.add_argument("--frames", required=True, help="frame store: FRAMES/<corpus> or FRAMES")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--plot", help="PNG of the closest val/train pairs (default: none)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --plot")
    p.add_argument("--max-distance", type=int, default=NEAR_DISTANCE,
                   help=f"near-duplicate Hamming distance, of 64 bits (default {NEAR_DISTANCE})")
    p.add_argument("--max-near-share", type=float, default=0.0,
                   help="share of val frames with a near-duplicate tolerated (default 0)")
    p.add_argument("--workers", type=int, default=2,
                   help="threads decoding and searching (default 2)")
    p.add_argument("--hash-every", type=float, default=HASH_EVERY_S,
                   help=f"perceptually hash one frame per this many seconds (default "
                        f"{HASH_EVERY_S}; 0 = every frame)")


def run(args: argparse.Namespace) -> int:
    if not 0 <= args.max_distance <= 64:
        raise GemNavDataError(f"--max-distance must be in 0..64, got {args.max_distance}")
    if not 0.0 <= args.max_near_share <= 1.0:
        raise GemNavDataError(f"--max-near-share must be in [0, 1], got {args.max_near_share}")
    plot = Path(args.plot) if args.plot else None
    if plot is not None and plot.exists() and not args.overwrite:
        raise GemNavDataError(f"{plot}: already exists; pass --overwrite to replace it")
    chains = load_chains(args.manifests, args.frames)
    if args.hash_every < 0:
        raise GemNavDataError(f"--hash-every must be >= 0 seconds, got {args.hash_every}")
    reports = [audit_chain(c, args.max_distance, args.max_near_share, args.workers,
                           args.hash_every) for c in chains]
    if plot is not None:
        from gemnav_data.auditplot import plot_pairs
        write_atomic(plot, lambda tmp: plot_pairs(reports, {c.store.corpus: c.store
                                                            for c in chains}, tmp))
    leak = any(r["leak"] for r in reports)
    if args.json:
        print(json.dumps({"leak": leak, "corpora": reports}, indent=1))
    else:
        print(render(reports))
    if plot is not None:
        print(f"wrote {plot}", file=sys.stderr)
    return 1 if leak else 0
