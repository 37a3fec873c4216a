"""Policies for the evaluation rollouts: a pure ``act`` function and its parameters, for a
run's trained policy or the random / zero baselines (``parkour eval``, ``parkour rewards``)."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from parkour.common.spec import spec_obs_clip

ActFn = Callable[[Any, jax.Array, jax.Array], jax.Array]
"""``act(params, actor_obs [B, A_obs], keys [B, 2]) -> actions [B, 12]`` in [-1, 1]."""


@dataclass(frozen=True)
class Policy:
    """A policy for the rollout: a pure ``act`` function and its (array) parameters."""

    name: str
    act: ActFn
    params: Any
    cache_key: tuple
    """Equal keys mean the same ``act`` program (for reusing compiled rollouts)."""


def baseline_policy(kind: str, action_size: int = 12) -> Policy:
    """``random``: a ~ U(-1, 1)^12 every step; ``zero``: a = 0 (hold q_nom).

    Both are ``a = s * U(-1, 1)`` with s = 1 or 0 as a traced parameter, so they share one
    compiled program."""
    if kind not in ("random", "zero"):
        raise ValueError(f"unknown baseline policy {kind!r}; valid: 'random', 'zero'")

    def act(scale: jax.Array, obs: jax.Array, keys: jax.Array) -> jax.Array:
        u = jax.vmap(lambda k: jax.random.uniform(k, (action_size,), minval=-1.0, maxval=1.0))
        return scale * u(keys)

    scale = jnp.asarray(1.0 if kind == "random" else 0.0, jnp.float32)
    return Policy(kind, act, scale, ("uniform", action_size))


def trained_policy(source: str | Path, deterministic: bool = True) -> Policy:
    """A run's (or checkpoint's) policy: c tanh(mu / c) if ``deterministic`` else a sample.
    """
    from parkour.ppo.policy import load_policy, load_policy_spec

    apply_fn, actor, norm = load_policy(source, deterministic=deterministic)

    def act(params: Any, obs: jax.Array, keys: jax.Array) -> jax.Array:
        if deterministic:
            return apply_fn(params["actor"], params["normalizer"], obs)
        one = lambda o, k: apply_fn(params["actor"], params["normalizer"], o, k)
        return jax.vmap(one)(obs, keys)

    shapes = json.dumps(jax.tree.map(lambda x: list(np.shape(x)), actor), sort_keys=True)
    return Policy(str(source), act, {"actor": actor, "normalizer": norm},
                  ("trained", deterministic, shapes, *policy_program_key(load_policy_spec(source))))


def policy_program_key(spec: dict[str, Any]) -> tuple[str, float, float | None, str, int]:
    """What of a policy spec fixes the compiled ``apply_fn`` besides the parameter shapes: the
    network config, the normalizer's std epsilon and bound, the observation layout and the
    action size."""
    dump = lambda x: json.dumps(x, sort_keys=True, default=str)
    return (dump(spec.get("network")), float(spec["normalizer_std_eps"]), spec_obs_clip(spec),
            dump(spec.get("obs_layout")), int(spec.get("action_size", -1)))
