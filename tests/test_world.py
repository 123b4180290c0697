"""The procedural world: determinism, camera geometry, pose dependence."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from gemnav_data.errors import GemNavDataError
from gemnav_data.synthetic.world import World, WorldConfig

W, H = 128, 72


def _free_poses(world: World, n: int, seed: int) -> np.ndarray:
    """n poses (x, y, yaw) with 8 m free ahead, so moved cameras stay outside landmarks."""
    rng = np.random.default_rng(seed)
    out: list[tuple[float, float, float]] = []
    while len(out) < n:
        x, y = rng.uniform(-20, 20, 2)
        yaw = rng.uniform(-np.pi, np.pi)
        ahead = np.stack(
            [x + np.linspace(0, 8, 17) * np.cos(yaw), y + np.linspace(0, 8, 17) * np.sin(yaw)],
            axis=-1,
        )
        if world.clearance_m(ahead).min() > 0.3:
            out.append((x, y, yaw))
    return np.array(out)


def _mad(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean())


def test_render_shape_dtype_and_determinism() -> None:
    img = World(3).render(1.0, -2.0, 0.4, W, H)
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert np.array_equal(img, World(3).render(1.0, -2.0, 0.4, W, H))
    assert _mad(img, World(4).render(1.0, -2.0, 0.4, W, H)) > 5.0
    assert img.std() > 10.0  # not a flat frame


def test_single_pillar_projects_where_the_pinhole_model_says() -> None:
    cfg = WorldConfig(n_cylinders=1, n_boxes=0, camera_height_m=0.8, horizon_frac=0.45)
    world = World(0, cfg)
    (px, py), r, h = world.xy_m[0], world.radius_m[0], world.height_m[0]
    dist = 6.0
    yaw = 0.7
    cam = (px - dist * np.cos(yaw), py - dist * np.sin(yaw))
    img = world.render(cam[0], cam[1], yaw, 160, 120, hfov_deg=90.0)
    hidden = copy.copy(world)
    hidden.height_m = np.zeros(1)  # a zero-height landmark covers no rows
    background = hidden.render(cam[0], cam[1], yaw, 160, 120, hfov_deg=90.0)
    f, cy, depth = 80.0, 0.45 * 120, dist - r
    changed = np.nonzero(np.any(img[:, 80] != background[:, 80], axis=-1))[0]
    top = cy - f * (h - 0.8) / depth
    bottom = cy + f * 0.8 / depth
    assert abs(changed.min() - max(top, 0.0)) <= 1.0
    assert abs(changed.max() + 1 - bottom) <= 1.0
    # Its width: the silhouette spans 2 * f * r / sqrt(d^2 - r^2) pixels at the centre.
    row = int(cy + 0.5 * f * 0.8 / depth)
    cols = np.nonzero(np.any(img[row] != background[row], axis=-1))[0]
    assert abs(cols.size - 2 * f * r / np.sqrt(dist**2 - r**2)) <= 2.0
    assert abs(cols.mean() - 79.5) <= 1.0


def test_views_are_more_alike_nearby_than_far() -> None:
    world = World(11)
    near: list[float] = []
    far: list[float] = []
    for x, y, yaw in _free_poses(world, 8, seed=1):
        base = world.render(x, y, yaw, W, H)
        for step, acc in ((0.2, near), (6.0, far)):
            moved = world.render(x + step * np.cos(yaw), y + step * np.sin(yaw), yaw, W, H)
            acc.append(_mad(base, moved))
    assert np.mean(near) < 0.5 * np.mean(far)
    assert sum(n < f for n, f in zip(near, far, strict=True)) >= 7


def test_turning_left_shifts_the_scene_right() -> None:
    world = World(5)
    delta = np.radians(8.0)
    f = 0.5 * W / np.tan(np.radians(45.0))
    expected = f * np.tan(delta)  # ~9 px at the image centre
    shifts = []
    for x, y, yaw in _free_poses(world, 4, seed=2):
        a = world.render(x, y, yaw, W, H).astype(np.int16)
        b = world.render(x, y, yaw + delta, W, H).astype(np.int16)
        mid = slice(40, 88)
        errs = {s: np.abs(b[:, 40 + s : 88 + s] - a[:, mid]).mean() for s in range(-16, 17)}
        shifts.append(min(errs, key=errs.__getitem__))
    assert all(abs(s - expected) <= 2.0 for s in shifts), (shifts, expected)


def test_goal_view_a_few_metres_ahead_shows_the_approached_landmark_larger() -> None:
    world = World(2, WorldConfig(n_cylinders=1, n_boxes=0))
    (px, py), yaw = world.xy_m[0], 0.0
    far = world.render(px - 8.0, py, yaw, W, H)
    goal = world.render(px - 3.0, py, yaw, W, H)
    hidden = copy.copy(world)
    hidden.height_m = np.zeros(1)
    area_far = np.any(far != hidden.render(px - 8.0, py, yaw, W, H), axis=-1).sum()
    area_goal = np.any(goal != hidden.render(px - 3.0, py, yaw, W, H), axis=-1).sum()
    assert area_goal > 3 * area_far > 0


def test_clearance_matches_geometry() -> None:
    world = World(0, WorldConfig(n_cylinders=1, n_boxes=0))
    (px, py), r = world.xy_m[0], world.radius_m[0]
    d = world.clearance_m(np.array([[px + 3.0, py], [px, py]]))
    assert d[0] == pytest.approx(3.0 - r) and d[1] == pytest.approx(-r)
    boxes = World(0, WorldConfig(n_cylinders=0, n_boxes=1))
    (bx, by), (hx, hy), rot = boxes.xy_m[0], boxes.half_m[0], boxes.rot_rad[0]
    along = np.array([np.cos(rot), np.sin(rot)])
    pts = np.array([[bx, by], [bx, by] + (hx + 2.0) * along])
    assert boxes.clearance_m(pts) == pytest.approx([-min(hx, hy), 2.0])


def test_landmarks_respect_the_gap_and_field() -> None:
    world = World(7)
    cfg = world.config
    d = np.hypot(*(world.xy_m[:, None] - world.xy_m[None]).transpose(2, 0, 1))
    gap = d - world.bound_m[:, None] - world.bound_m[None]
    np.fill_diagonal(gap, np.inf)
    assert gap.min() >= cfg.min_gap_m
    assert np.hypot(*world.xy_m.T).max() <= cfg.field_radius_m
    assert len(world.xy_m) == cfg.n_cylinders + cfg.n_boxes


def test_bad_config_and_arguments_are_reported() -> None:
    with pytest.raises(GemNavDataError, match=r"camera_height_m.*layers"):
        World(0, WorldConfig(camera_height_m=0.0, layers=0))
    with pytest.raises(GemNavDataError, match="only"):
        World(0, WorldConfig(field_radius_m=3.0, n_cylinders=100))
    with pytest.raises(GemNavDataError, match="hfov_deg"):
        World(0).render(0, 0, 0, 32, 18, hfov_deg=180.0)


def test_yard_style_differs_from_campus() -> None:
    a = World(1, WorldConfig(style="campus")).render(0, 0, 0, W, H)
    b = World(1, WorldConfig(style="yard")).render(0, 0, 0, W, H)
    assert _mad(a, b) > 5.0
