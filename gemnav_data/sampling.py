"""Sample construction over a whole corpus at once: candidates, waypoints, goals, history.

Every trajectory of a corpus is concatenated into flat arrays (:class:`Poses`): frame ``f`` of
trajectory ``j`` is flat row ``starts[j] + f``. All functions here are pure numpy, vectorised
over every candidate of every trajectory, and take an explicit ``numpy.random.Generator``.

Goal rules (paper, "Data pipeline"):

- distance sampler: draw ``d ~ U[d_min, d_max)``; the goal is the first frame after t whose
  straight-line displacement from p_t exceeds d. When the trajectory ends first, ``far_goal``
  decides: ``drop`` the row (the paper's literal reading, the default), ``redraw`` d for that
  row up to ``max_redraws`` times and then drop it, or ``truncate`` d to the farthest the rest
  of the trajectory gets (the goal is the first frame of maximal displacement; dropped when
  that is not beyond d_min).
- frame sampler: ``t_g = t + offset * sigma``, ``offset`` uniform over those of 1..8 whose
  frame lies outside the goal radius (a goal inside it is what a stop row is); none: dropped.
- stop rows (``goal_reached``): let ``e`` be the first frame after t whose displacement from
  p_t reaches the goal radius (or the trajectory end). ``t_g ~ U{t+1, ..., e-1}``: a frame
  strictly after t of the contiguous stretch during which the robot has not yet left the radius
  around p_t (t_g > t, the paper's rule: the goal view is never the current view). A candidate
  with no such frame (the next frame is already outside the radius) cannot be a stop row.
- waypoints: body-frame positions at the exact times ``stamp(t) + k * sigma / rate_hz``,
  positions interpolated linearly between the two frames around each time, so sigma spans the
  same time on every robot even where decimation leaves uneven frame spacing.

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
from typing import Any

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
    kinds: tuple[str, ...]           # "<robot>|<image topic>" of each trajectory
    starts: I64                      # flat row of frame 0 of each trajectory
    n_frames: I64
    x_m: F64
    y_m: F64
    yaw_rad: F64
    stamp_ns: I64                    # frame stamps
    arclen_m: F64                    # cumulative path length along the flat arrays
    # Bounding box of frames j..last of j's trajectory (suffix min/max of x and y).
    suffix_box_m: F64                # (N, 4): x_min, x_max, y_min, y_max
    # Stamps made monotone over the flat axis: trajectory j's frames lie in
    # [j * time_offset_ns, (j + 1) * time_offset_ns), so one searchsorted finds any time.
    flat_time_ns: I64
    time_offset_ns: int

    @property
    def last(self) -> I64:
        """Flat row of the last frame of each trajectory."""
        return self.starts + self.n_frames - 1


def make_poses(traj_ids: list[str], groups: list[str], xs: list[NDArray[np.floating]],
               ys: list[NDArray[np.floating]], yaws: list[NDArray[np.floating]],
               stamps_ns: list[NDArray[np.integer]] | None = None,
               kinds: list[str] | None = None, rate_hz: float = 20.0) -> Poses:
    """Concatenate per-trajectory arrays (given in ``traj_ids`` order, sorted by the caller).

    Without ``stamps_ns`` frames are taken as evenly ``1 / rate_hz`` apart."""
    n = np.array([len(a) for a in xs], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64)
    x = np.concatenate(xs).astype(np.float64) if xs else np.zeros(0)
    y = np.concatenate(ys).astype(np.float64) if ys else np.zeros(0)
    yaw = np.concatenate(yaws).astype(np.float64) if yaws else np.zeros(0)
    if stamps_ns is None:
        stamps_ns = [np.round(np.arange(len(a)) * 1e9 / rate_hz).astype(np.int64) for a in xs]
    stamp = (np.concatenate(stamps_ns).astype(np.int64) if stamps_ns
             else np.zeros(0, dtype=np.int64))
    step = np.hypot(np.diff(x), np.diff(y))
    arclen = np.concatenate([[0.0], np.cumsum(step)])
    box = np.empty((x.size, 4))
    rel = np.zeros(x.size, dtype=np.int64)
    for s, e in zip(starts, starts + n, strict=True):   # one pass per trajectory, not per frame
        for col, a, acc in ((0, x, np.minimum), (1, x, np.maximum), (2, y, np.minimum),
                            (3, y, np.maximum)):
            box[s:e, col] = acc.accumulate(a[s:e][::-1])[::-1]
        if e > s:
            rel[s:e] = stamp[s:e] - stamp[s]
    offset = int(rel.max(initial=0)) + 1
    flat_time = rel + np.repeat(np.arange(n.size, dtype=np.int64), n) * offset
    return Poses(tuple(traj_ids), tuple(groups), tuple(kinds or [""] * len(traj_ids)), starts,
                 n, x, y, yaw, stamp, arclen, box, flat_time, offset)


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


def horizon_ns(sigma: int, rate_hz: float) -> I64:
    """Offsets (ns) of the 8 waypoint times after t: k * sigma / rate_hz, k = 1..8."""
    return np.round(np.arange(1, N_WAYPOINTS + 1) * sigma * 1e9 / rate_hz).astype(np.int64)


def has_waypoints(poses: Poses, traj: I64, t: I64, sigma: int,
                  rate_hz: float) -> NDArray[np.bool_]:
    """Whether the last waypoint time t + 8*sigma/rate_hz lies within the trajectory's span."""
    base = poses.starts[traj] + t
    end = poses.stamp_ns[base] + horizon_ns(sigma, rate_hz)[-1]
    return end <= poses.stamp_ns[poses.last[traj]]


def waypoints_body(poses: Poses, traj: I64, t: I64, sigma: int, rate_hz: float) -> F64:
    """(n, 16) x1, y1, ..., x8, y8 in the body frame at t at the exact waypoint times (poses
    interpolated linearly between the frames around each time); NaN rows past the end."""
    base = poses.starts[traj] + t
    ok = has_waypoints(poses, traj, t, sigma, rate_hz)
    # Flat-time targets; rows past their end are clamped to their last frame (then NaN).
    target = poses.flat_time_ns[base][:, None] + horizon_ns(sigma, rate_hz)
    target = np.minimum(target, poses.flat_time_ns[poses.last[traj]][:, None])
    hi = np.searchsorted(poses.flat_time_ns, target, side="left")
    hi = np.minimum(np.maximum(hi, base[:, None] + 1), poses.last[traj][:, None])
    lo = np.maximum(hi - 1, base[:, None])
    t_lo, t_hi = poses.flat_time_ns[lo], poses.flat_time_ns[hi]
    u = ((target - t_lo) / np.maximum(t_hi - t_lo, 1)).astype(np.float64)
    wx = poses.x_m[lo] + u * (poses.x_m[hi] - poses.x_m[lo])
    wy = poses.y_m[lo] + u * (poses.y_m[hi] - poses.y_m[lo])
    # to_body_frame written out on the two axes: the hot path of a build, so no (n, 8, 2) stacks.
    dx = wx - poses.x_m[base][:, None]
    dy = wy - poses.y_m[base][:, None]
    c, s = np.cos(poses.yaw_rad[base])[:, None], np.sin(poses.yaw_rad[base])[:, None]
    wp = np.empty((len(t), 2 * N_WAYPOINTS), dtype=np.float64)
    wp[:, 0::2] = c * dx + s * dy
    wp[:, 1::2] = c * dy - s * dx
    wp[~ok] = np.nan
    return wp


def mean_rate_hz(poses: Poses) -> F64:
    """Mean frame rate of each trajectory: (frames - 1) / duration (NaN for one frame)."""
    dur = (poses.stamp_ns[poses.last] - poses.stamp_ns[poses.starts]) / 1e9
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(dur > 0, (poses.n_frames - 1) / np.where(dur > 0, dur, 1.0), np.nan)


def timing_facts(poses: Poses, rate_hz: float, sigma: int, history_stride: int,
                 mismatch: float) -> dict[str, Any]:
    """Frame timing facts for the metadata: rate, sigma and history stride in seconds, and the
    trajectories whose mean frame rate differs from ``rate_hz`` by more than ``mismatch``."""
    rates = mean_rate_hz(poses)
    off = np.abs(rates / rate_hz - 1.0) > mismatch
    gaps = np.diff(poses.stamp_ns) / 1e9
    same = np.ones(gaps.size, dtype=bool)
    same[poses.starts[1:] - 1] = False                   # steps between trajectories
    d = history_stride
    hist = (poses.stamp_ns[d:] - poses.stamp_ns[:-d]) / 1e9 if poses.x_m.size > d else gaps[:0]
    within = np.ones(hist.size, dtype=bool)
    for s in poses.starts[1:]:                           # pairs that straddle two trajectories
        within[max(s - d, 0):s] = False
    return {
        "rate_hz": rate_hz, "sigma_frames": sigma,
        "sigma_s": sigma / rate_hz, "waypoint_times": "exact times, interpolated",
        "history_stride_frames": d, "history_stride_s": d / rate_hz,
        "history_stride_s_median": float(np.median(hist[within])) if within.any() else None,
        "frame_gap_s_median": float(np.median(gaps[same])) if same.any() else None,
        "rate_mismatch_trajectories": int(np.count_nonzero(off)),
        "_rate_mismatch_examples": [f"{poses.traj_ids[i]} ({rates[i]:.2f} Hz)"
                                    for i in np.flatnonzero(off)[:3]],
    }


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


FAR_GOAL = ("drop", "redraw", "truncate")


def distance_goals(poses: Poses, traj: I64, t: I64, d_min_m: float, d_max_m: float,
                   far_goal: str, max_redraws: int,
                   rng: np.random.Generator) -> tuple[I64, int, F64]:
    """Goal frames of the distance sampler (-1: dropped), the redraw count and the drawn d.

    ``far_goal`` (see the module docstring) decides rows whose trajectory ends before any frame
    is beyond d; ``d`` holds each row's last draw (truncated rows: their draw, not the reach).
    """
    if far_goal not in FAR_GOAL:
        raise ValueError(f"far_goal must be one of {FAR_GOAL}, got {far_goal!r}")
    base = poses.starts[traj] + t
    last = poses.last[traj]
    goal = np.full(t.shape, -1, dtype=np.int64)
    drawn = np.zeros(t.shape, dtype=np.float64)
    todo = np.arange(t.size, dtype=np.int64)
    redraws = 0
    for attempt in range((max_redraws if far_goal == "redraw" else 0) + 1):
        if not todo.size:
            break
        if attempt:
            redraws += int(todo.size)
        d = rng.uniform(d_min_m, d_max_m, size=todo.size)
        drawn[todo] = d
        j = first_exceeding(poses, base[todo], base[todo] + 1, last[todo], d * d)
        ok = j >= 0
        goal[todo[ok]] = j[ok] - poses.starts[traj[todo[ok]]]
        todo = todo[~ok]
    if far_goal == "truncate" and todo.size:
        j = farthest_frame(poses, base[todo], last[todo])
        d2 = displacement_sq_m2(poses, base[todo], np.maximum(j, 0))
        ok = (j >= 0) & (d2 > d_min_m * d_min_m)
        goal[todo[ok]] = j[ok] - poses.starts[traj[todo[ok]]]
    return goal, redraws, drawn


def farthest_frame(poses: Poses, base: I64, last: I64) -> I64:
    """Per row, the first flat index in (base, last] of maximal |p_j - p_base|; -1 if none.

    Work is chunked so no (rows x frames) block exceeds a few million elements."""
    out = np.full(base.size, -1, dtype=np.int64)
    span = last - base
    order = np.argsort(span, kind="stable")
    budget = 4_000_000
    i = 0
    while i < order.size:
        j = i + 1
        while j < order.size and (j - i + 1) * max(int(span[order[j]]), 1) <= budget:
            j += 1
        rows = order[i:j]
        width = int(max(span[rows].max(initial=0), 0))
        if width > 0:
            idx = base[rows, None] + 1 + np.arange(width)
            valid = idx <= last[rows, None]
            d2 = displacement_sq_m2(poses, base[rows], np.minimum(idx, last[rows, None]))
            d2 = np.where(valid, d2, -1.0)
            out[rows] = base[rows] + 1 + np.argmax(d2, axis=1)
        i = j
    return out


def frame_goals(poses: Poses, traj: I64, t: I64, sigma: int, radius_m: float,
                rng: np.random.Generator) -> I64:
    """Goal frames of the legacy frame sampler: t + offset * sigma, offset uniform over those
    of 1..8 whose frame exists and lies outside the goal radius; -1 where none does."""
    base = poses.starts[traj] + t
    k = np.arange(1, N_WAYPOINTS + 1, dtype=np.int64) * sigma
    idx = base[:, None] + k
    exists = idx <= poses.last[traj][:, None]
    d2 = displacement_sq_m2(poses, base, np.minimum(idx, poses.last[traj][:, None]))
    allowed = exists & (d2 > radius_m * radius_m)
    n_allowed = allowed.sum(axis=1)
    pick = np.floor(rng.random(t.size) * n_allowed).astype(np.int64)     # the pick-th allowed
    rank = np.cumsum(allowed, axis=1) - 1
    col = np.argmax(allowed & (rank == pick[:, None]), axis=1)
    return np.where(n_allowed > 0, t + (col + 1) * sigma, -1)


def stop_goals(poses: Poses, traj: I64, t: I64, radius_m: float,
               rng: np.random.Generator) -> I64:
    """Stop-row goal frames: uniform over t+1 .. e-1, -1 where that is empty (module doc)."""
    base = poses.starts[traj] + t
    last = poses.last[traj]
    e = first_exceeding(poses, base, base + 1, last, np.full(t.shape, radius_m**2),
                        inclusive=True)
    e = np.where(e < 0, last + 1, e) - poses.starts[traj]
    room = e - t - 1
    g = t + 1 + np.floor(rng.random(t.size) * np.maximum(room, 0)).astype(np.int64)
    return np.where(room > 0, g, -1)


def standing(wp: F64, max_m: float) -> NDArray[np.bool_]:
    """Rows whose 8 waypoints all lie within ``max_m`` of p_t (the robot stands still over the
    horizon); rows without waypoints are not standing."""
    w = wp.reshape(len(wp), N_WAYPOINTS, 2)
    reach = np.hypot(w[..., 0], w[..., 1]).max(axis=1, initial=0.0)
    return np.isfinite(reach) & (reach < max_m)


def history_indices(t: I64, h: int, delta: int = 1) -> NDArray[np.int32]:
    """(n, h) past frames t - k*delta for k = h..1 (oldest first), clamped at 0."""
    k = np.arange(h, 0, -1, dtype=np.int64) * delta
    return np.maximum(t[:, None] - k, 0).astype(np.int32)
