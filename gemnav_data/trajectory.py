"""Cut a bag's synchronised frames into trajectories (pure numpy).

A trajectory is cut where consecutive frames are more than ``max_time_gap_s`` apart, where the
pose moves faster than ``max_speed_mps`` between them (an odometry jump or reset), and at
non-finite poses (those frames are dropped). It is NOT cut where the robot stops: unlike
visualnav-transformer, which cuts at every stop and loses the last frame of each segment,
stops are kept because the stop samples of the manifest come from them. Segments shorter than
``min_frames`` are dropped and counted.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

I64 = NDArray[np.int64]


@dataclass(frozen=True)
class SegmentConfig:
    max_time_gap_s: float
    max_speed_mps: float
    min_frames: int

    def __post_init__(self) -> None:
        problems = [
            f"{k} must be > 0, got {v!r}"
            for k, v in (
                ("max_time_gap_s", self.max_time_gap_s),
                ("max_speed_mps", self.max_speed_mps),
                ("min_frames", self.min_frames),
            )
            if not v > 0
        ]
        if problems:
            raise ValueError("SegmentConfig: " + "; ".join(problems))


@dataclass(frozen=True)
class Segmentation:
    segments: list[I64]  # frame indices (into the input arrays) of each kept segment, in order
    n_nonfinite: int  # frames dropped for a non-finite pose
    n_short_frames: int  # frames dropped with segments shorter than min_frames
    n_short_segments: int
    cuts_time_gap: int
    cuts_pose_jump: int
    cuts_nonfinite: int  # runs of non-finite poses inside the data


def segment(
    stamp_ns: I64, xyz_m: NDArray[np.float64], quat_xyzw: NDArray[np.float64], cfg: SegmentConfig
) -> Segmentation:
    """Segments of sorted, distinct-stamp frames (see module doc)."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    finite = np.isfinite(xyz_m).all(axis=1) & np.isfinite(quat_xyzw).all(axis=1)
    idx = np.flatnonzero(finite)
    n_nonfinite = int(len(stamp_ns) - len(idx))
    if len(idx) == 0:
        return Segmentation([], n_nonfinite, 0, 0, 0, 0, 0)
    dt_s = np.diff(stamp_ns[idx]).astype(np.float64) / 1e9
    dist_m = np.linalg.norm(np.diff(xyz_m[idx], axis=0), axis=1)
    gap = dt_s > cfg.max_time_gap_s
    # dt > 0 always (stamps are distinct); compare distance, not speed, to avoid dividing.
    jump = ~gap & (dist_m > cfg.max_speed_mps * dt_s)
    nonfinite_between = (np.diff(idx) > 1) & ~gap & ~jump
    cut = gap | jump | nonfinite_between
    bounds = np.concatenate([[0], np.flatnonzero(cut) + 1, [len(idx)]])
    segments, n_short_frames, n_short = [], 0, 0
    for a, b in itertools.pairwise(bounds.tolist()):
        if b - a < cfg.min_frames:
            n_short_frames += b - a
            n_short += 1
        else:
            segments.append(idx[a:b].astype(np.int64))
    return Segmentation(
        segments=segments,
        n_nonfinite=n_nonfinite,
        n_short_frames=n_short_frames,
        n_short_segments=n_short,
        cuts_time_gap=int(gap.sum()),
        cuts_pose_jump=int(jump.sum()),
        cuts_nonfinite=int(nonfinite_between.sum()),
    )


def path_length_m(xyz_m: NDArray[np.float64]) -> float:
    """Length of the polyline through the positions (m)."""
    if len(xyz_m) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(xyz_m, axis=0), axis=1).sum())
