"""Go2 constants: joint order, nominal pose, limits, and ids looked up in the compiled model.

Numbers come from ``shared/go2_facts.md`` (Unitree go2_description / MuJoCo Menagerie). The joint
and actuator order is FL, FR, RL, RR, each (hip, thigh, calf): the same as ``qpos[7:]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # MuJoCo is imported where a model is read: the robot runtime runs without it
    import mujoco

LEGS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
JOINT_KINDS: tuple[str, ...] = ("hip", "thigh", "calf")
JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{k}_joint" for leg in LEGS for k in JOINT_KINDS)
FOOT_GEOMS: tuple[str, ...] = LEGS  # foot spheres are named after their leg
LEG_GEOMS: tuple[str, ...] = tuple(f"{leg}_{part}" for leg in LEGS for part in ("thigh", "shin"))
FOOT_SITES: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEGS)
NUM_JOINTS = 12

# Nominal standing pose q_nom [12]: hips 0, thigh 0.8 front / 1.0 rear, calf -1.5 (the
# unitree_rl_gym pose without its +-0.1 rad hip splay, which under p = 20 lets the feet creep
# outward on pyramidal cones). Under the paper's PD gains (p 20, d 0.5) the trunk settles near
# 0.27-0.28 m; the knees sag ~0.3 rad under the weight, which the policy's actions absorb.
Q_NOM: np.ndarray = np.array(
    [0.0, 0.8, -1.5, 0.0, 0.8, -1.5, 0.0, 1.0, -1.5, 0.0, 1.0, -1.5], dtype=np.float32
)

# Torque limits [12] in N m: hip and thigh 23.7, calf (knee) 45.43.
TORQUE_LIMITS: np.ndarray = np.tile(np.array([23.7, 23.7, 45.43], dtype=np.float32), 4)

# Joint velocity limits [12] in rad/s (URDF): hip/thigh 30.1, calf 15.70. Used to normalize the
# joint-velocity observation (paper, Table IV note 1) and the joint-velocity penalty.
VELOCITY_LIMITS: np.ndarray = np.tile(np.array([30.1, 30.1, 15.70], dtype=np.float32), 4)

# Joint ranges [12, 2] in rad (go2.xml, from the URDF): hip +-1.0472, thigh front -1.5708..3.4907,
# thigh rear -0.5236..4.5379, calf -2.7227..-0.83776. The robot runtime clamps targets into them
# without reading the model; tests/deploy check them against the compiled model.
_FRONT = [[-1.0472, 1.0472], [-1.5708, 3.4907], [-2.7227, -0.83776]]
_REAR = [[-1.0472, 1.0472], [-0.5236, 4.5379], [-2.7227, -0.83776]]
JOINT_RANGE: np.ndarray = np.array(_FRONT * 2 + _REAR * 2, dtype=np.float32)

# Position (m) of the 'lidar' site in the base frame (go2.xml): the centre of the height map.
LIDAR_OFFSET: tuple[float, float, float] = (0.28945, 0.0, -0.046825)

# Lying pose [12] (Unitree's go2_stand_example start pose: thigh 1.36, calf -2.65): where
# `parkour deploy` lies the robot down at the end.
Q_LIE: np.ndarray = np.tile(np.array([0.0, 1.36, -2.65], dtype=np.float32), 4)

TOTAL_MASS = 15.206  # kg, menagerie mass distribution
NOMINAL_TRUNK_MASS = 6.921  # kg


def model_path() -> str:
    """Path of the packaged ``go2.xml``."""
    return str(resources.files("parkour.robot").joinpath("go2.xml"))


@dataclass(frozen=True)
class Go2Ids:
    """Indices into a compiled Go2 (+ terrain) model, looked up by name once."""

    base_body: int
    trunk_geom: int
    lidar_geom: int
    foot_geoms: tuple[int, ...]  # [4]
    leg_geoms: tuple[int, ...]  # [8] thigh, shin per leg (FL, FR, RL, RR)
    imu_site: int
    lidar_site: int
    foot_sites: tuple[int, ...]  # [4]
    floor_geom: int  # -1 when the terrain is a heightfield
    box_geom: int  # -1 when the terrain is a heightfield
    hfield_geom: int  # -1 when the terrain is the box geom
    qpos_joints: tuple[int, ...]  # [12] qpos addresses of the leg joints
    qvel_joints: tuple[int, ...]  # [12] dof addresses of the leg joints
    joint_range: np.ndarray  # [12, 2] rad

    @property
    def terrain_geoms(self) -> tuple[int, ...]:
        return tuple(g for g in (self.floor_geom, self.box_geom, self.hfield_geom) if g >= 0)


def lookup_ids(m: mujoco.MjModel) -> Go2Ids:
    """Look every named element up; raises KeyError naming the missing element."""
    import mujoco

    def get(kind: mujoco.mjtObj, name: str, required: bool = True) -> int:
        i = mujoco.mj_name2id(m, kind, name)
        if i < 0 and required:
            raise KeyError(f"the Go2 model has no {kind.name[6:].lower()} named {name!r}")
        return int(i)

    g = mujoco.mjtObj.mjOBJ_GEOM
    joints = [get(mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES]
    return Go2Ids(
        base_body=get(mujoco.mjtObj.mjOBJ_BODY, "base"),
        trunk_geom=get(g, "trunk"),
        lidar_geom=get(g, "lidar"),
        foot_geoms=tuple(get(g, n) for n in FOOT_GEOMS),
        leg_geoms=tuple(get(g, n) for n in LEG_GEOMS),
        imu_site=get(mujoco.mjtObj.mjOBJ_SITE, "imu"),
        lidar_site=get(mujoco.mjtObj.mjOBJ_SITE, "lidar"),
        foot_sites=tuple(get(mujoco.mjtObj.mjOBJ_SITE, n) for n in FOOT_SITES),
        floor_geom=get(g, "floor", required=False),
        box_geom=get(g, "box", required=False),
        hfield_geom=get(g, "terrain_hfield", required=False),
        qpos_joints=tuple(int(m.jnt_qposadr[j]) for j in joints),
        qvel_joints=tuple(int(m.jnt_dofadr[j]) for j in joints),
        joint_range=np.asarray(m.jnt_range[joints], dtype=np.float32),
    )
