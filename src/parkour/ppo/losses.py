"""GAE and the PPO loss (pure functions over arrays; shapes in comments).

Notation per rollout step t (all [T, B]):
    r_t       reward of the step
    done_t    1 if the episode ended at t (terminated OR truncated)
    trunc_t   1 if it ended by time-out only
    term_t    = done_t * (1 - trunc_t)
    V_t       V(obs_t)
    V_{t+1}   the value of the state this step reached BEFORE the auto-reset, i.e. V(final_obs_t).
              (When done_t = 0, final_obs_t == obs_{t+1}; on a time-out it is the value of the
              truncated state, used to bootstrap; on a termination it is multiplied by 0.)

GAE(gamma, lambda), computed backwards with A_T = 0:
    delta_t = r_t + gamma * (1 - term_t) * V_{t+1} - V_t
    A_t     = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}
    R_t     = A_t + V_t                             (value target)

PPO loss on a minibatch (means over the minibatch):
    rho_t      = exp(log pi_new(a_t) - log pi_old(a_t))
    L_policy   = -mean( min(rho_t * A_t, clip(rho_t, 1 - eps, 1 + eps) * A_t) )
    L_value    = 0.5 * vf_coef * mean( (V_new(obs_t) - R_t)^2 )
    L_entropy  = -entropy_cost * mean( H_hat_t )
    L          = L_policy + L_value + L_entropy
The decoupled objective (the overlapped loop's ``PPOConfig.overlap_clip = "proximal"``; the
samples are pi_behav's, the clip is centred on pi_prox, the policy the update starts from):
    rho_t      = pi_new / pi_prox,   w_t = min(pi_prox / pi_behav, c)   (no gradient through w)
    L_policy   = -mean( w_t * min(rho_t * A_t, clip(rho_t, 1 - eps, 1 + eps) * A_t) )
    approx_kl  = mean( w_t * ((rho_t - 1) - log rho_t) )   (the estimator needs the weight too)
Diagnostics: approx_kl = mean((rho - 1) - log rho) (the non-negative "k3" estimator of
KL(old || new)), clip_frac = mean(|rho - 1| > eps).

Adaptive learning rate (``PPOConfig.lr_schedule = "adaptive_kl"``; rsl_rl's rule, which
legged_gym, IsaacLab and mjlab train with, and Brax's ADAPTIVE_KL option), with kl the exact
KL(rollout policy || current policy) of the minibatch before its Adam step:
    lr <- max(lr / factor, lr_min)   if kl > 2 * desired_kl
    lr <- min(lr * factor, lr_max)   if kl < desired_kl / 2
    lr unchanged                     otherwise
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp


def next_values(
    values: jax.Array,  # [T, B]  V(obs_t)
    final_values: jax.Array,  # [T, B]  V(final_obs_t) where done_t, else anything
    dones: jax.Array,  # [T, B]
    last_value: jax.Array,  # [B]  V(obs_T) of the state the rollout reached
) -> jax.Array:
    """V(final_obs_t) [T, B] for GAE: where an episode ended at t, the value of its final
    state; elsewhere final_obs_t = obs_{t+1}, whose value the next step already has:

        next_t = done_t ? V(final_obs_t) : V(obs_{t+1})     (V(obs_T) = last_value)
    """
    following = jnp.concatenate([values[1:], last_value[None]])  # [T, B]
    return jnp.where(dones > 0, final_values, following)


def gae(
    rewards: jax.Array,  # [T, B]
    values: jax.Array,  # [T, B]  V(obs_t)
    next_values: jax.Array,  # [T, B]  V(final_obs_t)
    dones: jax.Array,  # [T, B]
    truncations: jax.Array,  # [T, B]
    gamma: float,
    gae_lambda: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalized advantage estimation; returns (advantages [T, B], value targets [T, B])."""
    terminations = dones * (1.0 - truncations)  # [T, B]
    deltas = rewards + gamma * (1.0 - terminations) * next_values - values  # [T, B]
    continues = gamma * gae_lambda * (1.0 - dones)  # [T, B]

    def backward(next_adv: jax.Array,  # [B] = A_{t+1}
                 xs: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        delta_t, cont_t = xs
        adv_t = delta_t + cont_t * next_adv  # A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}
        return adv_t, adv_t

    _, advantages = jax.lax.scan(
        backward, jnp.zeros_like(values[0]), (deltas, continues), reverse=True
    )
    return advantages, advantages + values


def normalize_advantages(
    adv: jax.Array, pmean: Callable[[Any], Any] | None = None, eps: float = 1e-8
) -> jax.Array:
    """(A - mean) / (std + eps) over all of ``adv`` [N] (and over devices with ``pmean``, the
    trainer's mean over devices of a pytree: one reduction for both moments)."""
    mean = jnp.mean(adv)
    mean_sq = jnp.mean(jnp.square(adv))
    if pmean is not None:
        mean, mean_sq = pmean((mean, mean_sq))
    std = jnp.sqrt(jnp.maximum(mean_sq - jnp.square(mean), 0.0))
    return (adv - mean) / (std + eps)


def log_weight(
    logp_prox: jax.Array,  # [N] log pi_prox(a_t)
    logp_behav: jax.Array,  # [N] log pi_behav(a_t)
    weight_max: float,
) -> jax.Array:
    """log w_t = min(log pi_prox - log pi_behav, log c) [N]: the decoupled clip's truncated
    importance weight, in log space (exp of it never overflows: w <= c)."""
    return jnp.minimum(logp_prox - logp_behav, math.log(weight_max))


def decoupled_terms(
    logp_new: jax.Array,  # [N] log pi_new(a_t)
    logp_prox: jax.Array,  # [N] log pi_prox(a_t): the policy the update starts from
    logp_behav: jax.Array,  # [N] log pi_behav(a_t): the policy that sampled a_t
    advantages: jax.Array,  # [N]
    *,
    clip_eps: float,
    weight_max: float,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The decoupled objective per sample, in log space (module docstring):

        log w       = min(log pi_prox - log pi_behav, log c)          (no gradient)
        log (w rho) = min(log pi_new - log pi_behav, log rho + log c)
        objective   = min(w rho A, w clip(rho, 1 - eps, 1 + eps) A)
        k3          = w rho - w (1 + log rho)                           = w ((rho - 1) - log rho)

    An action rare under pi_prox makes rho = pi_new / pi_prox overflow while w underflows to 0
    (0 * inf = nan); w rho = pi_new / pi_behav is the synchronous loop's ratio and stays finite,
    and clip(rho) is taken on log rho, so neither the value nor its gradient meets an inf.
    Returns (objective [N], k3 [N], clipped [N] float)."""
    stop = jax.lax.stop_gradient
    log_c = math.log(weight_max)
    log_ratio = logp_new - logp_prox  # [N] log rho
    w = jnp.exp(stop(log_weight(logp_prox, logp_behav, weight_max)))  # [N] <= c
    w_ratio = jnp.exp(jnp.minimum(logp_new - stop(logp_behav), log_ratio + log_c))  # [N]
    lo, hi = math.log1p(-clip_eps), math.log1p(clip_eps)
    w_clipped = w * jnp.exp(jnp.clip(log_ratio, lo, hi))  # [N] w clip(rho)
    objective = jnp.minimum(w_ratio * advantages, w_clipped * advantages)
    k3 = stop(w_ratio - w * (1.0 + log_ratio))
    clipped = ((log_ratio < lo) | (log_ratio > hi)).astype(jnp.float32)
    return objective, k3, clipped


def ppo_loss_terms(
    logp_new: jax.Array,  # [N]
    logp_old: jax.Array,  # [N]
    advantages: jax.Array,  # [N] (already normalized if desired)
    values_new: jax.Array,  # [N]
    returns: jax.Array,  # [N]
    entropy: jax.Array,  # [N] entropy estimate per state
    *,
    clip_eps: float,
    vf_coef: float,
    entropy_cost: float,
    logp_behav: jax.Array | None = None,  # [N] the decoupled clip: logp_old is pi_prox's
    weight_max: float = 2.0,  # its truncation c
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Total PPO loss and its parts (see the module docstring for the equations); with
    ``logp_behav``, the decoupled objective (:func:`decoupled_terms`)."""
    if logp_behav is None:
        log_ratio = logp_new - logp_old  # [N]
        ratio = jnp.exp(log_ratio)  # [N]
        surrogate = ratio * advantages
        surrogate_clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantages
        objective = jnp.minimum(surrogate, surrogate_clipped)  # [N]
        k3 = (ratio - 1.0) - log_ratio  # [N]
        clipped = (jnp.abs(ratio - 1.0) > clip_eps).astype(jnp.float32)
    else:
        objective, k3, clipped = decoupled_terms(logp_new, logp_old, logp_behav, advantages,
                                                 clip_eps=clip_eps, weight_max=weight_max)
    policy_loss = -jnp.mean(objective)
    value_loss = 0.5 * vf_coef * jnp.mean(jnp.square(values_new - returns))
    mean_entropy = jnp.mean(entropy)
    total = policy_loss + value_loss - entropy_cost * mean_entropy
    stop = jax.lax.stop_gradient
    metrics = {
        "losses/total": total,
        "losses/policy": policy_loss,
        "losses/value": value_loss,
        "losses/entropy": mean_entropy,
        "losses/approx_kl": stop(jnp.mean(k3)),
        "losses/clip_frac": stop(jnp.mean(clipped)),
    }
    return total, metrics


def adapt_learning_rate(
    lr: jax.Array,  # []
    kl: jax.Array,  # []
    *,
    desired_kl: float,
    factor: float,
    lr_min: float,
    lr_max: float,
) -> jax.Array:
    """One step of the adaptive-KL schedule (module docstring); never leaves [lr_min, lr_max]."""
    down = jnp.maximum(lr / factor, lr_min)
    up = jnp.minimum(lr * factor, lr_max)
    new = jnp.where(kl > 2.0 * desired_kl, down, jnp.where(kl < desired_kl / 2.0, up, lr))
    return jnp.clip(new, lr_min, lr_max).astype(lr.dtype)
