"""Rotations and the observation pieces in numpy float32 for the robot runtime: the rotation
formulas are :mod:`parkour.common.rotations`' (the task runs the same ones in JAX), the types
(float32 arrays, Python floats) the controller's."""

from __future__ import annotations

import numpy as np

from parkour.common import rotations as rot

F32 = np.float32


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] (body -> world) of a unit quaternion (w, x, y, z)."""
    return rot.quat_to_mat(np, np.asarray(q, F32)).astype(F32)


def quat_from_yaw(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], F32)


def yaw_of(q: np.ndarray) -> float:
    """Heading of the body x axis in the world xy plane."""
    return float(rot.yaw_of(np, np.asarray(q, F32)))


def projected_gravity(q: np.ndarray) -> np.ndarray:
    """g_b = R^T (0, 0, -1) [3]."""
    return rot.projected_gravity(np, np.asarray(q, F32)).astype(F32)


def tilt_angle(gravity: np.ndarray) -> float:
    """Angle between the trunk z axis and the world vertical: arccos(-g_z)."""
    return float(np.arccos(np.clip(-float(gravity[2]), -1.0, 1.0)))


def to_yaw_frame(v_xy: np.ndarray, yaw: float) -> np.ndarray:
    """World xy vector [2] in the robot's yaw frame: R(-yaw) v (in float64, then float32)."""
    return rot.to_yaw_frame(np, np.asarray(v_xy, np.float64), float(yaw)).astype(F32)


def go2_lidar_offset() -> tuple[float, float, float]:
    """Position of the 'lidar' site in the base frame (``go2.LIDAR_OFFSET``, the packaged
    model's; tests/deploy check it against the compiled model)."""
    from parkour.robot import go2

    return go2.LIDAR_OFFSET
