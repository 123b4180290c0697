"""Behind-the-robot and rotation-in-place filters."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gemnav_data import filters

FAST = settings(max_examples=30, deadline=None, derandomize=True)


def test_behind_threshold_is_strict() -> None:
    xy = np.array([[-0.31, 0.0], [-0.3, 5.0], [2.0, -1.0], [-5.0, 0.0]])
    assert filters.behind_robot(xy, -0.3).tolist() == [True, False, False, True]


def test_rotation_applies_to_stop_rows_only_and_wraps() -> None:
    stop = np.array([True, True, False, True, True])
    dyaw = np.array([0.6, 0.5, 3.0, -0.6, 2 * np.pi + 0.1])  # the last is a 0.1 rad turn
    got = filters.rotation_in_place(stop, dyaw, np.deg2rad(30))
    assert got.tolist() == [True, False, False, True, False]


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seed=st.integers(0, 10_000))
def test_apply_filters_counts_each_drop_once(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 200
    xy = rng.uniform(-2, 5, size=(n, 2))
    stop = rng.random(n) < 0.5
    dyaw = rng.uniform(-np.pi, np.pi, n)
    res = filters.apply_filters(xy, stop, dyaw, -0.3, np.deg2rad(30))
    behind = xy[:, 0] < -0.3
    rot = stop & (np.abs(dyaw) > np.deg2rad(30))
    assert res.keep.tolist() == (~behind & ~rot).tolist()
    assert res.dropped_behind == behind.sum()
    assert res.dropped_rotation == (rot & ~behind).sum()
    assert res.dropped_behind + res.dropped_rotation + res.keep.sum() == n
