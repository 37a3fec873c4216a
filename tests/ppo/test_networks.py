"""Table I network shapes/parameter counts, the observation normalizer and inference."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import traverse_util

from parkour.ppo import NetworkConfig, make_networks, param_count
from parkour.ppo.normalizer import init_stats, normalize, update_stats

TABLE_I_LAYOUT = {"actor": (45, 784), "critic": (53, 784)}


@pytest.fixture(scope="module")
def table_i():
    nets = make_networks(TABLE_I_LAYOUT, 12, NetworkConfig())
    # eval_shape: shapes only, no FLOPs
    params = jax.eval_shape(nets.init, jax.random.PRNGKey(0))
    return nets, params


def _shapes(tree):
    return {k: tuple(v.shape) for k, v in traverse_util.flatten_dict(tree, sep="/").items()}


def test_table_i_kernel_shapes(table_i):
    _, params = table_i
    enc = {
        "encoder/Dense_0/kernel": (784, 256),
        "encoder/Dense_0/bias": (256,),
        "encoder/Dense_1/kernel": (256, 128),
        "encoder/Dense_1/bias": (128,),
        "encoder/Dense_2/kernel": (128, 150),
        "encoder/Dense_2/bias": (150,),
    }
    actor = {
        **enc,
        "dense_0/kernel": (45 + 150, 512),
        "dense_0/bias": (512,),
        "layernorm/scale": (512,),
        "layernorm/bias": (512,),
        "dense_1/kernel": (512, 256),
        "dense_1/bias": (256,),
        "dense_2/kernel": (256, 128),
        "dense_2/bias": (128,),
        "head/kernel": (128, 24),
        "head/bias": (24,),
    }
    critic = {
        **enc,
        "dense_0/kernel": (53 + 150, 512),
        "dense_0/bias": (512,),
        "dense_1/kernel": (512, 256),
        "dense_1/bias": (256,),
        "dense_2/kernel": (256, 128),
        "dense_2/bias": (128,),
        "head/kernel": (128, 1),
        "head/bias": (1,),
    }
    assert _shapes(params["actor"]) == actor
    assert _shapes(params["critic"]) == critic  # no LayerNorm in the critic


def test_table_i_param_counts(table_i):
    _, params = table_i
    # encoder: 784*256+256 = 200,960; 256*128+128 = 32,896; 128*150+150 = 19,350 -> 253,206
    # actor MLP: (45+150)*512+512 = 100,352; LayerNorm 2*512 = 1,024; 512*256+256 = 131,328;
    #            256*128+128 = 32,896; head 128*24+24 = 3,096 -> 268,696
    # actor total 253,206 + 268,696 = 521,902
    # critic MLP: (53+150)*512+512 = 104,448; 131,328; 32,896; head 128+1 = 129 -> 268,801
    # critic total 253,206 + 268,801 = 522,007
    assert param_count(params["actor"]) == 521_902
    assert param_count(params["critic"]) == 522_007
    assert param_count(params) == 1_043_909


def test_no_encoder_without_height_map():
    nets = make_networks({"actor": (6, 0), "critic": (7, 0)}, 3, NetworkConfig())
    params = jax.eval_shape(nets.init, jax.random.PRNGKey(0))
    assert "encoder" not in params["actor"] and "encoder" not in params["critic"]
    assert params["actor"]["dense_0"]["kernel"].shape == (6, 512)
    assert params["critic"]["dense_0"]["kernel"].shape == (7, 512)


def _elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0)))


def test_forward_initial_policy_and_layer_norm():
    cfg = NetworkConfig(
        encoder_hidden=(8,),
        encoder_latent=4,
        actor_hidden=(16, 8),
        critic_hidden=(16, 8),
        init_std=0.5,
    )
    nets = make_networks({"actor": (3, 5), "critic": (4, 5)}, 2, cfg)
    params = jax.jit(nets.init)(jax.random.PRNGKey(1))
    obs = np.asarray(jax.random.normal(jax.random.PRNGKey(2), (7, 8)))
    mu, sigma = map(np.asarray, jax.jit(nets.policy)(params["actor"], obs))
    assert mu.shape == sigma.shape == (7, 2)
    # kernel of the head is 0.01 x lecun -> sigma = softplus(bias + tiny) + 1e-3 ~ init_std
    np.testing.assert_allclose(sigma, 0.5, atol=0.02)
    assert np.max(np.abs(mu)) < 0.05
    value = jax.jit(nets.value)(params["critic"], np.zeros((7, 9), np.float32))
    assert value.shape == (7,)
    # recompute the actor in numpy (Dense -> LayerNorm -> ELU ...) to pin down the layer order
    p = jax.tree.map(np.asarray, params["actor"])
    enc = p["encoder"]
    h = _elu(obs[:, 3:] @ enc["Dense_0"]["kernel"] + enc["Dense_0"]["bias"])
    z = h @ enc["Dense_1"]["kernel"] + enc["Dense_1"]["bias"]
    x = np.concatenate([obs[:, :3], z], -1) @ p["dense_0"]["kernel"] + p["dense_0"]["bias"]
    x = (x - x.mean(-1, keepdims=True)) / np.sqrt(x.var(-1, keepdims=True) + 1e-6)
    x = _elu(x * p["layernorm"]["scale"] + p["layernorm"]["bias"])
    x = _elu(x @ p["dense_1"]["kernel"] + p["dense_1"]["bias"])
    head = x @ p["head"]["kernel"] + p["head"]["bias"]
    np.testing.assert_allclose(mu, head[:, :2], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(sigma, np.log1p(np.exp(head[:, 2:])) + 1e-3, rtol=1e-5)
    # deterministic inference = tanh(mu) of the normalized obs (identity stats here)
    policy = jax.jit(nets.make_inference_fn(deterministic=True, std_eps=0.0))
    act = np.asarray(policy(params["actor"], init_stats(3), obs))
    np.testing.assert_allclose(act, np.tanh(mu), rtol=1e-5, atol=1e-7)
    sample = jax.jit(nets.make_inference_fn(deterministic=False))(
        params["actor"], init_stats(3), obs, jax.random.PRNGKey(0)
    )
    assert sample.shape == (7, 2) and float(jnp.max(jnp.abs(sample))) < 1.0
    assert not np.allclose(np.asarray(sample), act)


def test_welford_matches_numpy():
    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, size=(n, 4)).astype(np.float32) for n in (5, 17, 1, 40)]
    stats = init_stats(4)
    for b in batches:
        stats = update_stats(stats, jnp.asarray(b))
    allx = np.concatenate(batches)
    np.testing.assert_allclose(np.asarray(stats.mean), allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(stats.var), allx.var(0), rtol=1e-4)
    assert float(stats.count) == 63.0
    # [T, B, P] batches are flattened over the leading axes
    s2 = update_stats(init_stats(4), jnp.asarray(allx[:60].reshape(3, 20, 4)))
    np.testing.assert_allclose(np.asarray(s2.var), allx[:60].var(0), rtol=1e-4)


def test_normalize_proprio_only():
    stats = init_stats(2).replace(mean=jnp.array([1.0, -1.0]), var=jnp.array([4.0, 0.25]))
    obs = jnp.array([3.0, 0.0, 7.0, -7.0])  # 2 proprio + 2 height entries
    out = normalize(stats, obs, std_eps=0.0)
    # (3 - 1) / 2 = 1;  (0 + 1) / 0.5 = 2;  height untouched
    np.testing.assert_allclose(np.asarray(out), [1.0, 2.0, 7.0, -7.0])
    out_eps = normalize(stats, obs, std_eps=0.5)  # (3-1)/(2+0.5) = 0.8; 1/(0.5+0.5) = 1
    np.testing.assert_allclose(np.asarray(out_eps), [0.8, 1.0, 7.0, -7.0])


def test_normalize_bounds_the_normalized_proprio_and_leaves_the_height_map():
    stats = init_stats(2).replace(mean=jnp.array([1.0, -1.0]), var=jnp.array([4.0, 0.25]))
    obs = jnp.array([1e7, -3.0, 5e6, -5e6])  # a finite blow-up in proprio 0 and the map
    out = normalize(stats, obs, std_eps=0.0, clip=100.0)
    # (1e7 - 1) / 2 -> bound 100;  (-3 + 1) / 0.5 = -4 inside it;  height untouched
    np.testing.assert_allclose(np.asarray(out), [100.0, -4.0, 5e6, -5e6])
    low = normalize(stats, -obs, std_eps=0.0, clip=3.0)  # (-1e7-1)/2 -> -3; (3+1)/0.5 = 8 -> 3
    np.testing.assert_allclose(np.asarray(low), [-3.0, 3.0, -5e6, 5e6])
    np.testing.assert_allclose(np.asarray(normalize(stats, obs, 0.0))[:2], [(1e7 - 1) / 2, -4.0])
