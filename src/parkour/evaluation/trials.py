"""Running the trials of a sweep in the training env: every env's first finished episode is
recorded (:class:`FirstEpisode`) while one compiled program steps the whole batch.

``BoxClimbEnv.reset_with`` forces the height / orientation / v_t of each env's first episode
with traced values, so ONE compiled program runs every grid point: all trials of a sweep are
one vmapped batch (chunked to ``batch_size`` envs, the last chunk padded) stepped in a jitted
``lax.while_loop`` for at most ``episode_steps`` (700 = 14 s) control steps, which stops early
once every env has finished its first episode. Later (auto-reset) episodes are ignored.

Randomness: trial ``j`` of a sweep resets with ``fold_in(key(seed, sweep), j)`` and draws its
action noise from ``fold_in(that, t)``, so results do not depend on the batch size.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from parkour.evaluation.policies import ActFn, Policy
from parkour.evaluation.protocol import TrialGrid
from parkour.ppo.rollout import policy_step
from parkour.task.env import BoxClimbEnv


class FirstEpisode(struct.PyTreeNode):
    """What each env's first finished episode did ([n] each)."""

    finished: jax.Array  # bool
    success: jax.Array  # float 0/1
    waypoints: jax.Array  # int32
    fell: jax.Array  # float 0/1
    box_contact: jax.Array  # float 0/1
    timeout: jax.Array  # float 0/1
    steps: jax.Array  # int32 control steps of the episode
    height: jax.Array  # float box height of that episode (m)
    orientation: jax.Array  # int32


def empty_record(n: int) -> FirstEpisode:
    """Nothing recorded yet for ``n`` envs."""
    z = jnp.zeros((n,), jnp.float32)
    zi = jnp.zeros((n,), jnp.int32)
    return FirstEpisode(jnp.zeros((n,), bool), z, zi, z, z, z, zi, z, zi)


def record_first(
    rec: FirstEpisode, done: jax.Array, success: jax.Array, waypoints: jax.Array,
    fell: jax.Array, box_contact: jax.Array, timeout: jax.Array, steps: jax.Array,
    height: jax.Array, orientation: jax.Array,
) -> FirstEpisode:
    """Record the envs that finish an episode now and had not finished one before.

    Envs already recorded keep their values: only the first finished episode counts."""
    new = (jnp.asarray(done) > 0) & ~rec.finished

    def pick(old: jax.Array, val: jax.Array) -> jax.Array:
        return jnp.where(new, jnp.asarray(val).astype(old.dtype), old)

    return FirstEpisode(
        finished=rec.finished | new,
        success=pick(rec.success, success),
        waypoints=pick(rec.waypoints, waypoints),
        fell=pick(rec.fell, fell),
        box_contact=pick(rec.box_contact, box_contact),
        timeout=pick(rec.timeout, timeout),
        steps=pick(rec.steps, jnp.broadcast_to(steps, rec.steps.shape)),
        height=pick(rec.height, height),
        orientation=pick(rec.orientation, orientation),
    )


def record_from_state(rec: FirstEpisode, state: Any, t: jax.Array) -> FirstEpisode:
    """:func:`record_first` from a batched env state after step ``t`` (1-based)."""
    m = state.metrics
    return record_first(
        rec, state.done, state.carry.last_success, state.carry.last_waypoints,
        m["episode/fall"], m["episode/box_contact"], m["episode/timeout"], t,
        state.carry.last_height, state.carry.last_orientation,
    )


def make_rollout(env: BoxClimbEnv, act: ActFn) -> Callable:
    """Jitted ``rollout(params, reset_keys [n, 2], act_keys [n, 2], heights, orientations,
    v_targets) -> FirstEpisode``: reset every env with its forced values and step the batch
    until all have finished their first episode (at most ``env.cfg.episode_steps`` steps)."""
    horizon = env.cfg.episode_steps
    level = env.cfg.curriculum.top_level

    def rollout(params: Any, reset_keys: jax.Array, act_keys: jax.Array, heights: jax.Array,
                orients: jax.Array, v_targets: jax.Array) -> FirstEpisode:
        reset = lambda k, h, o, v: env.reset_with(k, level, h, o, v)
        state = jax.vmap(reset)(reset_keys, heights, orients, v_targets)

        def cond(carry: tuple[jax.Array, Any, FirstEpisode]) -> jax.Array:
            t, _, rec = carry
            return (t < horizon) & ~jnp.all(rec.finished)

        def body(carry: tuple[jax.Array, Any, FirstEpisode]
                 ) -> tuple[jax.Array, Any, FirstEpisode]:
            t, s, rec = carry
            keys = jax.vmap(jax.random.fold_in, (0, None))(act_keys, t)
            s, _ = policy_step(env, lambda obs: (act(params, obs["actor"], keys), None), s)
            return t + 1, s, record_from_state(rec, s, t + 1)

        init = (jnp.asarray(0, jnp.int32), state, empty_record(heights.shape[0]))
        _, _, rec = jax.lax.while_loop(cond, body, init)
        return rec

    return jax.jit(rollout)


_ROLLOUTS: dict[tuple, Callable] = {}


def _rollout_for(env: BoxClimbEnv, policy: Policy) -> Callable:
    key = (env.cfg, policy.cache_key)
    if key not in _ROLLOUTS:
        _ROLLOUTS[key] = make_rollout(env, policy.act)
    return _ROLLOUTS[key]


def run_trials(
    env: BoxClimbEnv, policy: Policy, grid: TrialGrid, key: jax.Array, batch_size: int
) -> dict[str, np.ndarray]:
    """Run every trial of ``grid`` in chunks of exactly ``batch_size`` envs (one compiled shape;
    the last chunk is padded with copies of its last trial, dropped afterwards). Returns the
    :class:`FirstEpisode` fields as host arrays [n]."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    n = len(grid)
    b = batch_size
    rollout = _rollout_for(env, policy)
    ids = jnp.arange(n)
    reset_keys = jax.vmap(jax.random.fold_in, (None, 0))(jax.random.fold_in(key, 0), ids)
    act_keys = jax.vmap(jax.random.fold_in, (None, 0))(jax.random.fold_in(key, 1), ids)
    parts: list[dict[str, np.ndarray]] = []
    for start in range(0, n, b):
        idx = np.minimum(np.arange(start, start + b), n - 1)
        rec = rollout(
            policy.params, reset_keys[idx], act_keys[idx], jnp.asarray(grid.height_m[idx]),
            jnp.asarray(grid.orientation[idx]), jnp.asarray(grid.v_target[idx]),
        )
        real = min(b, n - start)
        rec = jax.device_get(rec)
        parts.append({f.name: np.asarray(getattr(rec, f.name))[:real]
                      for f in dataclasses.fields(rec)})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
