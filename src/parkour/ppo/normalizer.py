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


def batch_moments(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Mean [P] and population variance [P] over all leading axes of ``x`` [..., P]."""
    x = x.reshape(-1, x.shape[-1]).astype(jnp.float32)  # [N, P]
    mean = jnp.mean(x, axis=0)  # [P]
    var = jnp.mean(jnp.square(x - mean), axis=0)  # [P]
    return mean, var


def combine_moments(means: jax.Array, variances: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The moments of the union of D equally-sized batches from theirs [D, P] each:

        mean = mean_d(mean_d)        var = mean_d(var_d) + mean_d((mean_d - mean)^2)

    (each device's variance is taken around its own mean, for accuracy)."""
    mean = jnp.mean(means, axis=0)  # [P]
    return mean, jnp.mean(variances + jnp.square(means - mean), axis=0)


def merge_batch(stats: RunningStats, mean_b: jax.Array, var_b: jax.Array,
                n_b: jax.Array) -> RunningStats:
    """Merge a batch of ``n_b`` samples with moments (``mean_b``, ``var_b``) [P] (Chan et al.):

        n = n_0 + n_b,  w = n_b / n,  d = mean_b - mean_0
        mean = mean_0 + w d,  var = (1 - w) var_0 + w var_b + w (1 - w) d^2
    """
    n = stats.count + n_b
    w = n_b / n
    delta = mean_b - stats.mean
    mean = stats.mean + w * delta
    var = (1.0 - w) * stats.var + w * var_b + w * (1.0 - w) * jnp.square(delta)
    return RunningStats(mean=mean, var=var, count=n)


def update_stats(stats: RunningStats, x: jax.Array) -> RunningStats:
    """Merge the batch ``x`` [..., P] (:func:`merge_batch` of its :func:`batch_moments`)."""
    mean_b, var_b = batch_moments(x)
    return merge_batch(stats, mean_b, var_b, jnp.float32(x.size // x.shape[-1]))


def normalize(stats: RunningStats, obs: jax.Array, std_eps: float,
              clip: float | None = None) -> jax.Array:
    """Normalize the first P entries of ``obs`` [..., P + H], each bounded to +-``clip``
    (None: unbounded); the rest (the height map) passes through."""
    p = stats.mean.shape[-1]
    proprio = (obs[..., :p] - stats.mean) / (jnp.sqrt(stats.var) + std_eps)  # [..., P]
    if clip is not None:
        proprio = jnp.clip(proprio, -clip, clip)
    return jnp.concatenate([proprio, obs[..., p:]], axis=-1)  # [..., P + H]
