"""Sampling rules against brute force on generated trajectories."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from manifest_fixtures import walk

from gemnav_data import sampling

FAST = settings(max_examples=30, deadline=None, derandomize=True)


def corpus(seed: int, n_traj: int = 3, n_frames: int = 200, noise: bool = True) -> sampling.Poses:
    rng = np.random.default_rng(seed)
    xs, ys, yaws = [], [], []
    for i in range(n_traj):
        x, y, yaw = walk(rng, n_frames + 37 * i)
        if not noise:
            x, y = np.round(x, 1), np.round(y, 1)  # exact repeats: ties and standstills
        xs.append(x)
        ys.append(y)
        yaws.append(yaw)
    ids = [f"t{i}" for i in range(n_traj)]
    return sampling.make_poses(ids, [f"g{i}" for i in range(n_traj)], xs, ys, yaws)


def brute_first(
    p: sampling.Poses, base: int, first: int, last: int, thr2: float, inclusive: bool
) -> int:
    for j in range(first, last + 1):
        # dx*dx, not dx**2: numpy's scalar power can differ from the product in the last bit,
        # and the exact-tie cases below compare squared distances bit for bit.
        dx, dy = p.x_m[j] - p.x_m[base], p.y_m[j] - p.y_m[base]
        d2 = dx * dx + dy * dy
        if d2 >= thr2 if inclusive else d2 > thr2:
            return j
    return -1


@FAST
@given(seed=st.integers(0, 10_000), noise=st.booleans(), inclusive=st.booleans())
def test_first_exceeding_matches_brute_force(seed: int, noise: bool, inclusive: bool) -> None:
    p = corpus(seed, noise=noise)
    rng = np.random.default_rng(seed)
    traj, t = sampling.candidate_frames(p, 3)
    base = p.starts[traj] + t
    thr = rng.uniform(0.0, 12.0, size=t.size)
    # Exact thresholds taken from real displacements exercise ties.
    tie = rng.random(t.size) < 0.3
    j_tie = np.minimum(base + 5, p.last[traj])
    thr2 = np.where(tie, sampling.displacement_sq_m2(p, base, j_tie), thr**2)
    got = sampling.first_exceeding(p, base, base + 1, p.last[traj], thr2, inclusive=inclusive)
    want = [
        brute_first(p, int(b), int(b) + 1, int(e), float(h), inclusive)
        for b, e, h in zip(base, p.last[traj], thr2, strict=True)
    ]
    assert got.tolist() == want


@FAST
@given(seed=st.integers(0, 10_000), stride=st.integers(1, 7))
def test_candidates_cover_every_trajectory_on_the_stride_grid(seed: int, stride: int) -> None:
    p = corpus(seed)
    traj, t = sampling.candidate_frames(p, stride)
    for j, n in enumerate(p.n_frames):
        assert t[traj == j].tolist() == list(range(0, int(n), stride))


def test_waypoints_in_the_body_frame() -> None:
    # A robot facing +y walks along +y at 0.1 m per frame: body x forward = world +y.
    n = 60
    y = np.arange(n) * 0.1
    p = sampling.make_poses(["a"], ["g"], [np.full(n, 2.0)], [y], [np.full(n, np.pi / 2)])
    wp = sampling.waypoints_body(p, np.array([0, 0]), np.array([0, 40]), sigma=4, rate_hz=20.0)
    expect = np.zeros(16)
    expect[0::2] = 0.4 * np.arange(1, 9)
    np.testing.assert_allclose(wp[0], expect, atol=1e-12)
    assert np.isnan(wp[1]).all()  # 40 + 32 > 59: not 8 future waypoints
    assert sampling.has_waypoints(p, np.array([0, 0]), np.array([27, 28]), 4, 20.0).tolist() == [
        True,
        False,
    ]


@FAST
@given(seed=st.integers(0, 10_000))
def test_waypoints_at_exact_times_on_uneven_frames(seed: int) -> None:
    # A 25 Hz camera decimated to 20 Hz: frames 40 or 80 ms apart. Waypoint k must be the pose
    # at stamp(t) + k * sigma / rate, interpolated (recomputed here with np.interp).
    rng = np.random.default_rng(seed)
    steps = rng.choice([40_000_000, 80_000_000], size=199, p=[0.75, 0.25])
    stamps = np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)
    x, y = np.cumsum(rng.normal(0.05, 0.02, 200)), np.cumsum(rng.normal(0, 0.02, 200))
    yaw = rng.uniform(-np.pi, np.pi, 200)
    p = sampling.make_poses(["a"], ["g"], [x], [y], [yaw], [stamps])
    t = np.arange(0, 150, 7)
    wp = sampling.waypoints_body(p, np.zeros(t.size, np.int64), t, 4, 20.0)
    for row, tt in zip(wp, t, strict=True):
        times = stamps[tt] + np.arange(1, 9) * 200_000_000
        if times[-1] > stamps[-1]:
            assert np.isnan(row).all()
            continue
        gx, gy = np.interp(times, stamps, x) - x[tt], np.interp(times, stamps, y) - y[tt]
        c, s_ = np.cos(yaw[tt]), np.sin(yaw[tt])
        np.testing.assert_allclose(row[0::2], c * gx + s_ * gy, atol=1e-9)
        np.testing.assert_allclose(row[1::2], -s_ * gx + c * gy, atol=1e-9)


@FAST
@given(seed=st.integers(0, 10_000))
def test_distance_goals_are_first_frames_beyond_a_drawn_d(seed: int) -> None:
    p = corpus(seed, n_frames=400)
    traj, t = sampling.candidate_frames(p, 5)
    goal, redraws, _ = sampling.distance_goals(p, traj, t, 0.5, 14.0, "redraw", 3,
                                               np.random.default_rng(seed))
    assert redraws >= 0
    for j, tt, g in zip(traj, t, goal, strict=True):
        if g < 0:
            continue
        b = p.starts[j] + tt
        d = np.hypot(
            p.x_m[b : p.starts[j] + g + 1] - p.x_m[b], p.y_m[b : p.starts[j] + g + 1] - p.y_m[b]
        )
        between = d[1:-1].max(initial=0.0)
        assert g > tt
        assert max(between, 0.5) < min(d[-1], 14.0)
    again, _, _ = sampling.distance_goals(p, traj, t, 0.5, 14.0, "redraw", 3,
                                          np.random.default_rng(seed))
    assert np.array_equal(goal, again)


def test_distance_goal_dropped_when_trajectory_too_short() -> None:
    n = 50  # 50 frames of 1 cm: 0.49 m, never beyond d >= 0.5 m
    p = sampling.make_poses(["a"], ["g"], [np.arange(n) * 0.01], [np.zeros(n)], [np.zeros(n)])
    for mode, n_redraws in (("redraw", 3 * 4), ("drop", 0), ("truncate", 0)):
        goal, redraws, _ = sampling.distance_goals(
            p, np.zeros(3, np.int64), np.arange(3), 0.5, 14.0, mode, 4, np.random.default_rng(0)
        )
        assert goal.tolist() == [-1, -1, -1]     # truncate: the reach 0.49 m is not beyond 0.5
        assert redraws == n_redraws


def test_far_goal_modes() -> None:
    # A 5 m straight walk (0.1 m a frame) then 20 frames standing at its end: every d > 5 m
    # has no frame beyond it.
    n = 51
    x = np.concatenate([np.arange(n) * 0.1, np.full(20, 5.0)])
    p = sampling.make_poses(["a"], ["g"], [x], [np.zeros(x.size)], [np.zeros(x.size)])
    t = np.zeros(4000, np.int64)
    traj = np.zeros(4000, np.int64)
    rng = np.random.default_rng
    drop, _, d = sampling.distance_goals(p, traj, t, 0.5, 14.0, "drop", 10, rng(1))
    assert ((drop < 0) == (d >= 5.0 - 1e-9)).all()         # dropped exactly when d is too far
    assert abs((drop < 0).mean() - 9 / 13.5) < 0.03         # P(d > 5) under U(0.5, 14)
    trunc, _, d = sampling.distance_goals(p, traj, t, 0.5, 14.0, "truncate", 10, rng(1))
    assert (trunc[d >= 5.0] == 50).all()                    # the first frame of maximal reach
    assert (trunc[d < 4.9] == np.floor(d[d < 4.9] / 0.1 + 1e-9).astype(int) + 1).all()
    redraw, redraws, d = sampling.distance_goals(p, traj, t, 0.5, 14.0, "redraw", 10, rng(1))
    assert redraws > 0 and abs((redraw < 0).mean() - (9 / 13.5) ** 11) < 0.006  # 11 misses
    # The shift redraw causes: kept goal distances pile up below 5 m.
    assert (x[redraw[redraw >= 0]] <= 5.0 + 1e-9).all()
    with pytest.raises(ValueError, match="far_goal"):
        sampling.distance_goals(p, traj, t, 0.5, 14.0, "nearest", 10, rng(1))


@FAST
@given(seed=st.integers(0, 10_000), sigma=st.integers(1, 5))
def test_frame_goals_are_waypoint_frames_outside_the_radius(seed: int, sigma: int) -> None:
    p = corpus(seed)
    traj, t = sampling.candidate_frames(p, 3)
    g = sampling.frame_goals(p, traj, t, sigma, 0.5, np.random.default_rng(seed))
    for j, tt, gg in zip(traj, t, g, strict=True):
        b, n = p.starts[j], p.n_frames[j]
        allowed = [k for k in range(1, 9) if tt + k * sigma < n
                   and np.hypot(p.x_m[b + tt + k * sigma] - p.x_m[b + tt],
                                p.y_m[b + tt + k * sigma] - p.y_m[b + tt]) > 0.5]
        if not allowed:
            assert gg == -1
        else:
            assert (gg - tt) % sigma == 0 and (gg - tt) // sigma in allowed


def test_frame_goal_offsets_are_uniform_over_the_allowed_ones() -> None:
    x = np.arange(200) * 0.1               # 0.1 m a frame: offsets k*2 frames, k >= 3 allowed
    p = sampling.make_poses(["a"], ["g"], [x], [np.zeros(200)], [np.zeros(200)])
    t = np.zeros(16_000, np.int64)
    g = sampling.frame_goals(p, t, t, 2, 0.5, np.random.default_rng(0))
    counts = np.bincount(g // 2, minlength=9)[1:]
    assert counts[:2].sum() == 0           # offsets 1, 2 (0.2, 0.4 m) lie inside the radius
    assert np.abs(counts[2:] / 16_000 - 1 / 6).max() < 0.015


@FAST
@given(seed=st.integers(0, 10_000), radius=st.floats(0.05, 2.0))
def test_stop_goals_stay_within_the_radius(seed: int, radius: float) -> None:
    p = corpus(seed)
    traj, t = sampling.candidate_frames(p, 2)
    g = sampling.stop_goals(p, traj, t, radius, np.random.default_rng(seed))
    for j, tt, gg in zip(traj, t, g, strict=True):
        b = p.starts[j]
        d = np.hypot(
            p.x_m[b + tt : b + gg + 1] - p.x_m[b + tt], p.y_m[b + tt : b + gg + 1] - p.y_m[b + tt]
        )
        if gg < 0:     # not a stop candidate: the next frame already leaves the radius
            nxt = min(tt + 1, p.n_frames[j] - 1)
            assert tt + 1 >= p.n_frames[j] or np.hypot(p.x_m[b + nxt] - p.x_m[b + tt],
                                                       p.y_m[b + nxt] - p.y_m[b + tt]) >= radius
            continue
        assert gg > tt and (d < radius).all()


def test_stop_goals_spread_over_a_standstill() -> None:
    n = 100
    p = sampling.make_poses(["a"], ["g"], [np.zeros(n)], [np.zeros(n)], [np.zeros(n)])
    g = sampling.stop_goals(
        p, np.zeros(2000, np.int64), np.zeros(2000, np.int64), 0.5, np.random.default_rng(0)
    )
    assert g.min() == 1 and g.max() == n - 1  # uniform over the standstill, strictly after t


@FAST
@given(
    t=st.lists(st.integers(0, 50), min_size=1, max_size=20),
    h=st.integers(0, 5),
    delta=st.integers(1, 3),
)
def test_history_indices(t: list[int], h: int, delta: int) -> None:
    got = sampling.history_indices(np.array(t, dtype=np.int64), h, delta)
    assert got.shape == (len(t), h)
    for row, tt in zip(got, t, strict=True):
        assert row.tolist() == [max(tt - k * delta, 0) for k in range(h, 0, -1)]
