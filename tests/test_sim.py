"""The closed-loop simulator core (numpy only): robot, controller, episodes, outcomes, loop.

Checks recompute what they test from the raw poses and the world's landmark arrays, not through
the simulator's helpers.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from gemnav_data.errors import GemNavDataError
from gemnav_data.synthetic.baselines import OraclePolicy, StraightPolicy
from gemnav_data.synthetic.closedloop import Action, Observation, SimConfig, run_episode
from gemnav_data.synthetic.episodes import (
    META_KEY,
    WORLD_VERSION,
    EpisodeConfig,
    build_world,
    make_episodes,
    read_episodes,
    records,
    write_episodes,
)
from gemnav_data.synthetic.outcomes import classify
from gemnav_data.synthetic.robot import PurePursuit, RobotConfig, Unicycle

CFG = EpisodeConfig(seed=3, n=6)


@pytest.fixture(scope="module")
def episode_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("episodes") / "e.parquet"
    df, meta = make_episodes(CFG)
    write_episodes(df, meta, path)
    return path


def _dist_to_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point to a densely resampled polyline (independent of the controller)."""
    dense = np.concatenate([np.linspace(a, b, 200) for a, b in itertools.pairwise(line)])
    return np.sqrt(((p[:, None, :] - dense[None]) ** 2).sum(-1)).min(axis=1)


@pytest.mark.parametrize("offset_m", [0.0, 0.4])
def test_controller_follows_a_path_within_tolerance(offset_m: float) -> None:
    s = np.linspace(0.0, 12.0, 121)
    path = np.stack([s, 1.5 * np.sin(s / 2.0)], axis=-1)  # an S-curve, radius >= 1.8 m
    cfg = RobotConfig()
    robot = Unicycle(np.array([0.0, offset_m, np.arctan2(0.75, 1.0)]), cfg)
    ctrl = PurePursuit(cfg)
    ctrl.set_path(path, speed_mps=1.0)
    poses = [robot.pose]
    for _ in range(600):
        v, w = ctrl.command(robot.pose, robot.speed_mps)
        poses.append(robot.step(v, w))
    xy = np.array(poses)[:, :2]
    err = _dist_to_polyline(xy, path)
    assert err[40:].max() < 0.15, err.max()  # after converging from the start offset
    assert np.hypot(*(xy[-1] - path[-1])) < 0.1  # stopped on the end, not past it
    speeds = np.hypot(*np.diff(xy, axis=0).T) / cfg.dt_s
    assert speeds.max() <= 1.0 + 1e-6


def test_unicycle_limits() -> None:
    cfg = RobotConfig()
    robot = Unicycle(np.zeros(3), cfg)
    robot.step(10.0, 10.0)
    assert robot.speed_mps == pytest.approx(cfg.max_accel_mps2 * cfg.dt_s)
    for _ in range(100):
        robot.step(10.0, 10.0)
    assert robot.speed_mps == pytest.approx(cfg.max_speed_mps)
    assert robot.yaw_rate_radps == pytest.approx(cfg.max_yaw_rate_radps)


def _episode_facing_landmark(world: Any) -> dict[str, Any]:
    """Start 3 m in front of the first free-standing cylinder, facing it."""
    from gemnav_data.synthetic.world import CYLINDER

    for i in np.nonzero(world.kind == CYLINDER)[0]:
        c = world.xy_m[i]
        start = c + np.array([-3.0 - world.radius_m[i], 0.0])
        pts = np.linspace(start, c - [world.radius_m[i] + 0.4, 0], 30)
        if world.clearance_m(start[None])[0] > 1.0 and np.all(world.clearance_m(pts) > 0.35):
            return {"episode": 0, "modality": 4, "start_x_m": start[0], "start_y_m": start[1],
                    "start_yaw_rad": 0.0, "goal_x_m": start[0], "goal_y_m": start[1] + 8.0,
                    "goal_yaw_rad": 0.0, "shortest_path_m": 8.0, "goal_in_view": False,
                    "landmark": int(i)}
    raise AssertionError("no cylinder with a free approach")


def test_collision_ends_the_episode() -> None:
    world = build_world(CFG.seed, CFG.profile)
    ep = _episode_facing_landmark(world)
    res = run_episode(world, CFG, ep, StraightPolicy(), SimConfig(time_limit_s=20.0))
    assert res.row["collided"] and res.row["end_reason"] == "collision"
    i = ep["landmark"]
    # Recomputed from the landmark itself: the last pose is inside the footprint radius of the
    # cylinder's surface, the one before is not.
    d = np.hypot(*(res.path_xy - world.xy_m[i]).T) - world.radius_m[i]
    assert d[-1] < RobotConfig().radius_m <= d[-2]
    assert res.row["time_s"] < 5.0 and res.row["outcome"] == "miss"


def test_oracle_episodes_succeed(episode_file: Path) -> None:
    df, _meta, world = read_episodes(episode_file)
    oracle = OraclePolicy(world)
    for ep in records(df):
        res = run_episode(world, CFG, ep, oracle, SimConfig())
        goal = np.array([ep["goal_x_m"], ep["goal_y_m"]])
        final = float(np.hypot(*(res.path_xy[-1] - goal)))
        assert res.row["outcome"] == "stop" and final <= 0.5 + 1e-9
        assert res.row["final_dist_m"] == pytest.approx(final)
        # Collision-free, recomputed against every landmark's surface.
        assert world.clearance_m(res.path_xy).min() >= RobotConfig().radius_m


@pytest.mark.parametrize(
    ("end", "final", "nearest", "expected"),
    [
        ("goal_reached", 0.4, 0.4, "stop"),
        ("goal_reached", 1.0, 0.8, "stop"),
        ("goal_reached", 1.5, 1.5, "partial"),  # stopped within 2 m
        ("goal_reached", 1.5, 0.7, "partial"),  # came close, stopped too far
        ("goal_reached", 3.0, 2.5, "miss"),
        ("goal_unreachable", 0.5, 0.5, "partial"),  # the wrong stop token near the goal
        ("goal_unreachable", 1.8, 1.8, "partial"),
        ("timeout", 0.3, 0.3, "partial"),  # never stopped
        ("timeout", 6.0, 0.9, "partial"),  # drove past
        ("collision", 4.0, 1.2, "miss"),
        ("timeout", 2.0, 1.01, "miss"),
    ],
)
def test_outcomes_on_hand_made_cases(end: str, final: float, nearest: float, expected: str) -> None:
    assert classify(end, final, nearest) == expected


def test_episodes_are_seeded_and_drawn_as_specified(episode_file: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.parquet"
    write_episodes(*make_episodes(CFG), again)
    assert again.read_bytes() == episode_file.read_bytes()
    df, _meta, world = read_episodes(episode_file)
    start = df[["start_x_m", "start_y_m"]].to_numpy()
    goal = df[["goal_x_m", "goal_y_m"]].to_numpy()
    d = np.hypot(*(goal - start).T)
    assert np.allclose(d, df["goal_dist_m"]) and d.min() >= 2.0 and d.max() < 14.0
    assert world.clearance_m(np.concatenate([start, goal])).min() >= CFG.min_clearance_m
    # The goal's bearing in the start frame, recomputed, against the camera's half view angle.
    rel = goal - start
    bearing = np.arctan2(rel[:, 1], rel[:, 0]) - df["start_yaw_rad"].to_numpy()
    bearing = np.mod(bearing + np.pi, 2 * np.pi) - np.pi
    in_view = np.abs(bearing) < np.radians(CFG.hfov_deg) / 2
    assert (in_view == df["goal_in_view"].to_numpy()).all()
    big = make_episodes(EpisodeConfig(seed=1, n=40))[0]
    assert (~big["goal_in_view"]).sum() == 12  # round(0.3 * 40)
    assert sorted(big["modality"].value_counts().tolist()) == [13, 13, 14]


def _rewrite_meta(src: Path, dst: Path, **changes: Any) -> Path:
    table = pq.read_table(src)
    meta = json.loads(table.schema.metadata[META_KEY])
    for key, value in changes.items():
        if key == "config_seed":
            meta["config"]["seed"] = value
        else:
            meta[key] = value
    pq.write_table(table.replace_schema_metadata({META_KEY: json.dumps(meta)}), dst)
    return dst


def test_episode_file_of_another_world_version_or_seed_is_refused(episode_file: Path,
                                                                  tmp_path: Path) -> None:
    old = _rewrite_meta(episode_file, tmp_path / "v0.parquet", world_version=0)
    with pytest.raises(GemNavDataError, match=f"world version 0.*world version {WORLD_VERSION}"):
        read_episodes(old)
    # The file claims seed 4 (consistently), but its goal images and world are seed 3's.
    from gemnav_data.synthetic.episodes import world_seed

    other = _rewrite_meta(episode_file, tmp_path / "s4.parquet", seed=4, config_seed=4,
                          world_seed=world_seed(4))
    with pytest.raises(GemNavDataError, match=r"world seed \d+ rebuilds world [0-9a-f]+ here, "
                                              r"the file was made in world [0-9a-f]+"):
        read_episodes(other)
    half = _rewrite_meta(episode_file, tmp_path / "half.parquet", seed=4)
    with pytest.raises(GemNavDataError, match=r"recorded seed 4.*config.s seed 3"):
        read_episodes(half)


def test_episode_file_with_a_foreign_goal_image_is_refused(episode_file: Path,
                                                           tmp_path: Path) -> None:
    table = pq.read_table(episode_file)
    df = table.to_pandas()
    df.loc[2, "goal_jpeg"] = df.loc[1, "goal_jpeg"]
    meta = json.loads(table.schema.metadata[META_KEY])
    write_episodes(df, meta, tmp_path / "swapped.parquet")
    with pytest.raises(GemNavDataError, match="episode 2's goal image"):
        read_episodes(tmp_path / "swapped.parquet")


class _Scripted:
    """Invalid for the first ``n_bad`` queries, then straight ahead; records what it saw."""

    needs_images = True

    def __init__(self, n_bad: int, history: int = 0) -> None:
        self.n_bad, self.history = n_bad, history
        self.seen: list[Observation] = []

    def reset(self, episode: dict[str, Any]) -> None:
        self.seen = []

    def act(self, obs: Observation) -> Action:
        self.seen.append(obs)
        if len(self.seen) <= self.n_bad:
            return Action("invalid", None, "<unused3> garbage")
        return StraightPolicy().act(obs)


def test_invalid_outputs_are_counted_and_the_robot_holds_still(episode_file: Path) -> None:
    df, _, world = read_episodes(episode_file)
    ep = records(df)[0]
    pol = _Scripted(n_bad=3)
    sim = SimConfig(time_limit_s=4.0)
    res = run_episode(world, CFG, ep, pol, sim)
    assert res.row["n_invalid"] == 3 and res.row["n_queries"] == len(pol.seen)
    held = 3 * sim.query_every  # control steps before the first valid output
    assert np.all(res.path_xy[: held + 1] == res.path_xy[0])
    assert res.row["path_length_m"] > 0.5  # it drives once the outputs are valid


def test_queries_at_the_policy_rate_and_history_at_its_spacing(episode_file: Path) -> None:
    df, _, world = read_episodes(episode_file)
    ep = records(df)[1]
    pol = _Scripted(n_bad=0, history=2)
    # History spacing = the query interval: each history frame is an earlier query's view.
    sim = SimConfig(time_limit_s=3.0, policy_hz=2.0, history_spacing_s=0.5)
    res = run_episode(world, CFG, ep, pol, sim)
    assert not res.row["collided"]
    assert np.allclose([o.time_s for o in pol.seen], 0.5 * np.arange(6))
    cur = [o.current for o in pol.seen]
    for j, obs in enumerate(pol.seen):
        expected = [cur[max(0, j - 2)], cur[max(0, j - 1)]]  # oldest first, clamped at 0
        assert all(np.array_equal(a, b) for a, b in zip(obs.history, expected, strict=True))
        step = round(obs.time_s / sim.robot.dt_s)
        assert np.allclose(obs.pose[:2], res.path_xy[step])
        view = world.render(obs.pose[0], obs.pose[1], obs.pose[2], CFG.width, CFG.height,
                            CFG.hfov_deg)
        assert np.array_equal(view, obs.current)
        goal = np.array([ep["goal_x_m"], ep["goal_y_m"]]) - obs.pose[:2]
        c, s_ = np.cos(obs.pose[2]), np.sin(obs.pose[2])
        if obs.goal_xy_m is not None:  # body frame: R(yaw)^T (goal - p)
            assert np.allclose(obs.goal_xy_m, [c * goal[0] + s_ * goal[1],
                                               -s_ * goal[0] + c * goal[1]])
        assert (obs.goal_xy_m is None) == (ep["modality"] == 6)
        assert (obs.goal_image is None) == (ep["modality"] == 4)
