"""The environment protocol the PPO trainer relies on.

Any object with the attributes and methods below can be trained; nothing else is assumed
(no base class, no registration).

Observation layout
    ``env.obs_layout`` maps ``"actor"`` and ``"critic"`` to ``(proprio_dim, height_dim)``. Each
    observation is one flat float32 vector: the proprioceptive part (the first ``proprio_dim``
    entries) followed by a flattened height map (the last ``height_dim`` entries; ``height_dim``
    may be 0). Only the proprio part is normalized by the trainer; the height map goes to the
    height encoder unnormalized. The critic observation may carry privileged information, so its
    dims may differ from the actor's.

Actions
    ``env.action_size`` floats in ``[-1, 1]`` (the policy is a tanh-squashed normal).

Single-env functions
    ``env.reset(key) -> State`` and ``env.step(state, action) -> State`` act on ONE environment and
    must be pure and jittable; the trainer ``jax.vmap``s them over the env batch. ``key`` is a raw
    ``uint32[2]`` key (``jax.random.PRNGKey``). ``step`` auto-resets: when an episode ends at this
    step, the returned state already belongs to the new episode, while ``reward``/``done``/
    ``truncation``/``final_obs`` still describe the step that ended the old one.

State
    A ``flax.struct.PyTreeNode`` (any pytree of arrays works) with at least the fields of
    :class:`EnvState`. Every array leaf of the batched state gets a leading env axis, which the
    trainer shards over devices. Leaves should be plain arrays (typed PRNG keys are converted to
    raw key data when checkpointing).

``final_obs`` is the observation reached by this step BEFORE any auto-reset. It equals ``obs``
when ``done == 0`` and is used to bootstrap the value on a time-out: for a truncated step the
GAE uses ``V(final_obs)`` as the next value.

Metrics
    ``state.metrics`` holds per-env float scalars; the trainer averages each over envs and rollout
    steps and logs it under the same name (e.g. ``"reward/tracking"``, ``"curriculum/beta"``).

Optional hooks
    ``env.count_metrics: tuple[str, ...]``: metric names that are 0/1 event flags per step; the
    trainer also logs ``<name>_count``, the number of events in the iteration (all envs, all
    steps). ``env.summary_fields(batched_state) -> {name: [B_local]}`` and
    ``env.summarize({name: [B]}) -> {name: []}``: per-env fields gathered over all devices after
    the rollout and summarized over the whole batch (min / max / histograms).
    ``env.step_batch(batched_state, actions [B, A]) -> batched_state``: used instead of
    ``jax.vmap(env.step)`` when present; it must compute the same function (e.g. a cheaper
    auto-reset, :meth:`parkour.task.env.BoxClimbEnv.step_batch`).
    ``env.stagger(state, key) -> state``: applied once to every freshly reset env when
    ``PPOConfig.stagger_start`` (spread the episodes' clocks so time-outs do not arrive together).
    ``env.migrate_state(saved) -> saved``: a checkpointed batched env state (nested dicts of
    arrays by field name) in an earlier layout of the env's state -> the current layout, so
    ``--resume`` reads checkpoints an earlier version wrote.
    Each hook is a typed protocol below (:class:`BatchStepEnv`, :class:`StaggerEnv`,
    :class:`CountMetricsEnv`, :class:`SummaryEnv`, :class:`MigrateStateEnv`); the trainer checks
    them with ``isinstance``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, TypeVar, runtime_checkable

import jax

OBS_KEYS = ("actor", "critic")


@runtime_checkable
class EnvState(Protocol):
    """Fields the trainer reads from a (single-env, un-batched) state; shapes in comments."""

    obs: dict[str, jax.Array]  # {"actor": [A_obs], "critic": [C_obs]}
    final_obs: dict[str, jax.Array]  # same shapes; obs before auto-reset
    reward: jax.Array  # [] float32
    done: jax.Array  # [] float32, 1.0 if the episode ended at this step (term. or trunc.)
    truncation: jax.Array  # [] float32, 1.0 if it ended by time-out only
    metrics: dict[str, jax.Array]  # {name: [] float32}


S = TypeVar("S", bound=EnvState)
"""The env's own state type (a pytree with at least :class:`EnvState`'s fields)."""


@runtime_checkable
class Env(Protocol[S]):
    """A single-environment, pure-functional RL environment (see the module docstring), generic
    in its state type ``S`` (``step`` takes the state its own ``reset`` made)."""

    @property
    def action_size(self) -> int:
        """Number of action dimensions; actions live in [-1, 1]^action_size."""
        ...

    @property
    def obs_layout(self) -> dict[str, tuple[int, int]]:
        """{"actor": (proprio_dim, height_dim), "critic": (proprio_dim, height_dim)}."""
        ...

    def reset(self, key: jax.Array) -> S:
        """Start a new episode for one env from a raw uint32[2] key."""
        ...

    def step(self, state: S, action: jax.Array) -> S:
        """Advance one env by one control step (auto-resets when done)."""
        ...


@runtime_checkable
class BatchStepEnv(Protocol):
    """Optional: a batched step computing the same function as ``vmap(env.step)``."""

    def step_batch(self, state: Any, action: jax.Array) -> Any:
        """Batched state [B, ...], actions [B, A] -> batched state."""
        ...


@runtime_checkable
class StaggerEnv(Protocol):
    """Optional: desynchronize the episodes of freshly reset envs."""

    def stagger(self, state: Any, key: jax.Array) -> Any:
        """One env's reset state and a key -> its staggered state."""
        ...


@runtime_checkable
class CountMetricsEnv(Protocol):
    """Optional: metrics that are 0/1 event flags per step (the trainer adds ``<name>_count``)."""

    count_metrics: tuple[str, ...]


@runtime_checkable
class SummaryEnv(Protocol):
    """Optional: per-env fields summarized over the whole (all-device) batch."""

    def summary_fields(self, state: Any) -> Mapping[str, jax.Array]:
        """Batched local state -> {name: [B_local]}."""
        ...

    def summarize(self, fields: Mapping[str, jax.Array]) -> Mapping[str, jax.Array]:
        """{name: [B]} over all envs -> {name: []}."""
        ...


@runtime_checkable
class MigrateStateEnv(Protocol):
    """Optional: read env states checkpointed in an earlier layout of the env's state."""

    def migrate_state(self, saved: dict[str, Any]) -> dict[str, Any]:
        """A saved batched env state (nested dicts of arrays) -> the current layout (returned
        unchanged when it already is)."""
        ...


def check_obs_layout(layout: dict[str, tuple[int, int]]) -> dict[str, tuple[int, int]]:
    """Validate ``env.obs_layout`` and return it with plain ints; raises ``ValueError``."""
    out: dict[str, tuple[int, int]] = {}
    for name in OBS_KEYS:
        if name not in layout:
            raise ValueError(f"env.obs_layout lacks {name!r}: got keys {sorted(layout)}")
        try:
            proprio, height = (int(v) for v in layout[name])
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"env.obs_layout[{name!r}] must be (proprio_dim, height_dim), got {layout[name]!r}"
            ) from err
        if proprio < 0 or height < 0 or proprio + height == 0:
            raise ValueError(f"env.obs_layout[{name!r}] = {(proprio, height)} is not valid")
        out[name] = (proprio, height)
    return out
