"""Deployment of an exported (ONNX) policy: the 50 Hz controller loop, robot interfaces (plain
MuJoCo for sim-to-sim, the Unitree Go2 over DDS), pose sources and the motion-capture height map.

The real-robot path (``controller``, ``dds``, ``observation``, ``geometry``, ``pose``,
``safety``, ``interfaces`` and this package's imports) is numpy + onnxruntime (+ MuJoCo C for
``ControlParams.default`` and the packaged model's lidar offset) and does not import JAX.
The sim-to-sim side does: ``mujoco_robot`` and ``sim2sim`` build the training model through
``parkour.sim`` / ``parkour.terrain`` and read ``parkour.task.commands``, which import JAX.
The observation layout, the height-map grid and the waypoint count come from the JAX-free
``parkour.spec``, which the env, the export sidecar and this package share.
"""

from parkour.deploy.controller import (
    Controller,
    ControllerConfig,
    ControlParams,
    StepRecord,
)
from parkour.deploy.interfaces import (
    BoxPose,
    HeightMapSource,
    JointCommand,
    Pose,
    PoseSource,
    RobotInterface,
    RobotState,
)
from parkour.deploy.observation import (
    MocapHeightMap,
    WaypointCommander,
    actor_observation,
    mocap_height_map,
)
from parkour.deploy.pose import PushPoseSource, RecordedPoseSource, SimPoseSource, load_poses

__all__ = [
    "BoxPose", "ControlParams", "Controller", "ControllerConfig", "HeightMapSource",
    "JointCommand", "MocapHeightMap", "Pose", "PoseSource", "PushPoseSource",
    "RecordedPoseSource", "RobotInterface", "RobotState", "SimPoseSource", "StepRecord",
    "WaypointCommander", "actor_observation", "load_poses", "mocap_height_map",
]
