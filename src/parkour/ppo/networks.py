"""Actor and critic networks of Table I (flax linen).

Each network has its OWN height encoder (no sharing):

    height [H] -> Dense(256) ELU -> Dense(128) ELU -> Dense(150)            (latent, no act.)
    x = concat(proprio [P], latent [150])                                  (skip enc. if H == 0)
    actor:  Dense(512) LayerNorm ELU -> Dense(256) ELU -> Dense(128) ELU -> Dense(2A)
    critic: Dense(512) ELU           -> Dense(256) ELU -> Dense(128) ELU -> Dense(1)

With Table I inputs the actor sees P = 45, H = 784 and the critic P = 53, H = 784; A = 12.
The actor's 2A outputs parameterize a tanh-squashed normal (see ``distribution.py``).
Observations are normalized (proprio part only) before the modules see them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn

from parkour.ppo import distribution as dist
from parkour.ppo.config import NetworkConfig
from parkour.ppo.normalizer import RunningStats, normalize

Params = Any  # a flax params pytree


class HeightEncoder(nn.Module):
    """Flat height map [..., H] -> latent [..., latent]."""

    hidden: Sequence[int]
    latent: int

    @nn.compact
    def __call__(self, h: jax.Array) -> jax.Array:
        for width in self.hidden:
            h = nn.elu(nn.Dense(width)(h))
        return nn.Dense(self.latent)(h)


class ObsMLP(nn.Module):
    """proprio + encoded height -> MLP -> head. Input [..., P + H], output [..., out_dim]."""

    proprio_dim: int
    height_dim: int
    encoder_hidden: Sequence[int]
    encoder_latent: int
    hidden: Sequence[int]
    layernorm: bool
    out_dim: int
    head_kernel_init: Callable = nn.initializers.lecun_normal()
    head_bias_init: Callable = nn.initializers.zeros_init()

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        proprio = obs[..., : self.proprio_dim]  # [..., P]
        if self.height_dim > 0:
            height = obs[..., self.proprio_dim : self.proprio_dim + self.height_dim]  # [..., H]
            latent = HeightEncoder(self.encoder_hidden, self.encoder_latent, name="encoder")(height)
            x = jnp.concatenate([proprio, latent], axis=-1)  # [..., P + latent]
        else:
            x = proprio
        for i, width in enumerate(self.hidden):
            x = nn.Dense(width, name=f"dense_{i}")(x)
            if i == 0 and self.layernorm:
                x = nn.LayerNorm(name="layernorm")(x)
            x = nn.elu(x)
        return nn.Dense(
            self.out_dim,
            kernel_init=self.head_kernel_init,
            bias_init=self.head_bias_init,
            name="head",
        )(x)


def _scaled_lecun(scale: float) -> Callable:
    return nn.initializers.variance_scaling(scale**2, "fan_in", "truncated_normal")


def _inverse_softplus(y: float) -> float:
    return float(np.log(np.expm1(y)))


@dataclass(frozen=True)
class PPONetworks:
    """The actor and critic modules plus the shapes they were built for."""

    actor: ObsMLP
    critic: ObsMLP
    obs_layout: dict[str, tuple[int, int]]
    action_size: int
    config: NetworkConfig

    def init(self, key: jax.Array) -> dict[str, Params]:
        """{"actor": params, "critic": params} for a fresh network."""
        k_actor, k_critic = jax.random.split(key)
        a_dim = sum(self.obs_layout["actor"])
        c_dim = sum(self.obs_layout["critic"])
        actor = self.actor.init(k_actor, jnp.zeros((1, a_dim), jnp.float32))["params"]
        critic = self.critic.init(k_critic, jnp.zeros((1, c_dim), jnp.float32))["params"]
        return {"actor": actor, "critic": critic}

    def policy(self, actor_params: Params, normalized_obs: jax.Array) -> tuple[jax.Array, ...]:
        """Normalized actor obs [..., A_obs] -> (mu [..., A], sigma [..., A])."""
        head = cast(jax.Array, self.actor.apply({"params": actor_params}, normalized_obs))
        return dist.split_params(head, self.config.min_scale)

    def value(self, critic_params: Params, normalized_obs: jax.Array) -> jax.Array:
        """Normalized critic obs [..., C_obs] -> V [...]."""
        v = cast(jax.Array, self.critic.apply({"params": critic_params}, normalized_obs))
        return v[..., 0]

    def make_inference_fn(self, *, deterministic: bool = True, std_eps: float = 1e-2,
                          obs_clip: float | None = None) -> Callable:
        """See :func:`make_inference_fn`."""
        return make_inference_fn(self, deterministic=deterministic, std_eps=std_eps,
                                 obs_clip=obs_clip)


def make_networks(
    obs_layout: dict[str, tuple[int, int]], action_size: int, config: NetworkConfig
) -> PPONetworks:
    """Build the Table I actor/critic for an env's ``obs_layout`` and ``action_size``."""
    a_p, a_h = obs_layout["actor"]
    c_p, c_h = obs_layout["critic"]
    actor = ObsMLP(
        proprio_dim=a_p,
        height_dim=a_h,
        encoder_hidden=tuple(config.encoder_hidden),
        encoder_latent=config.encoder_latent,
        hidden=tuple(config.actor_hidden),
        layernorm=config.actor_layernorm,
        out_dim=2 * action_size,
        head_kernel_init=_scaled_lecun(config.policy_head_init_scale),
        head_bias_init=_policy_bias_init(action_size, config),
    )
    critic = ObsMLP(
        proprio_dim=c_p,
        height_dim=c_h,
        encoder_hidden=tuple(config.encoder_hidden),
        encoder_latent=config.encoder_latent,
        hidden=tuple(config.critic_hidden),
        layernorm=config.critic_layernorm,
        out_dim=1,
    )
    return PPONetworks(
        actor=actor,
        critic=critic,
        obs_layout=dict(obs_layout),
        action_size=int(action_size),
        config=config,
    )


def _policy_bias_init(action_size: int, config: NetworkConfig) -> Callable:
    """Bias init of the actor head: 0 for the means, softplus^-1(init_std - min_scale) for the
    scales, so the initial pre-tanh std is ``init_std``."""
    scale_bias = _inverse_softplus(config.init_std - config.min_scale)

    def init(key: jax.Array, shape: tuple[int, ...], dtype: Any = jnp.float32) -> jax.Array:
        del key
        return jnp.concatenate(
            [jnp.zeros((action_size,), dtype), jnp.full((action_size,), scale_bias, dtype)]
        ).reshape(shape)

    return init


def make_inference_fn(
    networks: PPONetworks, *, deterministic: bool = True, std_eps: float = 1e-2,
    obs_clip: float | None = None,
) -> Callable:
    """Return ``policy(params, normalizer, actor_obs, key=None) -> action``.

    ``params`` are the ACTOR params, ``normalizer`` the actor :class:`RunningStats`,
    ``actor_obs`` [..., A_obs] raw (unnormalized) actor observations. Deterministic:
    c tanh(mu / c) (c = ``config.action_bound``);
    otherwise a sample (``key`` required). Pure, so it can be jitted or exported.
    """

    bound = networks.config.action_bound

    def policy(
        params: Params, normalizer: RunningStats, actor_obs: jax.Array, key: jax.Array | None = None
    ) -> jax.Array:
        mu, sigma = networks.policy(params, normalize(normalizer, actor_obs, std_eps, obs_clip))
        if deterministic:
            return dist.mode(mu, bound)
        if key is None:
            raise ValueError("a stochastic policy needs a PRNG key")
        return dist.squash(dist.sample_raw(key, mu, sigma), bound)

    return policy


def param_count(params: Params) -> int:
    """Total number of scalars in a params pytree."""
    return int(sum(np.prod(x.shape) for x in jax.tree.leaves(params)))
