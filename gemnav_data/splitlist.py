"""Splits at the edges: ``gemnav-data split`` writes a stratified val list (the way a lab
publishes and pins a split), and ``assign_splits`` gives a build its split from the rule or a
list (the rules themselves are in splits.py).

    gemnav-data split --frames FRAMES/scand --val-frac 0.1 [--split-seed 0] \
        [--split-by route] --out val.txt

One source group a line, sorted; ``#`` comment lines record the seed, the fraction, the store
fingerprint and the val groups per robot. Every robot with two or more bags gets at least one
bag in val and one in train (``splits.stratified_val``). ``gemnav-data build --val-groups
val.txt`` then puts exactly those groups in val; every recipe of one chain should name the
same list.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from gemnav_data import splits
from gemnav_data.errors import GemNavDataError
from gemnav_data.framestore import INDEX_FILE, FrameStore, find_store, open_store, write_atomic
from gemnav_data.profiles import CorpusProfile, load_profile
from gemnav_data.sampling import Poses


def route_pattern(profile: CorpusProfile, split_by: str) -> str:
    """The profile's split_group regex; an error when ``split_by`` needs one it lacks."""
    if split_by != "bag" and not profile.split_group:
        raise GemNavDataError(
            f"{profile.source_file}: corpus profile {profile.name!r} defines no split_group "
            f"regex, which split_by {split_by!r} needs; add one or use --split-by bag")
    return profile.split_group


def val_list_text(robot_of_group: dict[str, str], split_seed: int, val_frac: float,
                  fingerprint: str, corpus: str, split_by: str = "bag") -> tuple[str, list[str]]:
    """The file's text and its val groups."""
    val = splits.stratified_val(robot_of_group, split_seed, val_frac)
    lines = [f"# gemnav-data split: corpus {corpus}, split_by {split_by}, split_seed "
             f"{split_seed}, val_frac {val_frac}, frame store {fingerprint}",
             f"# split fingerprint {splits.split_fingerprint(val)}"]
    for robot in sorted(set(robot_of_group.values())):
        mine = [g for g, r in robot_of_group.items() if r == robot]
        n_val = sum(g in val for g in mine)
        lines.append(f"# robot {robot}: {n_val} of {len(mine)} groups in val")
    return "\n".join([*lines, *val]) + "\n", val


def assign_splits(poses: Poses, store: FrameStore, val_groups: str, split_seed: int,
                  val_frac: float, val_only: bool, split_by: str = "bag",
                  pattern: str = "") -> tuple[np.ndarray, dict[str, Any], list[str]]:
    """The build's split: code per trajectory, the metadata ``split`` block and the warnings
    to print (``val_groups``: a val list file, "" for the hash rule; ``split_by`` and the
    profile's ``pattern`` give each bag its split group, splits.split_groups)."""
    group_of, unmatched = splits.split_groups(poses.groups, split_by, pattern)
    val_list = splits.read_val_list(val_groups, group_of.values(), split_by) \
        if val_groups else None
    split_of = splits.assign_groups(group_of.values(), split_seed, val_frac, val_only, val_list)
    traj_split = np.array([split_of[group_of[g]] for g in poses.groups], dtype=np.int8)
    robot_of_bag = {str(g): str(r) for g, r in zip(store.index["source_group"],
                                                   store.index["robot"], strict=True)}
    robot_of = splits.group_robots(group_of, robot_of_bag)
    val = sorted(g for g, c in split_of.items() if c == splits.VAL)
    rule = "val_only" if val_only else ("list" if val_list is not None else "hash")
    block: dict[str, Any] = {
        "rule": rule, "split_by": split_by, "split_seed": split_seed, "val_frac": val_frac,
        "val_groups": val, "train_groups": sorted(set(split_of) - set(val)),
        "fingerprint": splits.split_fingerprint(val),
        "val_robots": sorted({robot_of_bag.get(b, "") for b, g in group_of.items()
                              if split_of[g] == splits.VAL})}
    if split_by != "bag":
        block.update(group_pattern=pattern, group_of_bag=group_of,
                     unmatched_bags=len(unmatched), unmatched_bag_names=unmatched)
    problems = splits.split_warnings(split_of, robot_of, bool(val_only))
    warnings = []
    if problems:
        warnings.append(
            f"split (rule {rule}, split_seed {split_seed}): {'; '.join(problems)}; pin a "
            "stratified split with `gemnav-data split --frames FRAMES --val-frac X --out "
            "val.txt` and build with --val-groups val.txt")
    if unmatched:
        warnings.append(
            f"split_by {split_by}: {len(unmatched)} bag(s) whose name does not match the "
            f"profile's split_group are their own split group (e.g. {unmatched[:3]}); rename "
            "them or extend the profile's split_group regex")
    return traj_split, block, warnings


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", required=True, help="frame store: FRAMES/<corpus> or FRAMES")
    p.add_argument("--val-frac", type=float, required=True,
                   help="share of each robot's source groups put in val")
    p.add_argument("--split-seed", type=int, default=0, help="hash seed (default 0)")
    p.add_argument("--out", required=True, help="val list file to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--split-by", choices=splits.SPLIT_BY, default="bag",
                   help="split groups: bags, or routes from the profile's split_group "
                        "(default bag; the headline SCAND recipes use route)")
    p.add_argument("--profile", help="corpus profile name or path (default: the corpus name)")


def run(args: argparse.Namespace) -> int:
    if not 0.0 <= args.val_frac <= 1.0:
        raise GemNavDataError(f"--val-frac must be in [0, 1], got {args.val_frac}")
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise GemNavDataError(f"{out}: already exists; pass --overwrite to replace it")
    if not out.parent.is_dir():
        raise GemNavDataError(f"{out.parent}: output folder does not exist; create it first")
    root = Path(args.frames)
    if root.is_dir() and not (root / INDEX_FILE).is_file():  # FRAMES holding one corpus
        corpora = [d.name for d in sorted(root.iterdir()) if (d / INDEX_FILE).is_file()]
        if len(corpora) == 1:
            root = root / corpora[0]
    store = open_store(find_store(root, ""))
    robot_of_bag = {str(g): str(r) for g, r in zip(store.index["source_group"],
                                                   store.index["robot"], strict=True)}
    pattern = ""
    if args.split_by != "bag":
        pattern = route_pattern(load_profile(args.profile or store.corpus), args.split_by)
    group_of, unmatched = splits.split_groups(robot_of_bag, args.split_by, pattern)
    robot_of = splits.group_robots(group_of, robot_of_bag)
    text, val = val_list_text(robot_of, args.split_seed, args.val_frac, store.fingerprint(),
                              store.corpus, args.split_by)
    write_atomic(out, lambda tmp: Path(tmp).write_text(text))
    if unmatched:
        print(f"gemnav-data split: warning: {len(unmatched)} bag(s) do not match the profile's "
              f"split_group and are their own group (e.g. {unmatched[:3]})", file=sys.stderr)
    print(f"wrote {out}: {len(val)} of {len(robot_of)} {args.split_by} split groups in val "
          f"(fingerprint {splits.split_fingerprint(val)})")
    return 0
