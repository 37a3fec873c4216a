"""Exact terrain heights, the yaw-aligned height map, and the heightfield rendering."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from parkour.physics.config import SimConfig
from parkour.physics.mjx import MjxSim
from parkour.physics.terrain import (
    ORIENT_LENGTH,
    ORIENT_WIDTH,
    TerrainConfig,
    height_at,
    height_map,
    hfield_grid,
    hfield_height_at,
    make_box,
    map_offsets,
    render_hfield,
    sample_box,
)

CFG = TerrainConfig()


def _box(h=0.3, long=1.4, short=0.8, orient=ORIENT_WIDTH):
    return make_box(jnp.asarray(h), jnp.asarray(long), jnp.asarray(short), jnp.asarray(orient))


def test_orientation_and_heights_at_interior_exterior_edge() -> None:
    w = _box(orient=ORIENT_WIDTH)  # depth 0.8 along x, 1.4 across (y)
    np.testing.assert_allclose(w.half, [0.4, 0.7, 0.15])
    ln = _box(orient=ORIENT_LENGTH)
    np.testing.assert_allclose(ln.half, [0.7, 0.4, 0.15])
    pts = jnp.array([
        [0.0, 0.0],  # interior
        [0.39, 0.69],  # interior near the corner
        [0.4, 0.0],  # on the front/back edge: the closed footprint counts
        [0.0, -0.7],  # on the side edge
        [0.41, 0.0],  # just outside
        [0.0, 0.71],
        [-2.0, 0.0],  # far away on the floor
    ])
    np.testing.assert_allclose(height_at(pts, w), [0.3, 0.3, 0.3, 0.3, 0.0, 0.0, 0.0])
    # The 'length' box covers (0.6, 0) but not (0, 0.6).
    np.testing.assert_allclose(height_at(jnp.array([[0.6, 0.0], [0.0, 0.6]]), ln), [0.3, 0.0])


def test_height_map_grid_and_values_for_a_rotated_robot() -> None:
    off = map_offsets(CFG)
    assert off.shape == (784, 2)
    # 28 points per side, spacing 0.06 m, centred: extremes at +-13.5 * 0.06 = +-0.81 m.
    np.testing.assert_allclose(off.min(0), [-0.81, -0.81], atol=1e-6)
    np.testing.assert_allclose(off.max(0), [0.81, 0.81], atol=1e-6)
    np.testing.assert_allclose(off[1] - off[0], [0.0, 0.06], atol=1e-6)  # j runs along y
    np.testing.assert_allclose(off[28] - off[0], [0.06, 0.0], atol=1e-6)  # i runs along x
    box = _box(h=0.25)  # footprint |x| <= 0.4, |y| <= 0.7
    trunk_z = 0.3
    lidar = jnp.array([-0.6, 0.0])
    for yaw in (0.0, np.pi / 2, 0.7):
        hm = np.asarray(height_map(box, lidar, jnp.asarray(yaw), jnp.asarray(trunk_z), CFG))
        # Independent world coordinates of every point: rotate offsets by yaw by hand.
        c, s = np.cos(yaw), np.sin(yaw)
        wx = -0.6 + c * off[:, 0] - s * off[:, 1]
        wy = 0.0 + s * off[:, 0] + c * off[:, 1]
        on_box = (np.abs(wx) <= 0.4) & (np.abs(wy) <= 0.7)
        np.testing.assert_allclose(hm, np.where(on_box, 0.25, 0.0) - trunk_z, atol=1e-6)
        assert 0 < on_box.sum() < 784
    # Facing +x (yaw 0) the front rows (large i) see the box, the back rows do not.
    hm0 = np.asarray(height_map(box, lidar, jnp.asarray(0.0), jnp.asarray(trunk_z), CFG))
    grid = hm0.reshape(28, 28)
    assert grid[-1, 14] == pytest.approx(-0.05) and grid[0, 14] == pytest.approx(-0.3)
    # Facing +y (yaw pi/2) the robot's forward axis points along world y: the box edge at
    # x = 0.4 ... the lidar at x = -0.6 sees the box on its right side (negative j, world +x).
    hm90 = np.asarray(height_map(box, lidar, jnp.asarray(np.pi / 2), jnp.asarray(trunk_z), CFG))
    g90 = hm90.reshape(28, 28)
    assert g90[14, 0] == pytest.approx(-0.05) and g90[14, -1] == pytest.approx(-0.3)


def test_sample_box_mix_and_ranges() -> None:
    keys = jax.random.split(jax.random.PRNGKey(0), 20000)
    beta = jnp.full(20000, 0.5)
    boxes = jax.vmap(sample_box, in_axes=(0, 0, None))(keys, beta, CFG)
    h_max = 0.02 + 0.5 * 0.43
    h = np.asarray(boxes.height)
    at_max = np.asarray(boxes.at_max_height)
    assert at_max.mean() == pytest.approx(0.7, abs=0.015)
    np.testing.assert_allclose(h[at_max], h_max, rtol=1e-6)
    low = h[~at_max]
    assert low.min() >= 0.02 - 1e-6 and low.max() <= h_max + 1e-6
    assert low.mean() == pytest.approx((0.02 + h_max) / 2, abs=0.005)
    orient = np.asarray(boxes.orientation)
    assert orient.mean() == pytest.approx(0.5, abs=0.015)
    half = np.asarray(boxes.half)
    length = orient == ORIENT_LENGTH
    assert (half[length, 0] >= half[length, 1]).all()
    assert (half[~length, 1] >= half[~length, 0]).all()
    assert half[:, :2].max() <= CFG.max_half_extent + 1e-6


def test_heightfield_rendering_answers_the_same_heights() -> None:
    """The box rendered into per-env heightfield data: our interpolation of it equals MuJoCo's own
    ray cast onto the compiled heightfield, and equals the exact box height away from the edges
    (within one cell of an edge the heightfield ramps)."""
    sim = MjxSim(SimConfig(terrain="hfield"), CFG)
    m = sim.mj_model
    box = _box(h=0.33, orient=ORIENT_LENGTH)
    data = np.asarray(render_hfield(box, jnp.asarray(hfield_grid(CFG)), CFG))
    m.hfield_data[:] = data
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.uniform(-1.5, 1.5, (300, 2)), [[0.0, 0.0], [0.69, 0.0], [-2, 1]]])
    ours = np.asarray(hfield_height_at(jnp.asarray(pts, jnp.float32), jnp.asarray(data), CFG))
    exact = np.asarray(height_at(jnp.asarray(pts, jnp.float32), box))
    geomid = np.zeros(1, np.int32)
    terrain_only = np.array([1, 0, 0, 0, 0, 0], np.uint8)  # geom group 0: the heightfield
    ray_h = []
    for x, y in pts:
        dist = mujoco.mj_ray(m, d, np.array([x, y, 2.0]), np.array([0, 0, -1.0]), terrain_only,
                             1, -1, geomid)
        ray_h.append(2.0 - dist)
    np.testing.assert_allclose(ours, ray_h, atol=1e-4)
    cell = CFG.hfield_resolution
    near_edge = (np.abs(np.abs(pts[:, 0]) - box.half[0]) < cell) | (
        np.abs(np.abs(pts[:, 1]) - box.half[1]) < cell
    )
    assert (~near_edge).sum() > 250
    np.testing.assert_allclose(ours[~near_edge], exact[~near_edge], atol=1e-5)
    # Near an edge the heightfield lies between floor and top.
    assert (ours[near_edge] >= -1e-6).all() and (ours[near_edge] <= 0.33 + 1e-6).all()


def test_terrain_config_errors() -> None:
    with pytest.raises(ValueError, match="max_height_prob"):
        TerrainConfig(max_height_prob=1.5)
    with pytest.raises(ValueError, match="long_side"):
        TerrainConfig(long_side=(1.0, 0.5))
