"""End-to-end PPO: learning on the toy point mass, determinism, Table I network smoke test,
non-finite loss detection, and the toy env's own dynamics."""

import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from parkour.ppo import NetworkConfig, load_policy, train
from parkour.task.toy import PointMassEnv, toy_ppo_config

# Learning test: the default toy config (64 envs x 16 steps = 1,024 per iteration).
LEARN_STEPS = 40_960  # 40 iterations
RETURN_THRESHOLD = 28.0  # mean over the last 5 iterations; initial policy ~7, optimum ~37


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("learn")
    t0 = time.perf_counter()
    result = train(
        PointMassEnv(), toy_ppo_config(total_env_steps=LEARN_STEPS), run_dir, progress=False
    )
    return result, time.perf_counter() - t0


def test_learns_point_mass(learned):
    result, wall = learned
    rets = [row["train/episode_return"] for row in result.history]
    assert result.env_steps == LEARN_STEPS
    assert np.mean(rets[-5:]) >= RETURN_THRESHOLD, rets
    assert rets[1] < 15.0  # the untrained policy is far from it (checks the metric, too)
    assert wall < 60.0


def test_learned_policy_reaches_target(learned):
    """The known answer: the deterministic policy brings the mass to the target."""
    result, _ = learned
    env = PointMassEnv()
    apply_fn, params, normalizer = load_policy(result.run_dir)

    @jax.jit
    def final_distance(key):
        state = jax.vmap(env.reset)(jax.random.split(key, 256))

        def body(s, _):
            return jax.vmap(env.step)(s, apply_fn(params, normalizer, s.obs["actor"])), None

        state, _ = jax.lax.scan(body, state, None, length=25)  # < min episode length: no reset
        return jnp.linalg.norm(state.pos - state.target, axis=-1)  # [256]

    dist = np.asarray(final_distance(jax.random.PRNGKey(123)))
    start = np.linalg.norm(
        np.asarray(jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(123), 256)).target),
        axis=-1,
    )
    assert start.mean() > 0.7  # targets start ~0.77 away on average
    assert dist.mean() < 0.15, dist.mean()


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("perf/sps", "time_s")} for r in rows]


def test_same_seed_identical_metrics(tmp_path):
    cfg = toy_ppo_config(total_env_steps=3 * 1024)
    a = train(PointMassEnv(), cfg, tmp_path / "a", progress=False)
    b = train(PointMassEnv(), cfg, tmp_path / "b", progress=False)
    assert _strip(a.history) == _strip(b.history)
    for x, y in zip(jax.tree.leaves(a.state.params), jax.tree.leaves(b.state.params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # and the metrics are real numbers that move
    assert len({r["losses/value"] for r in a.history}) == 3


def test_metric_names(learned):
    result, _ = learned
    row = result.history[-1]
    required = [
        "iteration",
        "env_steps",
        "train/episode_return",
        "train/episode_length",
        "train/reward",
        "losses/policy",
        "losses/value",
        "losses/entropy",
        "losses/approx_kl",
        "losses/clip_frac",
        "losses/grad_norm",
        "perf/sps",
        # the env's own metrics, averaged, with their names
        "reward/tracking",
        "env/distance",
        "curriculum/beta",
    ]
    missing = [k for k in required if k not in row]
    assert not missing
    assert row["curriculum/beta"] == 1.0
    assert row["env_steps"] == row["iteration"] * 1024
    assert 0.0 <= row["losses/clip_frac"] <= 1.0 and row["losses/approx_kl"] >= 0.0
    # every line of metrics.jsonl is one JSON object per iteration
    lines = (result.run_dir / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["iteration"] for x in lines] == list(range(1, 41))


@pytest.mark.slow  # the Table I widths on the toy env: ~35 s of compilation
def test_table_i_network_trains_without_nan(tmp_path):
    """The default (Table I) network trains; with ONE epoch of ONE minibatch the update sees
    the same normalizer and params as the rollout, so the first step's ratio is exactly 1."""
    env = PointMassEnv(height_grid=28, grid_spacing=0.05)  # 28 x 28 = 784 height entries
    assert env.obs_layout["actor"][1] == 784
    cfg = toy_ppo_config(
        num_envs=16,
        unroll_length=8,
        num_minibatches=1,
        num_updates_per_batch=1,
        total_env_steps=2 * 128,
        network=NetworkConfig(),
    )
    result = train(env, cfg, tmp_path / "table1", progress=False)
    assert result.iterations == 2
    for row in result.history:
        for k, v in row.items():
            assert v is not None and np.isfinite(v), (k, v)
        assert row["losses/clip_frac"] == 0.0  # ratio == 1 before the only Adam step
        assert abs(row["losses/approx_kl"]) < 1e-6
        assert abs(row["losses/policy"]) < 1e-5  # -mean(normalized A) at ratio 1
        assert row["losses/grad_norm"] > 0.0
    enc = result.state.params["actor"]["encoder"]["Dense_0"]["kernel"]
    assert enc.shape == (784, 256)
    # the normalizer merged exactly the 2 x 128 rollout samples
    assert float(result.state.normalizer["actor"].count) == 256.0


@dataclasses.dataclass(frozen=True)
class _NaNRewardEnv:
    """The toy env, but rewards turn NaN from the 20th step of an episode on."""

    inner: PointMassEnv = PointMassEnv()

    action_size = property(lambda self: self.inner.action_size)
    obs_layout = property(lambda self: self.inner.obs_layout)

    def reset(self, key):
        return self.inner.reset(key)

    def step(self, state, action):
        out = self.inner.step(state, action)
        bad = jnp.logical_and(state.steps >= 19, out.done == 0)
        return out.replace(reward=jnp.where(bad, jnp.nan, out.reward))


def test_toy_env_dynamics_and_auto_reset():
    env = PointMassEnv(min_episode_steps=3, max_episode_steps=3)
    step = jax.jit(env.step)
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    p0, g = np.asarray(s.pos), np.asarray(s.target)
    a = jnp.array([1.0, -0.5])
    s1 = step(s, a)
    # v' = 0 + 0.1 * (4 * a - 0) = [0.4, -0.2]; p' = p + 0.1 v'
    np.testing.assert_allclose(np.asarray(s1.vel), [0.4, -0.2], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(s1.pos), p0 + [0.04, -0.02], rtol=1e-5)
    d2 = np.sum((p0 + [0.04, -0.02] - g) ** 2)
    np.testing.assert_allclose(float(s1.reward), np.exp(-d2 / 0.25) - 0.01 * 1.25, rtol=1e-5)
    # the height map is the target bowl around p: centre entry = 0.5 |p - g|^2
    np.testing.assert_allclose(float(s1.obs["actor"][4 + 4]), 0.5 * d2, rtol=1e-5)
    s3 = step(step(s1, a), a)  # third step: time-out
    assert float(s3.done) == 1.0 and float(s3.truncation) == 1.0
    assert int(s3.steps) == 0  # auto-reset happened
    assert not np.allclose(np.asarray(s3.final_obs["actor"]), np.asarray(s3.obs["actor"]))
    # termination: push out of the arena (|p| > 2) -> done without truncation
    far = s.replace(pos=jnp.array([1.99, 0.0]), vel=jnp.array([1.0, 0.0]))
    st = step(far, jnp.array([1.0, 0.0]))
    assert float(st.done) == 1.0 and float(st.truncation) == 0.0
