"""The observation spec (parkour.common.spec): hand-computed layout and grid, and the env, the
deployment and the export sidecar all building their vectors from it."""

import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from parkour.common import spec
from parkour.deploy.interfaces import RobotState
from parkour.deploy.observation import actor_observation
from parkour.robot import go2
from parkour.task.observations import Proprio, actor_vector, critic_vector


def test_go2_layout_by_hand():
    blocks = spec.observation_layout(45, 784)
    got = [(b["name"], b["start"], b["stop"], b["normalized"]) for b in blocks]
    assert got == [
        ("joint_pos", 0, 12, True), ("joint_vel", 12, 24, True), ("last_action", 24, 36, True),
        ("ang_vel", 36, 39, True), ("projected_gravity", 39, 42, True), ("heading", 42, 44, True),
        ("v_target", 44, 45, True), ("height_map", 45, 829, False),
    ]
    assert (spec.ACTOR_PROPRIO, spec.CRITIC_PROPRIO) == (45, 53)
    toy = spec.observation_layout(4, 0)
    assert [(b["name"], b["start"], b["stop"]) for b in toy] == [("proprio", 0, 4)]


def test_map_grid_by_hand():
    # n = 3, s = 0.1: offsets (i - 1) * 0.1, (j - 1) * 0.1 with k = 3 i + j
    want = np.array([[x, y] for x in (-0.1, 0.0, 0.1) for y in (-0.1, 0.0, 0.1)], np.float32)
    np.testing.assert_allclose(spec.map_grid(3, 0.1), want, atol=1e-7)
    assert spec.map_grid(28, 0.06).shape == (784, 2)
    assert spec.map_grid(28, 0.06).dtype == np.float32


def _proprio() -> Proprio:
    """Every block a distinct value, so a swapped or shifted block shows."""
    f = lambda v, n: jnp.full((n,), v, jnp.float32)
    return Proprio(joint_pos=f(1.0, 12), joint_vel=f(2.0, 12), last_action=f(3.0, 12),
                   ang_vel=f(4.0, 3), gravity=f(5.0, 3), heading=f(6.0, 2),
                   v_target=jnp.float32(7.0), lin_vel=f(8.0, 3), height=jnp.float32(9.0),
                   contacts=f(10.0, 4))


def test_env_vectors_follow_the_spec_blocks():
    vel = jnp.asarray(go2.VELOCITY_LIMITS)
    actor = np.asarray(actor_vector(_proprio(), vel))
    critic = np.asarray(critic_vector(_proprio(), vel))
    want = {"joint_pos": 1.0, "last_action": 3.0, "ang_vel": 4.0, "projected_gravity": 5.0,
            "heading": 6.0, "v_target": 7.0, "lin_vel": 8.0, "height": 9.0, "contacts": 10.0}
    start = 0
    for b in spec.CRITIC_PROPRIO_BLOCKS:
        seg = critic[start:start + b.size]
        if b.name == "joint_vel":
            np.testing.assert_allclose(seg, 2.0 / go2.VELOCITY_LIMITS, rtol=1e-6)
        else:
            assert np.all(seg == want[b.name]), b.name
        start += b.size
    assert critic.shape == (53,) and actor.shape == (45,)
    np.testing.assert_array_equal(actor, critic[:45])


def test_deploy_actor_observation_equals_the_env_vector():
    rng = np.random.default_rng(0)
    q_nom = rng.uniform(-1, 1, 12).astype(np.float32)
    q = rng.uniform(-1, 1, 12).astype(np.float32)
    qd = rng.uniform(-10, 10, 12).astype(np.float32)
    gyro, grav = rng.normal(size=3).astype(np.float32), rng.normal(size=3).astype(np.float32)
    last, head = rng.uniform(-1, 1, 12).astype(np.float32), rng.normal(size=2).astype(np.float32)
    hmap = rng.normal(size=784).astype(np.float32)
    got = actor_observation(RobotState(q=q, qd=qd, gyro=gyro, gravity=grav), last, head, 0.6,
                            hmap, q_nom, go2.VELOCITY_LIMITS)
    p = Proprio(joint_pos=jnp.asarray(q - q_nom), joint_vel=jnp.asarray(qd),
                last_action=jnp.asarray(last), ang_vel=jnp.asarray(gyro),
                gravity=jnp.asarray(grav), heading=jnp.asarray(head),
                v_target=jnp.float32(0.6), lin_vel=jnp.zeros(3), height=jnp.float32(0.0),
                contacts=jnp.zeros(4))
    want = np.concatenate([np.asarray(actor_vector(p, jnp.asarray(go2.VELOCITY_LIMITS))), hmap])
    np.testing.assert_array_equal(got, want)


def test_a_block_of_the_wrong_size_names_it():
    parts = {b.name: np.zeros(b.size) for b in spec.ACTOR_PROPRIO_BLOCKS}
    parts["heading"] = np.zeros(3)
    with pytest.raises(ValueError, match="'heading' has 3 values, the spec says 2"):
        spec.concat_blocks(spec.ACTOR_PROPRIO_BLOCKS, parts, np.concatenate, np.reshape)


def test_spec_imports_without_jax():
    code = ("import sys; import parkour.common.spec; "
            "print('jax' in sys.modules, 'mujoco' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False False"
