"""The 'fixed_then_adaptive_kl' schedule: fixed until a metric reaches its value, then the
adaptive-KL rate; checked against the fork it replaces (a fixed run continued by
``--init-from`` under 'adaptive_kl'), on resume, and with the overlapped loop."""

import json

import jax
import numpy as np
import pytest

from parkour.ppo import train
from parkour.task.toy import PointMassEnv, toy_ppo_config

ITER = 1024  # env steps per iteration of the toy config


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("perf/sps", "time_s")} for r in rows]


def _switching(**overrides):
    """Fixed for iterations 1-2 (row 2 has iteration 2 >= 2), adaptive from iteration 3."""
    return toy_ppo_config(lr_schedule="fixed_then_adaptive_kl", adaptive_from_metric="iteration",
                          adaptive_from=2.0, checkpoint_every=1, keep_checkpoints=0, **overrides)


def _same_state(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def switched(tmp_path_factory):
    """4 iterations that switch after the second."""
    run = tmp_path_factory.mktemp("switch") / "run"
    return train(PointMassEnv(), _switching(total_env_steps=4 * ITER), run, progress=False)


def test_the_switch_is_the_fork_to_adaptive_kl_bitwise(switched, tmp_path):
    """2 fixed iterations, then --init-from under 'adaptive_kl' (the recipe it replaces):
    the same rows and state bit for bit; the rate is 1e-3 through row 2 and moves after."""
    cfg = toy_ppo_config(total_env_steps=2 * ITER, checkpoint_every=2)
    parent = train(PointMassEnv(), cfg, tmp_path / "fixed", progress=False)
    adaptive = toy_ppo_config(lr_schedule="adaptive_kl", total_env_steps=4 * ITER)
    child = train(PointMassEnv(), adaptive, tmp_path / "fork", progress=False,
                  init_from=parent.run_dir)
    assert _strip(parent.history + child.history) == _strip(switched.history)
    _same_state(child.state, switched.state)
    lrs = [r["train/learning_rate"] for r in switched.history]
    assert lrs[:2] == [pytest.approx(1e-3)] * 2 and lrs[2] != pytest.approx(1e-3)


def test_a_switch_never_reached_is_the_fixed_rate(switched, tmp_path):
    fixed = train(PointMassEnv(), toy_ppo_config(total_env_steps=3 * ITER), tmp_path / "fixed",
                  progress=False)
    cfg = toy_ppo_config(lr_schedule="fixed_then_adaptive_kl", adaptive_from_metric="iteration",
                         adaptive_from=99.0, total_env_steps=3 * ITER)
    never = train(PointMassEnv(), cfg, tmp_path / "never", progress=False)
    assert _strip(never.history) == _strip(fixed.history)
    _same_state(never.state, fixed.state)


def test_a_resumed_run_stays_adaptive(switched, tmp_path):
    """Stopped after iteration 3 (switched at 2), resumed to 4: the rows say it switched, so
    it continues adaptive, as the uninterrupted run (a latch forgotten on resume fails)."""
    run = tmp_path / "run"
    first = train(PointMassEnv(), _switching(total_env_steps=3 * ITER), run, progress=False)
    second = train(PointMassEnv(), _switching(total_env_steps=4 * ITER), run, resume=True,
                   progress=False)
    assert _strip(first.history + second.history) == _strip(switched.history)
    _same_state(second.state, switched.state)


def test_the_overlapped_loop_switches_too(tmp_path):
    rows = train(PointMassEnv(), _switching(total_env_steps=4 * ITER, overlap=True),
                 tmp_path / "overlap", progress=False).history
    lrs = [r["train/learning_rate"] for r in rows]
    assert lrs[:2] == [pytest.approx(1e-3)] * 2 and lrs[2] != pytest.approx(1e-3)


def test_a_metric_the_rows_lack_is_one_clear_error(tmp_path):
    cfg = toy_ppo_config(lr_schedule="fixed_then_adaptive_kl", adaptive_from_metric="no/such",
                         total_env_steps=2 * ITER)
    with pytest.raises(ValueError, match="'no/such' is not a metric of this run"):
        train(PointMassEnv(), cfg, tmp_path / "bad", progress=False)
    with pytest.raises(ValueError, match="lr_schedule must be one of"):
        toy_ppo_config(lr_schedule="cosine")
    with pytest.raises(ValueError, match="adaptive_kl needs 0 < lr_min"):
        toy_ppo_config(lr_schedule="fixed_then_adaptive_kl", lr_min=1.0)
    assert json.dumps(toy_ppo_config().to_dict())  # the new fields serialize
