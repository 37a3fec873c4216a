"""The joint PD law of paper eq. 1, written once for both sides: jax.numpy in the simulator
(:mod:`parkour.physics.pd`) and numpy on the robot (:mod:`parkour.deploy.safety`). The array
module is the first argument, so this module imports neither."""

from __future__ import annotations

from typing import Any

Array = Any  # a numpy or a JAX array


def pd_torque(xp: Any, q: Array, qd: Array, q_target: Array, kp: Array, kd: Array,
              limit: Array, *, qd_target: Array | None = None, tau_ff: Array | None = None,
              strength: Array | None = None, asymmetry: Array | None = None) -> Array:
    """Joint torques [12] of eq. 1 with the Table V control hooks:

    tau_pd = kp (q* - q) + kd (qd* - qd) + tau_ff      (qd* = 0 and tau_ff = 0 when not given)
    tau    = clip(strength * where(tau_pd > 0, asym, 2 - asym) * tau_pd, -limit, limit)

    ``kp`` / ``kd`` are the gains the joint sees (already times a randomized gain factor);
    ``strength`` / ``asymmetry`` (Table V's motor strength and torque asymmetry) are left out
    of the expression, not multiplied by one, when not given; the products are taken in the
    order written ((tau_pd x asym) x strength), so both sides round alike."""
    tau = kp * (q_target - q)
    tau = tau - kd * qd if qd_target is None else tau + kd * (qd_target - qd)
    if tau_ff is not None:
        tau = tau + tau_ff
    if asymmetry is not None:
        tau = tau * xp.where(tau > 0, asymmetry, 2.0 - asymmetry)
    if strength is not None:
        tau = tau * strength
    return xp.clip(tau, -limit, limit)
