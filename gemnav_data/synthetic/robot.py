"""The simulated robot: a unicycle with Spot-like limits, and the pure-pursuit controller that
follows a policy's waypoints between queries.

Pose is ``(x_m, y_m, yaw_rad)`` in the world frame (yaw CCW from +x, docs/DESIGN.md). A command
is a forward speed and a yaw rate; each control step of ``dt_s`` first limits the change of
both (acceleration limits), then their size (speed and turn-rate limits), then integrates the
exact arc. The defaults are those of a Boston Dynamics Spot walking: 1.6 m/s top speed, about
1 rad/s yaw rate.

The controller is textbook pure pursuit on a world-frame polyline (the 8 waypoints as a policy
gave them, anchored at the pose they were predicted from): a goal point ``lookahead`` metres
along the path from the nearest point, curvature ``2 sin(alpha) / L``. The speed is the one the
waypoints encode (their length over the time they span, ``horizon_s``), slowed on tight curves
(turn-rate limit) and before the path's end (so the robot stops on the last waypoint instead of
overshooting); a goal point behind the robot turns it in place.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gemnav_data.errors import GemNavDataError
from gemnav_data.geometry import wrap_angle

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class RobotConfig:
    """Robot limits and controller settings; :meth:`validate` reports every problem at once."""

    max_speed_mps: float = 1.6
    max_yaw_rate_radps: float = 1.0
    max_accel_mps2: float = 1.0
    max_yaw_accel_radps2: float = 3.0
    # Collision footprint: a disc of this radius around the pose (Spot is ~1.1 x 0.5 m).
    radius_m: float = 0.3
    dt_s: float = 0.05
    # Time the 8 waypoints span: SCAND's 32 frames at 20 Hz (sigma 4 frames per waypoint).
    horizon_s: float = 1.6
    min_lookahead_m: float = 0.4
    lookahead_s: float = 0.5
    # Closer than this to the path's end counts as arrived (the robot holds there).
    arrive_m: float = 0.05

    def validate(self) -> None:
        problems = [
            f"{name} must be > 0, got {getattr(self, name)!r}"
            for name in ("max_speed_mps", "max_yaw_rate_radps", "max_accel_mps2",
                         "max_yaw_accel_radps2", "radius_m", "dt_s", "horizon_s",
                         "min_lookahead_m", "lookahead_s", "arrive_m")
            if not float(getattr(self, name)) > 0.0
        ]
        if problems:
            raise GemNavDataError("RobotConfig: " + "; ".join(problems))


def body_to_world(points_body: NDArray[np.floating], pose: F64) -> F64:
    """Body-frame points (n, 2) at ``pose`` to world coordinates: p_w = p_t + R(yaw) p_b."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    p = np.asarray(points_body, np.float64)
    return np.stack([pose[0] + c * p[:, 0] - s * p[:, 1], pose[1] + s * p[:, 0] + c * p[:, 1]],
                    axis=-1)


def world_to_body(points_world: NDArray[np.floating], pose: F64) -> F64:
    """World points (n, 2) into the body frame at ``pose``: p_b = R(yaw)^T (p_w - p_t)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(points_world, np.float64) - pose[:2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1)


class Unicycle:
    """Pose and current (speed, yaw rate); :meth:`step` applies one limited command."""

    def __init__(self, pose: F64, config: RobotConfig) -> None:
        config.validate()
        self.cfg = config
        self.pose = np.asarray(pose, np.float64).copy()
        self.speed_mps = 0.0
        self.yaw_rate_radps = 0.0

    def step(self, speed_mps: float, yaw_rate_radps: float) -> F64:
        """Apply a command for one ``dt_s``; returns the new pose."""
        cfg, dt = self.cfg, self.cfg.dt_s
        dv = np.clip(speed_mps - self.speed_mps, -cfg.max_accel_mps2 * dt, cfg.max_accel_mps2 * dt)
        dw = np.clip(yaw_rate_radps - self.yaw_rate_radps, -cfg.max_yaw_accel_radps2 * dt,
                     cfg.max_yaw_accel_radps2 * dt)
        v = float(np.clip(self.speed_mps + dv, -cfg.max_speed_mps, cfg.max_speed_mps))
        w = float(np.clip(self.yaw_rate_radps + dw, -cfg.max_yaw_rate_radps,
                          cfg.max_yaw_rate_radps))
        x, y, yaw = self.pose
        if abs(w) < 1e-9:
            x, y = x + v * dt * np.cos(yaw), y + v * dt * np.sin(yaw)
        else:  # the exact arc of radius v / w
            x += v / w * (np.sin(yaw + w * dt) - np.sin(yaw))
            y -= v / w * (np.cos(yaw + w * dt) - np.cos(yaw))
        self.pose = np.array([x, y, float(wrap_angle(yaw + w * dt))])
        self.speed_mps, self.yaw_rate_radps = v, w
        return self.pose


class PurePursuit:
    """Follows one world-frame polyline at a time (:meth:`set_path`), one command per step."""

    def __init__(self, config: RobotConfig) -> None:
        config.validate()
        self.cfg = config
        self.path: F64 | None = None
        self.cum: F64 = np.zeros(1)
        self.speed_mps = 0.0

    def set_path(self, path_world: F64 | None, speed_mps: float | None = None) -> None:
        """A new path (None: hold still). ``speed_mps`` default: the length over ``horizon_s``
        (the speed the waypoints encode), capped at the robot's top speed."""
        if path_world is None or len(path_world) == 0:
            self.path = None
            return
        p = np.asarray(path_world, np.float64)
        seg = np.hypot(*np.diff(p, axis=0).T) if len(p) > 1 else np.zeros(0)
        self.path, self.cum = p, np.concatenate([[0.0], np.cumsum(seg)])
        v = self.cum[-1] / self.cfg.horizon_s if speed_mps is None else speed_mps
        self.speed_mps = float(min(v, self.cfg.max_speed_mps))

    def _project(self, xy: F64) -> float:
        """Arc length of the path point nearest to ``xy``."""
        p = self.path
        assert p is not None
        if len(p) == 1:
            return 0.0
        a, b = p[:-1], p[1:]
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", xy - a, ab) / np.maximum((ab**2).sum(1), 1e-12), 0, 1)
        d = np.hypot(*(a + t[:, None] * ab - xy).T)
        i = int(np.argmin(d))
        return float(self.cum[i] + t[i] * (self.cum[i + 1] - self.cum[i]))

    def _point_at(self, s: float) -> F64:
        p = self.path
        assert p is not None
        s = float(np.clip(s, 0.0, self.cum[-1]))
        return np.array([np.interp(s, self.cum, p[:, 0]), np.interp(s, self.cum, p[:, 1])])

    def command(self, pose: F64, current_speed_mps: float = 0.0) -> tuple[float, float]:
        """(speed, yaw rate) toward the lookahead point; (0, 0) without a path or at its end."""
        cfg = self.cfg
        if self.path is None:
            return 0.0, 0.0
        s = self._project(pose[:2])
        end = self.path[-1]
        to_end = float(np.hypot(*(end - pose[:2])))
        remaining = max(self.cum[-1] - s, to_end)
        if to_end < cfg.arrive_m or self.speed_mps <= 0.0:
            return 0.0, 0.0
        look = max(cfg.min_lookahead_m, cfg.lookahead_s * abs(current_speed_mps))
        target = self._point_at(s + look) if s + look < self.cum[-1] else end
        dx, dy = world_to_body(target[None, :], pose)[0]
        dist = float(np.hypot(dx, dy))
        alpha = float(np.arctan2(dy, dx))
        if abs(alpha) > np.pi / 2 and dist > cfg.arrive_m:  # behind: turn in place
            return 0.0, float(np.sign(alpha) * cfg.max_yaw_rate_radps)
        kappa = 2.0 * np.sin(alpha) / max(dist, 1e-6)
        # Stop on the end point: v <= sqrt(2 a d) leaves room to brake.
        v = min(self.speed_mps, np.sqrt(2.0 * cfg.max_accel_mps2 * remaining))
        if abs(kappa) > 1e-9:
            v = min(v, cfg.max_yaw_rate_radps / abs(kappa))
        return float(v), float(v * kappa)
