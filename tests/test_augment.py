"""Modality mix, cross-trajectory negatives and mirroring."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gemnav_data import augment, sampling
from gemnav_data.geometry import wrap_angle

FAST = settings(max_examples=30, deadline=None, derandomize=True)


def poses(groups: list[str], n: int = 30) -> sampling.Poses:
    k = len(groups)
    z = [np.arange(n, dtype=float) for _ in range(k)]
    return sampling.make_poses([f"t{i}" for i in range(k)], groups, z, z, z)


@FAST
@given(
    w=st.tuples(*[st.sampled_from([0.0, 0.5, 1.0, 3.0])] * 3).filter(lambda w: sum(w) > 0),
    seed=st.integers(0, 1000),
)
def test_modalities_follow_the_weights(w: tuple[float, float, float], seed: int) -> None:
    m = augment.assign_modalities(6000, w, np.random.default_rng(seed))
    for mod, weight in zip((4, 5, 6), w, strict=True):
        share = (m == mod).mean()
        assert abs(share - weight / sum(w)) < 0.03
        assert (weight == 0) == (share == 0)


@FAST
@given(seed=st.integers(0, 1000), frac=st.floats(0.0, 1.0))
def test_negatives_come_from_another_group_of_the_same_split(seed: int, frac: float) -> None:
    groups = ["a", "a", "b", "c", "d", "d", "e"]
    p = poses(groups)
    traj_split = np.array([0, 0, 0, 1, 1, 1, 0], np.int8)  # train a,b,e; val c,d
    rng = np.random.default_rng(seed)
    n = 3000
    traj = rng.integers(0, len(groups), n)
    goal_t = rng.integers(0, 30, n)
    modality = rng.choice(np.array([4, 5, 6], np.int8), n)
    eligible = rng.random(n) < 0.8
    neg = augment.cross_trajectory_negatives(
        p, traj, goal_t, modality, eligible, traj_split, frac, np.random.default_rng(seed)
    )
    g = np.array(groups)
    assert not (neg.is_negative & ((modality == 4) | ~eligible)).any()
    rows = neg.is_negative
    assert (g[neg.goal_traj[rows]] != g[traj[rows]]).all()
    assert (traj_split[neg.goal_traj[rows]] == traj_split[traj[rows]]).all()
    assert ((neg.goal_t[rows] >= 0) & (neg.goal_t[rows] < 30)).all()
    assert (neg.goal_traj[~rows] == traj[~rows]).all()
    assert (neg.goal_t[~rows] == goal_t[~rows]).all()
    image = eligible & (modality != 4)
    assert abs(rows.sum() - frac * image.sum()) < 4 * np.sqrt(image.sum() * 0.25) + 1
    assert neg.impossible == 0


def test_negative_goal_frames_are_uniform_over_other_groups() -> None:
    z: list[np.ndarray] = [np.zeros(10), np.zeros(30), np.zeros(60)]
    p = sampling.make_poses(["t0", "t1", "t2"], ["a", "b", "c"], z, z, z)
    n = 30000
    neg = augment.cross_trajectory_negatives(
        p,
        np.zeros(n, np.int64),
        np.zeros(n, np.int64),
        np.full(n, 6, np.int8),
        np.ones(n, bool),
        np.zeros(3, np.int8),
        1.0,
        np.random.default_rng(1),
    )
    share_t1 = (neg.goal_traj == 1).mean()  # 30 of the 90 other-group frames
    assert abs(share_t1 - 1 / 3) < 0.02 and not (neg.goal_traj == 0).any()


def test_single_group_split_gets_no_negatives_and_is_counted() -> None:
    p = poses(["a", "a", "b"])
    traj = np.array([0, 1, 0, 1, 2])
    neg = augment.cross_trajectory_negatives(
        p,
        traj,
        np.zeros(5, np.int64),
        np.full(5, 5, np.int8),
        np.ones(5, bool),
        np.array([1, 1, 0], np.int8),
        1.0,
        np.random.default_rng(0),
    )
    assert not neg.is_negative.any()
    assert neg.impossible == 5 and sorted(neg.impossible_splits) == [0, 1]


@FAST
@given(seed=st.integers(0, 1000))
def test_negatives_keep_to_the_rows_robot_and_camera(seed: int) -> None:
    # train: spot bags a, b, c and jackal bags d, e; val: spot f, g and one jackal bag h.
    groups = ["a", "b", "c", "d", "e", "f", "g", "h"]
    kinds = ["spot|/img"] * 3 + ["jackal|/cam"] * 2 + ["spot|/img"] * 2 + ["jackal|/cam"]
    z = [np.arange(20, dtype=float)] * 8
    p = sampling.make_poses([f"t{i}" for i in range(8)], groups, z, z, z, kinds=kinds)
    traj_split = np.array([0, 0, 0, 0, 0, 1, 1, 1], np.int8)
    rng = np.random.default_rng(seed)
    n = 4000
    traj = rng.integers(0, 8, n)
    neg = augment.cross_trajectory_negatives(
        p, traj, rng.integers(0, 20, n), np.full(n, 6, np.int8), np.ones(n, bool), traj_split,
        0.5, np.random.default_rng(seed))
    k = np.array(kinds)
    rows = np.flatnonzero(neg.is_negative)
    cross = k[neg.goal_traj[rows]] != k[traj[rows]]
    # Only the val jackal bag h has no other bag of its kind in its split: its negatives (and
    # only those) fall back to another kind, and they are counted.
    assert (cross == (traj[rows] == 7)).all()
    assert neg.fallback == int(cross.sum()) > 0
    assert (np.array(groups)[neg.goal_traj[rows]] != np.array(groups)[traj[rows]]).all()
    assert (traj_split[neg.goal_traj[rows]] == traj_split[traj[rows]]).all()


@FAST
@given(seed=st.integers(0, 1000))
def test_mirror_is_an_involution_that_negates_y_and_yaw(seed: int) -> None:
    rng = np.random.default_rng(seed)
    wp, xy = rng.normal(size=(50, 16)), rng.normal(size=(50, 2))
    dyaw = np.concatenate([rng.uniform(-np.pi, np.pi, 49), [-np.pi]])
    mwp, mxy, mdy = augment.mirror(wp, xy, dyaw)
    assert np.array_equal(mwp[:, 0::2], wp[:, 0::2]) and np.array_equal(mwp[:, 1::2], -wp[:, 1::2])
    assert np.array_equal(mxy[:, 1], -xy[:, 1]) and np.array_equal(mxy[:, 0], xy[:, 0])
    assert (mdy >= -np.pi).all() and (mdy < np.pi).all()
    np.testing.assert_allclose(wrap_angle(mdy + dyaw), 0.0, atol=1e-12)
    back = augment.mirror(mwp, mxy, mdy)
    assert np.array_equal(back[0], wp) and np.array_equal(back[1], xy)
