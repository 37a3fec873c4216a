"""The Go2 in plain MuJoCo (C API, ``mujoco.MjData`` / ``mj_step``): the sim-to-sim robot.

Same model as training (``parkour.physics.model.build_model``), same physics step (0.005 s) and the
PD law
of eq. 1 recomputed at every substep from the held :class:`JointCommand`, with the torque
limits. The box is the model's box geom, resized and placed by :meth:`MujocoRobot.set_box`.
:meth:`MujocoRobot.randomize` puts one episode's Table V sample in place (model rows, PD hooks,
action delay, initial state; pushes through :meth:`MujocoRobot.push`), or the nominal robot
back (``parkour.sim2sim.randomize``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from parkour.deploy.geometry import projected_gravity, quat_from_yaw
from parkour.deploy.interfaces import BoxPose, JointCommand, Pose, RobotState
from parkour.deploy.observation import box_height_at
from parkour.deploy.safety import pd_torque
from parkour.physics.config import SimConfig, TerrainConfig
from parkour.physics.model import build_model
from parkour.robot import go2
from parkour.sim2sim import randomize as rnd

_HIDDEN_BOX = BoxPose(center=(50.0, 50.0), size=(0.02, 0.02, 0.002))


class MujocoRobot:
    """A :class:`RobotInterface` over ``mujoco.MjData``."""

    def __init__(
        self,
        box: BoxPose | None = None,
        sim_cfg: SimConfig | None = None,
        terrain_cfg: TerrainConfig | None = None,
        torque_limits: np.ndarray | None = None,
    ):
        self.sim_cfg = sim_cfg or SimConfig()
        self.model = build_model(self.sim_cfg, terrain_cfg or TerrainConfig())
        self.data = mujoco.MjData(self.model)
        self.ids = go2.lookup_ids(self.model)
        self.torque_limits = np.asarray(
            go2.TORQUE_LIMITS if torque_limits is None else torque_limits, np.float64
        )
        self._jq = np.asarray(self.ids.qpos_joints)
        self._jv = np.asarray(self.ids.qvel_joints)
        self._body = {self.ids.trunk_geom, self.ids.lidar_geom}
        self.command: JointCommand | None = None
        self.box = _HIDDEN_BOX
        self.dr: rnd.EpisodeDR | None = None
        self._nominal = rnd.nominal_rows(self.model)
        self._received: JointCommand | None = None  # the last command sent (for the delay)
        self._delay_rng = np.random.default_rng(0)
        self.set_box(box)

    def randomize(self, episode: rnd.EpisodeDR | None) -> None:
        """Use one episode's DR sample (None: the nominal robot) from the next reset on."""
        self.dr = episode
        if episode is None:
            rnd.restore(self.model, self._nominal)
        else:
            episode.write(self.model, self.ids, self._nominal)
            self._delay_rng = np.random.default_rng(episode.push_key)
        self.set_box(self.box)  # the box rows were part of the nominal ones

    # --- scene -----------------------------------------------------------------------------
    def set_box(self, box: BoxPose | None) -> None:
        """Resize and place the box geom (None: a tiny box far away). Updates ``geom_rbound``
        and ``geom_aabb``, which MuJoCo's broadphase reads, with the new size."""
        self.box = _HIDDEN_BOX if box is None else box
        g = self.ids.box_geom
        half = np.asarray(self.box.size, np.float64) / 2
        self.model.geom_size[g] = half
        self.model.geom_pos[g] = [self.box.center[0], self.box.center[1], half[2]]
        self.model.geom_quat[g] = quat_from_yaw(self.box.yaw)
        self.model.geom_rbound[g] = float(np.linalg.norm(half))
        self.model.geom_aabb[g] = np.concatenate([np.zeros(3), half])

    def reset(self, xy: tuple[float, float], yaw: float, z: float = 0.32,
              q: np.ndarray | None = None) -> None:
        """Trunk at (x, y, z) facing ``yaw``, joints at ``q`` (default q_nom), at rest."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:3] = [xy[0], xy[1], z]
        self.data.qpos[3:7] = quat_from_yaw(yaw)
        self.data.qpos[self._jq] = go2.Q_NOM if q is None else q
        if self.dr is not None:  # the sampled initial orientation, joints and velocities
            quat, joints, qvel = self.dr.initial_state(yaw)
            self.data.qpos[3:7] = quat
            self.data.qpos[self._jq] = joints if q is None else q
            self.data.qvel[:] = qvel
        self.command = self._received = None
        mujoco.mj_forward(self.model, self.data)

    # --- RobotInterface --------------------------------------------------------------------
    def read_state(self) -> RobotState:
        d = self.data
        quat = d.qpos[3:7].astype(np.float32)
        return RobotState(
            q=d.qpos[self._jq].astype(np.float32), qd=d.qvel[self._jv].astype(np.float32),
            gyro=d.qvel[3:6].astype(np.float32), quat=quat, gravity=projected_gravity(quat),
            time=float(d.time),
        )

    def send_command(self, cmd: JointCommand) -> None:
        """Hold ``cmd``; with DR, with the sample's delay probability the previous command
        is applied for one more control step instead (``randomization.delay_action``)."""
        prev, self._received = self._received, cmd
        delayed = (self.dr is not None and prev is not None
                   and self._delay_rng.random() < self.dr.delay_prob)
        self.command = prev if delayed else cmd

    def push(self, step: int, dt: float) -> None:
        """With DR: this control step's possible push of the trunk (``maybe_push``)."""
        if self.dr is not None:
            self.data.qvel[:3] = self.dr.maybe_push(step, self.data.qvel[:3], dt)

    def step_time(self, dt: float) -> None:
        """``dt / timestep`` physics steps; with a command, tau of eq. 1 at every one of them
        (zero torque before the first command)."""
        n = max(1, int(round(dt / self.model.opt.timestep)))
        for _ in range(n):
            if self.command is not None:
                self.data.ctrl[:] = pd_torque(
                    self.command, self.data.qpos[self._jq], self.data.qvel[self._jv],
                    self.torque_limits, None if self.dr is None else self.dr.pd,
                )
            else:
                self.data.ctrl[:] = 0.0
            mujoco.mj_step(self.model, self.data)

    # --- ground truth for the evaluation ---------------------------------------------------
    def base_pose(self) -> Pose:
        d = self.data
        return Pose(position=d.qpos[:3].astype(np.float32), quat=d.qpos[3:7].astype(np.float32),
                    time=float(d.time))

    def height_above_terrain(self) -> float:
        xy = self.data.qpos[None, :2].astype(np.float32)
        return float(self.data.qpos[2] - box_height_at(xy, self.box)[0])

    def height_above_footprint(self) -> float:
        """Trunk height above the lowest terrain under the trunk capsule (its centre and both
        ends): the fall rule of training (``EnvConfig.fall_reference = 'footprint'``)."""
        g = self.ids.trunk_geom
        r, half = self.model.geom_size[g, 0], self.model.geom_size[g, 1]
        axis = self.data.xmat[self.ids.base_body].reshape(3, 3)[:2, 0]  # body x in the xy plane
        c = self.data.qpos[:2]
        pts = np.stack([c, c + (half + r) * axis, c - (half + r) * axis]).astype(np.float32)
        return float(self.data.qpos[2] - box_height_at(pts, self.box).min())

    def body_contacts(self) -> tuple[bool, bool]:
        """(trunk/lidar touches the box, trunk/lidar touches the floor), penetrating contacts."""
        box_hit = floor_hit = False
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if c.dist >= 0.0:
                continue
            pair = {int(c.geom1), int(c.geom2)}
            if pair & self._body:
                box_hit |= self.ids.box_geom in pair
                floor_hit |= self.ids.floor_geom in pair
        return box_hit, floor_hit


class SimPoseSource:
    """The trunk pose of a :class:`MujocoRobot` (ground truth, as a perfect motion capture)."""

    def __init__(self, robot: MujocoRobot) -> None:
        self.robot = robot

    def read_pose(self) -> Pose:
        return self.robot.base_pose()
