"""Safety functions of the deployment loop (pure, numpy)."""

from __future__ import annotations

import numpy as np

from parkour.deploy.interfaces import JointCommand
from parkour.robot import pd as eq1

DAMPING_KD = 8.0
"""Joint damping (N m s / rad) of the stop command: unitree_rl_gym's damping mode (kp 0, kd 8),
what its deploy_real sends on the remote's select button."""


def clamp_targets(target: np.ndarray, joint_range: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Clip joint targets [12] into [lo + margin, hi - margin] of ``joint_range`` [12, 2]."""
    jr = np.asarray(joint_range, np.float32)
    return np.clip(target, jr[:, 0] + margin, jr[:, 1] - margin).astype(np.float32)


def pd_torque(cmd: JointCommand, q: np.ndarray, qd: np.ndarray, limit: np.ndarray,
              hooks: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """tau = clip(kp (q* - q) + kd (qd* - qd) + tau_ff, -limit, limit)  (paper eq. 1, the
    law of :func:`parkour.robot.pd.pd_torque`, which the simulator runs too).

    With the Table V control ``hooks`` (a DR sample, as ``parkour.physics.pd.pd_torque``):
    tau_pd = kp kp_f ((q* + offset) - q) + kd kd_f (qd* - qd) + tau_ff
    tau    = clip(strength * where(tau_pd > 0, asym, 2 - asym) * tau_pd, -limit, limit)
    """
    if hooks is None:
        return eq1.pd_torque(np, q, qd, cmd.q_target, cmd.kp, cmd.kd, limit,
                             qd_target=cmd.qd_target, tau_ff=cmd.tau_ff)
    h = hooks
    return eq1.pd_torque(np, q, qd, cmd.q_target + h["joint_offset"], cmd.kp * h["kp_factor"],
                         cmd.kd * h["kd_factor"], limit, qd_target=cmd.qd_target,
                         tau_ff=cmd.tau_ff, strength=h["motor_strength"],
                         asymmetry=h["asymmetry"])


def torque_limited_target(
    cmd: JointCommand, q: np.ndarray, qd: np.ndarray, limit: np.ndarray
) -> JointCommand:
    """For a robot that runs the PD loop itself (the Go2 motor drivers): move the position
    target so that the PD torque at the current (q, qd) equals the clipped torque of eq. 1.
    Joints with kp = 0 keep their target."""
    tau = pd_torque(cmd, q, qd, limit)
    kp = np.asarray(cmd.kp, np.float64)
    safe = np.where(kp > 0, kp, 1.0)
    rest = cmd.kd * (cmd.qd_target - qd) + cmd.tau_ff
    target = np.where(kp > 0, q + (tau - rest) / safe, cmd.q_target)
    return JointCommand(
        q_target=target.astype(np.float32), kp=cmd.kp, kd=cmd.kd, qd_target=cmd.qd_target,
        tau_ff=cmd.tau_ff, damping=cmd.damping,
    )


def damping_command(q: np.ndarray, kd: float) -> JointCommand:
    """The stop command: no position gain, joint damping ``kd``, zero feed-forward."""
    n = len(q)
    return JointCommand(
        q_target=np.asarray(q, np.float32).copy(), kp=np.zeros(n, np.float32),
        kd=np.full(n, kd, np.float32), damping=True,
    )
