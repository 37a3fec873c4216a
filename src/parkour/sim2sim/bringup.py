"""``parkour deploy --sim``: the deploy session (:mod:`parkour.deploy.session`) against the
plain-MuJoCo Go2 (:class:`~parkour.sim2sim.robot.MujocoRobot`) instead of the real one, with
the ground-truth pose as a perfect motion capture. Nothing else differs: the same states, the
same safety rules, the same log; the clock is the simulator's."""

from __future__ import annotations

import numpy as np

from parkour.deploy.controller import ControlParams
from parkour.deploy.interfaces import BoxPose, JointCommand, PoseSource
from parkour.deploy.observation import MocapHeightMap
from parkour.deploy.operator import NoSportMode, OperatorInput
from parkour.deploy.session import RobotSide
from parkour.robot import go2
from parkour.sim2sim.robot import MujocoRobot, SimPoseSource


def lying_robot(box: BoxPose | None, start_xy: tuple[float, float], yaw: float,
                params: ControlParams, settle_s: float = 1.0) -> MujocoRobot:
    """The simulated Go2 lying at ``start_xy`` facing ``yaw``: its legs held at go2.Q_LIE by
    PD (the policy's gains) for ``settle_s``, as the robot's own controller lays it down; no
    command is held afterwards (the robot receives nothing until the session sends)."""
    robot = MujocoRobot(box, torque_limits=params.torque_limits)
    robot.reset(start_xy, yaw, z=0.15, q=go2.Q_LIE)
    robot.send_command(JointCommand(q_target=go2.Q_LIE.copy(), kp=np.full(12, params.kp),
                                    kd=np.full(12, params.kd)))
    robot.step_time(settle_s)
    robot.command = None
    return robot


def sim_side(robot: MujocoRobot, box: BoxPose, params: ControlParams,
             operator: OperatorInput, pose_source: PoseSource | None = None) -> RobotSide:
    """The :class:`RobotSide` of ``robot``: its ground-truth pose (or ``pose_source``), the
    mocap height map of the known ``box``, no sport mode, the simulator's clock."""
    hmap = MocapHeightMap(box, params.map_size, params.map_spacing,
                          params.map_relative_to_trunk, params.lidar_offset)
    return RobotSide(connect=lambda: robot, pose_source=pose_source or SimPoseSource(robot),
                     height_map=hmap, box=lambda: box, operator=operator, sport=NoSportMode(),
                     clock=lambda: float(robot.data.time))
