"""Baseline policies for the closed-loop simulator (no model, no images).

- :class:`OraclePolicy` (the ceiling): privileged, it knows the goal pose and the obstacles.
  It plans a collision-free path once per episode (:func:`planner.plan_path`), and at each query
  gives the next 8 points along it, ``cruise_mps * horizon_s / 8`` apart, from the point nearest
  the robot; within ``stop_m`` (0.5 m) of the goal it emits ``goal_reached``.
- :class:`StraightPolicy`: 8 waypoints straight ahead at cruise speed; never stops.
- :class:`RandomPolicy`: a seeded random arc per query (curvature and speed uniform) and a stop
  with a small probability per query (so a random stop near the goal is possible).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gemnav_data.manifest import N_WAYPOINTS
from gemnav_data.synthetic.closedloop import Action, Observation
from gemnav_data.synthetic.planner import PlannerConfig, plan_path, resample
from gemnav_data.synthetic.robot import world_to_body
from gemnav_data.synthetic.world import World

CRUISE_MPS = 1.2
HORIZON_S = 1.6


def _arc(speed_mps: float, curvature_per_m: float) -> np.ndarray:
    """8 body-frame waypoints along an arc driven at ``speed_mps`` for ``HORIZON_S``."""
    s = speed_mps * HORIZON_S * np.arange(1, N_WAYPOINTS + 1) / N_WAYPOINTS
    if abs(curvature_per_m) < 1e-9:
        return np.stack([s, np.zeros_like(s)], axis=-1)
    k = curvature_per_m
    return np.stack([np.sin(k * s) / k, (1.0 - np.cos(k * s)) / k], axis=-1)


class OraclePolicy:
    history = 0
    needs_images = False

    def __init__(self, world: World, stop_m: float = 0.5, cruise_mps: float = CRUISE_MPS,
                 planner: PlannerConfig | None = None) -> None:
        self.world, self.stop_m, self.cruise_mps = world, stop_m, cruise_mps
        self.planner = planner or PlannerConfig()
        self.path: np.ndarray | None = None

    def reset(self, episode: dict[str, Any]) -> None:
        start = np.array([episode["start_x_m"], episode["start_y_m"]])
        goal = np.array([episode["goal_x_m"], episode["goal_y_m"]])
        path = plan_path(start, goal, self.world.clearance_m, self.planner)
        self.path = None if path is None else resample(path, 0.05)
        self.progress = 0

    def act(self, obs: Observation) -> Action:
        if np.hypot(*(obs.goal_pose[:2] - obs.pose[:2])) <= self.stop_m:
            return Action("goal_reached")
        if self.path is None:
            return Action("goal_unreachable")
        # Progress only forward along the path (the nearest point of the next few metres).
        ahead = self.path[self.progress:self.progress + 80]
        self.progress += int(np.argmin(np.hypot(*(ahead - obs.pose[:2]).T)))
        step = self.cruise_mps * HORIZON_S / N_WAYPOINTS
        idx = self.progress + np.round(np.arange(1, N_WAYPOINTS + 1) * step / 0.05).astype(int)
        pts = self.path[np.minimum(idx, len(self.path) - 1)]
        return Action("trajectory", world_to_body(pts, obs.pose))


class StraightPolicy:
    history = 0
    needs_images = False

    def reset(self, episode: dict[str, Any]) -> None:
        pass

    def act(self, obs: Observation) -> Action:
        return Action("trajectory", _arc(CRUISE_MPS, 0.0))


class RandomPolicy:
    history = 0
    needs_images = False

    def __init__(self, seed: int = 0, stop_prob: float = 0.02) -> None:
        self.seed, self.stop_prob = seed, stop_prob
        self.rng = np.random.default_rng(seed)

    def reset(self, episode: dict[str, Any]) -> None:
        self.rng = np.random.default_rng([self.seed, int(episode["episode"])])

    def act(self, obs: Observation) -> Action:
        if self.rng.uniform() < self.stop_prob:
            return Action("goal_reached")
        return Action("trajectory", _arc(float(self.rng.uniform(0.3, 1.4)),
                                         float(self.rng.uniform(-0.8, 0.8))))


BASELINES = ("oracle", "straight", "random")


def make_baseline(name: str, world: World,
                  seed: int = 0) -> OraclePolicy | StraightPolicy | RandomPolicy:
    if name == "oracle":
        return OraclePolicy(world)
    if name == "straight":
        return StraightPolicy()
    if name == "random":
        return RandomPolicy(seed)
    raise ValueError(name)
