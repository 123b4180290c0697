"""Segmentation: cut at time gaps, pose jumps and non-finite poses; not at stops."""

from __future__ import annotations

import numpy as np
import pytest

from gemnav_data.trajectory import SegmentConfig, path_length_m, segment

CFG = SegmentConfig(max_time_gap_s=1.0, max_speed_mps=4.0, min_frames=3)


def _frames(
    n: int, hz: float = 10.0, speed: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.round(np.arange(n) / hz * 1e9).astype(np.int64)
    xyz = np.stack([t / 1e9 * speed, np.zeros(n), np.zeros(n)], axis=-1)
    quat = np.tile([0.0, 0, 0, 1], (n, 1))
    return t, xyz, quat


def test_one_segment_when_nothing_happens() -> None:
    seg = segment(*_frames(30), CFG)
    assert [s.tolist() for s in seg.segments] == [list(range(30))]
    assert (seg.cuts_time_gap, seg.cuts_pose_jump, seg.cuts_nonfinite) == (0, 0, 0)


def test_cut_exactly_at_a_time_gap() -> None:
    t, xyz, quat = _frames(30)
    t[12:] += 1_500_000_000  # 1.6 s between frame 11 and 12
    seg = segment(t, xyz, quat, CFG)
    assert [(s[0], s[-1]) for s in seg.segments] == [(0, 11), (12, 29)]
    assert seg.cuts_time_gap == 1


def test_a_gap_at_the_limit_does_not_cut() -> None:
    t, xyz, quat = _frames(30)
    t[12:] += 900_000_000  # exactly 1.0 s
    assert len(segment(t, xyz, quat, CFG).segments) == 1


def test_cut_exactly_at_a_pose_jump() -> None:
    t, xyz, quat = _frames(30)
    xyz[20:, 1] += 0.5  # 0.5 m sideways in 0.1 s: 5 m/s
    seg = segment(t, xyz, quat, CFG)
    assert [(s[0], s[-1]) for s in seg.segments] == [(0, 19), (20, 29)]
    assert seg.cuts_pose_jump == 1


def test_not_cut_at_a_stop() -> None:
    t, xyz, quat = _frames(40)
    xyz[10:25] = xyz[10]  # stands still for 1.5 s
    xyz[25:, 0] -= xyz[25, 0] - xyz[10, 0]  # then moves on from where it stopped
    seg = segment(t, xyz, quat, CFG)
    assert len(seg.segments) == 1 and len(seg.segments[0]) == 40


def test_nonfinite_poses_are_dropped_and_cut() -> None:
    t, xyz, quat = _frames(30)
    xyz[10, 0] = np.nan
    quat[11] = np.inf
    seg = segment(t, xyz, quat, CFG)
    assert [(s[0], s[-1]) for s in seg.segments] == [(0, 9), (12, 29)]
    assert seg.n_nonfinite == 2 and seg.cuts_nonfinite == 1


def test_short_segments_are_dropped_and_counted() -> None:
    t, xyz, quat = _frames(30)
    t[2:] += 2_000_000_000
    t[28:] += 2_000_000_000
    seg = segment(t, xyz, quat, CFG)
    assert [(s[0], s[-1]) for s in seg.segments] == [(2, 27)]
    assert (seg.n_short_segments, seg.n_short_frames) == (2, 4)


def test_all_nonfinite() -> None:
    t, xyz, quat = _frames(5)
    xyz[:] = np.nan
    seg = segment(t, xyz, quat, CFG)
    assert seg.segments == [] and seg.n_nonfinite == 5


def test_config_validation_reports_every_problem() -> None:
    with pytest.raises(ValueError, match=r"max_time_gap_s.*max_speed_mps.*min_frames"):
        SegmentConfig(max_time_gap_s=0, max_speed_mps=-1, min_frames=0)


def test_path_length() -> None:
    assert path_length_m(np.array([[0.0, 0, 0], [3, 4, 0], [3, 4, 1]])) == pytest.approx(6.0)
    assert path_length_m(np.zeros((1, 3))) == 0.0
