"""Synchronisation: stamp choice, sort/dedupe, interpolation at image stamps, decimation."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gemnav_data.geometry import quat_to_rpy, rpy_to_quat, wrap_angle
from gemnav_data.sync import (
    choose_stamps,
    choose_stamps_pair,
    decimate,
    interpolate,
    sort_dedupe,
)

MS = 1_000_000


def test_choose_stamps_falls_back_to_receive_time_only_for_zero_stamps() -> None:
    t, n = choose_stamps(np.array([0, 5, 0, 9]), np.array([1, 6, 8, 10]))
    assert t.tolist() == [1, 5, 8, 9]
    assert n == 2


def test_sort_dedupe_keeps_first_received_and_counts() -> None:
    s = sort_dedupe(np.array([30, 10, 20, 10, 40, 30]))
    assert s.order.tolist() == [1, 2, 0, 4]  # stamps 10 (first of two), 20, 30 (first), 40
    assert s.n_duplicates == 2
    assert s.n_out_of_order == 3  # 10 after 30, 10 after 20, 30 after 40


def test_interpolate_linear_position_and_slerp_yaw() -> None:
    pose_ns = np.array([0, 100, 200]) * MS
    xyz = np.array([[0.0, 0, 0], [1.0, 2.0, 0], [2.0, 2.0, 1.0]])
    quat = rpy_to_quat(0.0, 0.0, np.array([0.0, 0.4, -3.0]))
    img = np.array([25, 100, 150]) * MS
    r = interpolate(img, pose_ns, xyz, quat, max_gap_ns=150 * MS)
    assert r.ok.all()
    np.testing.assert_allclose(
        r.xyz_m, [[0.25, 0.5, 0], [1.0, 2.0, 0], [1.5, 2.0, 0.5]], atol=1e-12
    )
    yaw = quat_to_rpy(r.quat_xyzw)[2]
    # slerp at 1/4 of 0 -> 0.4 is 0.1; 0.4 -> -3.0 goes the short way through +pi
    mid = wrap_angle(0.4 + 0.5 * wrap_angle(-3.0 - 0.4))
    np.testing.assert_allclose(yaw, [0.1, 0.4, mid], atol=1e-9)


def test_interpolate_needs_a_pose_on_both_sides_within_the_gap() -> None:
    pose_ns = np.array([100, 200, 600]) * MS
    xyz = np.zeros((3, 3))
    quat = np.tile([0.0, 0, 0, 1], (3, 1))
    img = np.array([50, 100, 150, 300, 600, 700]) * MS
    r = interpolate(img, pose_ns, xyz, quat, max_gap_ns=150 * MS)
    # before the first pose: no; exactly on a pose: yes; 200->600 brackets 300 but 300 ms away: no
    assert r.ok.tolist() == [False, True, True, False, True, False]
    assert len(r.xyz_m) == 3


def test_interpolate_without_poses_keeps_nothing() -> None:
    r = interpolate(
        np.array([1, 2]), np.array([], np.int64), np.zeros((0, 3)), np.zeros((0, 4)), 10
    )
    assert not r.ok.any()


def _intervals(stamp_ns: np.ndarray, rate_hz: float) -> np.ndarray:
    return np.diff(stamp_ns[decimate(stamp_ns, rate_hz)]) / 1e9


def test_decimate_rates() -> None:
    rng = np.random.default_rng(0)

    def cam(hz: float, jit: float) -> np.ndarray:
        return np.round((np.arange(200) / hz + rng.uniform(-jit, jit, 200)) * 1e9).astype(np.int64)

    # a 20 Hz camera with 3 ms jitter at a 20 Hz target keeps every frame
    assert decimate(np.sort(cam(20.0, 0.003)), 20.0).all()
    # a slower camera keeps all
    assert decimate(cam(10.0, 0.0), 20.0).all()
    # 40 Hz -> every other frame, exactly 20 Hz
    np.testing.assert_allclose(_intervals(cam(40.0, 0.0), 20.0), 0.05)
    # Jackal's ~30.9 Hz and Spot's 25 Hz: 20 Hz on average, never two ticks' frames merged,
    # intervals one or two camera periods
    for hz in (30.9, 25.0):
        iv = _intervals(cam(hz, 0.0), 20.0)
        assert abs(1.0 / iv.mean() - 20.0) < 0.2
        assert iv.min() >= 1 / hz - 1e-9 and iv.max() <= 2 / hz + 1e-9


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.integers(0, 10_000), min_size=1, max_size=200, unique=True), st.floats(1.0, 100.0)
)
def test_decimate_property(stamps_ms: list[int], rate_hz: float) -> None:
    t = np.sort(np.array(stamps_ms, np.int64)) * MS
    keep = decimate(t, rate_hz)
    assert keep[0]
    period = 1e9 / rate_hz
    n_ticks = int(np.floor((t[-1] - t[0]) / period + 0.25)) + 1
    # at most one frame per tick, and every tick's nearest frame is kept
    assert keep.sum() <= min(len(t), n_ticks)
    ticks = t[0] + np.round(np.arange(n_ticks) * period)
    nearest = np.abs(t[None, :] - ticks[:, None]).min(axis=1)
    kept = t[keep]
    assert (np.abs(kept[None, :] - ticks[:, None]).min(axis=1) == nearest).all()


def test_receive_time_for_both_streams_when_either_falls_back() -> None:
    img_h, img_r = np.array([100, 200, 300]), np.array([130, 230, 330])
    pose_h, pose_r = np.array([90, 0, 290]), np.array([95, 195, 295])
    img, pose, source, n_img, n_pose = choose_stamps_pair(img_h, img_r, pose_h, pose_r)
    # One pose message without a header stamp: every stamp of BOTH streams is a receive time.
    assert source == "receive" and (n_img, n_pose) == (0, 1)
    assert img.tolist() == img_r.tolist() and pose.tolist() == pose_r.tolist()
    img, pose, source, n_img, n_pose = choose_stamps_pair(np.array([0, 200, 300]), img_r,
                                                          np.array([90, 190]), pose_r[:2])
    assert source == "receive" and (n_img, n_pose) == (1, 0)
    assert pose.tolist() == [95, 195]
    img, pose, source, _, _ = choose_stamps_pair(img_h, img_r, np.array([90, 190, 290]), pose_r)
    assert source == "header" and img.tolist() == img_h.tolist()
    assert pose.tolist() == [90, 190, 290]
