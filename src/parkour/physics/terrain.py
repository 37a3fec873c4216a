"""Per-environment box terrain on a flat floor, and exact terrain-height queries.

Each environment holds one axis-aligned box centred at the origin of its 6 m x 6 m arena. The box
is a box geom whose half sizes and position are per-env model fields (``geom_size``,
``geom_pos``); the same :class:`Box` parameters answer every height query exactly, so the height
map, the feet clearance and the below-ground checks never disagree with the physics.

Orientation: ``width`` puts the long side across the walking direction (+x), a hurdle/step;
``length`` puts it along the walking direction, so the robot has to balance on top.
Height: h = min_height + beta * height_range (paper: 0.02 + beta * 0.43 m); 70 % of resets use the
env's current maximum height, 30 % a height uniform in [min_height, h_max].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from parkour.common import spec
from parkour.physics.config import TerrainConfig

ORIENT_WIDTH = 0  # long side along y (across the walking direction)
ORIENT_LENGTH = 1  # long side along x (along the walking direction)


class Box(struct.PyTreeNode):
    """One env's box (batched: a leading env axis on every field)."""

    center: jax.Array  # [2] xy of the box centre (m)
    half: jax.Array  # [3] half sizes (hx, hy, hz); hz = height / 2
    orientation: jax.Array  # [] int32, ORIENT_WIDTH or ORIENT_LENGTH
    at_max_height: jax.Array  # [] bool, the reset used the env's current maximum height

    @property
    def height(self) -> jax.Array:
        return 2.0 * self.half[..., 2]


def max_box_height(beta: jax.Array, cfg: TerrainConfig) -> jax.Array:
    """h_max = min_height + beta * height_range (paper: 0.02 m + beta * 0.43 m)."""
    return cfg.min_height + beta * cfg.height_range


def make_box(
    height: jax.Array, long: jax.Array, short: jax.Array, orientation: jax.Array
) -> Box:
    """A box at the arena centre with the given height, sides (m) and orientation."""
    is_length = orientation == ORIENT_LENGTH
    hx = jnp.where(is_length, long, short) / 2
    hy = jnp.where(is_length, short, long) / 2
    half = jnp.stack([hx, hy, height / 2])
    return Box(
        center=jnp.zeros(2, jnp.float32),
        half=half.astype(jnp.float32),
        orientation=orientation.astype(jnp.int32),
        at_max_height=jnp.asarray(True),
    )


def sample_box(key: jax.Array, beta: jax.Array, cfg: TerrainConfig) -> Box:
    """Sample one env's box for its curriculum coefficient beta (one env; vmap for many).

    Height: with probability ``max_height_prob`` h = h_max(beta), else h ~ U(min_height, h_max).
    """
    k_mix, k_h, k_long, k_short, k_or = jax.random.split(key, 5)
    h_max = max_box_height(beta, cfg)
    at_max = jax.random.uniform(k_mix) < cfg.max_height_prob
    h = jnp.where(at_max, h_max, jax.random.uniform(k_h, minval=cfg.min_height, maxval=h_max))
    long = jax.random.uniform(k_long, minval=cfg.long_side[0], maxval=cfg.long_side[1])
    short = jax.random.uniform(k_short, minval=cfg.short_side[0], maxval=cfg.short_side[1])
    orientation = (jax.random.uniform(k_or) < cfg.length_prob).astype(jnp.int32)
    return make_box(h, long, short, orientation).replace(at_max_height=at_max)


def inside_footprint(points: jax.Array, box: Box) -> jax.Array:
    """Whether xy points [..., 2] lie on the closed footprint |x - cx| <= hx, |y - cy| <= hy."""
    d = jnp.abs(points - box.center)  # [..., 2]
    return (d[..., 0] <= box.half[0]) & (d[..., 1] <= box.half[1])


def height_at(points: jax.Array, box: Box) -> jax.Array:
    """Exact terrain height [...] at xy points [..., 2]: the box top on its footprint, else 0."""
    return jnp.where(inside_footprint(points, box), box.height, 0.0)


def map_offsets(cfg: TerrainConfig) -> np.ndarray:
    """Height-map grid offsets [784, 2] in the yaw frame, centred at 0: the one grid,
    :func:`parkour.common.spec.map_grid`, at the config's size and spacing."""
    return spec.map_grid(cfg.map_size, cfg.map_spacing)


def map_points(center_xy: jax.Array, yaw: jax.Array, offsets: jax.Array) -> jax.Array:
    """World xy [784, 2] of the yaw-aligned grid: p = c + R(yaw) @ offset."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    rot = jnp.array([[c, -s], [s, c]])  # [2, 2]
    return center_xy + offsets @ rot.T


def height_map(
    box: Box, lidar_xy: jax.Array, yaw: jax.Array, trunk_z: jax.Array, cfg: TerrainConfig
) -> jax.Array:
    """Ground-truth height map [784] centred at the lidar, yaw-aligned.

    value_k = h(p_k) - z_trunk (or h(p_k) when ``map_relative_to_trunk`` is off).
    """
    pts = map_points(lidar_xy, yaw, jnp.asarray(map_offsets(cfg)))
    h = height_at(pts, box)
    return h - trunk_z if cfg.map_relative_to_trunk else h


# ---------------------------------------------------------------------------------------------
# Writing the terrain into the model.


def box_geom_fields(
    box: Box, geom_size: jax.Array, geom_pos: jax.Array, box_geom: int
) -> tuple[jax.Array, jax.Array]:
    """Per-env ``geom_size`` [ngeom, 3] and ``geom_pos`` [ngeom, 3] with this env's box written in.

    The box geom's centre sits at half its height: pos = (cx, cy, hz), size = (hx, hy, hz).
    """
    pos = jnp.concatenate([box.center, box.half[2:]])
    return geom_size.at[box_geom].set(box.half), geom_pos.at[box_geom].set(pos)


def hfield_shape(cfg: TerrainConfig) -> tuple[int, int]:
    """(nrow, ncol) of the heightfield rendering: one sample every ``hfield_resolution`` metres."""
    n = int(round(2 * cfg.arena_half / cfg.hfield_resolution)) + 1
    return n, n


def hfield_grid(cfg: TerrainConfig) -> np.ndarray:
    """World xy [nrow * ncol, 2] of the heightfield samples, in MuJoCo's row-major order.

    MuJoCo's row r runs along y (r = 0 at y = -half) and column c along x (c = 0 at x = -half).
    """
    nrow, ncol = hfield_shape(cfg)
    x = np.linspace(-cfg.arena_half, cfg.arena_half, ncol, dtype=np.float32)
    y = np.linspace(-cfg.arena_half, cfg.arena_half, nrow, dtype=np.float32)
    gy, gx = np.meshgrid(y, x, indexing="ij")  # [nrow, ncol]
    return np.stack([gx.ravel(), gy.ravel()], axis=-1)


def render_hfield(box: Box, grid: jax.Array, cfg: TerrainConfig) -> jax.Array:
    """Normalized heightfield data [nrow * ncol] in [0, 1]: height / max_height at every sample."""
    return height_at(grid, box) / cfg.max_height


def hfield_height_at(points: jax.Array, data: jax.Array, cfg: TerrainConfig) -> jax.Array:
    """Height [...] of the rendered heightfield at xy points [..., 2].

    MuJoCo draws each cell as two triangles split along the (r, c) -> (r+1, c+1) diagonal; this
    interpolates the same way, so it answers what the heightfield collides with.
    """
    nrow, ncol = hfield_shape(cfg)
    z = data.reshape(nrow, ncol) * cfg.max_height
    step = 2 * cfg.arena_half / (ncol - 1)
    u = jnp.clip((points[..., 0] + cfg.arena_half) / step, 0, ncol - 1 - 1e-6)  # column coord
    v = jnp.clip((points[..., 1] + cfg.arena_half) / step, 0, nrow - 1 - 1e-6)  # row coord
    c0, r0 = jnp.floor(u).astype(jnp.int32), jnp.floor(v).astype(jnp.int32)
    fu, fv = u - c0, v - r0
    z00, z11 = z[r0, c0], z[r0 + 1, c0 + 1]
    z01, z10 = z[r0, c0 + 1], z[r0 + 1, c0]  # (row, col+1) and (row+1, col)
    # Lower triangle (fu >= fv): vertices (0,0), (0,1)->x, (1,1); upper: (0,0), (1,0)->y, (1,1).
    lower = z00 + fu * (z01 - z00) + fv * (z11 - z01)
    upper = z00 + fv * (z10 - z00) + fu * (z11 - z10)
    return jnp.where(fu >= fv, lower, upper)
