"""Sampling rules against brute force on generated trajectories."""

from __future__ import annotations

import numpy as np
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
        d2 = (p.x_m[j] - p.x_m[base]) ** 2 + (p.y_m[j] - p.y_m[base]) ** 2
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
    wp = sampling.waypoints_body(p, np.array([0, 0]), np.array([0, 40]), sigma=4)
    expect = np.zeros(16)
    expect[0::2] = 0.4 * np.arange(1, 9)
    np.testing.assert_allclose(wp[0], expect, atol=1e-12)
    assert np.isnan(wp[1]).all()  # 40 + 32 > 59: not 8 future waypoints
    assert sampling.has_waypoints(p, np.array([0, 0]), np.array([27, 28]), 4).tolist() == [
        True,
        False,
    ]


@FAST
@given(seed=st.integers(0, 10_000))
def test_distance_goals_are_first_frames_beyond_a_drawn_d(seed: int) -> None:
    p = corpus(seed, n_frames=400)
    traj, t = sampling.candidate_frames(p, 5)
    goal, redraws = sampling.distance_goals(p, traj, t, 0.5, 14.0, 3, np.random.default_rng(seed))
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
    again, _ = sampling.distance_goals(p, traj, t, 0.5, 14.0, 3, np.random.default_rng(seed))
    assert np.array_equal(goal, again)


def test_distance_goal_dropped_when_trajectory_too_short() -> None:
    n = 50  # 50 frames of 1 cm: 0.49 m, never beyond d >= 0.5 m
    p = sampling.make_poses(["a"], ["g"], [np.arange(n) * 0.01], [np.zeros(n)], [np.zeros(n)])
    goal, redraws = sampling.distance_goals(
        p, np.zeros(3, np.int64), np.arange(3), 0.5, 14.0, 4, np.random.default_rng(0)
    )
    assert goal.tolist() == [-1, -1, -1]
    assert redraws == 3 * 4


@FAST
@given(seed=st.integers(0, 10_000), sigma=st.integers(1, 5))
def test_frame_goals_are_waypoint_frames(seed: int, sigma: int) -> None:
    t = np.arange(100)
    g = sampling.frame_goals(t, sigma, np.random.default_rng(seed))
    off = g - t
    assert (off % sigma == 0).all() and off.min() >= sigma and off.max() <= 8 * sigma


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
        assert gg >= tt and (d < radius).all()


def test_stop_goals_spread_over_a_standstill() -> None:
    n = 100
    p = sampling.make_poses(["a"], ["g"], [np.zeros(n)], [np.zeros(n)], [np.zeros(n)])
    g = sampling.stop_goals(
        p, np.zeros(2000, np.int64), np.zeros(2000, np.int64), 0.5, np.random.default_rng(0)
    )
    assert g.min() == 0 and g.max() == n - 1  # uniform over the whole standstill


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
