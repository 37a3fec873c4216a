"""The overlapped loop (``PPOConfig.overlap``): its one-iteration policy lag rebuilt by hand
from the trainer's two programs, the rows it writes, and a bitwise resume across a drain."""

import json

import jax
import numpy as np
import pytest

from parkour.ppo import train
from parkour.ppo.trainer import make_trainer
from parkour.task.toy import PointMassEnv, toy_ppo_config

ITER = 1024  # env steps per iteration of the toy config


def _cfg(iterations: int, **kw):
    return toy_ppo_config(total_env_steps=iterations * ITER, overlap=True, keep_checkpoints=0,
                          **kw)


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("perf/sps", "time_s")} for r in rows]


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """3 overlapped iterations, checkpoints (drain points) every 2."""
    run = tmp_path_factory.mktemp("overlap") / "run"
    return train(PointMassEnv(), _cfg(3, checkpoint_every=2), run, progress=False)


def _assert_trees_equal(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_the_schedule_is_rollout_k_plus_1_beside_update_k(straight):
    """Rebuilt by hand: batch k + 1 is collected with the params batch k is updating
    (theta_{k-1}), except right after a drain point (the checkpoint at 2), where the pipeline
    restarts with the updated params; the result is the loop's, bit for bit."""
    tr = make_trainer(PointMassEnv(), _cfg(3, checkpoint_every=2))
    collect, learn = tr.make_collect(), tr.make_learn()
    s = tr.init_state()

    def rollout(s, params):
        env_state, episode, normalizer, key, pending, _, _ = collect(
            params, s.normalizer, s.env_state, s.episode, s.key)
        return s.replace(env_state=env_state, episode=episode, normalizer=normalizer,
                         key=key), pending

    def update(s, pending):
        params, opt_state, lr, finite, _ = learn(s.params, s.opt_state, s.learning_rate, pending)
        assert bool(finite)
        return s.replace(params=params, opt_state=opt_state, learning_rate=lr)

    theta0 = s.params
    s, b1 = rollout(s, theta0)
    s, b2 = rollout(s, theta0)       # beside update 1: collected with theta_0 (the lag)
    s = update(s, b1)                # theta_1
    s = update(s, b2)                # theta_2: drain point (checkpoint at 2), nothing beside
    s, b3 = rollout(s, s.params)     # the pipeline restarts with theta_2
    s = update(s, b3)                # theta_3: the end
    _assert_trees_equal(s.params, straight.state.params)
    _assert_trees_equal(s.normalizer, straight.state.normalizer)
    _assert_trees_equal(s.env_state, straight.state.env_state)
    assert int(straight.state.iteration) == 3


def test_rows_are_whole_iterations(straight):
    rows = straight.history
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert [r["env_steps"] for r in rows] == [ITER * i for i in range(1, 4)]
    for r in rows:  # every row has its rollout's and its update's metrics
        assert "train/episode_return" in r and "losses/kl" in r and r["perf/sps"] > 0


def test_resume_across_a_drain_is_bitwise(straight, tmp_path):
    run = tmp_path / "run"
    first = train(PointMassEnv(), _cfg(2, checkpoint_every=2), run, progress=False)
    second = train(PointMassEnv(), _cfg(3, checkpoint_every=2), run, resume=True,
                   progress=False)
    assert _strip(first.history + second.history) == _strip(straight.history)
    _assert_trees_equal(second.state, straight.state)
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]


def test_a_time_budget_drains_keeps_a_checkpoint_and_resumes_bitwise(straight, tmp_path):
    """``max_minutes`` under the overlap: past the budget (600 us) after iteration 1, the update
    of the rollout in flight is drained (row 2), the state of iteration 2 is checkpointed, and
    the run resumed without a budget ends as the straight run (a drain at a checkpoint, as at
    a periodic one)."""
    run = tmp_path / "run"
    first = train(PointMassEnv(), _cfg(3, checkpoint_every=2, max_minutes=1e-5), run,
                  progress=False)
    assert first.iterations == 2 and [r["iteration"] for r in first.history] == [1, 2]
    second = train(PointMassEnv(), _cfg(3, checkpoint_every=2), run, resume=True,
                   progress=False)
    assert _strip(first.history + second.history) == _strip(straight.history)
    _assert_trees_equal(second.state, straight.state)


def test_overlap_needs_one_iteration_per_dispatch():
    with pytest.raises(ValueError, match="overlap needs iterations_per_dispatch 1"):
        toy_ppo_config(overlap=True, iterations_per_dispatch=2)


def _gaussian_logpdf(u, mu, sigma):  # [N, A] -> [N]: sum_j log N(u_j; mu_j, sigma_j)
    return np.sum(-0.5 * ((u - mu) / sigma) ** 2 - np.log(sigma) - 0.5 * np.log(2 * np.pi), -1)


def test_the_proximal_clip_weights_the_lag_by_pi_prox_over_pi_behav():
    """``overlap_clip = "proximal"``: batch 2 is collected with theta_0 and updated from
    theta_1; its importance weight is min(pi_theta1(a) / pi_theta0(a), c), here recomputed as
    a ratio of Gaussian densities of the pre-tanh action (the tanh Jacobian is the same in both and
    cancels), and ``losses/lag_kl`` is the closed-form KL(pi_theta0 || pi_theta1). With no lag
    (batch 1, collected and updated from theta_0) every weight is 1 and the update is the
    behaviour-clip update."""
    tr = make_trainer(PointMassEnv(), _cfg(3, overlap_clip="proximal"))
    ref = make_trainer(PointMassEnv(), _cfg(3))
    collect, learn = tr.make_collect(), tr.make_learn()
    s = tr.init_state()
    theta0 = s.params
    out = collect(theta0, s.normalizer, s.env_state, s.episode, s.key)
    b1 = out[4]
    b2 = collect(theta0, out[2], out[0], out[1], out[3])[4]
    theta1, opt1, lr1, _, m1 = learn(theta0, s.opt_state, s.learning_rate, b1)
    np.testing.assert_allclose(float(m1["losses/is_weight_mean"]), 1.0, atol=1e-6)
    np.testing.assert_allclose(float(m1["losses/lag_kl"]), 0.0, atol=1e-9)
    ref_theta1 = ref.make_learn()(theta0, s.opt_state, s.learning_rate, b1)[0]
    for a, b in zip(jax.tree.leaves(theta1), jax.tree.leaves(ref_theta1), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)

    obs = tr._normalize(b2.normalizer, "actor", b2.data["obs_actor"])
    mu1, sigma1 = (np.asarray(x, np.float64) for x in tr.networks.policy(theta1["actor"], obs))
    mu0, sigma0 = (np.asarray(b2.data[k], np.float64) for k in ("mu", "sigma"))
    u = np.asarray(b2.data["raw_action"], np.float64)
    w = np.exp(_gaussian_logpdf(u, mu1, sigma1) - _gaussian_logpdf(u, mu0, sigma0))
    kl = np.mean(np.sum(np.log(sigma1 / sigma0)
                        + (sigma0**2 + (mu0 - mu1) ** 2) / (2 * sigma1**2) - 0.5, -1))
    assert kl > 1e-6 and np.std(w) > 1e-4  # the lag is there
    c = 1.01  # the truncation: min(w, c), a share of the weights above it
    assert 0 < np.mean(w > c) < 1
    m2 = make_trainer(PointMassEnv(), _cfg(3, overlap_clip="proximal", overlap_weight_max=c)
                      ).make_learn()(theta1, opt1, lr1, b2)[4]
    np.testing.assert_allclose(float(m2["losses/is_weight_mean"]), np.mean(np.minimum(w, c)),
                               rtol=1e-4)
    np.testing.assert_allclose(float(m2["losses/is_weight_truncated"]), np.mean(w > c),
                               atol=1e-6)
    np.testing.assert_allclose(float(m2["losses/lag_kl"]), kl, rtol=1e-3)


def test_the_behaviour_clip_logs_no_lag():
    m = make_trainer(PointMassEnv(), _cfg(1)).make_learn()
    tr = make_trainer(PointMassEnv(), _cfg(1))
    s = tr.init_state()
    pending = tr.make_collect()(s.params, s.normalizer, s.env_state, s.episode, s.key)[4]
    metrics = m(s.params, s.opt_state, s.learning_rate, pending)[4]
    assert "losses/kl" in metrics and "losses/lag_kl" not in metrics


def test_overlap_clip_is_checked():
    with pytest.raises(ValueError, match="overlap_clip must be one of behaviour, proximal"):
        toy_ppo_config(overlap_clip="lagged")
    with pytest.raises(ValueError, match="overlap_weight_max must be >= 1, got 0.5"):
        toy_ppo_config(overlap_weight_max=0.5)
