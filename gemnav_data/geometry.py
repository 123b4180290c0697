"""Frame and angle conventions, written once (see docs/DESIGN.md, "Conventions").

World frame: the bag's odometry frame. Body frame at frame t (REP-103): x forward, y left,
z up, yaw counter-clockwise. ``p_body = R(yaw_t)^T (p_world - p_t)``.
All functions are pure numpy and vectorised over leading axes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def wrap_angle(a_rad: NDArray[np.floating] | float) -> F64:
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(a_rad, dtype=np.float64)
    return np.mod(a + np.pi, 2.0 * np.pi) - np.pi


def quat_normalize(q: NDArray[np.floating]) -> F64:
    """Normalise quaternions (..., 4) in (x, y, z, w) order; zero-norm rows become NaN."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return q / n


def quat_to_rpy(q: NDArray[np.floating]) -> tuple[F64, F64, F64]:
    """Roll, pitch, yaw (rad) from unit quaternions (..., 4) in (x, y, z, w) order (ZYX)."""
    q = quat_normalize(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sinp = np.clip(2.0 * (w * y - z * x), -1.0, 1.0)
    pitch = np.arcsin(sinp)
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def rpy_to_quat(roll: NDArray[np.floating] | float, pitch: NDArray[np.floating] | float,
                yaw: NDArray[np.floating] | float) -> F64:
    """Unit quaternions (..., 4) in (x, y, z, w) order from ZYX roll, pitch, yaw (rad)."""
    r = np.asarray(roll, dtype=np.float64) / 2.0
    p = np.asarray(pitch, dtype=np.float64) / 2.0
    y = np.asarray(yaw, dtype=np.float64) / 2.0
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def slerp(q0: NDArray[np.floating], q1: NDArray[np.floating],
          u: NDArray[np.floating]) -> F64:
    """Spherical linear interpolation between unit quaternions (n, 4) at fractions u (n,)."""
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    u = np.asarray(u, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)  # shortest path
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


def to_body_frame(p_world: NDArray[np.floating], origin_xy: NDArray[np.floating],
                  yaw_rad: NDArray[np.floating] | float) -> F64:
    """Body-frame (x, y) of world points (..., 2) seen from poses at origin_xy (..., 2), yaw.

    Broadcasts: origin_xy and yaw_rad carry the leading axes of the body frames.
    ``p_body = R(yaw)^T (p_world - origin)``.
    """
    d = np.asarray(p_world, dtype=np.float64) - np.asarray(origin_xy, dtype=np.float64)
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    bx = c * d[..., 0] + s * d[..., 1]
    by = -s * d[..., 0] + c * d[..., 1]
    return np.stack([bx, by], axis=-1)
