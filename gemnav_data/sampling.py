"""Sample construction over a whole corpus at once: candidates, waypoints, goals, history.

Every trajectory of a corpus is concatenated into flat arrays (:class:`Poses`): frame ``f`` of
trajectory ``j`` is flat row ``starts[j] + f``. All functions here are pure numpy, vectorised
over every candidate of every trajectory, and take an explicit ``numpy.random.Generator``.

Goal rules (paper, "Data pipeline"):

- distance sampler: draw ``d ~ U[d_min, d_max)``; the goal is the first frame after t whose
  straight-line displacement from p_t exceeds d. If the trajectory ends first, d is redrawn
  (for those rows only) up to ``max_redraws`` times, then the row is dropped and counted.
- frame sampler: ``t_g = t + offset * sigma``, ``offset ~ U{1..8}``.
- stop rows (``goal_reached``): let ``e`` be the first frame after t whose displacement from
  p_t reaches the goal radius (or the trajectory end). ``t_g ~ U{t, ..., e-1}``: a frame of the
  contiguous stretch during which the robot has not yet left the radius around p_t, so stops
  and slow segments give many distinct stop goals and a fast walk gives t_g = t (the goal view
  is the current view: the robot is at the goal).

The search "first frame j > t with |p_j - p_t| > d" is exact and needs no fixed horizon (a stop
can last minutes): displacement never exceeds the path length walked, so frames whose
cumulative arc length from t is below d are skipped with one ``searchsorted``; the remaining
frames are scanned in windows, for unresolved rows only; after each window the same bound
from its last frame k (D(j) <= D(k) + arclen(k, j)) skips ahead again. A row stops
early when the bounding box of the rest of its trajectory lies within the threshold of p_t
(no later frame can exceed it), so a d too long for the trajectory's remainder costs little.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gemnav_data.geometry import to_body_frame, wrap_angle

I64 = NDArray[np.int64]
F64 = NDArray[np.float64]

N_WAYPOINTS = 8
# Arc-length pruning slack (m): absorbs rounding of the cumulative sum; scanning from a frame
# too early is harmless (the exact test runs there too), too late would not be.
_ARCLEN_SLACK_M = 1e-6
# Frames tested per row and step; after each window the arc-length bound jumps ahead, so
# short windows waste least (bench: 4 frames beat 2, 8 and 16).
_WINDOW = 4
# ... up to this many for rows still open after many rounds (see first_exceeding).
_MAX_WINDOW = 256


@dataclass(frozen=True)
class Poses:
    """All trajectories of a corpus as flat arrays (see the module docstring)."""

    traj_ids: tuple[str, ...]        # sorted; the trajectory index is a position in this tuple
    groups: tuple[str, ...]          # source_group of each trajectory
    starts: I64                      # flat row of frame 0 of each trajectory
    n_frames: I64
    x_m: F64
    y_m: F64
    yaw_rad: F64
    arclen_m: F64                    # cumulative path length along the flat arrays
    # Bounding box of frames j..last of j's trajectory (suffix min/max of x and y).
    suffix_box_m: F64                # (N, 4): x_min, x_max, y_min, y_max

    @property
    def last(self) -> I64:
        """Flat row of the last frame of each trajectory."""
        return self.starts + self.n_frames - 1


def make_poses(traj_ids: list[str], groups: list[str], xs: list[NDArray[np.floating]],
               ys: list[NDArray[np.floating]], yaws: list[NDArray[np.floating]]) -> Poses:
    """Concatenate per-trajectory arrays (given in ``traj_ids`` order, sorted by the caller)."""
    n = np.array([len(a) for a in xs], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64)
    x = np.concatenate(xs).astype(np.float64) if xs else np.zeros(0)
    y = np.concatenate(ys).astype(np.float64) if ys else np.zeros(0)
    yaw = np.concatenate(yaws).astype(np.float64) if yaws else np.zeros(0)
    step = np.hypot(np.diff(x), np.diff(y))
    arclen = np.concatenate([[0.0], np.cumsum(step)])
    box = np.empty((x.size, 4))
    for s, e in zip(starts, starts + n, strict=True):   # one pass per trajectory, not per frame
        for col, a, acc in ((0, x, np.minimum), (1, x, np.maximum), (2, y, np.minimum),
                            (3, y, np.maximum)):
            box[s:e, col] = acc.accumulate(a[s:e][::-1])[::-1]
    return Poses(tuple(traj_ids), tuple(groups), starts, n, x, y, yaw, arclen, box)


def displacement_sq_m2(poses: Poses, base: I64, idx: NDArray[np.int64]) -> F64:
    """|p_idx - p_base|^2 (m^2); ``idx`` may carry a trailing window axis.

    Squared distances are what every goal rule compares, in the build and in validate alike,
    so both decide ties identically.
    """
    b = base if idx.ndim == 1 else base[:, None]
    dx = poses.x_m[idx] - poses.x_m[b]
    dy = poses.y_m[idx] - poses.y_m[b]
    return dx * dx + dy * dy


def reach_bound_m(poses: Poses, base: I64, lo: I64) -> F64:
    """An upper bound on |p_j - p_base| over frames j >= lo of the same trajectory."""
    box = poses.suffix_box_m[lo]
    bx, by = poses.x_m[base], poses.y_m[base]
    dx = np.maximum(np.abs(bx - box[:, 0]), np.abs(box[:, 1] - bx))
    dy = np.maximum(np.abs(by - box[:, 2]), np.abs(box[:, 3] - by))
    return np.hypot(dx, dy) * (1 + 1e-12) + 1e-12     # rounding slack keeps it an upper bound


def first_exceeding(poses: Poses, base: I64, first: I64, last: I64, threshold_sq_m2: F64,
                    inclusive: bool = False) -> I64:
    """Per row, the smallest flat index j in [first, last] with |p_j - p_base|^2 > threshold
    (>= when ``inclusive``); -1 where there is none.

    Exact: frames whose arc length from ``base`` is below the threshold distance cannot reach
    it and are skipped; the rest are scanned in short windows, each followed by the same skip
    from the window's last frame k (D(j) <= D(k) + arclen(k, j)); a row ends early when the
    bounding box of the rest of its trajectory stays inside the threshold.
    """
    base, last = np.asarray(base, np.int64), np.asarray(last, np.int64)
    thr2 = np.broadcast_to(np.asarray(threshold_sq_m2, np.float64), base.shape)
    thr = np.sqrt(thr2)
    cum = poses.arclen_m
    lo = np.searchsorted(cum, cum[base] + thr - _ARCLEN_SLACK_M, side="left").astype(np.int64)
    lo = np.maximum(np.asarray(first, np.int64), lo)
    out = np.full(base.shape, -1, dtype=np.int64)
    active = np.flatnonzero(lo <= last)
    rounds = 0
    while active.size:
        # Rows still open after many rounds stand still or creep (a stop, a slow turn): widen
        # their window geometrically so the tail costs a few rounds, not hundreds.
        offs = np.arange(min(_WINDOW << (rounds // 4), _MAX_WINDOW), dtype=np.int64)
        rounds += 1
        active = active[reach_bound_m(poses, base[active], lo[active]) + _ARCLEN_SLACK_M
                        >= thr[active]]
        idx = lo[active, None] + offs
        valid = idx <= last[active, None]
        np.minimum(idx, last[active, None], out=idx)
        d2 = displacement_sq_m2(poses, base[active], idx)
        hit = (d2 >= thr2[active, None]) if inclusive else (d2 > thr2[active, None])
        hit &= valid
        found = hit.any(axis=1)
        out[active[found]] = idx[found, np.argmax(hit[found], axis=1)]
        rest = active[~found]
        # Frames after the window's last frame k satisfy D(j) <= D(k) + arclen(k, j): jump to
        # the first frame whose arc length from k could close the gap thr - D(k).
        k = idx[~found, -1]
        gap = thr[rest] - np.sqrt(d2[~found, -1])
        jump = np.searchsorted(cum, cum[k] + gap - _ARCLEN_SLACK_M, side="left")
        lo[rest] = np.maximum(k + 1, jump)
        active = rest[lo[rest] <= last[rest]]
    return out


def candidate_frames(poses: Poses, stride: int) -> tuple[I64, I64]:
    """(trajectory index, t) of every candidate current frame: t = 0, stride, 2*stride, ..."""
    per = (poses.n_frames + stride - 1) // stride
    traj = np.repeat(np.arange(len(per), dtype=np.int64), per)
    first_of = np.repeat(np.cumsum(per) - per, per)
    t = (np.arange(traj.size, dtype=np.int64) - first_of) * stride
    return traj, t


def has_waypoints(poses: Poses, traj: I64, t: I64, sigma: int) -> NDArray[np.bool_]:
    """Whether the 8 waypoint frames t + k*sigma (k = 1..8) exist."""
    return t + N_WAYPOINTS * sigma <= poses.n_frames[traj] - 1


def waypoints_body(poses: Poses, traj: I64, t: I64, sigma: int) -> F64:
    """(n, 16) x1, y1, ..., x8, y8 in the body frame at t; NaN rows where frames run out."""
    base = poses.starts[traj] + t
    k = np.arange(1, N_WAYPOINTS + 1, dtype=np.int64) * sigma
    idx = np.minimum(base[:, None] + k, poses.last[traj][:, None])
    # to_body_frame written out on the two axes: the hot path of a build, so no (n, 8, 2) stacks.
    dx = poses.x_m[idx] - poses.x_m[base][:, None]
    dy = poses.y_m[idx] - poses.y_m[base][:, None]
    c, s = np.cos(poses.yaw_rad[base])[:, None], np.sin(poses.yaw_rad[base])[:, None]
    wp = np.empty((len(t), 2 * N_WAYPOINTS), dtype=np.float64)
    wp[:, 0::2] = c * dx + s * dy
    wp[:, 1::2] = c * dy - s * dx
    wp[~has_waypoints(poses, traj, t, sigma)] = np.nan
    return wp


def goal_geometry(poses: Poses, traj: I64, t: I64, goal_traj: I64,
                  goal_t: I64) -> tuple[F64, F64, F64]:
    """Goal (x, y) in the body frame at t, its distance (m) and wrapped yaw goal minus current."""
    base = poses.starts[traj] + t
    g = poses.starts[goal_traj] + goal_t
    origin = np.stack([poses.x_m[base], poses.y_m[base]], axis=-1)
    goal = np.stack([poses.x_m[g], poses.y_m[g]], axis=-1)
    xy = to_body_frame(goal, origin, poses.yaw_rad[base])
    dist = np.hypot(xy[:, 0], xy[:, 1])
    dyaw = wrap_angle(poses.yaw_rad[g] - poses.yaw_rad[base])
    return xy, dist, dyaw


def distance_goals(poses: Poses, traj: I64, t: I64, d_min_m: float, d_max_m: float,
                   max_redraws: int, rng: np.random.Generator) -> tuple[I64, int]:
    """Goal frames of the distance sampler (-1: dropped after redraws) and the redraw count."""
    base = poses.starts[traj] + t
    last = poses.last[traj]
    goal = np.full(t.shape, -1, dtype=np.int64)
    todo = np.arange(t.size, dtype=np.int64)
    redraws = 0
    for attempt in range(max_redraws + 1):
        if not todo.size:
            break
        if attempt:
            redraws += int(todo.size)
        d = rng.uniform(d_min_m, d_max_m, size=todo.size)
        j = first_exceeding(poses, base[todo], base[todo] + 1, last[todo], d * d)
        ok = j >= 0
        goal[todo[ok]] = j[ok] - poses.starts[traj[todo[ok]]]
        todo = todo[~ok]
    return goal, redraws


def frame_goals(t: I64, sigma: int, rng: np.random.Generator) -> I64:
    """Goal frames of the legacy frame sampler: t + offset * sigma, offset ~ U{1..8}."""
    return t + rng.integers(1, N_WAYPOINTS + 1, size=t.size) * sigma


def stop_goals(poses: Poses, traj: I64, t: I64, radius_m: float,
               rng: np.random.Generator) -> I64:
    """Stop-row goal frames: uniform over t .. e-1 (see the module docstring)."""
    base = poses.starts[traj] + t
    last = poses.last[traj]
    e = first_exceeding(poses, base, base + 1, last, np.full(t.shape, radius_m**2),
                        inclusive=True)
    e = np.where(e < 0, last + 1, e) - poses.starts[traj]
    return t + np.floor(rng.random(t.size) * (e - t)).astype(np.int64)


def history_indices(t: I64, h: int, delta: int = 1) -> NDArray[np.int32]:
    """(n, h) past frames t - k*delta for k = h..1 (oldest first), clamped at 0."""
    k = np.arange(h, 0, -1, dtype=np.int64) * delta
    return np.maximum(t[:, None] - k, 0).astype(np.int32)
