"""The closed-loop simulator: a policy drives the robot through the world, episode by episode.

Each control step (``dt_s``, 20 Hz) the pure-pursuit controller follows the last waypoints and
the unicycle moves; every ``1 / policy_hz`` seconds (default 2 Hz, the deployed rate) the
policy is queried with what the camera sees now, its history frames (``history`` frames
``history_spacing_s`` apart, oldest first, the oldest repeated before the start, as training
clamps at frame 0) and the goal of the episode's modality (goal image, goal coordinate in the
body frame, or both). The episode ends when the policy emits a stop token, when the robot's
footprint touches a landmark (a collision, counted) or at the time limit. An invalid output
(neither trajectory nor stop) is counted and the robot holds still until the next query.

Policies are objects with ``reset(episode)``, ``act(obs) -> Action`` and two attributes:
``history`` (frames wanted) and ``needs_images`` (False: nothing is rendered, the baselines
read the privileged pose instead).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from gemnav_data.errors import GemNavDataError
from gemnav_data.synthetic.episodes import EpisodeConfig
from gemnav_data.synthetic.outcomes import classify, spl
from gemnav_data.synthetic.robot import (
    PurePursuit,
    RobotConfig,
    Unicycle,
    body_to_world,
    world_to_body,
)
from gemnav_data.synthetic.world import World

F64 = NDArray[np.float64]
KINDS = ("trajectory", "goal_reached", "goal_unreachable", "invalid")


@dataclass(frozen=True)
class SimConfig:
    policy_hz: float = 2.0
    time_limit_s: float = 60.0
    history_spacing_s: float = 0.05
    robot: RobotConfig = field(default_factory=RobotConfig)

    def validate(self) -> None:
        self.robot.validate()
        problems = []
        if not self.policy_hz > 0 or self.query_every < 1:
            problems.append(f"policy_hz must be in (0, {1 / self.robot.dt_s:g}], got "
                            f"{self.policy_hz}")
        if not self.time_limit_s > 0:
            problems.append(f"time_limit_s must be > 0, got {self.time_limit_s}")
        if not self.history_spacing_s > 0:
            problems.append(f"history_spacing_s must be > 0, got {self.history_spacing_s}")
        if problems:
            raise GemNavDataError("sim: " + "; ".join(problems))

    @property
    def query_every(self) -> int:
        """Control steps between policy queries."""
        return round(1.0 / (self.policy_hz * self.robot.dt_s)) if self.policy_hz > 0 else 0


@dataclass(frozen=True)
class Observation:
    """What a policy gets at a query. Images are HxWx3 uint8 BGR (None for image-less
    policies); ``pose`` and ``goal_pose`` are privileged (only baselines may read them)."""

    time_s: float
    modality: int
    current: np.ndarray | None
    history: tuple[np.ndarray, ...]
    goal_image: np.ndarray | None  # modalities 5 and 6
    goal_xy_m: F64 | None  # goal in the body frame now; modalities 4 and 5
    pose: F64
    goal_pose: F64


@dataclass(frozen=True)
class Action:
    kind: str  # one of KINDS
    waypoints_m: F64 | None = None  # (8, 2) body frame at the query pose
    raw_text: str = ""


class SimPolicy(Protocol):
    history: int
    needs_images: bool

    def reset(self, episode: dict[str, Any]) -> None: ...

    def act(self, obs: Observation) -> Action: ...


@dataclass
class EpisodeResult:
    row: dict[str, Any]
    path_xy: F64  # (steps + 1, 2) world positions, one per control step
    frames: list[np.ndarray]  # the current view at each query (only when recorded)


class Camera:
    """Renders the episode camera at logged poses, each control step at most once."""

    def __init__(self, world: World, cfg: EpisodeConfig) -> None:
        self.world, self.cfg = world, cfg
        self.cache: dict[int, np.ndarray] = {}

    def at(self, step: int, pose: F64) -> np.ndarray:
        if step not in self.cache:
            self.cache[step] = self.world.render(pose[0], pose[1], pose[2], self.cfg.width,
                                                 self.cfg.height, self.cfg.hfov_deg)
        return self.cache[step]


def run_episode(world: World, ep_cfg: EpisodeConfig, episode: dict[str, Any], policy: SimPolicy,
                cfg: SimConfig, record: bool = False,
                on_query: Callable[[Action], None] | None = None) -> EpisodeResult:
    """Drive one episode; returns its outcome row, the driven path and recorded frames."""
    dt = cfg.robot.dt_s
    goal = np.array([episode["goal_x_m"], episode["goal_y_m"]])
    start = np.array([episode["start_x_m"], episode["start_y_m"], episode["start_yaw_rad"]])
    robot, ctrl, camera = Unicycle(start, cfg.robot), PurePursuit(cfg.robot), Camera(world, ep_cfg)
    modality = int(episode["modality"])
    goal_img = None
    if modality in (5, 6) and policy.needs_images:
        goal_img = world.render(episode["goal_x_m"], episode["goal_y_m"], episode["goal_yaw_rad"],
                                ep_cfg.width, ep_cfg.height, ep_cfg.hfov_deg)
    spacing = max(1, round(cfg.history_spacing_s / dt))
    poses, frames = [start], []
    n_steps = round(cfg.time_limit_s / dt)
    end, n_queries, n_invalid, step = "timeout", 0, 0, 0
    policy.reset(episode)
    for step in range(n_steps):
        pose = robot.pose
        if step % cfg.query_every == 0:
            obs = _observe(step, pose, poses, camera, policy, modality, goal, goal_img, spacing,
                           episode, dt)
            if record:
                frames.append(camera.at(step, pose))
            act = policy.act(obs)
            n_queries += 1
            if on_query is not None:
                on_query(act)
            if act.kind in ("goal_reached", "goal_unreachable"):
                end = act.kind
                break
            if act.kind != "trajectory" or act.waypoints_m is None:
                n_invalid += 1
                ctrl.set_path(None)  # hold still until the next query
            else:
                ctrl.set_path(np.vstack([pose[:2], body_to_world(act.waypoints_m, pose)]))
        v, w = ctrl.command(pose, robot.speed_mps)
        new = robot.step(v, w)
        poses.append(new)
        if world.clearance_m(new[None, :2])[0] < cfg.robot.radius_m:
            end = "collision"
            step += 1
            break
    else:
        step = n_steps
    path = np.array(poses)[:, :2]
    dists = np.hypot(*(path - goal).T)
    length = float(np.hypot(*np.diff(path, axis=0).T).sum())
    outcome = classify(end, float(dists[-1]), float(dists.min()))
    row = {
        "episode": int(episode["episode"]), "modality": modality, "outcome": outcome,
        "end_reason": end, "time_s": step * dt, "path_length_m": length,
        "final_dist_m": float(dists[-1]), "nearest_dist_m": float(dists.min()),
        "collided": end == "collision", "n_queries": n_queries, "n_invalid": n_invalid,
        "shortest_path_m": float(episode["shortest_path_m"]),
        "spl": spl(outcome, float(episode["shortest_path_m"]), length),
        "goal_in_view": bool(episode["goal_in_view"]),
    }
    return EpisodeResult(row, path, frames)


def _observe(step: int, pose: F64, poses: list[F64], camera: Camera, policy: SimPolicy,
             modality: int, goal: F64, goal_img: np.ndarray | None, spacing: int,
             episode: dict[str, Any], dt: float) -> Observation:
    current: np.ndarray | None = None
    history: tuple[np.ndarray, ...] = ()
    if policy.needs_images:
        current = camera.at(step, pose)
        past = [max(0, step - k * spacing) for k in range(policy.history, 0, -1)]
        history = tuple(camera.at(s, poses[s]) for s in past)
    goal_pose = np.array([episode["goal_x_m"], episode["goal_y_m"], episode["goal_yaw_rad"]])
    return Observation(
        time_s=step * dt, modality=modality, current=current, history=history,
        goal_image=goal_img if modality in (5, 6) else None,
        goal_xy_m=world_to_body(goal[None], pose)[0] if modality in (4, 5) else None,
        pose=pose.copy(), goal_pose=goal_pose,
    )
