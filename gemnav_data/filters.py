"""Sample filters: drop what the policy cannot learn (paper, "Filters, augmentation, negatives").

Each filter is a pure function returning a boolean mask of the rows it DROPS, so the build can
count every drop by name. Thresholds are settings (``BuildConfig``), not constants here.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from gemnav_data.geometry import wrap_angle

Mask = NDArray[np.bool_]


def behind_robot(goal_xy_body: NDArray[np.floating], behind_x_m: float) -> Mask:
    """Goals behind the robot (body x below ``behind_x_m``, e.g. -0.3 m): they need a U-turn."""
    return np.asarray(goal_xy_body)[:, 0] < behind_x_m


def rotation_in_place(is_stop: Mask, goal_dyaw_rad: NDArray[np.floating],
                      max_dyaw_rad: float) -> Mask:
    """Stop rows whose goal yaw differs from the current yaw by more than ``max_dyaw_rad``.

    Arriving there is a pure rotation, which an (x, y)-only output cannot express.
    """
    return np.asarray(is_stop) & (np.abs(wrap_angle(goal_dyaw_rad)) > max_dyaw_rad)


class FilterResult(NamedTuple):
    keep: Mask
    dropped_behind: int
    dropped_rotation: int


def apply_filters(goal_xy_body: NDArray[np.floating], is_stop: Mask,
                  goal_dyaw_rad: NDArray[np.floating], behind_x_m: float,
                  max_dyaw_rad: float) -> FilterResult:
    """Both filters; a row failing both is counted once, under the behind filter (run first)."""
    behind = behind_robot(goal_xy_body, behind_x_m)
    rotation = rotation_in_place(is_stop, goal_dyaw_rad, max_dyaw_rad) & ~behind
    keep = ~(behind | rotation)
    return FilterResult(keep, int(behind.sum()), int(rotation.sum()))
