"""Reward: the eq. 3 tracking term plus every Table III term, as small named functions.

r_raw = dt_track * c_track * r_tracking
        + dt * ( c_goal * 1[goal reached] - penalty_scale * sum_k c_k * penalty_k )
r     = max(r_raw, 0)   if RewardConfig.clip_negative (the lineages' convention), else r_raw

dt_track = 1 by default (only the Table III rows x dt, as the paper's Table III caption says),
dt with RewardConfig.tracking_times_dt (every term x dt, as legged_gym / Playground).

Every ``penalty_k`` below is a non-negative raw value; its Table III coefficient c_k lives in
:class:`RewardConfig`. ``penalty_scale`` is the curriculum's RP scale (beta for the rp / dr_rp
variants, 1 otherwise); it never touches the tracking term or the reached-goal reward.

The terms are declared once, in :data:`parkour.task.config.REWARD_TERMS` (name, coefficient
field, kind: tracking / penalty / goal). Here each name gets its raw function, marked
``@reward_term``; :data:`FUNCTIONS` pairs them at import and refuses a term without a function
or a function without a term.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
from flax import struct

from parkour.task.config import REWARD_TERMS, RewardConfig, RewardTerm


class RewardInputs(struct.PyTreeNode):
    """Everything the terms read, for one env at one control step."""

    lin_vel_world: jax.Array  # [3] trunk linear velocity (m/s)
    ang_vel_body: jax.Array  # [3] trunk angular velocity, body frame (rad/s)
    gravity_body: jax.Array  # [3] projected gravity (unit)
    forward_xy: jax.Array  # [2] unit heading of the body x axis in the world xy plane
    heading_target: jax.Array  # [2] h_t, world frame
    v_target: jax.Array  # []
    q: jax.Array  # [12]
    qd: jax.Array  # [12]
    qd_prev: jax.Array  # [12]
    joint_range: jax.Array  # [12, 2]
    vel_limit: jax.Array  # [12]
    torque: jax.Array  # [12]
    action: jax.Array  # [12]
    last_action: jax.Array  # [12]
    air_time: jax.Array  # [4] seconds since each foot left the ground
    contacts: jax.Array  # [4] foot contact flags (float)
    foot_clearance: jax.Array  # [4] foot sphere bottom above the terrain under it (m)
    foot_speed_xy: jax.Array  # [4] horizontal foot speed (m/s)
    base_height: jax.Array  # [] trunk height above the terrain under it (m)
    penetration: jax.Array  # [G] depth of each collision geom below the terrain (m, >= 0)
    body_box_contact: jax.Array  # [] 1 if the trunk or the lidar touches the box
    goal_reached: jax.Array  # [] 1 on the step a waypoint is reached
    dt: float = struct.field(pytree_node=False, default=0.02)


TermFn = Callable[[RewardInputs, RewardConfig], jax.Array]
"""raw_k = f_k(inputs, config): a term's raw value [] (the penalties' >= 0)."""

_DEFINED: dict[str, TermFn] = {}


def reward_term(fn: TermFn) -> TermFn:
    """Declare ``fn`` the raw function of the :data:`REWARD_TERMS` row named ``fn.__name__``."""
    if fn.__name__ in _DEFINED:
        raise ValueError(f"reward term {fn.__name__!r} has two functions")
    _DEFINED[fn.__name__] = fn
    return fn


# --- the eq. 3 tracking term ---------------------------------------------------------------


@reward_term
def tracking(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """r_tracking = min(<v, h_t>, v_t)  (eq. 3; v is the horizontal trunk velocity)."""
    return jnp.minimum(jnp.dot(x.lin_vel_world[:2], x.heading_target), x.v_target)


# --- Table III penalties (raw, >= 0) -------------------------------------------------------


@reward_term
def vertical_velocity(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """v_z^2."""
    return x.lin_vel_world[2] ** 2


@reward_term
def ang_vel_xy(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """Pitch/roll rate: w_x^2 + w_y^2 (body frame)."""
    return jnp.sum(x.ang_vel_body[:2] ** 2)


@reward_term
def orientation(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """Pitch/roll angle: g_x^2 + g_y^2 of the projected gravity (= sin^2 of the tilt)."""
    return jnp.sum(x.gravity_body[:2] ** 2)


@reward_term
def joint_limits(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """sum_j max(q_j - hi'_j, 0) + max(lo'_j - q_j, 0), with the range shrunk to the soft limit."""
    lo, hi = x.joint_range[:, 0], x.joint_range[:, 1]
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * c.soft_joint_limit
    return jnp.sum(jnp.maximum(x.q - (mid + half), 0.0) + jnp.maximum((mid - half) - x.q, 0.0))


@reward_term
def joint_velocity(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """sum_j (qd_j / qd_max_j)^2 (normalized like the observation, Table IV note 1)."""
    return jnp.sum((x.qd / x.vel_limit) ** 2)


@reward_term
def joint_acceleration(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """sum_j ((qd_j - qd_prev_j) / dt)^2."""
    return jnp.sum(((x.qd - x.qd_prev) / x.dt) ** 2)


@reward_term
def torque(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """sum_j tau_j^2."""
    return jnp.sum(x.torque**2)


@reward_term
def action_rate(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """sum_j (a_j - a_prev_j)^2."""
    return jnp.sum((x.action - x.last_action) ** 2)


@reward_term
def air_time(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """sum_f max(t_air_f - t_max, 0): feet kept in the air too long."""
    return jnp.sum(jnp.maximum(x.air_time - c.max_air_time, 0.0))


@reward_term
def base_height(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """(h - h_target)^2, h the trunk height above the terrain under it."""
    return (x.base_height - c.base_height_target) ** 2


@reward_term
def symmetry_air(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """Diagonal pairs (FL, RR) and (FR, RL) should share their contact state (a trot):
    |c_FL - c_RR| + |c_FR - c_RL|."""
    k = x.contacts
    return jnp.abs(k[0] - k[3]) + jnp.abs(k[1] - k[2])


@reward_term
def feet_clearance(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """sum over swing feet of max(h_target - clearance, 0)^2 * |v_foot_xy|."""
    short = jnp.maximum(c.clearance_target - x.foot_clearance, 0.0) ** 2
    return jnp.sum((1.0 - x.contacts) * short * x.foot_speed_xy)


@reward_term
def below_ground(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """sum_g max(depth_g - margin, 0): collision geoms sunk below the terrain surface."""
    return jnp.sum(jnp.maximum(x.penetration - c.below_ground_margin, 0.0))


@reward_term
def yaw_rate(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """w_z^2 (body frame)."""
    return x.ang_vel_body[2] ** 2


@reward_term
def heading(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """Front heading: 1 - <forward_xy, h_t>, 0 when the body faces the current waypoint."""
    return 1.0 - jnp.dot(x.forward_xy, x.heading_target)


@reward_term
def lidar_contact(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """1 while the trunk or the lidar touches the box."""
    return x.body_box_contact


@reward_term
def goal_reached(x: RewardInputs, c: RewardConfig) -> jax.Array:
    """1 on the step a waypoint is reached (the reached-goal reward)."""
    return x.goal_reached


def bind_functions(table: tuple[RewardTerm, ...],
                   defined: Mapping[str, TermFn]) -> dict[str, TermFn]:
    """{name: raw function} in table order; a row without a function, or a function without a
    row, is one ValueError naming them."""
    names = [t.name for t in table]
    missing = [n for n in names if n not in defined]
    extra = [n for n in defined if n not in names]
    if missing or extra:
        raise ValueError(
            "parkour.task.config.REWARD_TERMS and the @reward_term functions of "
            "parkour.task.rewards disagree: "
            + "; ".join([*(f"term {n!r} has no function" for n in missing),
                         *(f"function {n!r} is no term of the table" for n in extra)]))
    return {n: defined[n] for n in names}


FUNCTIONS: dict[str, TermFn] = bind_functions(REWARD_TERMS, _DEFINED)
"""The raw function of every :data:`REWARD_TERMS` row, in table order."""


def weight(t: RewardTerm, c: RewardConfig, dt: float) -> float:
    """w_k = c_k * dt, except the tracking term's w = c_track (c_track * dt with
    ``c.tracking_times_dt``)."""
    return getattr(c, t.coef) * (dt if t.kind != "tracking" or c.tracking_times_dt else 1.0)


def weighted(t: RewardTerm, w: float, raw: jax.Array, penalty_scale: jax.Array) -> jax.Array:
    """Penalty: -w_k * s * raw_k; tracking and goal: +w_k * raw_k (never x s)."""
    return -w * penalty_scale * raw if t.kind == "penalty" else w * raw


def compute_rewards(
    x: RewardInputs, c: RewardConfig, penalty_scale: jax.Array
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Step reward and the weighted terms (:func:`weight`, :func:`weighted`), one per
    :data:`REWARD_TERMS` row.

    Returns (reward [], {"<name>": [] for every term}); the env logs them as ``reward/<name>``.
    The terms are the unclipped parts: their sum is the raw total, and the reward is
    ``max(raw total, 0)`` when ``c.clip_negative`` (:func:`clip_total`).
    """
    terms = {t.name: weighted(t, weight(t, c, x.dt), FUNCTIONS[t.name](x, c), penalty_scale)
             for t in REWARD_TERMS}
    total = jnp.asarray(sum(terms.values()), jnp.float32)
    return clip_total(total, c), terms


def clip_total(total: jax.Array, c: RewardConfig) -> jax.Array:
    """r = max(total, 0) with ``c.clip_negative``, else ``total`` unchanged."""
    return jnp.maximum(total, 0.0) if c.clip_negative else total
