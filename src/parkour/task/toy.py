"""Small environments that follow the PPO env protocol (``parkour.ppo.protocol``) and have a
known answer, for learning tests and benchmarks.

``PointMassEnv``: a damped point mass in D dimensions (D = 1 or 2 typically) that must reach a
target and stay there.

Dynamics (semi-implicit Euler, control step ``dt``; action a in [-1, 1]^D):
    v' = v + dt * (accel * a - damping * v)
    p' = p + dt * v'
Reward (per step):
    r = exp(-|p' - g|^2 / sigma^2) - ctrl_cost * |a|^2              (in (-ctrl_cost*D, 1])
Episode end:
    termination  if max_i |p'_i| > arena            (left the arena: loses all future reward)
    truncation   if the step count reaches the episode's time limit, drawn per episode
                 uniformly in [min_episode_steps, max_episode_steps] (not observed)
Observations (flat, proprio first, then the "height map"):
    actor  proprio = [p, v]                               (2D)
    critic proprio = [p, v, g - p]                        (3D; the target is privileged)
    height map     = h(p + o_k) for a grid of offsets o_k (n^D entries, n = ``height_grid``),
                     where h(x) = 0.5 |x - g|^2 is a bowl centred on the target.
The ACTOR sees the target only through the height map (h(p + o) - h(p) = (p - g).o + |o|^2/2, a
linear read-out), so the height-encoder path is needed to solve the task. With
``height_grid = 0`` there is no height map and the target moves into the actor proprio instead.

Known answer: drive p to g and hold it there; the per-step reward of a perfect policy tends to
1, so the best return is close to the episode length minus the few steps needed to get there.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

if TYPE_CHECKING:
    from parkour.ppo.config import PPOConfig


class PointMassState(struct.PyTreeNode):
    pos: jax.Array  # [D]
    vel: jax.Array  # [D]
    target: jax.Array  # [D]
    steps: jax.Array  # [] int32, steps taken in this episode
    time_limit: jax.Array  # [] int32, this episode's time limit
    key: jax.Array  # [2] uint32
    obs: dict[str, jax.Array]  # {"actor": [A_obs], "critic": [C_obs]}
    final_obs: dict[str, jax.Array]
    reward: jax.Array  # []
    done: jax.Array  # []
    truncation: jax.Array  # []
    metrics: dict[str, jax.Array]


@dataclass(frozen=True)
class PointMassEnv:
    """Reach-a-target point mass (see the module docstring)."""

    dim: int = 2
    height_grid: int = 3
    grid_spacing: float = 0.3
    dt: float = 0.1
    accel: float = 4.0
    damping: float = 1.0
    arena: float = 2.0
    target_range: float = 1.0
    """Targets are uniform in [-beta * target_range, beta * target_range]^D."""
    beta: float = 1.0
    """Difficulty in [0, 1] (reported as ``curriculum/beta``)."""
    sigma: float = 0.5
    ctrl_cost: float = 0.01
    min_episode_steps: int = 30
    max_episode_steps: int = 50

    # --- protocol ------------------------------------------------------------------------------
    @property
    def action_size(self) -> int:
        return self.dim

    @property
    def height_dim(self) -> int:
        return self.height_grid**self.dim if self.height_grid > 0 else 0

    @property
    def obs_layout(self) -> dict[str, tuple[int, int]]:
        actor_p = 2 * self.dim if self.height_grid > 0 else 3 * self.dim
        return {"actor": (actor_p, self.height_dim), "critic": (3 * self.dim, self.height_dim)}

    def reset(self, key: jax.Array) -> PointMassState:
        key, k_episode = jax.random.split(key)
        pos, vel, target, limit = self._new_episode(k_episode)
        obs = self._obs(pos, vel, target)
        zero = jnp.zeros((), jnp.float32)
        return PointMassState(
            pos=pos,
            vel=vel,
            target=target,
            steps=jnp.zeros((), jnp.int32),
            time_limit=limit,
            key=key,
            obs=obs,
            final_obs=obs,
            reward=zero,
            done=zero,
            truncation=zero,
            metrics=self._metrics(pos, target, zero),
        )

    def stagger(self, state: PointMassState, key: jax.Array) -> PointMassState:
        """The first episode times out after U{1, .., its time limit} steps (the trainer's
        staggered start, ``PPOConfig.stagger_start``)."""
        limit = jax.random.randint(key, (), 1, state.time_limit + 1, jnp.int32)
        return state.replace(time_limit=limit)

    def step(self, state: PointMassState, action: jax.Array) -> PointMassState:
        a = jnp.clip(action, -1.0, 1.0)  # [D]
        vel = state.vel + self.dt * (self.accel * a - self.damping * state.vel)
        pos = state.pos + self.dt * vel
        dist2 = jnp.sum(jnp.square(pos - state.target))
        tracking = jnp.exp(-dist2 / self.sigma**2)
        reward = tracking - self.ctrl_cost * jnp.sum(jnp.square(a))
        steps = state.steps + 1
        terminated = jnp.max(jnp.abs(pos)) > self.arena
        timed_out = steps >= state.time_limit
        done = jnp.logical_or(terminated, timed_out)
        truncation = jnp.logical_and(timed_out, jnp.logical_not(terminated))
        final_obs = self._obs(pos, vel, state.target)
        metrics = self._metrics(pos, state.target, tracking)  # of this step, before any reset

        # auto-reset: where done, start a new episode from the state's key
        key, k_episode = jax.random.split(state.key)
        n_pos, n_vel, n_target, n_limit = self._new_episode(k_episode)
        pick = lambda new, old: jnp.where(done, new, old)
        pos, vel = pick(n_pos, pos), pick(n_vel, vel)
        target = pick(n_target, state.target)
        obs = jax.tree.map(pick, self._obs(pos, vel, target), final_obs)
        return PointMassState(
            pos=pos,
            vel=vel,
            target=target,
            steps=jnp.where(done, 0, steps).astype(jnp.int32),
            time_limit=jnp.where(done, n_limit, state.time_limit).astype(jnp.int32),
            key=key,
            obs=obs,
            final_obs=final_obs,
            reward=reward.astype(jnp.float32),
            done=done.astype(jnp.float32),
            truncation=truncation.astype(jnp.float32),
            metrics=metrics,
        )

    # --- helpers -------------------------------------------------------------------------------
    def _new_episode(self, key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        k_pos, k_target, k_limit = jax.random.split(key, 3)
        pos = jax.random.uniform(k_pos, (self.dim,), minval=-0.1, maxval=0.1)
        r = self.beta * self.target_range
        target = jax.random.uniform(k_target, (self.dim,), minval=-r, maxval=r)
        limit = jax.random.randint(
            k_limit, (), self.min_episode_steps, self.max_episode_steps + 1, jnp.int32
        )
        return pos, jnp.zeros((self.dim,), jnp.float32), target, limit

    def _offsets(self) -> np.ndarray:
        n = self.height_grid
        axis = self.grid_spacing * (np.arange(n) - (n - 1) / 2.0)
        return np.array(list(itertools.product(axis, repeat=self.dim)), np.float32)  # [n^D, D]

    def _obs(self, pos: jax.Array, vel: jax.Array, target: jax.Array) -> dict[str, jax.Array]:
        critic_proprio = jnp.concatenate([pos, vel, target - pos])  # [3D]
        if self.height_grid > 0:
            points = pos[None, :] + jnp.asarray(self._offsets())  # [n^D, D]
            heights = 0.5 * jnp.sum(jnp.square(points - target), axis=-1)  # [n^D]
            actor = jnp.concatenate([pos, vel, heights])
            critic = jnp.concatenate([critic_proprio, heights])
        else:
            actor = critic = critic_proprio
        return {"actor": actor.astype(jnp.float32), "critic": critic.astype(jnp.float32)}

    def _metrics(self, pos: jax.Array, target: jax.Array,
                 tracking: jax.Array) -> dict[str, jax.Array]:
        return {
            "reward/tracking": jnp.asarray(tracking, jnp.float32),
            "env/distance": jnp.sqrt(jnp.sum(jnp.square(pos - target))).astype(jnp.float32),
            "curriculum/beta": jnp.asarray(self.beta, jnp.float32),
        }


def toy_ppo_config(**overrides: Any) -> PPOConfig:
    """A small PPO config that solves the default ``PointMassEnv`` on CPU in ~20-40k env steps
    (small networks; 64 envs x 16 steps, 4 minibatches x 4 epochs, Adam 1e-3). Keyword
    arguments override ``PPOConfig`` fields. Tests share it so they share one compiled program.
    """
    from parkour.ppo.config import NetworkConfig, PPOConfig

    base = PPOConfig(
        num_envs=64,
        unroll_length=16,
        num_minibatches=4,
        num_updates_per_batch=4,
        learning_rate=1e-3,
        total_env_steps=60_000,
        checkpoint_every=0,
        network=NetworkConfig(
            encoder_hidden=(32,), encoder_latent=8, actor_hidden=(64, 64), critic_hidden=(64, 64)
        ),
    )
    return dataclasses.replace(base, **overrides)
