"""PPO for protocol envs (see ``parkour.ppo.protocol``): Table I networks, Table II config.

Main entry points::

    from parkour.ppo import PPOConfig, ppo_paper, ppo_cpu, train, load_policy
    result = train(env, ppo_cpu(), "runs/x")
    apply_fn, params, normalizer = load_policy("runs/x")
    action = apply_fn(params, normalizer, actor_obs)
"""

import importlib
from typing import Any

_HOME: dict[str, str] = {
    "CheckpointError": "checkpoint", "latest_checkpoint": "checkpoint",
    "list_checkpoints": "checkpoint",
    "NetworkConfig": "config", "PPOConfig": "config", "ppo_cpu": "config", "ppo_paper": "config",
    "gae": "losses", "ppo_loss_terms": "losses",
    "PPONetworks": "networks", "make_inference_fn": "networks", "make_networks": "networks",
    "param_count": "networks",
    "RunningStats": "normalizer",
    "load_policy": "policy",
    "Env": "protocol", "EnvState": "protocol",
    "TrainResult": "loop", "train": "loop",
    "Trainer": "trainer", "TrainState": "trainer", "make_trainer": "trainer",
}
"""Module of each public name. They load on first use (PEP 562), so ``parkour.ppo.config``
and ``parkour.training.config`` import without JAX."""


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module 'parkour.ppo' has no attribute {name!r}")
    return getattr(importlib.import_module(f"parkour.ppo.{home}"), name)


__all__ = sorted(_HOME)
