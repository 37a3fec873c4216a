"""The 50 Hz deployment loop: observation -> ONNX policy -> joint targets (paper eq. 1).

One :meth:`Controller.step`:

    1. read proprioception (robot) and the trunk pose (pose source);
    2. advance the waypoint command; h_t in the yaw frame;
    3. safety: tilt = arccos(-g_z) beyond ``tilt_limit``, a robot whose state cannot be read
       (RuntimeError: no / stale ``rt/lowstate``; the damping command then holds the last known
       q) or a pose source that raises RuntimeError (lost / stale tracking) latches the damping
       stop;
    4. build the raw actor observation (``actor_observation``) and run the policy;
    5. q* = q_nom + action_scale * clip(a, -c, c), clamped into the joint ranges (c: the
       policy's action bound, ``robot.action_bound`` of the sidecar);
    6. send (kp, kd, q*) unless ``dry_run`` (the command is still computed and returned).

With a ``monitor`` (:class:`~parkour.deploy.monitor.SafetyMonitor`) step 3's pose rule is
``parkour deploy``'s instead of the latch: the pose goes through
:meth:`SafetyMonitor.read_pose` on ``clock``; a hold fault (a short mocap loss) sends the last
policy target at the policy's gains (PD at q_nom before the first), a damp fault latches the
stop, and a non-finite observation or action latches it too (:meth:`policy_command`, the code
the deploy session runs in RUN). sim2sim's mocap faults run this path.

The robot evaluates tau = clip(kp (q* - q) - kd qd, +-limit): the simulator at every physics
substep (as in training), the Go2 motor drivers on board (see ``Go2DdsRobot``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from parkour.deploy.geometry import projected_gravity, tilt_angle
from parkour.deploy.interfaces import (
    HeightMapSource,
    JointCommand,
    Pose,
    PoseSource,
    RobotInterface,
    RobotState,
)
from parkour.deploy.monitor import Fault, Response, SafetyMonitor
from parkour.deploy.observation import WaypointCommander, actor_observation
from parkour.deploy.safety import DAMPING_KD, clamp_targets, damping_command

Policy = Callable[[np.ndarray], np.ndarray]


def state_gravity(state: RobotState) -> np.ndarray:
    """The projected gravity of a state: given, or from its quaternion."""
    if state.gravity is not None:
        return np.asarray(state.gravity, np.float32)
    if state.quat is None:
        raise ValueError("the robot state needs a quaternion or a projected gravity "
                         "(RobotState.quat and RobotState.gravity are both None)")
    return projected_gravity(state.quat)


@dataclass(frozen=True)
class ControlParams:
    """Low-level constants; :meth:`from_sidecar` reads them from an exported policy."""

    q_nom: np.ndarray
    action_scale: float
    kp: float
    kd: float
    torque_limits: np.ndarray
    qd_max: np.ndarray
    joint_range: np.ndarray  # [12, 2]
    control_dt: float = 0.02
    physics_dt: float = 0.005
    map_size: int = 28
    map_spacing: float = 0.06
    map_relative_to_trunk: bool = True
    lidar_offset: tuple[float, float, float] | None = None
    action_bound: float = 1.0  # |a| <= c (NetworkConfig.action_bound of the policy)

    @staticmethod
    def from_sidecar(meta: Mapping[str, Any]) -> ControlParams:
        r = meta.get("robot")
        if not r:
            raise ValueError("this policy was not exported for the Go2 (its sidecar has no robot)")
        hm = meta.get("height_map") or {}
        f = lambda k: np.asarray(r[k], np.float32)
        return ControlParams(
            q_nom=f("q_nom"), action_scale=float(r["action_scale"]), kp=float(r["kp"]),
            kd=float(r["kd"]), torque_limits=f("torque_limits"),
            qd_max=np.asarray(meta["observation"]["qd_max"], np.float32),
            joint_range=f("joint_range"), control_dt=float(r["control_dt"]),
            physics_dt=float(r["physics_dt"]), map_size=int(hm.get("size", 28)),
            map_spacing=float(hm.get("spacing", 0.06)),
            map_relative_to_trunk=bool(hm.get("relative_to_trunk", True)),
            lidar_offset=tuple(hm["lidar_offset"]) if "lidar_offset" in hm else None,
            action_bound=float(r.get("action_bound", 1.0)),
        )

    @staticmethod
    def default() -> ControlParams:
        """The training defaults (``SimConfig()``, ``go2`` constants; no MuJoCo needed)."""
        from parkour.physics.config import SimConfig
        from parkour.robot import go2

        s = SimConfig()
        return ControlParams(
            q_nom=go2.Q_NOM.copy(), action_scale=s.action_scale, kp=s.kp, kd=s.kd,
            torque_limits=go2.TORQUE_LIMITS.copy(), qd_max=go2.VELOCITY_LIMITS.copy(),
            joint_range=go2.JOINT_RANGE.copy(), control_dt=s.ctrl_dt, physics_dt=s.sim_dt,
        )


@dataclass(frozen=True)
class ControllerConfig:
    dry_run: bool = False
    """Compute observations, actions and commands but never send them."""
    tilt_limit: float = 1.0
    """Stop (damping mode) when the trunk tilt exceeds this angle (rad); training ends an
    episode at the same angle."""
    damping_kd: float = DAMPING_KD
    """Joint damping (N m s / rad) of the stop command (unitree_rl_gym's damping mode)."""
    joint_margin: float = 0.0
    """Keep targets this far (rad) inside the joint ranges."""


@dataclass
class StepRecord:
    obs: np.ndarray
    action: np.ndarray
    command: JointCommand
    stopped: bool
    sent: bool
    tilt: float
    waypoint: int
    latency_s: float  # observation + policy + command
    fault: Fault | None = None  # the monitor's fault of this tick (with a monitor)
    held: bool = False  # the last policy target held (a hold fault)


@dataclass(frozen=True)
class PolicyOutput:
    obs: np.ndarray
    action: np.ndarray  # clipped to the action bound
    command: JointCommand


@dataclass
class Controller:
    """See the module docstring."""

    policy: Policy
    robot: RobotInterface
    pose_source: PoseSource
    height_map: HeightMapSource
    commander: WaypointCommander
    params: ControlParams
    cfg: ControllerConfig = field(default_factory=ControllerConfig)
    last_action: np.ndarray = field(default_factory=lambda: np.zeros(12, np.float32))
    stopped: bool = False
    stop_reason: str = ""
    sent_commands: int = 0
    last_state: RobotState | None = None
    monitor: SafetyMonitor | None = None
    """``parkour deploy``'s pose rules and responses (see the module docstring)."""
    clock: Callable[[], float] = time.monotonic
    """The monitor's clock (a simulator: its time)."""
    hold_command: JointCommand | None = None
    """The last policy command: what a hold fault sends."""

    def reset(self, commander: WaypointCommander | None = None) -> None:
        self.last_action = np.zeros(12, np.float32)
        self.stopped, self.stop_reason, self.sent_commands = False, "", 0
        self.hold_command = None
        if commander is not None:
            self.commander = commander

    def stop(self, reason: str) -> None:
        """Latch the damping stop (only :meth:`reset` clears it)."""
        if not self.stopped:
            self.stopped, self.stop_reason = True, reason

    def target_command(self, action: np.ndarray) -> JointCommand:
        p = self.params
        c = p.action_bound
        target = p.q_nom + p.action_scale * np.clip(action, -c, c)
        target = clamp_targets(target, p.joint_range, self.cfg.joint_margin)
        n = len(target)
        return JointCommand(q_target=target, kp=np.full(n, p.kp, np.float32),
                            kd=np.full(n, p.kd, np.float32))

    def observe(self, state: RobotState, pose: Pose | None = None) -> np.ndarray:
        """The actor observation at ``state`` and ``pose`` (None: read the pose source)."""
        pose = self.pose_source.read_pose() if pose is None else pose
        self.commander.advance(pose.position[:2])
        return actor_observation(
            state, self.last_action, self.commander.heading_yaw(pose), self.commander.v_target,
            self.height_map(pose), self.params.q_nom, self.params.qd_max,
        )

    def read_state(self) -> RobotState | None:
        """The robot state, or None after latching the stop when it cannot be read (RuntimeError:
        no / stale ``rt/lowstate``)."""
        try:
            state = self.robot.read_state()
        except RuntimeError as err:
            self.stop(f"no robot state: {err}")
            return None
        self.last_state = state
        return state

    def policy_command(self, state: RobotState, pose: Pose, monitor: SafetyMonitor
                       ) -> PolicyOutput | Fault:
        """Observe at ``state`` / ``pose``, run the policy, check both (a non-finite
        observation or action is the monitor's damp fault) and make the target command."""
        obs = self.observe(state, pose)
        bad = monitor.check_observation(obs)
        if bad is not None:
            return bad
        raw = np.asarray(self.policy(obs), np.float32).reshape(-1)
        bad = monitor.check_action(raw)
        if bad is not None:
            return bad
        c = self.params.action_bound
        action = np.clip(raw, -c, c)
        self.last_action = action
        return PolicyOutput(obs, action, self.target_command(action))

    def step(self) -> StepRecord:
        t0 = time.perf_counter()
        state = self.read_state()
        if state is None:
            return self._send_stop(t0)
        tilt = tilt_angle(state_gravity(state))
        if tilt > self.cfg.tilt_limit:
            self.stop(f"tilt {tilt:.2f} rad > {self.cfg.tilt_limit:.2f} rad")
        if self.monitor is not None:
            return self._monitored_step(state, self.monitor, tilt, t0)
        try:
            obs = self.observe(state)
        except RuntimeError as err:  # e.g. the pose stream dropped
            self.stop(f"no observation: {err}")
            obs = np.zeros(0, np.float32)
        if self.stopped:
            action = np.zeros(12, np.float32)
            cmd = damping_command(state.q, self.cfg.damping_kd)
        else:
            c = self.params.action_bound
            action = np.clip(np.asarray(self.policy(obs), np.float32).reshape(-1), -c, c)
            cmd = self.target_command(action)
            self.last_action = action
        return self._send(cmd, obs, action, tilt, t0)

    def _monitored_step(self, state: RobotState, monitor: SafetyMonitor, tilt: float,
                        t0: float) -> StepRecord:
        obs, action = np.zeros(0, np.float32), np.zeros(12, np.float32)
        fault: Fault | None = None
        if not self.stopped:
            pose, fault = monitor.read_pose(self.pose_source, self.clock())
            if fault is None and pose is not None:
                out = self.policy_command(state, pose, monitor)
                if isinstance(out, Fault):
                    fault = out
                else:
                    obs, action, self.hold_command = out.obs, out.action, out.command
            if fault is not None and fault.response is Response.DAMP:
                self.stop(fault.line())
        if self.stopped:
            return self._send(damping_command(state.q, self.cfg.damping_kd), obs, action, tilt,
                              t0, fault)
        if fault is not None:  # hold: the last policy target at the policy's gains
            p = self.params
            held = self.hold_command or JointCommand(
                q_target=clamp_targets(p.q_nom, p.joint_range, self.cfg.joint_margin),
                kp=np.full(12, p.kp, np.float32), kd=np.full(12, p.kd, np.float32))
            return self._send(held, obs, action, tilt, t0, fault, held=True)
        assert self.hold_command is not None  # a tick without a fault ran the policy
        return self._send(self.hold_command, obs, action, tilt, t0)

    def _send_stop(self, t0: float) -> StepRecord:
        """The damping command at the last known q (q_nom before any state: kp = 0, so the
        target only matters for logging)."""
        q = self.last_state.q if self.last_state is not None else self.params.q_nom
        cmd = damping_command(q, self.cfg.damping_kd)
        return self._send(cmd, np.zeros(0, np.float32), np.zeros(12, np.float32), float("nan"),
                          t0)

    def _send(self, cmd: JointCommand, obs: np.ndarray, action: np.ndarray, tilt: float,
              t0: float, fault: Fault | None = None, held: bool = False) -> StepRecord:
        sent = not self.cfg.dry_run
        if sent:
            self.robot.send_command(cmd)
            self.sent_commands += 1
        return StepRecord(obs=obs, action=action, command=cmd, stopped=self.stopped, sent=sent,
                          tilt=tilt, waypoint=self.commander.index,
                          latency_s=time.perf_counter() - t0, fault=fault, held=held)

    def run(self, duration_s: float, on_step: Callable[[StepRecord], bool] | None = None) -> int:
        """Step for ``duration_s`` of robot time (``robot.step_time`` paces it); ``on_step``
        returning True ends early. Returns the number of steps. Any exception (Ctrl-C
        included) latches the stop and sends one damping command before it propagates, so the
        last command the robot holds is never a policy target (``parkour deploy``,
        :mod:`parkour.deploy.session`, keeps sending damping until the process ends)."""
        n = int(round(duration_s / self.params.control_dt))
        try:
            for i in range(n):
                rec = self.step()
                self.robot.step_time(self.params.control_dt)
                if on_step is not None and on_step(rec):
                    return i + 1
        except BaseException as err:
            self.stop(f"interrupted: {type(err).__name__}")
            self._send_stop(time.perf_counter())
            raise
        return n
