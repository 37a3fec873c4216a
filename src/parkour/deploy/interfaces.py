"""Data types and protocols of the deployment loop (all arrays numpy, joint order FL, FR, RL, RR).

A :class:`RobotInterface` reads proprioception and takes joint commands; a :class:`PoseSource`
gives the trunk pose in the world (motion capture, a recording, or the simulator); a
:class:`HeightMapSource` turns a trunk pose into the 28 x 28 height map.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class RobotState:
    """Proprioception of one control tick (our joint order)."""

    q: np.ndarray  # [12] joint positions (rad)
    qd: np.ndarray  # [12] joint velocities (rad/s)
    gyro: np.ndarray  # [3] trunk angular velocity, body frame (rad/s)
    quat: np.ndarray | None = None  # [4] (w, x, y, z) trunk orientation (IMU), if available
    gravity: np.ndarray | None = None  # [3] projected gravity (body frame), if given directly
    time: float = 0.0  # s, the robot's clock


@dataclass(frozen=True)
class JointCommand:
    """Joint-level command: tau = kp * (q_target - q) + kd * (qd_target - qd) + tau_ff,
    evaluated by the robot (the simulator at every physics substep, the Go2 motor drivers)."""

    q_target: np.ndarray  # [12]
    kp: np.ndarray  # [12]
    kd: np.ndarray  # [12]
    qd_target: np.ndarray = field(default_factory=lambda: np.zeros(12, np.float32))
    tau_ff: np.ndarray = field(default_factory=lambda: np.zeros(12, np.float32))
    damping: bool = False  # True for the safety stop (kp = 0)


@dataclass(frozen=True)
class Pose:
    """Trunk (base body origin) pose in the world frame, z up."""

    position: np.ndarray  # [3] m
    quat: np.ndarray  # [4] (w, x, y, z)
    time: float = 0.0  # s
    frame_id: int | None = None


@dataclass(frozen=True)
class BoxPose:
    """A box standing on the floor: centre xy, yaw about z, and FULL sizes (x, y, height)."""

    center: tuple[float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0


@runtime_checkable
class RobotInterface(Protocol):
    def read_state(self) -> RobotState:
        """The latest proprioception."""
        ...

    def send_command(self, cmd: JointCommand) -> None:
        """Hand a joint command to the robot (held until the next one)."""
        ...

    def step_time(self, dt: float) -> None:
        """Let ``dt`` seconds of robot time pass: a simulator integrates, a real robot sleeps to
        the next control tick."""
        ...


@runtime_checkable
class PoseSource(Protocol):
    def read_pose(self) -> Pose:
        """The latest trunk pose; raises RuntimeError when none is available (or it is stale)."""
        ...


@runtime_checkable
class HeightMapSource(Protocol):
    def __call__(self, robot_pose: Pose) -> np.ndarray:
        """The flattened height map [size * size] for the robot at ``robot_pose``."""
        ...
