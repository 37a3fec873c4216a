"""PPO for protocol envs (see ``parkour.ppo.protocol``): Table I networks, Table II config.

Main entry points::

    from parkour.ppo import PPOConfig, ppo_paper, ppo_cpu, train, load_policy
    result = train(env, ppo_cpu(), "runs/x")
    apply_fn, params, normalizer = load_policy("runs/x")
    action = apply_fn(params, normalizer, actor_obs)
"""

from parkour.ppo.checkpoint import CheckpointError, latest_checkpoint, list_checkpoints
from parkour.ppo.config import NetworkConfig, PPOConfig, ppo_cpu, ppo_paper
from parkour.ppo.losses import gae, ppo_loss_terms
from parkour.ppo.networks import PPONetworks, make_inference_fn, make_networks, param_count
from parkour.ppo.normalizer import RunningStats
from parkour.ppo.policy import load_policy
from parkour.ppo.protocol import Env, EnvState
from parkour.ppo.train import TrainResult, train
from parkour.ppo.trainer import Trainer, TrainState, make_trainer

__all__ = [
    "CheckpointError",
    "Env",
    "EnvState",
    "NetworkConfig",
    "PPOConfig",
    "PPONetworks",
    "RunningStats",
    "TrainResult",
    "TrainState",
    "Trainer",
    "gae",
    "latest_checkpoint",
    "list_checkpoints",
    "load_policy",
    "make_inference_fn",
    "make_networks",
    "make_trainer",
    "param_count",
    "ppo_cpu",
    "ppo_loss_terms",
    "ppo_paper",
    "train",
]
