"""Waypoint commands (paper eq. 2): three waypoints per episode, the target heading h_t toward
the current one, the target speed v_t, and the progress d along the waypoint path of length D."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from parkour.common import spec
from parkour.physics.terrain import Box
from parkour.task.config import CommandConfig

NUM_WAYPOINTS = spec.NUM_WAYPOINTS


class Commands(struct.PyTreeNode):
    """One env's episode command."""

    start: jax.Array  # [2] start xy
    waypoints: jax.Array  # [3, 2] xy
    index: jax.Array  # [] int32, current waypoint (3 = all reached)
    v_target: jax.Array  # [] target speed v_t (m/s)
    path_length: jax.Array  # [] D = |w1 - s| + |w2 - w1| + |w3 - w2|
    progress: jax.Array  # [] d: progress along the path (m)


def path_points(c: Commands) -> jax.Array:
    """[4, 2]: start, w1, w2, w3."""
    return jnp.concatenate([c.start[None], c.waypoints], axis=0)


def segment_lengths(c: Commands) -> jax.Array:
    """[3] lengths of the three path segments."""
    p = path_points(c)
    return jnp.linalg.norm(p[1:] - p[:-1], axis=-1)


def sample_commands(key: jax.Array, box: Box, cfg: CommandConfig) -> Commands:
    """Start ~2 m before the box, w1 on its top centre, w2 beyond it, w3 further on."""
    k_s, k_w, k_v, k_stand = jax.random.split(key, 4)
    hx = box.half[0]
    start = jnp.stack([
        box.center[0] - hx - cfg.start_gap,
        box.center[1] + jax.random.uniform(k_s, minval=-1, maxval=1) * cfg.start_lateral,
    ])
    lat = jax.random.uniform(k_w, (3,), minval=-1, maxval=1) * cfg.waypoint_lateral
    far = box.center[0] + hx + cfg.beyond_box
    wx = jnp.stack([box.center[0], far, far + cfg.final_gap])
    waypoints = jnp.stack([wx, box.center[1] + lat], axis=-1)  # [3, 2]
    v = jax.random.uniform(k_v, minval=cfg.v_min, maxval=cfg.v_max)
    v = jnp.where(jax.random.uniform(k_stand) < cfg.stand_prob, 0.0, v)
    c = Commands(
        start=start.astype(jnp.float32),
        waypoints=waypoints.astype(jnp.float32),
        index=jnp.asarray(0, jnp.int32),
        v_target=v.astype(jnp.float32),
        path_length=jnp.zeros((), jnp.float32),
        progress=jnp.zeros((), jnp.float32),
    )
    return c.replace(path_length=segment_lengths(c).sum())


def current_goal(c: Commands) -> jax.Array:
    """[2] xy of the current waypoint (the last one once all are reached)."""
    return c.waypoints[jnp.minimum(c.index, NUM_WAYPOINTS - 1)]


def target_heading(c: Commands, robot_xy: jax.Array) -> jax.Array:
    """h_t = (p_g - p_r) / |p_g - p_r|  [2], world frame (eq. 2)."""
    d = current_goal(c) - robot_xy
    return d / jnp.maximum(jnp.linalg.norm(d), 1e-6)


def path_progress(c: Commands, robot_xy: jax.Array) -> jax.Array:
    """d: length of the finished segments plus the projection of the robot on the current one.

    d = sum_{k < i} L_k + clip(<p_r - a_i, u_i>, 0, L_i), with segment i from a_i along u_i.
    """
    p = path_points(c)  # [4, 2]
    lengths = segment_lengths(c)  # [3]
    i = jnp.minimum(c.index, NUM_WAYPOINTS - 1)
    a, b = p[i], p[i + 1]
    u = (b - a) / jnp.maximum(lengths[i], 1e-6)
    along = jnp.clip(jnp.dot(robot_xy - a, u), 0.0, lengths[i])
    done_len = jnp.sum(jnp.where(jnp.arange(NUM_WAYPOINTS) < i, lengths, 0.0))
    return jnp.where(c.index >= NUM_WAYPOINTS, lengths.sum(), done_len + along)


def advance(c: Commands, robot_xy: jax.Array, cfg: CommandConfig) -> tuple[Commands, jax.Array]:
    """Advance to the next waypoint when the current one is within reach; update d.

    Returns the new commands and whether a waypoint was reached at this step.
    """
    active = c.index < NUM_WAYPOINTS
    reached = active & (jnp.linalg.norm(current_goal(c) - robot_xy) < cfg.reach_radius)
    c = c.replace(index=c.index + reached.astype(jnp.int32))
    return c.replace(progress=path_progress(c, robot_xy)), reached
