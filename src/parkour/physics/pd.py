"""The PD law of paper eq. 1 on the simulator's side: the position target of an action, and
the torque (MJX runs it at every substep; the MuJoCo C backend runs the same law as
actuators). The law itself is :func:`parkour.robot.pd.pd_torque`, shared with the robot."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from parkour.physics.config import SimConfig
from parkour.physics.interface import PDParams
from parkour.robot import pd as eq1


def joint_target(
    action: jax.Array, pd: PDParams, cfg: SimConfig, q_nom: jax.Array, joint_range: jax.Array
) -> jax.Array:
    """The position target [12] of eq. 1 for an action [12]:

    target = clip(q_nom + s * a, lo, hi) + offset

    The joint ranges ``joint_range`` [12, 2] are the outer bound of the target (as the deploy
    controller clamps it); the policy's own bound (``NetworkConfig.action_bound``) lies inside
    them or not. ``offset`` is Table V's encoder bias, which the robot does not know of."""
    return jnp.clip(q_nom + cfg.action_scale * action, joint_range[:, 0],
                    joint_range[:, 1]) + pd.joint_offset


def pd_torque(
    q: jax.Array,
    qd: jax.Array,
    action: jax.Array,
    pd: PDParams,
    cfg: SimConfig,
    q_nom: jax.Array,
    torque_limit: jax.Array,
    joint_range: jax.Array,
) -> jax.Array:
    """Joint torques [12], paper eq. 1 with the Table V control hooks
    (:func:`parkour.robot.pd.pd_torque`):

    tau_pd = p * kp_f * (target - q) - d * kd_f * qd        (eq. 1, target: joint_target)
    tau    = clip(strength * where(tau_pd > 0, asym, 2 - asym) * tau_pd, -limit, limit)
    """
    target = joint_target(action, pd, cfg, q_nom, joint_range)
    return eq1.pd_torque(jnp, q, qd, target, cfg.kp * pd.kp_factor, cfg.kd * pd.kd_factor,
                         torque_limit, strength=pd.motor_strength, asymmetry=pd.asymmetry)
