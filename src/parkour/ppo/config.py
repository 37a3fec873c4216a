"""PPO and network configuration (frozen dataclasses; field docstrings are read by tyro).

``ppo_paper()`` is Table II of the paper; ``ppo_cpu()`` is a small setting for a 2-core CPU.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from parkour.common import checks

MAX_ENVS = 2**24
"""Upper bound of num_envs (16.7M; far above any GPU's memory, and every count stays int32)."""


@dataclass(frozen=True)
class NetworkConfig:
    """Actor/critic sizes (defaults = Table I)."""

    encoder_hidden: tuple[int, ...] = (256, 128)
    """Hidden widths of each height-map encoder (Dense + ELU each)."""
    encoder_latent: int = 150
    """Output width of the height encoder (last Dense, no activation)."""
    actor_hidden: tuple[int, ...] = (512, 256, 128)
    """Hidden widths of the actor MLP after the concat (Dense + ELU each)."""
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    """Hidden widths of the critic MLP after the concat (Dense + ELU each)."""
    actor_layernorm: bool = True
    """LayerNorm between the first actor Dense and its ELU (Table I: actor only)."""
    critic_layernorm: bool = False
    """LayerNorm between the first critic Dense and its ELU (Table I: no)."""
    min_scale: float = 1e-3
    """Pre-tanh std = softplus(x) + min_scale."""
    init_std: float = 1.0
    """Pre-tanh std at initialization (sets the bias of the scale half of the actor head)."""
    policy_head_init_scale: float = 0.01
    """Multiplier of the actor head's kernel init, so initial means are near 0."""
    action_bound: float = 1.0
    """Bound c of the actions: a = c * tanh(u / c) in (-c, c) for the Gaussian sample u
    (``distribution.py``), so eq. 1's joint targets stay within q_nom +- action_scale * c (and
    inside the joint ranges, which clamp them). 1.0: the plain tanh squash (Brax's), targets
    within +- 0.3 rad at s = 0.3, which caps a front foot's lift at 10.6 cm (docs/results.md);
    the ``climb`` preset uses 4.0 (+- 1.2 rad, Extreme Parkour's bound)."""

    def __post_init__(self) -> None:
        """Every value checked on construction (``parkour.common.checks``)."""
        checks.require_finite(self)
        checks.positive(self, "min_scale", "action_bound")
        checks.non_negative(self, "policy_head_init_scale")
        for name in ("encoder_hidden", "actor_hidden", "critic_hidden"):
            widths = getattr(self, name)
            if any(int(w) <= 0 for w in widths):
                raise ValueError(f"network.{name} must hold positive widths, got {widths}")
        if len(self.actor_hidden) == 0 or len(self.critic_hidden) == 0:
            raise ValueError("network.actor_hidden and network.critic_hidden must be non-empty")
        if self.encoder_latent <= 0:
            raise ValueError(f"network.encoder_latent must be > 0, got {self.encoder_latent}")
        if self.min_scale <= 0:
            raise ValueError(f"network.min_scale must be > 0, got {self.min_scale}")
        if self.init_std <= self.min_scale:
            raise ValueError(
                f"network.init_std ({self.init_std}) must exceed min_scale ({self.min_scale})"
            )


LRSchedule = Literal["fixed", "adaptive_kl", "fixed_then_adaptive_kl"]
LR_SCHEDULES: tuple[str, ...] = get_args(LRSchedule)
"""The values of ``PPOConfig.lr_schedule``."""
OverlapClip = Literal["behaviour", "proximal"]
OVERLAP_CLIPS: tuple[str, ...] = get_args(OverlapClip)
"""The values of ``PPOConfig.overlap_clip``."""


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (defaults = Table II of the paper)."""

    num_envs: int = 8000
    """Parallel environments (split evenly over the local devices)."""
    unroll_length: int = 60
    """Env steps per env per iteration; batch_size = num_envs * unroll_length."""
    num_minibatches: int = 10
    """Minibatches per epoch; minibatch_size = batch_size / num_minibatches."""
    num_updates_per_batch: int = 10
    """Epochs (passes over the batch) per iteration."""
    learning_rate: float = 4e-4
    """Adam step size: constant with ``lr_schedule='fixed'``, the initial one with
    'adaptive_kl'."""
    lr_schedule: LRSchedule = "fixed"
    """'fixed': the step size stays ``learning_rate`` (Table II). 'adaptive_kl': before each
    Adam step the exact KL(rollout policy || current policy) of the minibatch moves it, divided
    by ``lr_factor`` when KL > 2 desired_kl, multiplied by it when KL < desired_kl / 2, within
    [lr_min, lr_max] (rsl_rl's schedule, as legged_gym / IsaacLab / mjlab train; Brax's
    ADAPTIVE_KL). 'fixed_then_adaptive_kl': 'fixed' until an iteration's metrics row has
    ``adaptive_from_metric`` >= ``adaptive_from``, 'adaptive_kl' (from ``learning_rate``) from
    the next dispatch on; the switch holds (a resumed or forked run whose rows reached it
    continues adaptive)."""
    adaptive_from_metric: str = "curriculum/beta_mean"
    """The metrics-row entry that ends the fixed phase of 'fixed_then_adaptive_kl'."""
    adaptive_from: float = 0.5
    """The value of ``adaptive_from_metric`` at which 'fixed_then_adaptive_kl' turns adaptive
    (mean beta 0.5: where the fork to 'adaptive_kl' was measured to help, docs/results.md)."""
    desired_kl: float = 0.01
    """Target KL of the adaptive schedule (rsl_rl's default 0.01)."""
    lr_factor: float = 1.5
    """Multiplier of one adaptive step (rsl_rl: 1.5)."""
    lr_min: float = 1e-5
    """Lower bound of the adaptive step size (rsl_rl: 1e-5)."""
    lr_max: float = 1e-2
    """Upper bound of the adaptive step size (rsl_rl: 1e-2)."""
    kl_early_stop: float = 0.0
    """> 0: an epoch ends (its remaining Adam steps are skipped) as soon as the KL of the
    current policy to the rollout policy, measured on a minibatch before its step, exceeds this
    (the target-KL stop of Stable-Baselines3 / OpenAI Spinning Up, which use 1.5 x target);
    0: off."""
    warn_kl: float = 0.1
    """Print a warning when an iteration's mean approx KL exceeds this (0: never)."""
    warn_clip_frac: float = 0.5
    """Print a warning when an iteration's clip fraction exceeds this (0: never)."""
    stagger_start: bool = True
    """Draw the first episode's time limit of every env uniformly from 1 .. the full limit
    (legged_gym's random initial episode length), so the envs that survive do not all time out
    in the same iteration. Needs the env's optional ``stagger`` hook (ignored without it)."""
    adam_eps: float = 1e-8
    """Adam epsilon."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.8
    """GAE lambda."""
    entropy_cost: float = 7e-4
    """Weight of the entropy bonus (subtracted from the loss)."""
    clip_eps: float = 0.2
    """PPO ratio clipping epsilon."""
    vf_coef: float = 0.5
    """Value loss weight: loss_value = 0.5 * vf_coef * mean((V - R)^2)."""
    max_grad_norm: float = 1.0
    """Global gradient-norm clip (<= 0 disables it)."""
    normalize_advantages: bool = True
    """Normalize advantages to zero mean / unit std per minibatch (stats over all devices)."""
    total_env_steps: int = 3_000_000_000
    """Training budget in env steps; iterations = ceil(total_env_steps / batch_size)."""
    max_minutes: float | None = None
    """Training budget in minutes of the run's clock (``time_s`` of its metrics rows, which a
    resumed run continues; compiling is not counted): the run stops at the first iteration
    boundary at or past it, with a checkpoint and the policy, as at ``total_env_steps`` (the
    earlier of the two ends it). None: no time budget. ``--resume`` with a larger value goes
    on."""
    normalize_observations: bool = True
    """Running (Welford) normalization of the proprio part of the observations."""
    normalizer_std_eps: float = 1e-2
    """Normalized proprio = (x - mean) / (std + normalizer_std_eps)."""
    obs_clip: float | None = 100.0
    """Bound on the normalized proprio the networks see: clip(x_hat, -obs_clip, obs_clip)
    (None: unbounded). 100 standard deviations never binds on a physical state (training is
    bit-identical with and without it, docs/choices.md); it keeps a finite blow-up that gets
    past the env's non-physical-state guard from reaching the networks at ~1e7."""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    """Actor/critic sizes."""
    checkpoint_every: int = 100
    """Save a full training checkpoint every this many iterations (and at the end); 0: only
    at the end."""
    keep_checkpoints: int = 3
    """Keep this many most recent checkpoints (0 keeps all)."""
    eval_every: int = 0
    """Call the ``eval_fn`` given to ``train`` every this many iterations (0: never)."""
    seed: int = 0
    """Seed for network init, env resets and all sampling."""
    iterations_per_dispatch: int = 1
    """Iterations run by one call of the compiled train step (a scan; metrics still logged per
    iteration): fewer host round trips. checkpoint_every and eval_every must be multiples."""
    overlap: bool = False
    """Run the rollout of iteration k + 1 beside the update of iteration k, on two host threads
    (one-iteration policy lag: batch k + 1 is collected with the parameters that batch k is
    still updating, and PPO's ratio starts from that older policy). On a CPU the physics and
    the update then use both cores (``benchmarks/iteration_profile.py``); the pipeline is
    drained (the pending update run alone) before every checkpoint, evaluation and the end, so
    a checkpoint holds a plain TrainState. Needs ``iterations_per_dispatch`` 1
    (docs/choices.md, "Overlapped rollout and update")."""
    overlap_clip: OverlapClip = "behaviour"
    """With ``overlap``, which policy PPO's clip is centred on. ``behaviour``: the one that
    collected the batch (one update older than the update's start). ``proximal``: the decoupled
    objective (Hilton et al. 2021), where the clip and the KL of the adaptive rate are taken
    around the parameters the update starts from, and the lag is carried by an importance
    weight w = pi_prox / pi_behav, truncated at ``overlap_weight_max`` (``parkour.ppo.losses``);
    ``losses/lag_kl`` logs KL(pi_behav || pi_prox). Without ``overlap`` the two coincide."""
    overlap_weight_max: float = 2.0
    """Truncation c of the proximal clip's importance weight, w = min(pi_prox / pi_behav, c)
    (V-trace truncates at 1). Untruncated, the weights of one climb run reached 656 (the median
    of the per-batch maximum 5); the share cut is logged as ``losses/is_weight_truncated``."""

    # --- derived sizes -------------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        """Transitions per iteration (all devices)."""
        return self.num_envs * self.unroll_length

    @property
    def minibatch_size(self) -> int:
        """Transitions per gradient step (all devices)."""
        return self.batch_size // self.num_minibatches

    @property
    def num_iterations(self) -> int:
        """Iterations needed to reach ``total_env_steps`` (rounded up)."""
        return -(-self.total_env_steps // self.batch_size)

    def __post_init__(self) -> None:
        """Every value checked on construction (``parkour.common.checks``); what also needs
        the device count is :meth:`check_devices`."""
        checks.require_finite(self)
        checks.int_between(self, "num_envs", 1, MAX_ENVS)
        checks.int_between(self, "unroll_length", 1, 1_000_000)
        checks.int_between(self, "num_minibatches", 1, 1_000_000)
        checks.int_between(self, "num_updates_per_batch", 1, 1_000_000)
        checks.int_between(self, "total_env_steps", 1, 2**53)
        if self.max_minutes is not None:
            checks.positive(self, "max_minutes")
        checks.int_between(self, "seed", 0, 2**32 - 1)
        for name in ("checkpoint_every", "keep_checkpoints", "eval_every"):
            checks.int_between(self, name, 0, checks.INT32_MAX)
        checks.int_between(self, "iterations_per_dispatch", 1, 100_000)
        for name in ("checkpoint_every", "eval_every"):
            if getattr(self, name) % self.iterations_per_dispatch:
                raise ValueError(f"{name} ({getattr(self, name)}) must be a multiple of "
                                 f"iterations_per_dispatch ({self.iterations_per_dispatch})")
        if self.overlap and self.iterations_per_dispatch != 1:
            raise ValueError(f"overlap needs iterations_per_dispatch 1, got "
                             f"{self.iterations_per_dispatch}")
        if self.batch_size > checks.INT32_MAX:
            raise ValueError(f"batch_size = num_envs * unroll_length = {self.batch_size} exceeds "
                             f"2^31 - 1")
        checks.positive(self, "adam_eps")
        checks.non_negative(self, "desired_kl", "lr_min", "lr_max", "lr_factor")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got "
                             f"{self.lr_schedule!r}")
        if not self.overlap_weight_max >= 1.0:
            raise ValueError(f"overlap_weight_max must be >= 1, got {self.overlap_weight_max}")
        if self.overlap_clip not in OVERLAP_CLIPS:
            raise ValueError(f"overlap_clip must be one of {', '.join(OVERLAP_CLIPS)}, got "
                             f"{self.overlap_clip!r}")
        if self.lr_schedule == "fixed_then_adaptive_kl" and not self.adaptive_from_metric:
            raise ValueError("fixed_then_adaptive_kl needs an adaptive_from_metric")
        if self.lr_schedule != "fixed":
            if not 0 < self.lr_min <= self.learning_rate <= self.lr_max:
                raise ValueError(
                    f"adaptive_kl needs 0 < lr_min <= learning_rate <= lr_max, got "
                    f"{self.lr_min}, {self.learning_rate}, {self.lr_max}"
                )
            if not self.desired_kl > 0 or not self.lr_factor > 1:
                raise ValueError(
                    f"adaptive_kl needs desired_kl > 0 and lr_factor > 1, got "
                    f"{self.desired_kl}, {self.lr_factor}"
                )
        if not self.kl_early_stop >= 0:
            raise ValueError(f"kl_early_stop must be >= 0 (0: off), got {self.kl_early_stop}")
        if not (self.warn_kl >= 0 and self.warn_clip_frac >= 0):
            raise ValueError("warn_kl and warn_clip_frac must be >= 0 (0: never warn)")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError(f"gae_lambda must be in [0, 1], got {self.gae_lambda}")
        if not self.clip_eps > 0:
            raise ValueError(f"clip_eps must be > 0, got {self.clip_eps}")
        if self.vf_coef < 0 or self.entropy_cost < 0:
            raise ValueError("vf_coef and entropy_cost must be >= 0")
        if self.normalizer_std_eps < 0:
            raise ValueError(f"normalizer_std_eps must be >= 0, got {self.normalizer_std_eps}")
        if self.obs_clip is not None and not (math.isfinite(self.obs_clip) and self.obs_clip > 0):
            raise ValueError(f"obs_clip must be a finite number > 0 (or None), got "
                             f"{self.obs_clip}")
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"batch_size = num_envs * unroll_length = {self.num_envs} * "
                f"{self.unroll_length} = {self.batch_size} is not divisible by "
                f"num_minibatches = {self.num_minibatches}"
            )

    def check_devices(self, num_devices: int) -> PPOConfig:
        """Raise ``ValueError`` with a clear message if the config cannot be split evenly over
        ``num_devices`` devices (known only where the trainer is built); returns self."""
        if num_devices <= 0:
            raise ValueError(f"num_devices must be >= 1, got {num_devices}")
        if self.num_envs % num_devices:
            raise ValueError(
                f"num_envs = {self.num_envs} is not divisible by the number of devices "
                f"({num_devices}); the env batch is split evenly over devices"
            )
        local_batch = self.num_envs // num_devices * self.unroll_length
        if local_batch % self.num_minibatches:
            raise ValueError(
                f"the per-device batch (num_envs / devices * unroll_length = {local_batch}) is not "
                f"divisible by num_minibatches = {self.num_minibatches}"
            )
        return self

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists) plus the derived sizes."""
        d = dataclasses.asdict(self)
        d["derived"] = {
            "batch_size": self.batch_size,
            "minibatch_size": self.minibatch_size,
            "num_iterations": self.num_iterations,
        }
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PPOConfig:
        """Inverse of :meth:`to_dict` (ignores ``derived`` and unknown keys raise)."""
        d = dict(d)
        d.pop("derived", None)
        net = d.pop("network", {})
        net = {k: tuple(v) if isinstance(v, list) else v for k, v in net.items()}
        return cls(network=NetworkConfig(**net), **d)


# Fields that may differ between a run and its resumption (they do not change the math of an
# iteration).
RESUMABLE_FIELDS = frozenset(
    {"total_env_steps", "max_minutes", "checkpoint_every", "keep_checkpoints", "eval_every",
     "warn_kl", "warn_clip_frac", "iterations_per_dispatch"}
)


def ppo_paper() -> PPOConfig:
    """Table II: 8000 envs x 60 steps = 480,000 per batch, 10 minibatches of 48,000,
    10 epochs, Adam 4e-4, gamma 0.99, lambda 0.8, entropy 7e-4, clip 0.2, 3e9 env steps."""
    return PPOConfig(
        num_envs=8000,
        unroll_length=60,
        num_minibatches=10,
        num_updates_per_batch=10,
        learning_rate=4e-4,
        gamma=0.99,
        gae_lambda=0.8,
        entropy_cost=7e-4,
        clip_eps=0.2,
        vf_coef=0.5,
        max_grad_norm=1.0,
        total_env_steps=3_000_000_000,
        network=NetworkConfig(),
    )


def ppo_cpu() -> PPOConfig:
    """A 2-core-CPU setting with the Table I network: 128 envs x 24 steps = 3,072 per batch,
    2 minibatches of 1,536, 4 epochs (8 Adam steps per iteration), 600 iterations (1.84M steps).
    The ``cpu`` preset (``parkour.training.config.preset``) narrows it to 64 envs, 300k env steps
    and
    the entropy bonus ``CPU_ENTROPY_COST``; the figures below are of this base.

    Measured on the shared 2-core dev machine (``benchmarks/train_throughput.py``, toy point
    mass with a 784-entry height map so the encoders have Table I inputs): 0.95-1.8 s per
    iteration depending on load, 88-94% of it in the update (one Adam step of the Table I nets
    on 1,536 samples: 0.10-0.21 s). 600 iterations are ~10 min of update time on an idle
    machine; the toy env reaches its learning threshold after ~10 iterations with this config.
    A real MJX env on CPU adds its own stepping cost: with ``parkour.task.env.BoxClimbEnv`` the same
    benchmark gave 1.8k env-only steps/s and 3.1 s per iteration (37% in the update), so this
    budget is ~30 min there; ~190 iterations (~580k steps) fit in 10 min.
    """
    return PPOConfig(
        num_envs=128,
        unroll_length=24,
        num_minibatches=2,
        num_updates_per_batch=4,
        learning_rate=4e-4,
        total_env_steps=600 * 128 * 24,
        checkpoint_every=50,
        network=NetworkConfig(),
    )
