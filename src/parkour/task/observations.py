"""Actor and critic observations (paper section III.C) and the Table IV observation noise.
The layout is :mod:`parkour.common.spec`'s (its blocks, in its order); this module computes them.

Actor proprio [45] = joint positions q - q_nom (12) + joint velocities qd / qd_max (12) + last
action (12) + trunk angular velocity in the body frame (3) + projected gravity (3) + command
(h_t in the robot's yaw frame (2), v_t (1)). Critic proprio [53] = the actor's 45 without noise +
trunk linear velocity in the body frame (3) + trunk height above the terrain (1) + foot contacts
(4). Each is followed by the flattened 28 x 28 height map [784]: noisy for the actor, ground
truth for the critic.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from parkour.common import rotations as rot
from parkour.common import spec
from parkour.task.config import NoiseConfig

ACTOR_PROPRIO = spec.ACTOR_PROPRIO  # 45
CRITIC_PROPRIO = spec.CRITIC_PROPRIO  # 53


class EpisodeNoise(struct.PyTreeNode):
    """Per-episode observation noise draws."""

    map_xy_offset: jax.Array  # [2] (m), in the yaw frame
    map_z_offset: jax.Array  # [] (m)


def sample_episode_noise(key: jax.Array, cfg: NoiseConfig) -> EpisodeNoise:
    k1, k2 = jax.random.split(key)
    on = float(cfg.enabled)
    return EpisodeNoise(
        map_xy_offset=on * cfg.map_xy_offset * jax.random.uniform(k1, (2,), minval=-1, maxval=1),
        map_z_offset=on * cfg.map_z_offset * jax.random.uniform(k2, minval=-1, maxval=1),
    )


# --- rotations (the one implementation: parkour.common.rotations) --------------------------


def quat_to_mat(q: jax.Array) -> jax.Array:
    """Rotation matrix [3, 3] (body -> world) of a unit quaternion (w, x, y, z)."""
    return rot.quat_to_mat(jnp, q)


def euler_to_quat(
    roll: jax.typing.ArrayLike, pitch: jax.typing.ArrayLike, yaw: jax.typing.ArrayLike
) -> jax.Array:
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot.euler_to_quat(jnp, roll, pitch, yaw)


def yaw_of(q: jax.Array) -> jax.Array:
    """Heading angle of the body x axis in the world xy plane."""
    return rot.yaw_of(jnp, q)


def projected_gravity(q: jax.Array) -> jax.Array:
    """Unit gravity direction in the body frame: g_b = R^T [0, 0, -1]  [3]."""
    return rot.projected_gravity(jnp, q)


def to_yaw_frame(v_xy: jax.Array, yaw: jax.Array) -> jax.Array:
    """World xy vector [2] expressed in the robot's yaw frame: R(-yaw) v."""
    return rot.to_yaw_frame(jnp, v_xy, yaw)


# --- observation vectors --------------------------------------------------------------------


class Proprio(struct.PyTreeNode):
    """Clean proprioceptive signals of one env (inputs to both observation vectors)."""

    joint_pos: jax.Array  # [12] q - q_nom (rad)
    joint_vel: jax.Array  # [12] qd (rad/s)
    last_action: jax.Array  # [12]
    ang_vel: jax.Array  # [3] body frame (rad/s)
    gravity: jax.Array  # [3] body frame, unit
    heading: jax.Array  # [2] h_t in the yaw frame
    v_target: jax.Array  # []
    lin_vel: jax.Array  # [3] body frame (m/s)
    height: jax.Array  # [] trunk height above the terrain (m)
    contacts: jax.Array  # [4] foot contact flags


def _block_values(p: Proprio, vel_limit: jax.Array) -> dict[str, jax.Array]:
    """Every proprio block of :mod:`parkour.common.spec` by name (qd normalized: qd / qd_max)."""
    return {"joint_pos": p.joint_pos, "joint_vel": p.joint_vel / vel_limit,
            "last_action": p.last_action, "ang_vel": p.ang_vel, "projected_gravity": p.gravity,
            "heading": p.heading, "v_target": p.v_target, "lin_vel": p.lin_vel,
            "height": p.height, "contacts": p.contacts}


def actor_vector(p: Proprio, vel_limit: jax.Array) -> jax.Array:
    """[45]: ``spec.ACTOR_PROPRIO_BLOCKS``: joint pos, qd / qd_max, last action, angular
    velocity, gravity, h_t, v_t."""
    return spec.concat_blocks(spec.ACTOR_PROPRIO_BLOCKS, _block_values(p, vel_limit),
                              jnp.concatenate, jnp.reshape)


def critic_vector(p: Proprio, vel_limit: jax.Array) -> jax.Array:
    """[53]: ``spec.CRITIC_PROPRIO_BLOCKS``: the clean actor blocks + body linear velocity,
    height above terrain, foot contacts."""
    return spec.concat_blocks(spec.CRITIC_PROPRIO_BLOCKS, _block_values(p, vel_limit),
                              jnp.concatenate, jnp.reshape)


def noisy_proprio(key: jax.Array, p: Proprio, cfg: NoiseConfig) -> Proprio:
    """Table IV proprioceptive noise, drawn every step: x + U(-n, n)."""
    if not cfg.enabled:
        return p
    k = jax.random.split(key, 4)
    u = lambda key, n, shape: n * jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)
    return p.replace(
        joint_pos=p.joint_pos + u(k[0], cfg.joint_pos, (12,)),
        joint_vel=p.joint_vel + u(k[1], cfg.joint_vel, (12,)),
        ang_vel=p.ang_vel + u(k[2], cfg.ang_vel, (3,)),
        gravity=p.gravity + u(k[3], cfg.gravity, (3,)),
    )


def noisy_height_map(
    key: jax.Array,
    clean: jax.Array,
    offsets: jax.Array,
    episode: EpisodeNoise,
    cfg: NoiseConfig,
) -> jax.Array:
    """Actor height map [784] from the clean values at the (already XY-offset) points.

    z_k = h_k + z_off + tan(pitch) * x_k - tan(roll) * y_k + N(0, std^2) + outlier_k
    (x_k, y_k: the point's offsets in the yaw frame; a pitched-down map sees the front higher).
    """
    if not cfg.enabled:
        return clean
    k_r, k_p, k_n, k_o, k_v = jax.random.split(key, 5)
    roll = cfg.map_tilt_roll * jax.random.uniform(k_r, minval=-1, maxval=1)
    pitch = cfg.map_tilt_pitch * jax.random.uniform(k_p, minval=-1, maxval=1)
    tilt = jnp.tan(pitch) * offsets[:, 0] - jnp.tan(roll) * offsets[:, 1]
    gauss = cfg.map_z_std * jax.random.normal(k_n, clean.shape)
    is_out = jax.random.uniform(k_o, clean.shape) < cfg.outlier_prob
    outlier = jnp.where(
        is_out, cfg.outlier_range * jax.random.uniform(k_v, clean.shape, minval=-1, maxval=1), 0.0
    )
    return clean + episode.map_z_offset + tilt + gauss + outlier
