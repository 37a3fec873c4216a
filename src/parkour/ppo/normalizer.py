"""Running mean/variance (Welford / Chan et al. parallel merge) for the proprio observations.

Only the first ``proprio_dim`` entries of an observation are normalized; the height map part is
passed through untouched.

Merge of the running stats (n_a, mean_a, var_a) with a batch (n_b, mean_b, var_b), all float32:

    n      = n_a + n_b
    w      = n_b / n
    delta  = mean_b - mean_a
    mean   = mean_a + w * delta
    var    = (1 - w) * var_a + w * var_b + w * (1 - w) * delta^2

(the population variance; identical to M2 / n of Welford's algorithm). Normalized value, bounded
(``PPOConfig.obs_clip``; None: unbounded):

    x_hat = clip((x - mean) / (sqrt(var) + std_eps), -obs_clip, obs_clip)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


class RunningStats(struct.PyTreeNode):
    """Running statistics of one observation's proprio part."""

    mean: jax.Array  # [P] float32
    var: jax.Array  # [P] float32, population variance
    count: jax.Array  # [] float32, number of samples merged so far


def init_stats(dim: int) -> RunningStats:
    """Empty stats (mean 0, var 1, count 0); the first merge replaces them."""
    return RunningStats(
        mean=jnp.zeros((dim,), jnp.float32),
        var=jnp.ones((dim,), jnp.float32),
        count=jnp.zeros((), jnp.float32),
    )


def init_normalizer(obs_layout: dict[str, tuple[int, int]]) -> dict[str, RunningStats]:
    """One :class:`RunningStats` per observation ("actor", "critic") over its proprio dims."""
    return {name: init_stats(proprio) for name, (proprio, _) in obs_layout.items()}


def batch_moments(x: jax.Array, axis_name: str | None = None) -> tuple[jax.Array, jax.Array]:
    """Mean and population variance over all leading axes of ``x`` [..., P].

    With ``axis_name`` the moments are over the union of all devices' equally-sized batches:
    mean = pmean(mean_d), E[x^2] = pmean(E_d[x^2]), var = E[x^2] - mean^2 (computed around the
    local mean for accuracy, then combined exactly as the merge above with equal weights).
    """
    x = x.reshape(-1, x.shape[-1]).astype(jnp.float32)  # [N, P]
    mean = jnp.mean(x, axis=0)  # [P]
    var = jnp.mean(jnp.square(x - mean), axis=0)  # [P]
    if axis_name is not None:
        g_mean = jax.lax.pmean(mean, axis_name)
        # var_total = mean_d(var_d) + mean_d((mean_d - g_mean)^2)
        var = jax.lax.pmean(var + jnp.square(mean - g_mean), axis_name)
        mean = g_mean
    return mean, var


def update_stats(
    stats: RunningStats, x: jax.Array, axis_name: str | None = None, num_devices: int = 1
) -> RunningStats:
    """Merge the batch ``x`` [..., P] (the local one of ``num_devices`` equal shards)."""
    n_b = jnp.float32(x.size // x.shape[-1] * num_devices)
    mean_b, var_b = batch_moments(x, axis_name)
    n = stats.count + n_b
    w = n_b / n
    delta = mean_b - stats.mean
    mean = stats.mean + w * delta
    var = (1.0 - w) * stats.var + w * var_b + w * (1.0 - w) * jnp.square(delta)
    return RunningStats(mean=mean, var=var, count=n)


def normalize(stats: RunningStats, obs: jax.Array, std_eps: float,
              clip: float | None = None) -> jax.Array:
    """Normalize the first P entries of ``obs`` [..., P + H], each bounded to +-``clip``
    (None: unbounded); the rest (the height map) passes through."""
    p = stats.mean.shape[-1]
    proprio = (obs[..., :p] - stats.mean) / (jnp.sqrt(stats.var) + std_eps)  # [..., P]
    if clip is not None:
        proprio = jnp.clip(proprio, -clip, clip)
    return jnp.concatenate([proprio, obs[..., p:]], axis=-1)  # [..., P + H]
