"""Safety functions of the deployment loop (pure, numpy)."""

from __future__ import annotations

import numpy as np

from parkour.deploy.interfaces import JointCommand


def clamp_targets(target: np.ndarray, joint_range: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Clip joint targets [12] into [lo + margin, hi - margin] of ``joint_range`` [12, 2]."""
    jr = np.asarray(joint_range, np.float32)
    return np.clip(target, jr[:, 0] + margin, jr[:, 1] - margin).astype(np.float32)


def pd_torque(cmd: JointCommand, q: np.ndarray, qd: np.ndarray, limit: np.ndarray,
              hooks: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """tau = clip(kp (q* - q) + kd (qd* - qd) + tau_ff, -limit, limit)  (paper eq. 1).

    With the Table V control ``hooks`` (a DR sample, as ``parkour.physics.mjx.pd_torque``):
    tau_pd = kp kp_f ((q* + offset) - q) + kd kd_f (qd* - qd) + tau_ff
    tau    = clip(strength * where(tau_pd > 0, asym, 2 - asym) * tau_pd, -limit, limit)
    """
    if hooks is None:
        tau = cmd.kp * (cmd.q_target - q) + cmd.kd * (cmd.qd_target - qd) + cmd.tau_ff
        return np.clip(tau, -limit, limit)
    h = hooks
    tau = (cmd.kp * h["kp_factor"] * ((cmd.q_target + h["joint_offset"]) - q)
           + cmd.kd * h["kd_factor"] * (cmd.qd_target - qd) + cmd.tau_ff)
    tau = tau * np.where(tau > 0, h["asymmetry"], 2.0 - h["asymmetry"]) * h["motor_strength"]
    return np.clip(tau, -limit, limit)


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
