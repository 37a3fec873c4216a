"""Rotations, written once for both sides: jax.numpy in the task (observations, the height
map, resets) and numpy float32 on the robot (:mod:`parkour.deploy.geometry`). The array module
is the first argument, so this module imports neither. Quaternions are (w, x, y, z), unit."""

from __future__ import annotations

from typing import Any

Array = Any  # a numpy or a JAX array


def quat_to_mat(xp: Any, q: Array) -> Array:
    """Rotation matrix [3, 3] (body -> world) of a unit quaternion q [4]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return xp.stack([
        xp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        xp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        xp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ])


def euler_to_quat(xp: Any, roll: Array, pitch: Array, yaw: Array) -> Array:
    """q [4] of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = xp.cos(roll / 2), xp.sin(roll / 2)
    cp, sp = xp.cos(pitch / 2), xp.sin(pitch / 2)
    cy, sy = xp.cos(yaw / 2), xp.sin(yaw / 2)
    return xp.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def yaw_of(xp: Any, q: Array) -> Array:
    """Heading angle [] of the body x axis in the world xy plane:
    atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return xp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def projected_gravity(xp: Any, q: Array) -> Array:
    """Unit gravity direction in the body frame [3]: g_b = R^T (0, 0, -1) = -(row 2 of R)."""
    return -quat_to_mat(xp, q)[2]


def to_yaw_frame(xp: Any, v_xy: Array, yaw: Array) -> Array:
    """World xy vector [2] in the robot's yaw frame: R(-yaw) v."""
    c, s = xp.cos(yaw), xp.sin(yaw)
    return xp.stack([c * v_xy[0] + s * v_xy[1], -s * v_xy[0] + c * v_xy[1]])
