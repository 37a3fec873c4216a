"""Update guards and rollout details: the adaptive-KL learning rate, the KL early stop, the
exact KL, staggered first episodes, and V(final_obs) computed only where an episode ended."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from parkour.ppo import distribution as dist
from parkour.ppo.loop import train
from parkour.ppo.losses import adapt_learning_rate, gae, next_values
from parkour.ppo.progress import WARN_EVERY, UpdateHealth
from parkour.ppo.trainer import AXIS, make_trainer
from parkour.task.toy import PointMassEnv, toy_ppo_config

RULE = dict(desired_kl=0.01, factor=1.5, lr_min=1e-5, lr_max=1e-2)


def test_adaptive_rate_moves_the_right_way_on_synthetic_kl() -> None:
    lr = jnp.asarray(1e-3, jnp.float32)
    # KL 0.05 > 2 x 0.01: divided by 1.5; KL 0.001 < 0.01 / 2: times 1.5; 0.01: unchanged
    assert float(adapt_learning_rate(lr, jnp.asarray(0.05), **RULE)) == pytest.approx(1e-3 / 1.5)
    assert float(adapt_learning_rate(lr, jnp.asarray(0.001), **RULE)) == pytest.approx(1.5e-3)
    assert float(adapt_learning_rate(lr, jnp.asarray(0.01), **RULE)) == pytest.approx(1e-3)
    # the band edges: exactly 2 x desired and desired / 2 change nothing
    assert float(adapt_learning_rate(lr, jnp.asarray(0.02), **RULE)) == pytest.approx(1e-3)
    assert float(adapt_learning_rate(lr, jnp.asarray(0.005), **RULE)) == pytest.approx(1e-3)


def test_adaptive_rate_stays_inside_its_bounds() -> None:
    lr = jnp.asarray(1e-3, jnp.float32)
    step = jax.jit(lambda lr, kl: adapt_learning_rate(lr, kl, **RULE))
    seen = []
    for kl in [1.0] * 40 + [0.0] * 60:  # 40 runaway steps, then 60 tiny ones
        lr = step(lr, jnp.asarray(kl))
        seen.append(float(lr))
    assert min(seen) == pytest.approx(1e-5) and max(seen) == pytest.approx(1e-2)
    assert seen[39] == pytest.approx(1e-5) and seen[-1] == pytest.approx(1e-2)
    # 1e-3 / 1.5^k reaches the floor after ceil(log(100) / log(1.5)) = 12 steps
    assert seen[10] > 1e-5 and seen[11] == pytest.approx(1e-5)


def test_exact_kl_of_two_normals() -> None:
    # one dimension: KL(N(0, 1) || N(1, 2)) = log 2 + (1 + 1) / 8 - 1/2 = 0.4431...
    kl = dist.kl_divergence(jnp.array([0.0]), jnp.array([1.0]), jnp.array([1.0]), jnp.array([2.0]))
    assert float(kl) == pytest.approx(np.log(2.0) + 2.0 / 8.0 - 0.5, rel=1e-6)
    same = dist.kl_divergence(jnp.ones((3, 4)), jnp.ones((3, 4)), jnp.ones((3, 4)),
                              jnp.ones((3, 4)))
    np.testing.assert_array_equal(np.asarray(same), 0.0)


def _update_batch(trainer, n: int, shift: float):
    """A batch of ``n`` samples whose rollout policy is the current one shifted by ``shift``
    in every pre-tanh mean (KL = 12 dims x shift^2 / (2 sigma^2))."""
    ts = trainer.init_state()
    env = trainer.env
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), n))
    obs_a, obs_c = state.obs["actor"], state.obs["critic"]
    norm = ts.normalizer
    mu, sigma = trainer.networks.policy(ts.params["actor"],
                                        trainer._normalize(norm, "actor", obs_a))
    u = mu + sigma * jax.random.normal(jax.random.PRNGKey(2), mu.shape)
    data = {
        "obs_actor": obs_a, "obs_critic": obs_c, "raw_action": u,
        "logp": dist.log_prob(mu + shift, sigma, u), "mu": mu + shift, "sigma": sigma,
        "advantages": jax.random.normal(jax.random.PRNGKey(3), (n,)),
        "returns": jax.random.normal(jax.random.PRNGKey(4), (n,)),
    }
    return ts, data


def _run_update(trainer, ts, data):
    """``Trainer._update`` on one device (its pmean over the mapped ``data`` axis of size 1)."""
    f = lambda p, o, lr, d: trainer._update(p, o, lr, ts.normalizer, d, jax.random.PRNGKey(5))
    lead = lambda t: jax.tree.map(lambda x: x[None], t)
    out = jax.vmap(f, axis_name=AXIS)(lead(ts.params), lead(ts.opt_state),
                                      lead(ts.learning_rate), lead(data))
    return jax.tree.map(lambda x: x[0], out)


def test_kl_early_stop_skips_every_step_of_a_high_kl_batch() -> None:
    env = PointMassEnv()
    cfg = toy_ppo_config(kl_early_stop=0.05)
    trainer = make_trainer(env, cfg)
    # shift 1.0 in all 2 dims, sigma ~1 at init -> KL ~ 2 x 1 / 2 = 1 >> 0.05
    ts, data = _update_batch(trainer, 256, shift=1.0)
    params, _, lr, metrics = _run_update(trainer, ts, data)
    assert float(metrics["losses/kl"]) > 0.5
    assert float(metrics["losses/early_stopped"]) == 1.0  # all E x M steps skipped
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(ts.params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # the same batch without the stop moves the parameters
    free = make_trainer(env, dataclasses.replace(cfg, kl_early_stop=0.0))
    moved, _, _, m_free = _run_update(free, ts, data)
    assert float(m_free["losses/early_stopped"]) == 0.0
    assert any(not np.array_equal(np.asarray(a), np.asarray(b))
               for a, b in zip(jax.tree.leaves(moved), jax.tree.leaves(ts.params), strict=True))
    # a batch from the current policy itself (KL 0 at the first step) is not stopped at once
    ts0, data0 = _update_batch(trainer, 256, shift=0.0)
    _, _, _, m0 = _run_update(trainer, ts0, data0)
    assert float(m0["losses/early_stopped"]) < 1.0


def test_adaptive_schedule_lowers_the_rate_on_a_high_kl_batch() -> None:
    cfg = toy_ppo_config(lr_schedule="adaptive_kl", learning_rate=1e-3)
    trainer = make_trainer(PointMassEnv(), cfg)
    ts, data = _update_batch(trainer, 256, shift=1.0)
    _, _, lr, _ = _run_update(trainer, ts, data)
    steps = cfg.num_updates_per_batch * cfg.num_minibatches  # 16 steps, each KL >> 0.02
    assert float(lr) == pytest.approx(max(1e-3 / 1.5**steps, 1e-5), rel=1e-5)


def test_staggered_first_episodes_are_uniform_over_the_time_limit() -> None:
    env = PointMassEnv(min_episode_steps=50, max_episode_steps=50)
    n = 20_000
    states = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), n))
    staggered = jax.vmap(env.stagger)(states, jax.random.split(jax.random.PRNGKey(1), n))
    limits = np.asarray(staggered.time_limit)
    assert limits.min() == 1 and limits.max() == 50
    counts = np.bincount(limits, minlength=51)[1:]  # 50 bins of expected 400
    chi2 = float(np.sum((counts - n / 50) ** 2 / (n / 50)))
    assert chi2 < 90.0  # chi-square, 49 dof: p(> 90) ~ 3e-4
    assert abs(limits.mean() - 25.5) < 3 * np.sqrt((50**2 - 1) / 12 / n)


def test_trainer_staggers_only_when_asked() -> None:
    env = PointMassEnv(min_episode_steps=50, max_episode_steps=50)
    on = make_trainer(env, toy_ppo_config(stagger_start=True)).init_state()
    off = make_trainer(env, toy_ppo_config(stagger_start=False)).init_state()
    assert np.all(np.asarray(off.env_state.time_limit) == 50)
    limits = np.asarray(on.env_state.time_limit)
    assert limits.min() >= 1 and limits.max() <= 50 and len(np.unique(limits)) > 20
    # everything else of the first state is the same
    np.testing.assert_array_equal(np.asarray(on.env_state.pos), np.asarray(off.env_state.pos))


def test_final_values_only_where_done_give_bitwise_the_same_gae() -> None:
    """The trainer's next values (V(final_obs) only in steps where an episode ended, else
    V(obs_{t+1}) of the next step) against V(final_obs_t) evaluated at every step, over a real
    toy rollout with resets: bitwise equal next values, so bitwise equal GAE."""
    env = PointMassEnv(min_episode_steps=4, max_episode_steps=9)
    trainer = make_trainer(env, toy_ppo_config())
    ts = trainer.init_state()
    value = jax.jit(lambda o: trainer._value(ts.params, ts.normalizer, o))
    final_values = jax.jit(lambda o, d: trainer._final_values(ts.params, ts.normalizer, o, d))
    step = jax.jit(jax.vmap(env.step))
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(7), 64))
    key = jax.random.PRNGKey(8)
    vals, finals, every, dones, truncs = [], [], [], [], []
    for _ in range(20):
        key, k = jax.random.split(key)
        vals.append(value(s.obs["critic"]))
        s = step(s, jax.random.uniform(k, (64, 2), minval=-1, maxval=1))
        finals.append(final_values(s.final_obs["critic"], s.done))
        every.append(value(s.final_obs["critic"]))
        dones.append(s.done)
        truncs.append(s.truncation)
    values, final, done = jnp.stack(vals), jnp.stack(finals), jnp.stack(dones)  # [T, B]
    trunc = jnp.stack(truncs)
    n_done = np.asarray(done).sum(-1)
    assert (n_done == 0).any() and (n_done > 0).any()  # both kinds of steps occur
    ours = next_values(values, final, done, value(s.obs["critic"]))  # the trainer's GAE input
    np.testing.assert_array_equal(np.asarray(ours), np.asarray(jnp.stack(every)))
    a = gae(jnp.ones_like(values), values, ours, done, trunc, 0.99, 0.8)
    b = gae(jnp.ones_like(values), values, jnp.stack(every), done, trunc, 0.99, 0.8)
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))


def test_timeout_bootstraps_from_the_final_value() -> None:
    """GAE inputs of the trainer: where done, the next value is V(final_obs) of that step;
    elsewhere V(obs_{t+1}) of the next step (the same state, final_obs = obs_{t+1})."""
    env = PointMassEnv(min_episode_steps=3, max_episode_steps=3)
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 4))
    step = jax.jit(jax.vmap(env.step))
    s1 = step(s, jnp.zeros((4, 2)))
    s2 = step(s1, jnp.zeros((4, 2)))
    np.testing.assert_array_equal(np.asarray(s1.done), 0.0)
    # not done: the step's final_obs is the obs the next rollout step evaluates V on
    np.testing.assert_array_equal(np.asarray(s1.final_obs["critic"]), np.asarray(s1.obs["critic"]))
    s3 = step(s2, jnp.zeros((4, 2)))  # the 3rd step times out
    assert np.all(np.asarray(s3.truncation) == 1.0)
    assert not np.allclose(np.asarray(s3.final_obs["critic"]), np.asarray(s3.obs["critic"]))
    # hand values: values [T=3, B=1] = V(obs_t) = 1, 2, 3; V(obs_T) = 9 (a new episode);
    # V(final_obs_2) = 4 (the truncated state). r = 0, gamma 0.5, lambda 1.
    values = jnp.array([[1.0], [2.0], [3.0]])
    final = jnp.array([[0.0], [0.0], [4.0]])
    done = jnp.array([[0.0], [0.0], [1.0]])
    next_value = next_values(values, final, done, jnp.array([9.0]))
    np.testing.assert_array_equal(np.asarray(next_value)[:, 0], [2.0, 3.0, 4.0])
    adv, _ = gae(jnp.zeros((3, 1)), values, next_value, done, done, 0.5, 1.0)
    # delta_2 = 0 + 0.5 * 4 - 3 = -1; delta_1 = 0.5 * 3 - 2 = -0.5; delta_0 = 0.5 * 2 - 1 = 0
    # A_2 = -1, A_1 = -0.5 + 0.5 * -1 = -1, A_0 = 0 + 0.5 * -1 = -0.5
    np.testing.assert_allclose(np.asarray(adv)[:, 0], [-0.5, -1.0, -1.0], rtol=1e-6)


def test_fixed_rate_and_logged_schedule_metrics(tmp_path) -> None:
    res = train(PointMassEnv(), toy_ppo_config(total_env_steps=2 * 1024), tmp_path / "fixed",
                progress=False)
    for row in res.history:
        assert row["train/learning_rate"] == pytest.approx(1e-3)
        assert row["losses/kl"] >= 0 and row["losses/early_stopped"] == 0.0
        assert "losses/entropy" in row and "losses/clip_frac" in row


def test_health_warning_fires_outside_the_band_and_is_rate_limited() -> None:
    h = UpdateHealth(toy_ppo_config(warn_kl=0.1, warn_clip_frac=0.5))
    assert h.check(1, {"losses/approx_kl": 0.05, "losses/clip_frac": 0.2}) is None
    msg = h.check(2, {"losses/approx_kl": 0.9, "losses/clip_frac": 0.97})
    assert msg is not None and "iteration 2" in msg and "approx KL 0.9 > 0.1" in msg
    assert "clip fraction 0.97 > 0.5" in msg and "\n" not in msg
    assert h.check(3, {"losses/approx_kl": 0.9, "losses/clip_frac": 0.1}) is None  # limited
    later = h.check(2 + WARN_EVERY, {"losses/approx_kl": float("nan")})
    assert later is not None and "1 more since iteration 2" in later


def test_several_iterations_per_dispatch_log_every_iteration(tmp_path) -> None:
    """3 iterations as dispatches of 2 + 1: the same rows (iteration, env steps, losses) and
    the same final parameters as one iteration per dispatch; a checkpoint at the end."""
    one = train(PointMassEnv(), toy_ppo_config(total_env_steps=3 * 1024), tmp_path / "one",
                progress=False)
    two = train(PointMassEnv(), toy_ppo_config(total_env_steps=3 * 1024,
                                               iterations_per_dispatch=2),
                tmp_path / "two", progress=False)
    assert [r["iteration"] for r in two.history] == [1, 2, 3]
    assert [r["env_steps"] for r in two.history] == [1024, 2048, 3072]
    for a, b in zip(one.history, two.history, strict=True):
        for k in ("losses/value", "losses/policy", "train/reward", "losses/kl"):
            assert a[k] == pytest.approx(b[k], rel=1e-5, abs=1e-7), k
    for x, y in zip(jax.tree.leaves(one.state.params), jax.tree.leaves(two.state.params),
                    strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    lines = (tmp_path / "two" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 3
    with pytest.raises(ValueError, match="multiple of iterations_per_dispatch"):
        toy_ppo_config(iterations_per_dispatch=4, checkpoint_every=6)
