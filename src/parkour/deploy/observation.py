"""The actor observation built from robot signals, and the motion-capture height map.

``actor_observation`` reproduces ``BoxClimbEnv._observe`` (without training noise):

    [q - q_nom (12), qd / qd_max (12), last action (12), gyro (3), projected gravity (3),
     h_t in the yaw frame (2), v_t (1), height map (784)]

``mocap_height_map`` reproduces ``terrain.height_map``: the grid is centred at the lidar site
(base position + R @ lidar_offset), rotated by the trunk yaw, and each value is the terrain
height at the point (box top on the box footprint, else 0) minus the trunk z. The box may be
rotated by a yaw; with yaw 0 every float32 operation is the simulator's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from parkour.common import spec
from parkour.deploy.geometry import (
    F32,
    go2_lidar_offset,
    projected_gravity,
    quat_to_mat,
    tilt_angle,
    to_yaw_frame,
    yaw_of,
)
from parkour.deploy.interfaces import BoxPose, Pose, PoseSource, RobotState
from parkour.task.config import CommandConfig

NUM_WAYPOINTS = spec.NUM_WAYPOINTS


def actor_observation(
    state: RobotState,
    last_action: np.ndarray,
    heading_yaw: np.ndarray,
    v_target: float,
    height_map: np.ndarray,
    q_nom: np.ndarray,
    qd_max: np.ndarray,
) -> np.ndarray:
    """The raw actor observation [45 + H] float32 (normalization is inside the ONNX graph)."""
    gravity = state.gravity
    if gravity is None:
        if state.quat is None:
            raise ValueError("the robot state needs a quaternion or a projected gravity")
        gravity = projected_gravity(state.quat)
    parts = {
        "joint_pos": np.asarray(state.q, F32) - np.asarray(q_nom, F32),
        "joint_vel": np.asarray(state.qd, F32) / np.asarray(qd_max, F32),
        "last_action": np.asarray(last_action, F32),
        "ang_vel": np.asarray(state.gyro, F32),
        "projected_gravity": np.asarray(gravity, F32),
        "heading": np.asarray(heading_yaw, F32),
        "v_target": np.asarray([v_target], F32),
    }
    proprio = spec.concat_blocks(spec.ACTOR_PROPRIO_BLOCKS, parts, np.concatenate, np.reshape)
    return np.concatenate([proprio, np.asarray(height_map, F32).reshape(-1)]).astype(F32)


def lidar_xy(pose: Pose, lidar_offset: Sequence[float]) -> np.ndarray:
    """World xy [2] of the lidar site: p + R(q) @ offset."""
    p = np.asarray(pose.position, F32)
    return (p + quat_to_mat(pose.quat) @ np.asarray(lidar_offset, F32))[:2].astype(F32)


def box_height_at(points: np.ndarray, box: BoxPose) -> np.ndarray:
    """Terrain height [N] at xy points [N, 2]: the box top on its (rotated) footprint, else 0."""
    c = np.asarray(box.center, F32)
    d = points.astype(F32) - c
    if box.yaw != 0.0:
        cy, sy = F32(np.cos(box.yaw)), F32(np.sin(box.yaw))
        d = np.stack([cy * d[:, 0] + sy * d[:, 1], -sy * d[:, 0] + cy * d[:, 1]], axis=-1)
    half = np.asarray(box.size, F32)[:2] / F32(2)
    inside = (np.abs(d[:, 0]) <= half[0]) & (np.abs(d[:, 1]) <= half[1])
    return np.where(inside, F32(box.size[2]), F32(0)).astype(F32)


def map_world_points(
    robot_pose: Pose,
    *,
    size: int = 28,
    spacing: float = 0.06,
    lidar_offset: Sequence[float] | None = None,
) -> np.ndarray:
    """World xy [size^2, 2] of the height-map grid: centred at the lidar site, rotated by the
    trunk yaw (``terrain.map_points``); ``lidar_offset`` None: the packaged Go2's."""
    offsets = spec.map_grid(size, spacing)
    centre = lidar_xy(robot_pose, go2_lidar_offset() if lidar_offset is None else lidar_offset)
    yaw = F32(yaw_of(robot_pose.quat))
    c, s = F32(np.cos(yaw)), F32(np.sin(yaw))
    rot = np.array([[c, -s], [s, c]], F32)
    return (centre + offsets @ rot.T).astype(F32)


def mocap_height_map(
    robot_pose: Pose,
    box: BoxPose,
    *,
    size: int = 28,
    spacing: float = 0.06,
    relative_to_trunk: bool = True,
    lidar_offset: Sequence[float] | None = None,
) -> np.ndarray:
    """The flattened height map [size^2] from the trunk pose and the box pose/size."""
    pts = map_world_points(robot_pose, size=size, spacing=spacing, lidar_offset=lidar_offset)
    h = box_height_at(pts, box)
    if relative_to_trunk:
        h = h - F32(robot_pose.position[2])
    return h.astype(F32)


@dataclass
class MocapHeightMap:
    """A :class:`HeightMapSource` from a known box; with ``box_source`` the box's xy and yaw
    follow that pose source (a tracked box), its size stays ``box.size``."""

    box: BoxPose
    size: int = 28
    spacing: float = 0.06
    relative_to_trunk: bool = True
    lidar_offset: tuple[float, float, float] | None = None
    box_source: PoseSource | None = None

    def __call__(self, robot_pose: Pose) -> np.ndarray:
        box = self.box
        if self.box_source is not None:
            bp = self.box_source.read_pose()
            box = BoxPose(center=(float(bp.position[0]), float(bp.position[1])),
                          size=box.size, yaw=yaw_of(bp.quat))
        return mocap_height_map(
            robot_pose, box, size=self.size, spacing=self.spacing,
            relative_to_trunk=self.relative_to_trunk, lidar_offset=self.lidar_offset,
        )


BOX_PIVOT_MAX_Z = 0.05
"""m: a box rigid body whose pivot is farther from the floor is refused (its pivot must sit at
the centre of the footprint, on the floor: docs/deployment.md, "Motive settings")."""
BOX_MAX_TILT = 0.1
"""rad: a box rigid body tilted more than this is refused (a box is read as standing level)."""


def box_from_pose(pose: Pose, size: tuple[float, float, float]) -> BoxPose:
    """The box of a tracked rigid body (pivot at the footprint centre on the floor, x along
    ``size[0]``): centre xy and yaw from ``pose``; ValueError when the pivot is not on the
    floor or the body is tilted (a pivot or ground plane set wrong in Motive)."""
    p = np.asarray(pose.position, np.float64)
    if not np.all(np.isfinite(p)) or not np.all(np.isfinite(pose.quat)):
        raise ValueError(f"the box pose is not finite ({p})")
    if abs(p[2]) > BOX_PIVOT_MAX_Z:
        raise ValueError(f"the box rigid body's pivot is at z = {p[2]:.3f} m, not on the floor "
                         f"(|z| <= {BOX_PIVOT_MAX_Z} m): put it at the footprint centre")
    tilt = tilt_angle(projected_gravity(pose.quat))
    if tilt > BOX_MAX_TILT:
        raise ValueError(f"the box rigid body is tilted {tilt:.2f} rad (> {BOX_MAX_TILT} rad): "
                         "re-create it with the box standing level")
    return BoxPose(center=(float(p[0]), float(p[1])), size=size, yaw=yaw_of(pose.quat))


class MocapBox:
    """A box tracked by motion capture, read once when the run starts (:meth:`read`, the
    session's ``box``: the robot on top would hide its markers later) and held for the height
    map (:meth:`height_map`, a :class:`MocapHeightMap` of that box)."""

    def __init__(self, source: PoseSource, size: tuple[float, float, float],
                 map_args: dict[str, Any] | None = None):
        self.source, self.size, self.map_args = source, size, map_args or {}
        self.box: BoxPose | None = None
        self._map: MocapHeightMap | None = None

    def read(self) -> BoxPose:
        """The box now (RuntimeError: no fresh pose; ValueError: a bad pivot)."""
        self.box = box_from_pose(self.source.read_pose(), self.size)
        self._map = MocapHeightMap(self.box, **self.map_args)
        return self.box

    def height_map(self, robot_pose: Pose) -> np.ndarray:
        if self._map is None:
            raise RuntimeError("the box pose has not been read yet")
        return self._map(robot_pose)


@dataclass
class WaypointCommander:
    """The waypoint command of ``parkour.task.commands``: the index moves on when the trunk is
    within ``reach_radius`` of the current waypoint (at most one per tick); h_t points at the
    current waypoint (the last one once all are reached). ``reach_radius`` defaults to the
    task's ``CommandConfig.reach_radius`` (its config is JAX-free); sim2sim passes the run's
    value."""

    waypoints: np.ndarray  # [3, 2]
    v_target: float
    reach_radius: float = CommandConfig().reach_radius
    index: int = 0
    _wp: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._wp = np.asarray(self.waypoints, F32).reshape(-1, 2)
        if len(self._wp) < 1:
            raise ValueError("need at least one waypoint")

    @property
    def done(self) -> bool:
        return self.index >= len(self._wp)

    def goal(self) -> np.ndarray:
        return self._wp[min(self.index, len(self._wp) - 1)]

    def advance(self, xy: np.ndarray) -> bool:
        """Update the index for the trunk at ``xy``; returns whether a waypoint was reached."""
        if self.done:
            return False
        reached = bool(np.linalg.norm(self.goal() - np.asarray(xy, F32)) < self.reach_radius)
        self.index += int(reached)
        return reached

    def heading_world(self, xy: np.ndarray) -> np.ndarray:
        d = self.goal() - np.asarray(xy, F32)
        return (d / max(float(np.linalg.norm(d)), 1e-6)).astype(F32)

    def heading_yaw(self, pose: Pose) -> np.ndarray:
        """h_t [2] in the robot's yaw frame."""
        return to_yaw_frame(self.heading_world(pose.position[:2]), yaw_of(pose.quat))
