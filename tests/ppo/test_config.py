"""Config presets (Table II) and validation messages."""

import dataclasses

import pytest

from parkour.ppo import NetworkConfig, PPOConfig, ppo_cpu, ppo_paper


def test_ppo_paper_is_table_ii():
    c = ppo_paper().check_devices(1)
    assert (c.num_envs, c.unroll_length) == (8000, 60)
    assert c.batch_size == 480_000  # 8000 * 60
    assert c.minibatch_size == 48_000 and c.num_minibatches == 10
    assert c.num_updates_per_batch == 10
    assert (c.learning_rate, c.gamma, c.gae_lambda) == (4e-4, 0.99, 0.8)
    assert (c.entropy_cost, c.clip_eps) == (7e-4, 0.2)
    assert c.total_env_steps == 3_000_000_000
    assert c.num_iterations == 6250  # 3e9 / 480,000
    assert c.network == NetworkConfig()
    assert c == PPOConfig()  # the defaults are the paper's


def test_ppo_cpu_is_valid_and_small():
    c = ppo_cpu().check_devices(2)
    assert c.num_envs <= 128 and c.batch_size % c.num_minibatches == 0


def test_round_trip_dict():
    c = ppo_cpu()
    assert PPOConfig.from_dict(c.to_dict()) == c


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(num_envs=10, unroll_length=3, num_minibatches=4), "not divisible by num_min"),
        (dict(gamma=1.5), "gamma"),
        (dict(num_envs=0), r"num_envs must be an integer in \[1, "),
        (dict(max_minutes=0.0), r"PPOConfig.max_minutes must be > 0, got 0.0"),
        (dict(max_minutes=float("inf")), r"max_minutes must be finite"),
    ],
)
def test_an_invalid_config_cannot_be_built(changes, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(PPOConfig(), **changes)


def test_an_invalid_network_cannot_be_built():
    with pytest.raises(ValueError, match="non-empty"):
        NetworkConfig(actor_hidden=())


@pytest.mark.parametrize(
    "changes, devices, message",
    [
        (dict(num_envs=8000), 3, "not divisible by the number of devices"),
        (dict(num_envs=4, unroll_length=3, num_minibatches=4), 2, "per-device batch"),
        (dict(), 0, "num_devices must be >= 1"),
    ],
)
def test_device_count_errors(changes, devices, message):
    cfg = dataclasses.replace(PPOConfig(), **changes)  # a valid config: only the split fails
    with pytest.raises(ValueError, match=message):
        cfg.check_devices(devices)


def test_the_presets():
    """``paper`` is Table II (entropy 7e-4); ``cpu`` is 64 envs x 24 steps (1,536 per batch,
    2 minibatches, 4 epochs), 300k env steps, and the lineages' entropy bonus 0.01."""
    from parkour.training.config import CLIMB_ACTION_BOUND, CPU_ENTROPY_COST, preset

    paper, cpu = preset("paper").ppo, preset("cpu").ppo.check_devices(1)
    table = ppo_paper()  # the paper bounds no action; the preset's c is the climbing one
    bound = dataclasses.replace(table.network, action_bound=CLIMB_ACTION_BOUND)
    assert paper.entropy_cost == 7e-4 and paper == dataclasses.replace(table, network=bound)
    assert paper.network.action_bound == 4.0 and table.network.action_bound == 1.0
    assert (cpu.num_envs, cpu.unroll_length, cpu.batch_size) == (64, 24, 1536)
    assert (cpu.num_minibatches, cpu.num_updates_per_batch) == (2, 4)
    assert cpu.total_env_steps == 300_000 and cpu.entropy_cost == CPU_ENTROPY_COST == 0.01
    # climb: fixed (Table II's rate) until mean beta 0.5, adaptive KL after; paper / cpu fixed
    climb = preset("climb").ppo
    assert (climb.lr_schedule, climb.adaptive_from_metric, climb.adaptive_from) == (
        "fixed_then_adaptive_kl", "curriculum/beta_mean", 0.5)
    assert paper.lr_schedule == cpu.lr_schedule == "fixed"
