"""Motion-capture faults for sim2sim (``parkour sim2sim --mocap-delay-ms --mocap-dropout
--mocap-jitter-mm --pivot-offset-mm``): a :class:`~parkour.deploy.interfaces.PoseSource` that
turns the simulator's ground-truth trunk pose into what a faulty motion capture would deliver,
read by the controller exactly where the robot's ``NatNetPoseSource`` is read.

At each read (one a control step), at simulator time t:

- delay d: the ground truth at t - d, interpolated between the two reads around it (linear in
  position, normalized linear in the quaternion); before t = d, the first pose;
- pivot offset o: the rigid body's pivot sits o away from the base origin, in a direction fixed
  in the body frame and drawn per episode (uniform on the sphere): p + R(q) o;
- jitter j: N(0, j^2) added to each position axis of each delivered frame;
- dropout p: with probability p (independently each control step) no new frame arrives; the last
  delivered one is held, with its frame id, as ``NatNetPoseSource`` holds it, and once it is
  older than ``max_age_s`` the read raises RuntimeError, as on the robot (``parkour deploy``
  builds its NatNetPoseSource with ``max_age_s`` = ``--frozen-ms``). sim2sim answers it with
  the robot's rules (``parkour.deploy.monitor``): the last target is held, and the robot is
  damped once no new frame came for ``lost_ms``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from parkour.deploy.geometry import quat_to_mat
from parkour.deploy.interfaces import Pose, PoseSource


@dataclass(frozen=True)
class MocapFaults:
    delay_s: float = 0.0
    dropout: float = 0.0
    jitter_m: float = 0.0
    pivot_offset_m: float = 0.0
    max_age_s: float = 0.1
    """Age beyond which a held pose is refused (``NatNetPoseSource``'s default)."""

    def __post_init__(self) -> None:
        finite = all(np.isfinite(v) for v in (self.delay_s, self.dropout, self.jitter_m,
                                               self.pivot_offset_m, self.max_age_s))
        if not finite or min(self.delay_s, self.jitter_m, self.pivot_offset_m) < 0:
            raise ValueError("mocap delay, jitter and pivot offset must be finite and >= 0")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"mocap dropout must lie in [0, 1), got {self.dropout}")
        if not self.max_age_s > 0:
            raise ValueError(f"mocap max age must be > 0, got {self.max_age_s}")

    @property
    def any(self) -> bool:
        return max(self.delay_s, self.dropout, self.jitter_m, self.pivot_offset_m) > 0


def _nlerp(a: np.ndarray, b: np.ndarray, w: float) -> np.ndarray:
    b = b if float(np.dot(a, b)) >= 0 else -b
    q = (1 - w) * a + w * b
    return q / np.linalg.norm(q)


class FaultyPoseSource:
    """``truth`` (the simulator's pose, its ``time`` the simulator clock) with ``faults``."""

    def __init__(self, truth: PoseSource, faults: MocapFaults, rng: np.random.Generator):
        self.truth, self.faults, self.rng = truth, faults, rng
        d = rng.normal(size=3)
        self.offset_body = faults.pivot_offset_m * d / np.linalg.norm(d)
        self._history: list[Pose] = []
        self._held: Pose | None = None
        self._frame = 0
        self.dropped = 0

    def _delayed(self, now: Pose) -> Pose:
        self._history.append(now)
        t = now.time - self.faults.delay_s
        h = self._history
        while len(h) > 2 and h[1].time <= t:
            h.pop(0)
        if t <= h[0].time or len(h) == 1:
            return h[0]
        a, b = h[0], h[1]
        w = (t - a.time) / (b.time - a.time)
        pos = (1 - w) * np.asarray(a.position, np.float64) + w * np.asarray(b.position, np.float64)
        quat = _nlerp(np.asarray(a.quat, np.float64), np.asarray(b.quat, np.float64), w)
        return Pose(pos, quat, time=t)

    def _measured(self, p: Pose) -> Pose:
        pos = np.asarray(p.position, np.float64) + quat_to_mat(p.quat) @ self.offset_body
        if self.faults.jitter_m > 0:
            pos = pos + self.rng.normal(0.0, self.faults.jitter_m, 3)
        self._frame += 1
        return Pose(pos.astype(np.float32), np.asarray(p.quat, np.float32), time=p.time,
                    frame_id=self._frame)

    def read_pose(self) -> Pose:
        now = self.truth.read_pose()
        sample = self._delayed(now)
        if self._held is None or self.rng.random() >= self.faults.dropout:
            self._held = self._measured(sample)
        else:
            self.dropped += 1
        age = now.time - self.faults.delay_s - self._held.time
        if age > self.faults.max_age_s + 1e-9:
            raise RuntimeError(f"mocap dropout: the latest pose (frame {self._held.frame_id}) "
                               f"is {age:.3f} s old (> {self.faults.max_age_s} s)")
        return self._held
