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


def test_overlap_needs_one_iteration_per_dispatch():
    with pytest.raises(ValueError, match="overlap needs iterations_per_dispatch 1"):
        toy_ppo_config(overlap=True, iterations_per_dispatch=2)
