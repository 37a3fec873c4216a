"""Rotations and the observation pieces in numpy float32, the same formulas as
``parkour.task.observations`` / ``parkour.physics.terrain`` / ``parkour.task.commands``."""

from __future__ import annotations

import functools

import numpy as np

F32 = np.float32


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] (body -> world) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (F32(v) for v in np.asarray(q, F32))
    one, two = F32(1), F32(2)
    return np.array([
        [one - two * (y * y + z * z), two * (x * y - w * z), two * (x * z + w * y)],
        [two * (x * y + w * z), one - two * (x * x + z * z), two * (y * z - w * x)],
        [two * (x * z - w * y), two * (y * z + w * x), one - two * (x * x + y * y)],
    ], F32)


def quat_from_yaw(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)], F32)


def yaw_of(q: np.ndarray) -> float:
    """Heading of the body x axis in the world xy plane."""
    w, x, y, z = (F32(v) for v in np.asarray(q, F32))
    return float(np.arctan2(F32(2) * (w * z + x * y), F32(1) - F32(2) * (y * y + z * z)))


def projected_gravity(q: np.ndarray) -> np.ndarray:
    """g_b = R^T (0, 0, -1) [3]."""
    return (-quat_to_mat(q)[2]).astype(F32)


def tilt_angle(gravity: np.ndarray) -> float:
    """Angle between the trunk z axis and the world vertical: arccos(-g_z)."""
    return float(np.arccos(np.clip(-float(gravity[2]), -1.0, 1.0)))


def to_yaw_frame(v_xy: np.ndarray, yaw: float) -> np.ndarray:
    """World xy vector [2] in the robot's yaw frame: R(-yaw) v."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([c * v_xy[0] + s * v_xy[1], -s * v_xy[0] + c * v_xy[1]], F32)


@functools.lru_cache(maxsize=1)
def go2_lidar_offset() -> tuple[float, float, float]:
    """Position of the 'lidar' site in the base frame, read from the packaged Go2 model."""
    import mujoco

    from parkour.robot import go2

    m = mujoco.MjModel.from_xml_path(go2.model_path())
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "lidar")
    x, y, z = (float(v) for v in m.site_pos[sid])
    return x, y, z
