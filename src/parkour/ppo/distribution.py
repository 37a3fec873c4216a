"""Bounded (scaled-tanh) diagonal normal policy distribution.

The actor head outputs ``2 * A`` numbers: ``mu`` (first A) and scale pre-activations ``s``
(last A). With the action bound ``c`` (:attr:`parkour.ppo.config.NetworkConfig.action_bound`)
the pre-squash sample and the action are

    sigma = softplus(s) + min_scale
    u     = mu + sigma * eps,  eps ~ N(0, I)        # "raw" action, stored in the rollout
    a     = c * tanh(u / c)                         # env action in (-c, c)

``c * tanh(u / c)`` has slope 1 at u = 0, so for |u| << c the action is the Gaussian sample
itself, and only large outputs are bent toward the bound (a soft clip). ``c = 1`` is the plain
tanh squash (bitwise: u / 1 and 1 * t are exact in floating point).

Log-probability with the change of variables (exact, evaluated at the stored u, so no atanh is
needed); da/du = 1 - tanh(u / c)^2:

    log pi(a) = sum_i [ log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i / c)^2) ]
    log N(u; mu, sigma) = -0.5 ((u - mu) / sigma)^2 - log sigma - 0.5 log(2 pi)
    log(1 - tanh(x)^2)  = 2 (log 2 - x - softplus(-2x))            (stable form)

Entropy: the squashed distribution has no closed form. We use the identity
H[g(U)] = H[U] + E_U[ sum_i log g'(U_i) ] and estimate the expectation with ONE
reparameterized sample u = mu + sigma * eps per state:

    H_hat = sum_i [ 0.5 + 0.5 log(2 pi) + log sigma_i ] + sum_i log(1 - tanh(u_i / c)^2)

It is unbiased, and its gradient flows through mu and sigma.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def split_params(head: jax.Array, min_scale: float) -> tuple[jax.Array, jax.Array]:
    """Actor head [..., 2A] -> (mu [..., A], sigma [..., A])."""
    mu, s = jnp.split(head, 2, axis=-1)
    return mu, jax.nn.softplus(s) + min_scale


def squash(u: jax.Array, bound: float = 1.0) -> jax.Array:
    """The action a = c tanh(u / c) in (-c, c) of a raw sample u. [..., A]."""
    return bound * jnp.tanh(u / bound)


def log_abs_det_jacobian(u: jax.Array, bound: float = 1.0) -> jax.Array:
    """log(da/du) = log(1 - tanh(u / c)^2) elementwise, stable for large |u|. [..., A]."""
    x = u / bound
    return 2.0 * (math.log(2.0) - x - jax.nn.softplus(-2.0 * x))


def sample_raw(key: jax.Array, mu: jax.Array, sigma: jax.Array) -> jax.Array:
    """Pre-squash sample u = mu + sigma * eps. [..., A]."""
    return mu + sigma * jax.random.normal(key, mu.shape, mu.dtype)


def log_prob(mu: jax.Array, sigma: jax.Array, u: jax.Array, bound: float = 1.0) -> jax.Array:
    """log pi(c tanh(u / c)) summed over the action axis. [..., A] -> [...]."""
    z = (u - mu) / sigma
    log_normal = -0.5 * jnp.square(z) - jnp.log(sigma) - _HALF_LOG_2PI  # [..., A]
    return jnp.sum(log_normal - log_abs_det_jacobian(u, bound), axis=-1)


def entropy(mu: jax.Array, sigma: jax.Array, eps: jax.Array, bound: float = 1.0) -> jax.Array:
    """One-sample entropy estimate of c tanh(N(mu, sigma) / c) with standard-normal noise
    ``eps``. [..., A] -> [...]."""
    normal_entropy = 0.5 + _HALF_LOG_2PI + jnp.log(sigma)  # [..., A]
    u = mu + sigma * eps
    return jnp.sum(normal_entropy + log_abs_det_jacobian(u, bound), axis=-1)


def mode(mu: jax.Array, bound: float = 1.0) -> jax.Array:
    """Deterministic action c tanh(mu / c) (the median of the squashed distribution)."""
    return squash(mu, bound)


def kl_divergence(
    mu_old: jax.Array, sigma_old: jax.Array, mu_new: jax.Array, sigma_new: jax.Array
) -> jax.Array:
    """KL(old || new) of two diagonal normals, summed over the action axis. [..., A] -> [...].

    KL = sum_i [ log(s_new / s_old) + (s_old^2 + (mu_old - mu_new)^2) / (2 s_new^2) - 1/2 ]

    The squash is a bijection, so this is also the KL of the squashed policies (exact, no sample).
    """
    var_new = jnp.square(sigma_new)
    kl = (jnp.log(sigma_new / sigma_old)
          + (jnp.square(sigma_old) + jnp.square(mu_old - mu_new)) / (2.0 * var_new) - 0.5)
    return jnp.sum(kl, axis=-1)
