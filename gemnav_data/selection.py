"""Which candidates become rows: the trajectory and stop outcome of every candidate, and the
per-split choice of stop rows that hits ``stop_frac`` after every filter.

Every candidate (t on the stride grid) gets both outcomes, each a pure function of the poses
and its own seeded generator:

- as a trajectory row: 8 waypoints at exact times must exist; the sampler's goal (distance or
  frame sampler, ``far_goal`` for goals past the trajectory's end); the goal must lie outside
  the goal radius (one rule for both samplers: a goal inside it is what a stop row is); the
  behind-robot filter; a standing row (waypoints all within ``standing_max_m``) is kept with
  probability ``standing_keep``.
- as a stop row: a goal frame strictly after t inside the radius (``sampling.stop_goals``);
  the behind-robot and rotation-in-place filters.

Per split, the candidates whose stop outcome survives are put in one seeded random order and
the first S become stop rows, the others of the split become trajectory rows where their
trajectory outcome survives. S minimises |S - stop_frac * rows(S)| (ties to the smaller S),
where rows(S) = S + the surviving trajectory outcomes of the candidates not among the first S;
so the stop share of each split's rows is stop_frac to within half a row, unless the split has
too few stop candidates (then all are used, counted in ``stop_short``).
Dropped candidates are counted once each, by the first trajectory-outcome reason in the order
short horizon, far goal, goal in radius, behind, standing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from gemnav_data import filters, sampling

if TYPE_CHECKING:
    from gemnav_data.build import BuildConfig

Rows = dict[str, np.ndarray]
T_TRAJ, T_REACHED = 0, 1
# Stage ids of the seeded generators (never renumber: it would change every manifest).
RNG_KIND, RNG_GOAL, RNG_STOP, RNG_MODALITY, RNG_NEG, RNG_EVAL, RNG_STANDING = range(7)
HIST_EDGES_M = tuple(float(e) for e in range(16))       # goal-distance histogram, 1 m bins


def stage_rng(seed: int, stage: int) -> np.random.Generator:
    """The generator of one build stage (RNG_*)."""
    return np.random.default_rng([seed, stage])


def stop_count(pool_traj_ok: np.ndarray, n_traj_ok: int, frac: float) -> int:
    """S of the module docstring, for a pool in its drawing order."""
    s = np.arange(pool_traj_ok.size + 1)
    taken = np.concatenate([[0], np.cumsum(pool_traj_ok)])
    g = s - frac * (s + n_traj_ok - taken)
    return int(np.argmin(np.abs(g)))


def histogram(dist: np.ndarray) -> list[int]:
    edges = np.array(HIST_EDGES_M)
    return [int(c) for c in np.histogram(np.clip(dist, 0, edges[-1]), bins=edges)[0]]


def sample_rows(poses: sampling.Poses, cfg: BuildConfig,
                traj_split: np.ndarray) -> tuple[Rows, dict[str, Any]]:
    """Rows before negatives and flip twins, as column arrays, and the per-stage counts."""
    sigma, rate, radius2 = cfg.sigma_frames, cfg.rate_hz, cfg.goal_radius_m ** 2
    traj, t = sampling.candidate_frames(poses, cfg.stride)
    n = t.size
    counts: dict[str, Any] = {"trajectories": len(poses.traj_ids), "frames": int(poses.x_m.size),
                              "candidates": int(n)}
    # --- trajectory outcome ---
    full = sampling.has_waypoints(poses, traj, t, sigma, rate)
    idx = np.flatnonzero(full)
    goal_rng = stage_rng(cfg.seed, RNG_GOAL)
    tg = np.full(n, -1, dtype=np.int64)
    redraws = 0
    if cfg.sampler == "distance":
        tg[idx], redraws, _ = sampling.distance_goals(poses, traj[idx], t[idx], cfg.d_min_m,
                                                      cfg.d_max_m, cfg.far_goal,
                                                      cfg.max_redraws, goal_rng)
    else:
        tg[idx] = sampling.frame_goals(poses, traj[idx], t[idx], sigma, cfg.goal_radius_m,
                                       goal_rng)
    found = tg >= 0
    base = poses.starts[traj] + t
    g_flat = poses.starts[traj] + np.maximum(tg, 0)
    in_radius = found & (sampling.displacement_sq_m2(poses, base, g_flat) <= radius2)
    xy_t, dist_t, dyaw_t = sampling.goal_geometry(poses, traj, t, traj, np.maximum(tg, 0))
    behind_t = found & ~in_radius & filters.behind_robot(xy_t, cfg.behind_x_m)
    wp = sampling.waypoints_body(poses, traj, t, sigma, rate)
    stand = found & ~in_radius & ~behind_t & sampling.standing(wp, cfg.standing_max_m)
    keep_stand = stage_rng(cfg.seed, RNG_STANDING).random(n) < cfg.standing_keep
    traj_ok = found & ~in_radius & ~behind_t & (~stand | keep_stand)
    # --- stop outcome ---
    sg = sampling.stop_goals(poses, traj, t, cfg.goal_radius_m, stage_rng(cfg.seed, RNG_STOP))
    s_found = sg >= 0
    xy_s, dist_s, dyaw_s = sampling.goal_geometry(poses, traj, t, traj, np.maximum(sg, 0))
    fr = filters.apply_filters(xy_s, s_found, dyaw_s, cfg.behind_x_m,
                               float(np.deg2rad(cfg.rotation_max_deg)))
    stop_ok = s_found & fr.keep
    # --- stop rows per split ---
    order = stage_rng(cfg.seed, RNG_KIND).permutation(n)
    is_stop = np.zeros(n, dtype=bool)
    cand_split = traj_split[traj]
    short: dict[str, int] = {}
    for split in np.unique(cand_split):
        in_s = cand_split == split
        pool = order[stop_ok[order] & in_s[order]]
        k = stop_count(traj_ok[pool], int((traj_ok & in_s).sum()), cfg.stop_frac)
        is_stop[pool[:k]] = True
        rows_s = k + int((traj_ok & in_s & ~is_stop).sum())
        if k == pool.size and k < cfg.stop_frac * rows_s - 0.5:
            short[("train", "val")[int(split)]] = round(cfg.stop_frac * rows_s) - k
    other = ~is_stop
    far = full & ~found
    counts["dropped_short_horizon"] = int((other & ~full).sum())
    counts["dropped_far_goal" if cfg.sampler == "distance" else "dropped_goal_in_radius"] = \
        int((other & far).sum())
    if cfg.sampler == "distance":
        counts["dropped_goal_in_radius"] = int((other & in_radius).sum())
    counts["dropped_behind"] = int((other & behind_t).sum())
    counts["dropped_standing"] = int((other & stand & ~keep_stand).sum())
    counts["standing_rows"] = int((other & stand & keep_stand).sum())
    counts["redraws"] = redraws
    counts["stop_pool"] = {"eligible": int(stop_ok.sum()),
                           "no_later_frame_in_radius": int((~s_found).sum()),
                           "behind": int((s_found & filters.behind_robot(
                               xy_s, cfg.behind_x_m)).sum()),
                           "rotation": fr.dropped_rotation}
    counts["stop_short"] = short
    keep = is_stop | traj_ok
    stop_k = is_stop[keep]
    pick = lambda a, b: np.where(stop_k if a.ndim == 1 else stop_k[:, None], a[keep], b[keep])  # noqa: E731
    rows: Rows = {"traj": traj[keep], "t": t[keep], "goal_t": pick(sg, tg),
                  "xy": pick(xy_s, xy_t), "dist": pick(dist_s, dist_t),
                  "dyaw": pick(dyaw_s, dyaw_t), "wp": wp[keep],
                  "target": np.where(stop_k, T_REACHED, T_TRAJ).astype(np.int8),
                  "standing": (stand & keep_stand)[keep] & ~stop_k}
    counts["goal_dist_hist_m"] = {
        "edges": list(HIST_EDGES_M),
        "trajectory": histogram(rows["dist"][~stop_k]),
        "goal_reached": histogram(rows["dist"][stop_k]),
    }
    with_rows = np.bincount(rows["traj"], minlength=len(poses.traj_ids))
    empty = [poses.traj_ids[i] for i in np.flatnonzero(with_rows == 0)]
    counts["trajectories_without_samples"] = len(empty)
    counts["_empty_examples"] = empty[:5]
    return rows, counts
