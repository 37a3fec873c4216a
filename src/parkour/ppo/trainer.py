"""The pure PPO trainer: state types, sharding and one jitted ``train_step`` per iteration
(:mod:`parkour.ppo.loop` is the host loop around it).

Iteration (all inside one ``jax.jit``, the state donated):
    1. rollout: ``lax.scan`` over ``unroll_length`` steps of the vmapped ``env.step`` with actions
       sampled from the tanh-normal policy; V(obs_t) is computed per step, V(final_obs_t) only
       in steps where an episode ended and used only for those envs (elsewhere final_obs_t =
       obs_{t+1}, whose value the next step computes; after the last step one more pass gives
       V(obs_T)); they bootstrap time-outs, see ``losses.gae``;
    2. GAE over the [T, B] rollout;
    3. ``num_updates_per_batch`` epochs; each shuffles the batch with the state's key and runs
       ``num_minibatches`` Adam steps (global-norm clipped) at the state's learning rate, which
       the ``adaptive_kl`` schedule moves before every step (``losses.adapt_learning_rate``);
       with ``kl_early_stop`` an epoch's remaining steps are skipped once the KL to the rollout
       policy exceeds it;
    4. the observation normalizer merges the rollout's proprio statistics (AFTER the update, so
       the update sees exactly the normalization the rollout used and the first epoch's ratio
       is exactly 1).

Data parallelism (``jax.shard_map`` over a 1-D ``Mesh`` named ``"data"``):
    The env batch is split evenly over ``jax.local_devices()``: every array leaf of the env
    state and the per-env episode accumulators carries ``PartitionSpec("data")`` on axis 0;
    params, optimizer state, normalizer, key and counters are replicated (``PartitionSpec()``).
    Inside the ``shard_map`` each device rolls out its own envs, computes GAE and shuffles its
    own transitions, and every minibatch step averages the per-device gradients
    (``Trainer.collectives``: ``lax.pmean`` over the mesh, or one shared-memory exchange
    between the one-device processes of one host, :mod:`parkour.ppo.collectives`; each device
    holds ``minibatch_size / num_devices`` samples, so the mean of the device means is the mean
    over the global minibatch). Advantage normalization and normalizer statistics are also computed
    over all devices. The replicated values stay bitwise identical across devices.
    Randomness: the action noise of env i at step t comes from ``fold_in(key_t, i)`` with the
    GLOBAL env index i, so a rollout does not depend on the device count (up to float
    reduction order); only the minibatch shuffles and entropy-estimate noise use per-device
    keys (``fold_in(key, axis_index)``).

    Several processes (:mod:`parkour.common.distributed`, joined before any JAX computation): the
    mesh
    spans ``jax.devices()``, the devices of every process, and the same jitted programs run in
    each (SPMD): every process computes the shards of the env state that live on its devices,
    the collectives above run over all devices, the replicated values are the same everywhere.
    ``make_trainer(devices=...)`` accepts any device list.
"""


from __future__ import annotations

import dataclasses
import functools
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from parkour.common import distributed
from parkour.common.spec import OBS_CLIP_KEY
from parkour.ppo import distribution as dist
from parkour.ppo.collectives import AXIS, AxisCollectives, Collectives, HostCollectives
from parkour.ppo.config import PPOConfig
from parkour.ppo.losses import (
    adapt_learning_rate,
    gae,
    log_weight,
    next_values,
    normalize_advantages,
    ppo_loss_terms,
)
from parkour.ppo.networks import PPONetworks, make_networks
from parkour.ppo.normalizer import (
    RunningStats,
    batch_moments,
    combine_moments,
    init_normalizer,
    merge_batch,
    normalize,
)
from parkour.ppo.protocol import (
    CountMetricsEnv,
    Env,
    StaggerEnv,
    SummaryEnv,
    check_obs_layout,
)
from parkour.ppo.rollout import policy_step


# ------------------------------------------------------------------------------------------------
# State
# ------------------------------------------------------------------------------------------------
class EpisodeStats(struct.PyTreeNode):
    """Per-env running accumulators (sharded) and the last logged means (replicated)."""

    ret: jax.Array  # [B] return of each env's current episode so far
    length: jax.Array  # [B] float32 length of each env's current episode so far
    last_return: jax.Array  # [] mean return of the episodes that ended in the latest
    #                         iteration that had any (0 before the first)
    last_length: jax.Array  # []


class TrainState(struct.PyTreeNode):
    params: Any  # {"actor": ..., "critic": ...}
    opt_state: Any  # optax state of the params
    normalizer: dict[str, RunningStats]  # {"actor": ..., "critic": ...}
    env_state: Any  # the env's State batched over [B] envs
    episode: EpisodeStats
    key: jax.Array  # [2] uint32
    iteration: jax.Array  # [] int32, completed iterations
    learning_rate: jax.Array  # [] float32, the Adam step size of the next update


class Transition(struct.PyTreeNode):
    """One rollout step for all local envs; stacked by the scan to [T, B, ...]."""

    obs_actor: jax.Array  # [B, A_obs] raw
    obs_critic: jax.Array  # [B, C_obs] raw
    raw_action: jax.Array  # [B, A] pre-tanh u
    logp: jax.Array  # [B] log pi_old(tanh u)
    mu: jax.Array  # [B, A] rollout policy mean (pre-tanh), for the exact KL
    sigma: jax.Array  # [B, A] rollout policy std (pre-tanh)
    value: jax.Array  # [B] V(obs_t)
    final_value: jax.Array  # [B] V(final_obs_t) where done_t, else 0
    reward: jax.Array  # [B]
    done: jax.Array  # [B]
    truncation: jax.Array  # [B]


LOGP_BEHAV = "logp_behav"
"""The update data's key of the rollout policy's log-probs under the decoupled clip, where
``logp`` holds the proximal policy's (``Trainer._proximal``)."""


class Pending(struct.PyTreeNode):
    """A collected batch whose update has not run yet (``cfg.overlap``): the update's data
    [N_l, ...] (sharded), the normalizer the rollout used and the update's key (replicated)."""

    data: dict[str, jax.Array]
    normalizer: dict[str, RunningStats]
    key: jax.Array  # [2] uint32, folded with the device index inside the update


_SHARDED: Any = P(AXIS)  # a spec stands where the pytree holds an array or a subtree
_REPLICATED: Any = P()
_EPISODE_SPECS = EpisodeStats(ret=_SHARDED, length=_SHARDED, last_return=_REPLICATED,
                              last_length=_REPLICATED)
_PENDING_SPECS = Pending(data=_SHARDED, normalizer=_REPLICATED, key=_REPLICATED)


def _state_specs() -> TrainState:
    """PartitionSpec prefix tree of a TrainState (env axis sharded, the rest replicated)."""
    rep: Any = P()  # a spec stands where the state holds a subtree
    env: Any = P(AXIS)
    return TrainState(
        params=rep,
        opt_state=rep,
        normalizer=rep,
        env_state=env,
        episode=EpisodeStats(ret=env, length=env, last_return=rep, last_length=rep),
        key=rep,
        iteration=rep,
        learning_rate=rep,
    )


# MJX's solver loops (while_loop / cond with constant initial carries) do not type-check under
# shard_map's varying-manual-axes (vma) tracking, so the sharded programs run with it off. Then
# gradients w.r.t. replicated params are the local ones and are pmean-ed explicitly.
_CHECK_VMA = False


def _varying(tree: Any) -> Any:
    """Mark every leaf as varying over the device axis (no-op for leaves that already are, and
    when vma tracking is off)."""
    if not _CHECK_VMA:
        return tree

    def is_varying(x: Any) -> bool:
        aval = jax.typeof(x)
        manual = getattr(aval, "manual_axis_type", None)  # jax 0.10
        return AXIS in (manual.varying if manual is not None else getattr(aval, "vma", ()))

    def cast(x: Any) -> Any:
        return x if is_varying(x) else jax.lax.pcast(x, AXIS, to="varying")

    return jax.tree.map(cast, tree)


def _all_finite(tree: Any) -> jax.Array:
    """[] bool: every entry of every leaf of ``tree`` is finite."""
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]))


def _keep_if(finite: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where ``finite``, else ``old`` (the non-finite guard), leaf by leaf."""
    return jax.tree.map(lambda n, o: jnp.where(finite, n, o), new, old)


def _expand_prefix(prefix: Any, tree: Any) -> Any:
    """Broadcast a PartitionSpec prefix tree to the full structure of ``tree``."""
    return jax.tree.map(
        lambda spec, sub: jax.tree.map(lambda _: spec, sub),
        prefix,
        tree,
        is_leaf=lambda x: isinstance(x, P),
    )


# ------------------------------------------------------------------------------------------------
# Trainer: the pure, jitted pieces
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trainer:
    """Everything needed to run PPO iterations for one (env, config, devices)."""

    env: Env
    cfg: PPOConfig
    networks: PPONetworks
    optimizer: optax.GradientTransformation
    mesh: Mesh
    collectives: Collectives = AxisCollectives()
    """How the devices reduce: JAX's collectives over the mesh, or a shared-memory exchange
    between the one-device processes of one host (:mod:`parkour.ppo.collectives`)."""

    def adaptive(self) -> Trainer:
        """This trainer under the 'adaptive_kl' schedule (the second phase of
        'fixed_then_adaptive_kl'; the state's layout is the same)."""
        return dataclasses.replace(self, cfg=dataclasses.replace(self.cfg,
                                                                 lr_schedule="adaptive_kl"))

    @property
    def num_devices(self) -> int:
        return int(self.mesh.devices.size)

    @property
    def std_eps(self) -> float:
        # with normalization off the stats stay (mean 0, var 1) and eps 0 makes it the identity
        return self.cfg.normalizer_std_eps if self.cfg.normalize_observations else 0.0

    # --- init ----------------------------------------------------------------------------------
    def state_shardings(self, state: TrainState) -> TrainState:
        specs = _expand_prefix(_state_specs(), state)
        return jax.tree.map(lambda s: NamedSharding(self.mesh, s), specs)

    def _init(self, key: jax.Array) -> TrainState:
        k_net, k_env, k_train = jax.random.split(key, 3)
        params = self.networks.init(k_net)
        env_keys = jax.random.split(k_env, self.cfg.num_envs)  # [B, 2], device-count independent
        b = self.cfg.num_envs
        env_state = jax.vmap(self.env.reset)(env_keys)
        if self.cfg.stagger_start and isinstance(self.env, StaggerEnv):
            stagger_keys = jax.random.split(jax.random.fold_in(k_env, 1), b)  # [B, 2]
            env_state = jax.vmap(self.env.stagger)(env_state, stagger_keys)
        return TrainState(
            params=params,
            opt_state=self.optimizer.init(params),
            normalizer=init_normalizer(self.networks.obs_layout),
            env_state=env_state,
            episode=EpisodeStats(
                ret=jnp.zeros((b,), jnp.float32),
                length=jnp.zeros((b,), jnp.float32),
                last_return=jnp.zeros((), jnp.float32),
                last_length=jnp.zeros((), jnp.float32),
            ),
            key=k_train,
            iteration=jnp.zeros((), jnp.int32),
            learning_rate=jnp.asarray(self.cfg.learning_rate, jnp.float32),
        )

    def init_state(self, seed: int | None = None) -> TrainState:
        """A fresh TrainState placed on the mesh (env state sharded over devices); one jit."""
        seed = self.cfg.seed if seed is None else seed
        key = jax.random.PRNGKey(seed)
        shardings = self.state_shardings(jax.eval_shape(self._init, key))
        return jax.jit(self._init, out_shardings=shardings)(key)

    # --- per-device pieces (run inside shard_map) ----------------------------------------------
    def _normalize(self, normalizer: dict[str, RunningStats], name: str,
                   obs: jax.Array) -> jax.Array:
        return normalize(normalizer[name], obs, self.std_eps, self.cfg.obs_clip)

    def _value(self, params: Any, normalizer: dict[str, RunningStats],
               critic_obs: jax.Array) -> jax.Array:
        """V(obs) [N] of raw critic observations [N, C_obs]."""
        return self.networks.value(params["critic"], self._normalize(normalizer, "critic",
                                                                     critic_obs))

    def _final_values(self, params: Any, normalizer: dict[str, RunningStats],
                      critic_obs: jax.Array, done: jax.Array) -> jax.Array:
        """V(final_obs) [B_l] where ``done`` [B_l], 0 elsewhere; no critic pass at all in a
        step where no local env ended. When one did, the whole local batch is evaluated: a
        gathered subset of rows gives values that differ in the last bit (XLA's dot results
        depend on the batch size, measured 1e-8 - 5e-7), and this way the GAE is bitwise the
        one of evaluating V(final_obs) at every step."""
        ended = done > 0
        values = jax.lax.cond(
            jnp.any(ended),
            lambda obs: self._value(params, normalizer, obs),
            lambda obs: jnp.zeros(obs.shape[:1], jnp.float32),
            critic_obs,
        )
        return jnp.where(ended, values, 0.0)

    def _rollout(self, params: Any, normalizer: dict[str, RunningStats], env_state: Any,
                 episode: EpisodeStats, key: jax.Array) -> tuple[Any, ...]:
        """Local rollout over T steps of the local envs. Returns the new env state, the new
        per-env accumulators, the Transition [T, B_l, ...], V(obs_T) [B_l] of the state
        reached, and per-step sums/means.
        ``key`` is replicated; the noise of each env is keyed by its global index."""
        nets = self.networks
        b_local = episode.ret.shape[0]
        env_ids = jax.lax.axis_index(AXIS) * b_local + jnp.arange(b_local)  # [B_l] global ids
        bound = nets.config.action_bound  # a = c tanh(u / c)

        def one_step(carry: tuple[Any, jax.Array, jax.Array],
                     k: jax.Array) -> tuple[tuple[Any, jax.Array, jax.Array], Any]:
            env_state, ep_ret, ep_len = carry
            obs = env_state.obs

            def act(obs: dict[str, jax.Array]) -> tuple[jax.Array, tuple[jax.Array, ...]]:
                mu, sigma = nets.policy(
                    params["actor"], self._normalize(normalizer, "actor", obs["actor"])
                )
                env_keys = jax.vmap(jax.random.fold_in, (None, 0))(k, env_ids)  # [B_l, 2]
                u = jax.vmap(dist.sample_raw)(env_keys, mu, sigma)  # [B_l, A]
                return dist.squash(u, bound), (mu, sigma, u)

            nxt, (mu, sigma, u) = policy_step(self.env, act, env_state)
            logp = dist.log_prob(mu, sigma, u, bound)  # [B_l]
            value = self._value(params, normalizer, obs["critic"])
            # env outputs that do not depend on the state (constants) must still be marked
            # device-varying to match the scan carry
            nxt = _varying(nxt)
            reward = nxt.reward.astype(jnp.float32)
            done = nxt.done.astype(jnp.float32)
            final_value = self._final_values(params, normalizer, nxt.final_obs["critic"], done)
            ep_ret = ep_ret + reward
            ep_len = ep_len + 1.0
            step_stats = {
                "episodes": jnp.sum(done),
                "return_sum": jnp.sum(done * ep_ret),
                "length_sum": jnp.sum(done * ep_len),
                "env": jax.tree.map(lambda m: jnp.mean(m.astype(jnp.float32)), nxt.metrics),
            }
            tr = Transition(
                obs_actor=obs["actor"],
                obs_critic=obs["critic"],
                raw_action=u,
                logp=logp,
                mu=mu,
                sigma=sigma,
                value=value,
                final_value=final_value,
                reward=reward,
                done=done,
                truncation=nxt.truncation.astype(jnp.float32),
            )
            carry = (nxt, ep_ret * (1.0 - done), ep_len * (1.0 - done))
            return carry, (tr, step_stats)

        keys = jax.random.split(key, self.cfg.unroll_length)
        (env_state, ep_ret, ep_len), (traj, stats) = jax.lax.scan(
            one_step, (env_state, episode.ret, episode.length), keys
        )
        last_value = self._value(params, normalizer, env_state.obs["critic"])  # [B_l] V(obs_T)
        return env_state, ep_ret, ep_len, traj, last_value, stats

    def _minibatch_step(self, data: dict[str, Any], normalizer: dict[str, RunningStats],
                        carry: tuple[Any, ...], xs: tuple[jax.Array, jax.Array]
                        ) -> tuple[tuple[Any, ...], dict[str, jax.Array]]:
        """One Adam step on the local part of a minibatch, gradients averaged over devices.
        ``xs = (idx [n], key)``: the minibatch is gathered here from ``data`` [N_l, ...], so only
        one minibatch is ever materialized besides the batch itself.
        ``carry = (params, opt_state, learning_rate [], stopped [])``: the schedule moves the
        rate by this minibatch's KL before the step; a stopped epoch (``kl_early_stop``)
        leaves params and optimizer state as they are."""
        params, opt_state, lr, stopped = carry
        idx, k_entropy = xs
        mb = jax.tree.map(lambda x: x[idx], data)  # [n, ...]
        cfg = self.cfg
        adv = mb["advantages"]  # [n]
        if cfg.normalize_advantages:
            adv = normalize_advantages(adv, self.collectives.pmean)
        noise = jax.random.normal(k_entropy, mb["raw_action"].shape)  # [n, A]
        obs_a = self._normalize(normalizer, "actor", mb["obs_actor"])
        obs_c = self._normalize(normalizer, "critic", mb["obs_critic"])

        def loss_fn(p: Any) -> tuple[jax.Array, dict[str, jax.Array]]:
            mu, sigma = self.networks.policy(p["actor"], obs_a)
            bound = self.networks.config.action_bound
            logp = dist.log_prob(mu, sigma, mb["raw_action"], bound)
            ent = dist.entropy(mu, sigma, noise, bound)
            v = self.networks.value(p["critic"], obs_c)
            total, metrics = ppo_loss_terms(
                logp,
                mb["logp"],
                adv,
                v,
                mb["returns"],
                ent,
                clip_eps=cfg.clip_eps,
                vf_coef=cfg.vf_coef,
                entropy_cost=cfg.entropy_cost,
                logp_behav=mb.get(LOGP_BEHAV),
                weight_max=cfg.overlap_weight_max,
            )
            kl = dist.kl_divergence(mb["mu"], mb["sigma"], mu, sigma)  # [n]
            metrics["losses/kl"] = jax.lax.stop_gradient(jnp.mean(kl))
            return total, metrics

        # The gradient must be the LOCAL one, averaged explicitly below. With vma checking off
        # (``_CHECK_VMA = False``) that is what grad returns; with it on, differentiating
        # w.r.t. a device-varying copy avoids the implicit psum of the broadcast's cotangent.
        local_params = _varying(params)
        (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(local_params)
        grads, metrics = self.collectives.pmean((grads, metrics))
        metrics["losses/grad_norm"] = optax.tree.norm(grads)
        kl = metrics["losses/kl"]  # [] over the global minibatch, before this step
        if cfg.kl_early_stop > 0:
            stopped = stopped | (kl > cfg.kl_early_stop)
        new_lr = lr
        if cfg.lr_schedule == "adaptive_kl":
            new_lr = adapt_learning_rate(lr, kl, desired_kl=cfg.desired_kl, factor=cfg.lr_factor,
                                         lr_min=cfg.lr_min, lr_max=cfg.lr_max)
        direction, new_opt_state = self.optimizer.update(grads, opt_state, params)
        new_params = optax.apply_updates(params, jax.tree.map(lambda d: -new_lr * d, direction))
        if cfg.kl_early_stop > 0:  # a stopped epoch changes nothing, the rate included
            keep = lambda old, new: jax.tree.map(lambda a, b: jnp.where(stopped, a, b), old, new)
            new_params, new_opt_state = keep(params, new_params), keep(opt_state, new_opt_state)
            new_lr = jnp.where(stopped, lr, new_lr)
        metrics["losses/early_stopped"] = stopped.astype(jnp.float32)
        return (new_params, new_opt_state, new_lr, stopped), metrics

    def _update(self, params: Any, opt_state: Any, lr: jax.Array,
                normalizer: dict[str, RunningStats], data: dict[str, Any],
                key: jax.Array) -> tuple[Any, Any, jax.Array, dict[str, jax.Array]]:
        """``num_updates_per_batch`` shuffled epochs over the local data [N_l, ...]; returns
        the new params, optimizer state, learning rate and the metrics' means over [E, M]."""
        cfg = self.cfg
        n = data["logp"].shape[0]
        m = cfg.num_minibatches

        step = functools.partial(self._minibatch_step, data, normalizer)

        def epoch(carry: tuple[Any, Any, jax.Array],
                  k: jax.Array) -> tuple[tuple[Any, Any, jax.Array], dict[str, jax.Array]]:
            k_perm, k_ent = jax.random.split(k)
            perm = jax.random.permutation(k_perm, n).reshape(m, n // m)  # [M, n]
            params, opt_state, lr = carry
            (params, opt_state, lr, _), metrics = jax.lax.scan(
                step, (params, opt_state, lr, jnp.asarray(False)),
                (perm, jax.random.split(k_ent, m)),
            )
            return (params, opt_state, lr), metrics

        keys = jax.random.split(key, cfg.num_updates_per_batch)
        (params, opt_state, lr), metrics = jax.lax.scan(epoch, (params, opt_state, lr), keys)
        return params, opt_state, lr, jax.tree.map(jnp.mean, metrics)

    def _batch(self, traj: Transition, last_value: jax.Array) -> dict[str, jax.Array]:
        """GAE over the rollout [T, B_l] (time-outs bootstrapped, see ``losses.gae``) and the
        update's data: every field it reads, flattened to [T * B_l, ...]."""
        cfg = self.cfg
        advantages, returns = gae(
            traj.reward,
            traj.value,
            next_values(traj.value, traj.final_value, traj.done, last_value),
            traj.done,
            traj.truncation,
            cfg.gamma,
            cfg.gae_lambda,
        )  # [T, B_l] each
        flat = lambda x: x.reshape(-1, *x.shape[2:])  # [T, B_l, ...] -> [T * B_l, ...]
        return {
            "obs_actor": flat(traj.obs_actor),
            "obs_critic": flat(traj.obs_critic),
            "raw_action": flat(traj.raw_action),
            "logp": flat(traj.logp),
            "mu": flat(traj.mu),
            "sigma": flat(traj.sigma),
            "advantages": flat(advantages),
            "returns": flat(returns),
        }

    def _iteration_stats(self, normalizer: dict[str, RunningStats], traj: Transition,
                         stats: dict[str, Any], env_state: Any, episode: EpisodeStats,
                         after: Any = None) -> tuple[Any, ...]:
        """The iteration's reductions over all devices, as ONE reduction point
        (:mod:`parkour.ppo.collectives`). Returns

        - ``normalizer`` with the rollout's statistics merged (the first ``p`` proprio columns
          of each observation [T, B_l, obs]; as it was with normalization off). The update
          must run on the normalization the rollout used, so this comes after it;
        - (mean return [], mean length []) of the episodes that ended this iteration; an
          iteration where none ended keeps the previous means;
        - the ``train/`` metrics {name: []} (those two, the episodes that ended and the mean
          step reward);
        - the env's metrics {name: []}: the means of its per-step metrics, then the optional
          hooks (see protocol.py): counts per iteration of per-step event flags, and summaries
          over the whole env batch (e.g. min / max / histogram of the curriculum).

        ``after``: values the host exchange waits for (the update's results)."""
        cfg = self.cfg
        moments: dict[str, tuple[jax.Array, jax.Array]] = {}  # {name: (mean [P], var [P])}
        if cfg.normalize_observations:
            for name, obs in (("actor", traj.obs_actor), ("critic", traj.obs_critic)):
                moments[name] = batch_moments(obs[..., :normalizer[name].mean.shape[0]])
        summary = (self.env.summary_fields(env_state) if isinstance(self.env, SummaryEnv)
                   else {})  # {name: [B_l]}
        red = self.collectives.reduce(
            mean={"reward": jnp.mean(traj.reward), "env": jax.tree.map(jnp.mean, stats["env"])},
            sum={k: jnp.sum(stats[k]) for k in ("episodes", "return_sum", "length_sum")},
            stack=moments, tiled=summary, after=after)

        merged = dict(normalizer)
        n_b = jnp.float32(traj.obs_actor.shape[0] * traj.obs_actor.shape[1] * self.num_devices)
        for name, (means, variances) in red["stack"].items():  # [D, P] each
            merged[name] = merge_batch(normalizer[name], *combine_moments(means, variances), n_b)

        sums = red["sum"]
        episodes = sums["episodes"]
        any_done = episodes > 0
        denom = jnp.maximum(episodes, 1.0)
        last_return = jnp.where(any_done, sums["return_sum"] / denom, episode.last_return)
        last_length = jnp.where(any_done, sums["length_sum"] / denom, episode.last_length)
        train = {"train/episode_return": last_return, "train/episode_length": last_length,
                 "train/episodes": episodes, "train/reward": red["mean"]["reward"]}

        env_means = red["mean"]["env"]
        env_metrics = dict(env_means)
        counted = self.env.count_metrics if isinstance(self.env, CountMetricsEnv) else ()
        for name in counted:
            if name in env_means:
                env_metrics[f"{name}_count"] = env_means[name] * (cfg.num_envs * cfg.unroll_length)
        if isinstance(self.env, SummaryEnv):
            env_metrics.update(self.env.summarize(red["tiled"]))  # {name: []} over all B envs
        return merged, (last_return, last_length), train, env_metrics

    def _local_train_step(self, ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
        """One iteration on this device's envs (inside ``shard_map``): rollout, GAE, update,
        normalizer, the non-finite guard, and the iteration's metrics {name: []}."""
        key, k_roll, k_update = jax.random.split(ts.key, 3)
        device = jax.lax.axis_index(AXIS)
        k_update = jax.random.fold_in(k_update, device)

        env_state, ep_ret, ep_len, traj, last_value, stats = self._rollout(
            ts.params, ts.normalizer, ts.env_state, ts.episode, k_roll
        )
        data = self._batch(traj, last_value)
        params, opt_state, lr, loss_metrics = self._update(
            ts.params, ts.opt_state, ts.learning_rate, ts.normalizer, data, k_update
        )
        normalizer, (last_return, last_length), train, env_metrics = self._iteration_stats(
            ts.normalizer, traj, stats, env_state, ts.episode, after=loss_metrics)
        # Non-finite guard: an update with a non-finite loss (or parameters) is not applied, so
        # the returned state keeps the last good networks (the host loop saves them and stops).
        learner = (params, opt_state, lr, normalizer)
        finite = _all_finite((learner, loss_metrics))
        params, opt_state, lr, normalizer = _keep_if(
            finite, learner, (ts.params, ts.opt_state, ts.learning_rate, ts.normalizer))

        metrics = {**train, "train/learning_rate": lr, **loss_metrics, **env_metrics}
        new_state = TrainState(
            params=params,
            opt_state=opt_state,
            normalizer=normalizer,
            env_state=env_state,
            episode=EpisodeStats(
                ret=ep_ret, length=ep_len, last_return=last_return, last_length=last_length
            ),
            key=key,
            iteration=ts.iteration + finite.astype(jnp.int32),
            learning_rate=lr,
        )
        return new_state, metrics

    # --- the overlapped iteration (cfg.overlap): the rollout and the update as two programs --
    def _local_collect(self, params: Any, normalizer: dict[str, RunningStats], env_state: Any,
                       episode: EpisodeStats, key: jax.Array) -> tuple[Any, ...]:
        """The rollout half of an iteration with the same keys as ``_local_train_step``:
        returns (env_state, episode, normalizer merged with the rollout, key, Pending,
        normalizer finite [], metrics {name: []}); the update of the Pending batch is
        :meth:`_local_learn`."""
        key, k_roll, k_update = jax.random.split(key, 3)
        env_state, ep_ret, ep_len, traj, last_value, stats = self._rollout(
            params, normalizer, env_state, episode, k_roll)
        pending = Pending(data=self._batch(traj, last_value), normalizer=normalizer,
                          key=k_update)
        merged, (last_return, last_length), train, env_metrics = self._iteration_stats(
            normalizer, traj, stats, env_state, episode)
        finite = _all_finite(merged)
        merged = _keep_if(finite, merged, normalizer)
        metrics = {**train, **env_metrics}
        episode = EpisodeStats(ret=ep_ret, length=ep_len, last_return=last_return,
                               last_length=last_length)
        return env_state, episode, merged, key, pending, finite, metrics

    def _local_learn(self, params: Any, opt_state: Any, lr: jax.Array,
                     pending: Pending) -> tuple[Any, ...]:
        """The update half: the epochs over a Pending batch under the normalization its rollout
        used; a non-finite result is not applied. Returns (params, opt_state, learning rate,
        finite [], metrics {name: []})."""
        k_update = jax.random.fold_in(pending.key, jax.lax.axis_index(AXIS))
        data = pending.data
        lag_metrics: dict[str, jax.Array] = {}
        if self.cfg.overlap_clip == "proximal":
            data, lag_metrics = self._proximal(params, pending.normalizer, data)
        new = self._update(params, opt_state, lr, pending.normalizer, data, k_update)
        learner, loss_metrics = new[:3], {**new[3], **lag_metrics}
        finite = _all_finite((learner, loss_metrics))
        params, opt_state, lr = _keep_if(finite, learner, (params, opt_state, lr))
        return params, opt_state, lr, finite, {"train/learning_rate": lr, **loss_metrics}

    def _proximal(self, params: Any, normalizer: dict[str, RunningStats],
                  data: dict[str, jax.Array]) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
        """The decoupled clip (``overlap_clip = "proximal"``): the batch [N_l, ...] with its
        old-policy fields (log-prob, mean, std) taken under ``params``, the policy the update
        starts from (pi_prox), and the rollout's log-probs kept as ``LOGP_BEHAV`` for the
        truncated importance weight of the one-update lag

            w_t = min(pi_prox(a_t | o_t) / pi_behav(a_t | o_t), c)       c = overlap_weight_max

        so the clip, the approx KL and the adaptive rate's KL measure the update's own step,
        as in the synchronous loop, and w carries the lag (``losses.decoupled_terms``).
        Metrics: KL(pi_behav || pi_prox), w's mean and the share of truncated weights over the
        global batch."""
        obs_a = self._normalize(normalizer, "actor", data["obs_actor"])  # [N_l, A_obs]
        mu, sigma = self.networks.policy(params["actor"], obs_a)  # [N_l, A] each
        logp = dist.log_prob(mu, sigma, data["raw_action"], self.networks.config.action_bound)
        log_w = log_weight(logp, data["logp"], self.cfg.overlap_weight_max)  # [N_l]
        truncated = log_w < logp - data["logp"]  # [N_l] where the truncation cut w
        lag_kl = dist.kl_divergence(data["mu"], data["sigma"], mu, sigma)  # [N_l]
        metrics = self.collectives.pmean({
            "losses/lag_kl": jnp.mean(lag_kl), "losses/is_weight_mean": jnp.mean(jnp.exp(log_w)),
            "losses/is_weight_truncated": jnp.mean(truncated.astype(jnp.float32))})
        return {**data, "logp": logp, "mu": mu, "sigma": sigma, LOGP_BEHAV: data["logp"]}, metrics

    def _sharded(self, fn: Callable, in_specs: tuple, out_specs: tuple) -> jax.stages.Wrapped:
        named = lambda spec: NamedSharding(self.mesh, spec)
        out = jax.tree.map(named, out_specs, is_leaf=lambda x: isinstance(x, P))
        return jax.jit(jax.shard_map(fn, mesh=self.mesh, in_specs=in_specs, out_specs=out_specs,
                                     check_vma=_CHECK_VMA), out_shardings=out)

    def make_collect(self) -> jax.stages.Wrapped:
        """``collect(params, normalizer, env_state, episode, key) -> (env_state, episode,
        normalizer, key, Pending, finite, metrics)`` (:meth:`_local_collect`), jitted; donates
        nothing, so an update may read the same params at the same time."""
        rep = P()
        return self._sharded(self._local_collect, (rep, rep, P(AXIS), _EPISODE_SPECS, rep),
                             (P(AXIS), _EPISODE_SPECS, rep, rep, _PENDING_SPECS, rep, rep))

    def make_learn(self) -> jax.stages.Wrapped:
        """``learn(params, opt_state, lr, pending) -> (params, opt_state, lr, finite,
        metrics)`` (:meth:`_local_learn`), jitted."""
        rep = P()
        return self._sharded(self._local_learn, (rep, rep, rep, _PENDING_SPECS),
                             (rep, rep, rep, rep, rep))

    def pending_like(self, state: TrainState) -> Pending:
        """The shapes and shardings of the Pending batch ``collect`` makes from ``state`` (for
        compiling ``learn`` before the first batch exists)."""
        out = jax.eval_shape(self.make_collect(), state.params, state.normalizer,
                             state.env_state, state.episode, state.key)
        specs = _expand_prefix(_PENDING_SPECS, out[4])
        return jax.tree.map(lambda x, spec: jax.ShapeDtypeStruct(
            x.shape, x.dtype, sharding=NamedSharding(self.mesh, spec)), out[4], specs)

    # --- public jitted functions ---------------------------------------------------------------
    def make_train_step(
        self, iterations: int = 1
    ) -> jax.stages.Wrapped:
        """``train_step(state) -> (state, metrics)``: one full iteration, jitted, the input
        state donated (do not reuse it after the call). ``iterations > 1``: that many
        iterations in one dispatch (a ``lax.scan``), metrics stacked to [iterations]."""
        local = self._local_train_step
        if iterations > 1:
            def local(ts: TrainState) -> tuple[TrainState, dict[str, jax.Array]]:
                return jax.lax.scan(lambda c, _: self._local_train_step(c), ts, None,
                                    length=iterations)

        sharded = jax.shard_map(
            local,
            mesh=self.mesh,
            in_specs=(_state_specs(),),
            out_specs=(_state_specs(), P()),
            check_vma=_CHECK_VMA,
        )
        # The output shardings stated for the jit too: left to XLA, a zero-size env-state leaf
        # (MJX's data.act [B, 0], ...) comes back replicated on more than one device, and the
        # next call, compiled for the sharded input, refuses it.
        named = lambda spec: NamedSharding(self.mesh, spec)
        out = (jax.tree.map(named, _state_specs(), is_leaf=lambda x: isinstance(x, P)),
               named(P()))
        return jax.jit(sharded, donate_argnums=0, out_shardings=out)

    def make_rollout_fn(self) -> Callable:
        """``rollout(state) -> (env_state, reward_mean)``: the rollout alone (policy sampling +
        env stepping, no update), for benchmarking; does not donate."""

        def local(ts: TrainState) -> tuple[Any, jax.Array]:
            env_state, _, _, traj, _, _ = self._rollout(
                ts.params, ts.normalizer, ts.env_state, ts.episode, ts.key
            )
            return env_state, self.collectives.pmean(jnp.mean(traj.reward))

        return jax.jit(
            jax.shard_map(
                local,
                mesh=self.mesh,
                in_specs=(_state_specs(),),
                out_specs=(P(AXIS), P()),
                check_vma=_CHECK_VMA,
            )
        )

    def policy_spec(self) -> dict[str, Any]:
        """What ``load_policy`` needs to rebuild the networks."""
        return {
            "network": dataclasses.asdict(self.cfg.network),
            "obs_layout": {k: list(v) for k, v in self.networks.obs_layout.items()},
            "action_size": self.networks.action_size,
            "normalizer_std_eps": self.std_eps,
            OBS_CLIP_KEY: self.cfg.obs_clip,
        }


def make_optimizer(cfg: PPOConfig) -> optax.GradientTransformation:
    """Adam's direction (no step size), after global-norm clipping of the (device-averaged)
    gradient; the trainer applies ``-learning_rate * direction`` with the rate carried in the
    TrainState (the same numbers as ``optax.adam(learning_rate)`` for a fixed rate)."""
    adam = optax.scale_by_adam(eps=cfg.adam_eps)
    if cfg.max_grad_norm > 0:
        return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), adam)
    return adam


def make_trainer(env: Env, cfg: PPOConfig, devices: Sequence[jax.Device] | None = None) -> Trainer:
    """Check that ``cfg`` splits over ``devices`` (default: all devices, of every process when
    several run: :mod:`parkour.common.distributed`) and build the Trainer. The processes of one
    host (one CPU device each, over all devices) reduce through shared memory
    (:func:`parkour.common.distributed.host_exchange`); a collective then: every process
    calls this at the same point."""
    devices = list(jax.devices() if devices is None else devices)
    cfg.check_devices(len(devices))
    layout = check_obs_layout(env.obs_layout)
    networks = make_networks(layout, int(env.action_size), cfg.network)
    mesh = Mesh(np.array(devices), (AXIS,))
    collectives: Collectives = AxisCollectives()
    if (jax.process_count() > 1 and not cfg.overlap
            and [d.process_index for d in devices] == list(range(jax.process_count()))):
        # (device d of the mesh is process d's; the overlapped loop's two programs would reach
        # their exchanges in either order, so it keeps JAX's collectives)
        exchange = distributed.host_exchange(exchange_capacity(networks, cfg))
        if exchange is not None:
            collectives = HostCollectives(exchange)
            if distributed.is_main():
                print(f"{jax.process_count()} processes on this host: the trainer reduces "
                      "through shared memory", file=sys.stderr, flush=True)
    return Trainer(env=env, cfg=cfg, networks=networks, optimizer=make_optimizer(cfg), mesh=mesh,
                   collectives=collectives)


def exchange_capacity(networks: PPONetworks, cfg: PPOConfig) -> int:
    """Floats a host exchange may carry: the gradient (one per parameter) and the metrics of a
    minibatch step, or the iteration's statistics (the normalizer's moments, the env's metrics
    and its per-env summary fields); 2^20 covers all but the gradient with room to spare."""
    shapes = jax.eval_shape(networks.init, jax.random.PRNGKey(0))
    return sum(int(np.prod(x.shape)) for x in jax.tree.leaves(shapes)) + (1 << 20) + \
        64 * cfg.num_envs
