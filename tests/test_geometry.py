"""geometry.py (scipy Rotation) equals the closed-form quaternion maths it replaced.

The reference formulas below are written out independently of the implementation: the ZYX
Euler angles of a unit quaternion, the half-angle product for the inverse, and textbook slerp.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from gemnav_data.geometry import quat_normalize, quat_to_rpy, rpy_to_quat, slerp, wrap_angle


def ref_rpy(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def ref_quat(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=1)


def ref_slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    out = []
    for a, b, t in zip(q0, q1, u, strict=True):
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        d = float(a @ b)
        if d < 0:
            b, d = -b, -d
        th = np.arccos(min(d, 1.0))
        if th < 1e-9:
            r = (1 - t) * a + t * b
        else:
            r = (np.sin((1 - t) * th) * a + np.sin(t * th) * b) / np.sin(th)
        out.append(r / np.linalg.norm(r))
    return np.array(out)


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> None:
    """q and -q are the same rotation: compare up to sign."""
    d = np.minimum(np.abs(a - b).max(axis=-1), np.abs(a + b).max(axis=-1))
    assert d.max() < tol


@pytest.fixture
def quats() -> np.ndarray:
    rng = np.random.default_rng(7)
    q = rng.normal(size=(500, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quat_to_rpy_equals_closed_form(quats: np.ndarray) -> None:
    got = np.stack(quat_to_rpy(quats), axis=1)
    np.testing.assert_allclose(got, ref_rpy(quats), atol=1e-9)
    # unnormalised input and leading axes
    got2 = np.stack(quat_to_rpy(3.0 * quats.reshape(5, 100, 4)), axis=-1).reshape(-1, 3)
    np.testing.assert_allclose(got2, ref_rpy(quats), atol=1e-9)


def test_rpy_round_trip_and_closed_form() -> None:
    rng = np.random.default_rng(3)
    roll, yaw = rng.uniform(-np.pi, np.pi, (2, 400))
    pitch = rng.uniform(-1.5, 1.5, 400)
    q = rpy_to_quat(roll, pitch, yaw)
    same_rotation(q, ref_quat(roll, pitch, yaw))
    r, p, y = quat_to_rpy(q)
    np.testing.assert_allclose(wrap_angle(r - roll), 0, atol=1e-9)
    np.testing.assert_allclose(p, pitch, atol=1e-9)
    np.testing.assert_allclose(wrap_angle(y - yaw), 0, atol=1e-9)
    assert rpy_to_quat(0.0, 0.0, 0.3).shape == (4,)  # scalars give one quaternion
    assert rpy_to_quat(0.0, 0.0, np.zeros(7)).shape == (7, 4)  # broadcast


def test_slerp_equals_closed_form_and_scipy(quats: np.ndarray) -> None:
    rng = np.random.default_rng(11)
    q0, q1 = quats[:250], quats[250:]
    u = rng.uniform(0, 1, 250)
    got = slerp(q0, q1, u)
    same_rotation(got, ref_slerp(q0, q1, u))
    for i in range(0, 250, 50):  # row i is scipy's Slerp between the two ends
        rot = Slerp([0.0, 1.0], Rotation.from_quat(np.stack([q0[i], q1[i]])))(u[i])
        same_rotation(got[i : i + 1], rot.as_quat()[None])
    # the ends, and nearly equal quaternions
    same_rotation(slerp(q0, q1, np.zeros(250)), q0)
    same_rotation(slerp(q0, q1, np.ones(250)), q1)
    same_rotation(slerp(q0, q0 + 1e-12, u), q0)


def test_slerp_takes_the_short_way() -> None:
    # yaw 0.4 -> -3.0: the short way passes through +pi, so 1/4 of the way is 0.4 + 0.72
    q = rpy_to_quat(0.0, 0.0, np.array([0.4, -3.0]))
    mid = slerp(q[:1], q[1:], np.array([0.25]))
    yaw = quat_to_rpy(mid)[2][0]
    step = wrap_angle(-3.0 - 0.4)
    assert abs(wrap_angle(yaw - (0.4 + 0.25 * step))) < 1e-9


def test_invalid_quaternions_give_nan() -> None:
    q = np.array([[0.0, 0.0, 0.0, 0.0], [np.nan, 0, 0, 1], [0.0, 0.0, 0.0, 1.0]])
    r, p, y = quat_to_rpy(q)
    assert np.isnan([r[0], p[0], y[0], r[1]]).all() and y[2] == 0.0
    s = slerp(q, np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)), np.full(3, 0.5))
    assert np.isnan(s[:2]).all() and np.isfinite(s[2]).all()
    assert np.isnan(quat_normalize(q[:1])).all()
