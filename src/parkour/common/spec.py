"""The observation spec (paper section III.C): the one owner of the observation layout, the
height-map grid and the waypoint count. JAX-free (numpy only), so the env, the export sidecar
and the real-robot deployment all derive from it:

- ``parkour.task.observations`` concatenates the env's vectors in :data:`ACTOR_PROPRIO_BLOCKS` /
  :data:`CRITIC_PROPRIO_BLOCKS` order (:func:`concat_blocks`);
- ``parkour.export`` writes :func:`observation_layout` into the ONNX sidecar;
- ``parkour.deploy.observation`` builds the robot's actor vector with :func:`concat_blocks`;
- ``parkour.physics.terrain`` and ``parkour.deploy.observation`` place the height map on
  :func:`map_grid`.

Actor vector = actor proprio blocks [45] + flattened height map [map_size^2] (noisy).
Critic vector = critic proprio blocks [53] (the clean actor blocks + 3 privileged ones) + the
ground-truth height map. Only the proprio part is normalized.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

NUM_WAYPOINTS = 3
"""Waypoints per episode (before, on and beyond the box; eq. 4's w = 3)."""


@dataclass(frozen=True)
class ObsBlock:
    """One contiguous block of an observation vector."""

    name: str
    size: int
    description: str
    normalized: bool = True
    """Whether the running normalizer applies (every proprio block; not the height map)."""


ACTOR_PROPRIO_BLOCKS: tuple[ObsBlock, ...] = (
    ObsBlock("joint_pos", 12, "q - q_nom (rad), joint order of robot.joint_names"),
    ObsBlock("joint_vel", 12, "qd / qd_max (qd_max = observation.qd_max)"),
    ObsBlock("last_action", 12, "previous policy output in [-1, 1]"),
    ObsBlock("ang_vel", 3, "trunk angular velocity, body frame (rad/s)"),
    ObsBlock("projected_gravity", 3, "R^T (0, 0, -1), body frame, unit"),
    ObsBlock("heading", 2, "unit vector to the current waypoint in the robot's yaw frame"),
    ObsBlock("v_target", 1, "target speed (m/s)"),
)
"""The actor's proprioceptive blocks, in order (noisy in training, Table IV)."""

CRITIC_PROPRIO_BLOCKS: tuple[ObsBlock, ...] = ACTOR_PROPRIO_BLOCKS + (
    ObsBlock("lin_vel", 3, "trunk linear velocity, body frame (m/s)"),
    ObsBlock("height", 1, "trunk height above the terrain under it (m)"),
    ObsBlock("contacts", 4, "foot contact flags FL, FR, RL, RR"),
)
"""The critic's: the actor's blocks without noise, then the privileged ones."""

HEIGHT_MAP = "height_map"
"""Name of the height-map block that follows the proprio blocks."""
HEIGHT_MAP_DESCRIPTION = "terrain height minus trunk height at the grid points"


def size_of(blocks: Sequence[ObsBlock]) -> int:
    """Total length of ``blocks``."""
    return sum(b.size for b in blocks)


ACTOR_PROPRIO = size_of(ACTOR_PROPRIO_BLOCKS)  # 45
CRITIC_PROPRIO = size_of(CRITIC_PROPRIO_BLOCKS)  # 53


def concat_blocks(blocks: Sequence[ObsBlock], parts: Mapping[str, Any], concatenate: Any,
                  reshape: Any) -> Any:
    """``concatenate([parts[b.name] as [b.size] for b in blocks])``: one vector in spec order.

    ``concatenate`` / ``reshape`` are the array library's (``jnp`` or ``np``), so the env and the
    deployment build the same layout; a part of the wrong size is a ValueError naming it."""
    out = []
    for b in blocks:
        x = reshape(parts[b.name], (-1,))
        if x.shape[0] != b.size:
            raise ValueError(f"observation block {b.name!r} has {x.shape[0]} values, the spec "
                             f"says {b.size}")
        out.append(x)
    return concatenate(out)


def observation_layout(proprio_dim: int, height_dim: int) -> list[dict[str, Any]]:
    """Blocks of the actor observation: name, [start, stop), normalized flag, description.

    The Go2 layout (45 + H) names every proprio block; any other proprio size is one 'proprio'
    block (a toy env)."""
    named = ACTOR_PROPRIO_BLOCKS if proprio_dim == ACTOR_PROPRIO else (
        ObsBlock("proprio", proprio_dim, "proprioceptive observation"),
    )
    if height_dim:
        named = named + (ObsBlock(HEIGHT_MAP, height_dim, HEIGHT_MAP_DESCRIPTION, False),)
    blocks: list[dict[str, Any]] = []
    start = 0
    for b in named:
        blocks.append({"name": b.name, "start": start, "stop": start + b.size,
                       "normalized": b.normalized, "description": b.description})
        start += b.size
    return blocks


OBS_CLIP_KEY = "obs_clip"
"""Policy-spec key of the bound on the normalized proprio (``PPOConfig.obs_clip``)."""


def spec_obs_clip(spec: Mapping[str, Any]) -> float | None:
    """The bound a policy spec records: normalized proprio in [-clip, clip] (None: unbounded).
    A policy trained before the bound existed has no key: it was trained, and runs, unbounded."""
    clip = spec.get(OBS_CLIP_KEY)
    return None if clip is None else float(clip)


def map_grid(size: int, spacing: float) -> np.ndarray:
    """Height-map grid offsets [size^2, 2] float32 in the yaw frame, centred at 0.

    Point k = i * size + j sits at ((i - (n-1)/2) s, (j - (n-1)/2) s): i runs along the robot's
    forward axis (back to front), j along its left axis (right to left)."""
    a = (np.arange(size, dtype=np.float32) - (size - 1) / 2) * spacing
    gx, gy = np.meshgrid(a, a, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=-1).astype(np.float32)
