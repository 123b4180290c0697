"""Scripted motions: every segment kind, continuity, and consistency of pose and velocity."""

from __future__ import annotations

import numpy as np
import pytest

from gemnav_data.errors import GemNavDataError
from gemnav_data.geometry import wrap_angle
from gemnav_data.synthetic.motion import (
    MIN_FULL_DURATION_S,
    REQUIRED_KINDS,
    MotionConfig,
    Trajectory,
    scripted_motion,
)
from gemnav_data.synthetic.world import World

DURATION_S = 75.0


@pytest.fixture(scope="module")
def world() -> World:
    return World(21)


@pytest.fixture(scope="module")
def motions(world: World) -> list[Trajectory]:
    cfg = MotionConfig(arena_radius_m=24.0)
    return [scripted_motion(seed, DURATION_S, cfg, world.clearance_m) for seed in range(4)]


def _segments(tr: Trajectory, kind: str) -> list[tuple[float, float]]:
    """(start, end) of each segment of ``kind`` that lies wholly inside the trajectory."""
    return [
        (s.t0_s, s.t0_s + s.duration_s)
        for s in tr.segments
        if s.kind == kind and s.t0_s + s.duration_s <= tr.duration_s
    ]


def test_every_kind_appears(motions: list[Trajectory], world: World) -> None:
    for tr in motions:
        assert set(REQUIRED_KINDS) <= set(tr.kinds())
    bare = scripted_motion(9, MIN_FULL_DURATION_S)  # no obstacles: nothing is substituted
    assert set(REQUIRED_KINDS) <= set(bare.kinds())


def test_stops_stand_still(motions: list[Trajectory]) -> None:
    for tr in motions:
        for t0, t1 in _segments(tr, "stop"):
            st = tr.state(np.linspace(t0, t1, 50))
            assert np.ptp(st.x_m) == 0.0 and np.ptp(st.y_m) == 0.0 and np.ptp(st.yaw_rad) == 0.0
            assert np.all(st.speed_mps == 0.0) and np.all(st.yaw_rate_radps == 0.0)
            assert t1 - t0 >= 2.0


def test_turns_in_place_rotate_without_moving(motions: list[Trajectory]) -> None:
    n = 0
    for tr in motions:
        for seg in tr.segments:
            if seg.kind != "turn_in_place" or seg.t0_s + seg.duration_s > tr.duration_s:
                continue
            st = tr.state(np.linspace(seg.t0_s, seg.t0_s + seg.duration_s - 1e-9, 60))
            assert np.ptp(st.x_m) < 1e-12 and np.ptp(st.y_m) < 1e-12
            turned = np.sum(wrap_angle(np.diff(st.yaw_rad)))
            assert turned == pytest.approx(seg.dyaw_rad, abs=0.05)
            assert abs(seg.dyaw_rad) > 0.3 or seg.duration_s == pytest.approx(0.5)
            n += 1
    assert n >= len(motions)


def test_reverse_moves_backwards(motions: list[Trajectory]) -> None:
    for tr in motions:
        (t0, t1), *_ = _segments(tr, "reverse")
        st = tr.state(np.linspace(t0, t1, 40))
        assert st.speed_mps[1:-1].max() < 0.0
        moved = np.array([st.x_m[-1] - st.x_m[0], st.y_m[-1] - st.y_m[0]])
        heading = np.array([np.cos(st.yaw_rad[0]), np.sin(st.yaw_rad[0])])
        assert moved @ heading < -0.4  # at least reverse_m[0] - a margin, straight back
        assert np.ptp(np.unwrap(st.yaw_rad)) < 1e-9


def test_gap_is_unrecorded_and_longer_than_extract_cuts(motions: list[Trajectory]) -> None:
    for tr in motions:
        gaps = tr.gaps_s()
        assert len(gaps) == 1
        g0, g1 = gaps[0]
        assert g1 - g0 >= 2.5 and g0 > 5.0 and g1 < tr.duration_s - 5.0
        t = np.linspace(0.0, tr.duration_s, 3001)
        inside = (t >= g0) & (t < g1)
        assert np.array_equal(tr.recorded(t), ~inside)
        assert tr.state(t[inside]).speed_mps.min() > 0.5  # the robot keeps moving meanwhile


def test_pose_and_speed_are_continuous(motions: list[Trajectory]) -> None:
    dt = 1e-3
    for tr in motions:
        t = np.arange(0.0, tr.duration_s, dt)
        st = tr.state(t)
        step = np.hypot(np.diff(st.x_m), np.diff(st.y_m))
        assert step.max() <= 2.0 * dt * 1.01  # no jump beyond the top speed (< 2 m/s)
        assert np.abs(wrap_angle(np.diff(st.yaw_rad))).max() <= 1.5 * dt
        assert np.abs(np.diff(st.speed_mps)).max() < 0.01  # raised-cosine ramps, no steps


def test_velocity_matches_finite_differences(motions: list[Trajectory]) -> None:
    dt = 1e-4
    for tr in motions:
        t = np.linspace(0.01, tr.duration_s - 0.01, 4000)
        a, b = tr.state(t - dt), tr.state(t + dt)
        st = tr.state(t)
        assert np.allclose((b.x_m - a.x_m) / (2 * dt), st.vx_mps, atol=1e-3)
        assert np.allclose((b.y_m - a.y_m) / (2 * dt), st.vy_mps, atol=1e-3)
        assert np.allclose(
            wrap_angle(b.yaw_rad - a.yaw_rad) / (2 * dt), st.yaw_rate_radps, atol=1e-3
        )


def test_heading_agrees_with_velocity(motions: list[Trajectory]) -> None:
    for tr in motions:
        st = tr.state(np.linspace(0.0, tr.duration_s, 5000))
        course = np.arctan2(st.vy_mps, st.vx_mps)
        fwd = st.speed_mps > 0.05
        back = st.speed_mps < -0.05
        assert fwd.sum() > 1000 and back.sum() > 10
        assert np.abs(wrap_angle(course[fwd] - st.yaw_rad[fwd])).max() < 1e-9
        assert np.abs(wrap_angle(course[back] - st.yaw_rad[back] - np.pi)).max() < 1e-9


def test_stays_in_arena_and_clear_of_landmarks(motions: list[Trajectory], world: World) -> None:
    for tr in motions:
        st = tr.state(np.linspace(0.0, tr.duration_s, 7501))
        xy = np.stack([st.x_m, st.y_m], axis=-1)
        assert np.hypot(st.x_m, st.y_m).max() <= 24.0 + 1e-6
        assert world.clearance_m(xy).min() >= 0.7 - 1e-6
        assert np.ptp(st.x_m) + np.ptp(st.y_m) > 10.0  # it does travel


def test_seeded() -> None:
    a = scripted_motion(3, 40.0)
    assert a == scripted_motion(3, 40.0)
    assert a != scripted_motion(4, 40.0)


def test_bad_inputs_are_reported() -> None:
    with pytest.raises(GemNavDataError, match=r"cruise_speed_mps.*arena_radius_m"):
        scripted_motion(0, 10.0, MotionConfig(cruise_speed_mps=(2.0, 1.0), arena_radius_m=0.0))
    with pytest.raises(GemNavDataError, match="duration_s"):
        scripted_motion(0, 0.0)
    with pytest.raises(GemNavDataError, match=r"\[0, 10.0\]"):
        scripted_motion(0, 10.0).state(np.array([11.0]))
    with pytest.raises(GemNavDataError, match="no free start"):
        scripted_motion(0, 10.0, clearance_fn=lambda xy: np.zeros(len(xy)))
