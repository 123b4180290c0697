"""Frame and angle conventions, written once (see docs/DESIGN.md, "Conventions").

World frame: the bag's odometry frame. Body frame at frame t (REP-103): x forward, y left,
z up, yaw counter-clockwise. ``p_body = R(yaw_t)^T (p_world - p_t)``.
Rotations go through ``scipy.spatial.transform.Rotation``; everything is vectorised over
leading axes.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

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


def _rotations(q: NDArray[np.floating]) -> tuple[Rotation, NDArray[np.bool_], tuple[int, ...]]:
    """scipy Rotations of the valid rows of q (..., 4); which rows were valid; leading shape.

    Rows that are not finite or have zero norm cannot be rotations: the callers give NaN there.
    """
    q = np.asarray(q, dtype=np.float64)
    lead = q.shape[:-1]
    flat = q.reshape(-1, 4)
    ok = np.isfinite(flat).all(axis=1) & (np.linalg.norm(flat, axis=1) > 0)
    good = flat[ok] if ok.any() else np.array([[0.0, 0.0, 0.0, 1.0]])
    return Rotation.from_quat(good), ok, lead


def quat_to_rpy(q: NDArray[np.floating]) -> tuple[F64, F64, F64]:
    """Roll, pitch, yaw (rad) from quaternions (..., 4) in (x, y, z, w) order (ZYX: yaw about z,
    then pitch about the new y, then roll about the new x); NaN for a zero or non-finite one."""
    rot, ok, lead = _rotations(q)
    out = np.full((ok.size, 3), np.nan)
    if ok.any():
        with warnings.catch_warnings():  # gimbal lock (pitch +-pi/2): scipy sets roll to 0
            warnings.simplefilter("ignore", UserWarning)
            out[ok] = rot.as_euler("ZYX")  # yaw, pitch, roll
    out = out.reshape(*lead, 3)
    return out[..., 2], out[..., 1], out[..., 0]


def rpy_to_quat(roll: NDArray[np.floating] | float, pitch: NDArray[np.floating] | float,
                yaw: NDArray[np.floating] | float) -> F64:
    """Unit quaternions (..., 4) in (x, y, z, w) order from ZYX roll, pitch, yaw (rad)."""
    r, p, y = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw)))
    angles = np.stack([y, p, r], axis=-1)
    lead = angles.shape[:-1]
    quat = Rotation.from_euler("ZYX", angles.reshape(-1, 3)).as_quat()
    return np.asarray(quat, dtype=np.float64).reshape(*lead, 4)


def slerp(q0: NDArray[np.floating], q1: NDArray[np.floating],
          u: NDArray[np.floating]) -> F64:
    """Spherical linear interpolation between quaternions (n, 4) at fractions u (n,).

    Row i is ``Slerp([0, 1], [q0[i], q1[i]])(u[i])`` (scipy), computed for all rows at once as
    ``q0 * exp(u * log(q0^-1 q1))``, the shortest way round; NaN where either end is invalid.
    """
    a, ok_a, lead = _rotations(q0)
    b, ok_b, _ = _rotations(q1)
    u_flat = np.broadcast_to(np.asarray(u, dtype=np.float64), lead).reshape(-1)
    ok = ok_a & ok_b
    out = np.full((ok.size, 4), np.nan)
    if ok.any():
        ra = Rotation.from_quat(a.as_quat()[ok[ok_a]])
        rb = Rotation.from_quat(b.as_quat()[ok[ok_b]])
        step = Rotation.from_rotvec((ra.inv() * rb).as_rotvec() * u_flat[ok, None])
        out[ok] = (ra * step).as_quat()
    return out.reshape(*lead, 4)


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
