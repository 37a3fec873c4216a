"""The safety rules of ``parkour deploy``: every check of one control tick and the response it
asks for. Two responses, not one latch for everything:

- **hold** (transient): a short motion-capture loss (no new frame for more than
  ``frozen_ms``, or a pose source that raises) while the joint and IMU readings are still
  valid. The robot keeps the last safe joint target at the policy's PD gains; the policy
  resumes at the next fresh frame.
- **damp** (latched until the process ends): everything else. kp 0, kd ``DAMPING_KD`` (8,
  unitree_rl_gym's damping mode).

Rules (each has a test in tests/deploy/test_monitor.py that fails without it):

=================  ==========================================================  ========
rule               trigger                                                     response
=================  ==========================================================  ========
``mocap_frozen``   no new frame (``Pose.frame_id``; its ``time`` when the id   hold
                   is None) for more than ``frozen_ms``, or the source raises
``mocap_lost``     the same for more than ``lost_ms``                          damp
``pose_nonfinite`` NaN / inf in the pose's position or quaternion              damp
``pose_jump``      a new frame more than ``jump_m`` + ``max_speed_mps`` x the  damp
                   time since the previous fresh one from that frame
``state_nonfinite`` NaN / inf in q, qd, the gyro or the IMU orientation        damp
``tilt``           arccos(-g_z) above ``tilt_limit``                           damp
``obs_nonfinite``  NaN / inf in the observation                                damp
``action_nonfinite`` NaN / inf in the policy's action                          damp
``overruns``       ``max_overruns`` loop overruns in a row (each counted and   damp
                   reported)
=================  ==========================================================  ========

The operator's e-stop, Ctrl-C / SIGTERM, an exception and an unreadable robot state damp
too; :mod:`parkour.deploy.session` handles those (they are not data checks).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from parkour.common import checks
from parkour.deploy.geometry import tilt_angle
from parkour.deploy.interfaces import Pose, PoseSource, RobotState


class Response(enum.Enum):
    HOLD = "hold"
    DAMP = "damp"


@dataclass(frozen=True)
class Fault:
    """One broken rule: its name, the response and one line for the operator."""

    rule: str
    response: Response
    message: str

    def line(self) -> str:
        return f"FAULT {self.rule} ({self.response.value}): {self.message}"


@dataclass(frozen=True)
class SafetyConfig:
    """The thresholds of the rules (see the module docstring)."""

    frozen_ms: float = 50.0
    """No new mocap frame for longer than this: hold (2.5 control ticks; Motive streams at
    120-360 Hz, a new frame every 3-8 ms)."""
    lost_ms: float = 300.0
    """No new mocap frame for longer than this: damp."""
    jump_m: float = 0.15
    """A new frame farther than this from the previous one (m), plus ``max_speed_mps`` times
    the time between the two, is a fault (a swapped or mislabelled rigid body)."""
    max_speed_mps: float = 2.0
    """The trunk speed the jump rule allows after a gap: a 1 m/s trunk (training's fastest
    target) moves 0.3 m during a 300 ms mocap loss, and the first frame after it is no jump
    (without this term sim2sim's dropout damped healthy runs, docs/deployment.md)."""
    tilt_limit: float = 1.0
    """rad; training ends an episode at the same tilt."""
    max_overruns: int = 5
    """This many loop overruns in a row damp (0.1 s without a fresh command at 50 Hz)."""

    def __post_init__(self) -> None:
        checks.require_finite(self)
        checks.positive(self, "frozen_ms", "lost_ms", "jump_m", "tilt_limit")
        checks.non_negative(self, "max_speed_mps")
        checks.require(self, "lost_ms", self.lost_ms > self.frozen_ms,
                       f"exceed frozen_ms ({self.frozen_ms:g})")
        checks.int_between(self, "max_overruns", 1)


def _finite(*arrays: np.ndarray | None) -> bool:
    return all(a is None or bool(np.isfinite(np.asarray(a, np.float64)).all()) for a in arrays)


class SafetyMonitor:
    """The data checks of one tick; it keeps what they need across ticks (the last fresh
    frame, the overrun count). Every check returns a :class:`Fault` or None."""

    def __init__(self, cfg: SafetyConfig | None = None):
        self.cfg = cfg or SafetyConfig()
        self._frame: int | float | None = None  # key of the last fresh frame
        self._fresh_at = -math.inf  # clock time it arrived
        self._position: np.ndarray | None = None
        self.overruns = 0  # counted over the whole run
        self.overruns_in_a_row = 0

    # --- motion capture --------------------------------------------------------------------
    def pose_age_s(self, now: float) -> float:
        """Seconds since the last fresh frame (inf before the first)."""
        return now - self._fresh_at

    def read_pose(self, source: PoseSource, now: float) -> tuple[Pose | None, Fault | None]:
        """Read ``source`` at clock time ``now`` and check what it gave: (pose, fault); a
        source that raises RuntimeError gives no pose and its message goes into the fault.
        ``parkour deploy`` (:mod:`parkour.deploy.session`) and sim2sim's mocap faults
        (:class:`parkour.deploy.controller.Controller` with a monitor) both read it here."""
        pose: Pose | None = None
        error = ""
        try:
            pose = source.read_pose()
        except RuntimeError as err:
            error = " ".join(str(err).split())
        return pose, self.check_pose(pose, now, error)

    def check_pose(self, pose: Pose | None, now: float, error: str = "") -> Fault | None:
        """``pose``: what the source gave at clock time ``now`` (None: it raised ``error``)."""
        if pose is not None:
            fault = self._new_frame(pose, now)
            if fault is not None:
                return fault
        age_ms = 1e3 * self.pose_age_s(now)
        why = f" ({error})" if error else ""
        if age_ms > self.cfg.lost_ms:
            return Fault("mocap_lost", Response.DAMP,
                         f"no new mocap frame for {_ms(age_ms)} (> {self.cfg.lost_ms:g} ms)"
                         f"{why}")
        if age_ms > self.cfg.frozen_ms:
            return Fault("mocap_frozen", Response.HOLD,
                         f"no new mocap frame for {_ms(age_ms)} (> {self.cfg.frozen_ms:g} ms)"
                         f"{why}; holding the last target")
        if pose is None:  # the source failed on a fresh stream: no pose to act on this tick
            return Fault("mocap_frozen", Response.HOLD,
                         f"no mocap pose{why}; holding the last target")
        return None

    def _new_frame(self, pose: Pose, now: float) -> Fault | None:
        if not _finite(pose.position, pose.quat):
            return Fault("pose_nonfinite", Response.DAMP,
                         f"the mocap pose is not finite (position {np.asarray(pose.position)}, "
                         f"quat {np.asarray(pose.quat)})")
        key = pose.time if pose.frame_id is None else pose.frame_id
        if key == self._frame:
            return None
        p = np.asarray(pose.position, np.float64)
        if self._position is not None:
            step = float(np.linalg.norm(p - self._position))
            gap = max(0.0, now - self._fresh_at)
            limit = self.cfg.jump_m + self.cfg.max_speed_mps * gap
            if step > limit:
                return Fault("pose_jump", Response.DAMP,
                             f"the mocap pose moved {step:.3f} m in one frame, "
                             f"{1e3 * gap:.0f} ms after the last (> {limit:.3f} m: "
                             f"{self.cfg.jump_m:g} m + {self.cfg.max_speed_mps:g} m/s)")
        self._frame, self._fresh_at, self._position = key, now, p
        return None

    # --- robot, observation, action --------------------------------------------------------
    def check_state(self, state: RobotState) -> Fault | None:
        if not _finite(state.q, state.qd, state.gyro, state.quat, state.gravity):
            return Fault("state_nonfinite", Response.DAMP,
                         "the robot state (q, qd, gyro or IMU) is not finite")
        if state.gravity is None:
            return None
        tilt = tilt_angle(state.gravity)
        if tilt > self.cfg.tilt_limit:
            return Fault("tilt", Response.DAMP,
                         f"trunk tilt {tilt:.2f} rad > {self.cfg.tilt_limit:g} rad")
        return None

    def check_observation(self, obs: np.ndarray) -> Fault | None:
        if _finite(obs):
            return None
        bad = np.flatnonzero(~np.isfinite(np.asarray(obs, np.float64)))
        return Fault("obs_nonfinite", Response.DAMP,
                     f"the observation is not finite at {len(bad)} entries (first {bad[0]})")

    def check_action(self, action: np.ndarray) -> Fault | None:
        if _finite(action):
            return None
        return Fault("action_nonfinite", Response.DAMP, "the policy's action is not finite")

    # --- loop timing -----------------------------------------------------------------------
    def check_timing(self, overrun: bool) -> Fault | None:
        """Count one tick (``overrun``: it missed its deadline)."""
        if not overrun:
            self.overruns_in_a_row = 0
            return None
        self.overruns += 1
        self.overruns_in_a_row += 1
        if self.overruns_in_a_row >= self.cfg.max_overruns:
            return Fault("overruns", Response.DAMP,
                         f"{self.overruns_in_a_row} loop overruns in a row "
                         f"({self.overruns} in all)")
        return None


def _ms(x: float) -> str:
    return "ever (none received)" if math.isinf(x) else f"{x:.0f} ms"
