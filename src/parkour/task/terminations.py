"""How an episode ends (one env, pure):

    fell       = tilt > fall_tilt  OR  z_trunk - h_ref < fall_height  OR  trunk / lidar on the floor
    box_fail   = trunk / lidar touches the box  AND  EnvConfig.terminate_on_box_contact
    terminated = fell OR box_fail OR non-finite physics
    success    = all waypoints reached
    timeout    = step >= time_limit AND NOT terminated AND NOT success      (a truncation)
    done       = terminated OR timeout OR success

with tilt = arccos(-g_z) of the projected gravity g (body frame) and h_ref the fall rule's
reference height (:func:`fall_reference`, ``EnvConfig.fall_reference``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from parkour.physics import terrain as tr
from parkour.task.config import EnvConfig


class Ends(struct.PyTreeNode):
    """The end flags [] of one step (booleans)."""

    fell: jax.Array
    box_fail: jax.Array
    terminated: jax.Array
    timeout: jax.Array
    done: jax.Array


def fall_reference(centre_xy: jax.Array, heading_xy: jax.Array, trunk_radius: jax.Array,
                   trunk_half_length: jax.Array, box: tr.Box, ref: str) -> jax.Array:
    """Height [] the fall rule measures the trunk from: h(c) for 'terrain',
    min(h(c), h(c + e), h(c - e)) for 'footprint' with e = (l + r) * x_body,xy (the trunk
    capsule's ends; ``heading_xy`` [2] is x_body,xy), 0 for 'floor'."""
    if ref == "floor":
        return jnp.zeros((), jnp.float32)
    if ref == "terrain":
        return tr.height_at(centre_xy, box)
    e = (trunk_half_length + trunk_radius) * heading_xy  # [2]
    return jnp.min(tr.height_at(jnp.stack([centre_xy, centre_xy + e, centre_xy - e]), box))


def episode_ends(gravity: jax.Array, trunk_z: jax.Array, fall_ref: jax.Array,
                 floor_hit: jax.Array, box_hit: jax.Array, finite: jax.Array,
                 success: jax.Array, step: jax.Array, time_limit: jax.Array,
                 cfg: EnvConfig) -> Ends:
    """The module docstring's rules; ``gravity`` [3] is the projected gravity (body frame),
    ``step`` the control steps done in this episode including this one."""
    tilt = jnp.arccos(jnp.clip(-gravity[2], -1.0, 1.0))
    fell = (tilt > cfg.fall_tilt) | (trunk_z - fall_ref < cfg.fall_height) | floor_hit
    box_fail = box_hit & cfg.terminate_on_box_contact
    terminated = fell | box_fail | ~finite
    timeout = (step >= time_limit) & ~terminated & ~success
    done = terminated | timeout | success
    return Ends(fell=fell, box_fail=box_fail, terminated=terminated, timeout=timeout, done=done)
