"""The robot runtime of an exported (ONNX) policy: the 50 Hz controller loop, the robot
interfaces (the Unitree Go2 over DDS), pose sources and the motion-capture height map.

Everything here is numpy + onnxruntime (no JAX, flax, optax, orbax or MuJoCo: the
``deploy`` extra installs it; tests/deploy import it with those blocked) and imports only the
JAX-free foundation (``parkour.common``,
``parkour.robot``, the task's config): tests/project/test_architecture.py holds it to that. The
sim-to-sim evaluation, which builds the training model and imports JAX, is
:mod:`parkour.sim2sim`. The observation layout, the height-map grid and the waypoint count come
from ``parkour.common.spec``, which the env, the export sidecar and this package share.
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
from parkour.deploy.pose import PushPoseSource, RecordedPoseSource, load_poses

__all__ = [
    "BoxPose", "ControlParams", "Controller", "ControllerConfig", "HeightMapSource",
    "JointCommand", "MocapHeightMap", "Pose", "PoseSource", "PushPoseSource",
    "RecordedPoseSource", "RobotInterface", "RobotState", "StepRecord",
    "WaypointCommander", "actor_observation", "load_poses", "mocap_height_map",
]
