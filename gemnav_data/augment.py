"""Augmentation at the manifest level: modality mix, cross-trajectory negatives, flip twins.

- Modalities: each row draws pose (4), ego+pose (5) or ego (6) with the recipe's weights.
- Negatives: about ``neg_frac`` of the image-bearing (5, 6) ``trajectory`` rows get the goal
  view of a frame drawn uniformly from the trajectories of ANOTHER source_group in the SAME
  split recorded by the SAME robot and image topic (its "kind"), and target
  ``goal_unreachable``, so "another robot's camera" is never a cue the positives lack. Only
  when the split holds no other group of the row's kind does the draw fall back to any other
  group of the split (counted: ``negatives_fallback``). ``goal_xy`` keeps the position of the
  positive goal it replaced, whose frame is kept in ``pos_goal_t``. Pose-only rows never become
  negatives (without a goal image there is nothing disconnected to refuse); stop rows stay stop
  rows (so ``goal_reached`` keeps its share and a negative's replaced goal is a sampler
  goal). A split holding a single source_group can get no negatives: its chosen rows stay
  positive and are counted.
- Flip twins: every row gets a mirrored twin (``flip=True``): body y and yaw deltas negated,
  same frames (the loader mirrors the images).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from gemnav_data.geometry import wrap_angle
from gemnav_data.manifest import IMAGE_MODALITIES, MODALITIES
from gemnav_data.sampling import Poses

I64 = NDArray[np.int64]


def assign_modalities(n: int, weights: tuple[float, float, float],
                      rng: np.random.Generator) -> NDArray[np.int8]:
    """Modality id per row, drawn with ``weights`` for (pose, ego+pose, ego)."""
    w = np.asarray(weights, dtype=np.float64)
    return rng.choice(np.asarray(MODALITIES, dtype=np.int8), size=n, p=w / w.sum())


class Negatives(NamedTuple):
    is_negative: NDArray[np.bool_]
    goal_traj: I64            # trajectory index of the goal view (own trajectory if positive)
    goal_t: I64
    impossible: int           # rows drawn as negatives in splits with one source_group
    impossible_splits: tuple[int, ...]
    fallback: int             # negatives whose goal is from another kind (none of theirs)


def _draw_from_pool(poses: Poses, pool: I64, group_of_traj: I64, rows_group: I64,
                    rng: np.random.Generator) -> tuple[I64, I64]:
    """(trajectory, frame) uniform over the frames of ``pool`` outside each row's own group.

    Every row's pool must hold a frame of another group."""
    pool = pool[np.lexsort((pool, group_of_traj[pool]))]   # each group one contiguous range
    pool_groups = group_of_traj[pool]
    sizes = poses.n_frames[pool]
    traj_first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    total = int(sizes.sum())
    g_ids, g_pos = np.unique(pool_groups, return_index=True)
    g_n = np.array([sizes[pool_groups == g].sum() for g in g_ids], dtype=np.int64)
    g_lo_of = np.full(int(group_of_traj.max()) + 1, 0, dtype=np.int64)
    g_n_of = np.zeros(int(group_of_traj.max()) + 1, dtype=np.int64)
    g_lo_of[g_ids] = traj_first[g_pos]
    g_n_of[g_ids] = g_n
    lo, own = g_lo_of[rows_group], g_n_of[rows_group]
    u = np.floor(rng.random(rows_group.size) * (total - own)).astype(np.int64)
    u = u + np.where(u >= lo, own, 0)            # skip over the row's own group
    k = np.searchsorted(traj_first, u, side="right") - 1
    return pool[k], u - traj_first[k]


def cross_trajectory_negatives(poses: Poses, traj: I64, goal_t: I64, modality: NDArray[np.int8],
                               eligible: NDArray[np.bool_], traj_split: NDArray[np.int8],
                               neg_frac: float, rng: np.random.Generator) -> Negatives:
    """Draw negatives among ``eligible`` image-bearing rows and their goal frames (uniform over
    the frames of other-group trajectories of the row's split and kind; module docstring)."""
    drawn = eligible & np.isin(modality, IMAGE_MODALITIES) & (rng.random(traj.size) < neg_frac)
    _, group_of_traj = np.unique(np.asarray(poses.groups, dtype=object), return_inverse=True)
    _, kind_of_traj = np.unique(np.asarray(poses.kinds, dtype=object), return_inverse=True)
    group_of_traj = group_of_traj.astype(np.int64)
    goal_traj = traj.copy()
    new_goal_t = goal_t.copy()
    is_neg = np.zeros(traj.size, dtype=bool)
    impossible, fallback = 0, 0
    impossible_splits: list[int] = []
    for split in np.unique(traj_split):
        in_split = traj_split == split
        rows = np.flatnonzero(drawn & in_split[traj])
        if not rows.size:
            continue
        if np.unique(group_of_traj[in_split]).size < 2:
            impossible += int(rows.size)
            impossible_splits.append(int(split))
            continue
        for kind in np.unique(kind_of_traj[traj[rows]]):
            k_rows = rows[kind_of_traj[traj[rows]] == kind]
            same = np.flatnonzero(in_split & (kind_of_traj == kind))
            if np.unique(group_of_traj[same]).size >= 2:
                pool = same
            else:                                 # no other group of this kind: any other
                pool = np.flatnonzero(in_split)
                fallback += int(k_rows.size)
            gt, gf = _draw_from_pool(poses, pool, group_of_traj, group_of_traj[traj[k_rows]],
                                     rng)
            goal_traj[k_rows], new_goal_t[k_rows] = gt, gf
            is_neg[k_rows] = True
    return Negatives(is_neg, goal_traj, new_goal_t, impossible, tuple(impossible_splits),
                     fallback)


def mirror(waypoints: NDArray[np.floating], goal_xy: NDArray[np.floating],
           goal_dyaw_rad: NDArray[np.floating]) -> tuple[NDArray[np.float64], ...]:
    """Left-right mirror of body-frame quantities: y -> -y, yaw delta -> -yaw delta (wrapped)."""
    wp = np.array(waypoints, dtype=np.float64)
    wp[:, 1::2] *= -1.0
    xy = np.array(goal_xy, dtype=np.float64)
    xy[:, 1] *= -1.0
    return wp, xy, wrap_angle(-np.asarray(goal_dyaw_rad, dtype=np.float64))
