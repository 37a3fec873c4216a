"""The one rollout primitive: a batch of envs stepped under a policy. The trainer's rollout,
the evaluation trials (:mod:`parkour.evaluation.trials`) and the reward breakdown
(:mod:`parkour.evaluation.reward_breakdown`) all step their envs through :func:`policy_step`;
they differ only in what their policy returns besides the action and in what they record.
(``parkour play`` and ``parkour sim2sim`` run the exported policy through the robot runtime
instead: :func:`parkour.sim2sim.sweep.control_step`.)"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import jax

from parkour.ppo.protocol import BatchStepEnv, Env

A = TypeVar("A")
Act = Callable[[dict[str, jax.Array]], tuple[jax.Array, A]]
"""``act(obs) -> (action [B, A], aux)``: the policy on the batch's observations (a dict of
[B, ...] arrays, e.g. ``obs["actor"]``); ``aux`` is whatever the caller keeps (log-probs,
values, nothing)."""


def batch_step(env: Env, state: Any, action: jax.Array) -> Any:
    """One step of a batch [B] of envs: ``env.step_batch`` when the env has one (it may draw
    auto-resets only where they are used), else ``jax.vmap(env.step)``."""
    if isinstance(env, BatchStepEnv):
        return env.step_batch(state, action)
    return jax.vmap(env.step)(state, action)


def policy_step(env: Env, act: Act[A], state: Any) -> tuple[Any, A]:
    """s' = step(s, a) with (a, aux) = act(s.obs), over a batch [B]: returns (s', aux)."""
    action, aux = act(state.obs)
    return batch_step(env, state, action), aux
