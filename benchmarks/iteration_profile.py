"""Where one training iteration's time goes, for a preset on this machine; one JSON line.

    python benchmarks/iteration_profile.py --preset climb                 # all cores
    taskset -c 0 python benchmarks/iteration_profile.py --preset climb    # one core

Every part is its own jitted program on the same env batch and state, timed after a warm-up
as the mean of ``--repeats`` calls (seconds per iteration of ``unroll_length`` steps):

    physics_s     the physics alone: ``sim.step`` of every env, zero actions (the backend's
                  limit at this env count: ``physics_sps``)
    env_s         the full env step (observations, rewards, terminations, resets, DR) under
                  random actions
    rollout_s     the trainer's rollout: policy inference + values + env steps
                  (``policy_s`` = rollout_s - env_s: the networks in the rollout)
    collect_s     rollout + GAE + the normalizer merge (``gae_normalizer_s`` = collect_s -
                  rollout_s)
    update_s      all epochs x minibatches of the update (``adam_step_s`` per minibatch step)
    train_step_s  the synchronous iteration (one program: rollout, GAE, update, normalizer)
    overlap_s     the overlapped iteration (``PPOConfig.overlap``): collect on a second
                  thread beside learn, both programs as ``parkour train`` runs them
    host_s        the host's share per iteration: metrics to numpy and one JSONL row
    checkpoint_s  one orbax checkpoint of the state (paid every ``checkpoint_every``
                  iterations: ``checkpoint_per_iter_s``)

``*_sps`` = batch / seconds. ``--threads`` sets the MuJoCo C pool size (default: the
backend's, one per core JAX sees).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from parkour.ppo.config import PPOConfig
from parkour.ppo.rundir import Checkpoints, StepCount
from parkour.ppo.trainer import make_trainer
from parkour.task.env import BoxClimbEnv
from parkour.training.config import preset


def _mean_s(fn: Callable[[], Any], repeats: int) -> float:
    """Mean wall seconds of ``fn()`` (blocked until ready) after one warm-up call."""
    jax.block_until_ready(fn())
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn()
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / repeats


def _scan(step: Callable[[Any, jax.Array], Any], steps: int) -> Callable:
    """``steps`` calls of ``state = step(state, key_t)`` in one jitted scan."""
    def run(state: Any, key: jax.Array) -> Any:
        return jax.lax.scan(lambda s, k: (step(s, k), None), state,
                            jax.random.split(key, steps))[0]
    return jax.jit(run)


def _overlapped(collect: Callable, learn: Callable, state: Any, pending: Any) -> Callable:
    """One overlapped iteration: collect on a thread beside learn, joined."""
    def once() -> Any:
        box: dict[str, Any] = {}
        th = threading.Thread(target=lambda: box.update(c=collect(
            state.params, state.normalizer, state.env_state, state.episode, state.key)))
        th.start()
        out = learn(state.params, state.opt_state, state.learning_rate, pending)
        th.join()
        return out, box["c"]
    return once


def profile(cfg: PPOConfig, env: BoxClimbEnv, repeats: int) -> dict[str, Any]:
    """The timings of the module docstring for ``env`` under ``cfg``."""
    tr = make_trainer(env, cfg)
    state = tr.init_state()
    t, b, a = cfg.unroll_length, cfg.num_envs, env.action_size
    zeros = jnp.zeros((b, a))

    def physics(s: Any, _: jax.Array) -> Any:
        data = jax.vmap(lambda st: env.sim.step(st.params, st.data, jnp.zeros(a), st.pd)[0])(s)
        return s.replace(data=data)

    env_step = lambda s, k: jax.vmap(env.step)(s, jax.random.uniform(k, zeros.shape, minval=-1,
                                                                      maxval=1))
    key = jax.random.PRNGKey(1)
    out: dict[str, Any] = {}
    physics_run, env_run = _scan(physics, t), _scan(env_step, t)
    out["physics_s"] = _mean_s(lambda: physics_run(state.env_state, key), repeats)
    out["env_s"] = _mean_s(lambda: env_run(state.env_state, key), repeats)
    rollout = tr.make_rollout_fn()
    out["rollout_s"] = _mean_s(lambda: rollout(state), repeats)
    collect = tr.make_collect().lower(state.params, state.normalizer, state.env_state,
                                      state.episode, state.key).compile()
    args = (state.params, state.normalizer, state.env_state, state.episode, state.key)
    out["collect_s"] = _mean_s(lambda: collect(*args), repeats)
    pending = collect(*args)[4]
    learn = tr.make_learn().lower(state.params, state.opt_state, state.learning_rate,
                                  pending).compile()
    out["update_s"] = _mean_s(lambda: learn(state.params, state.opt_state, state.learning_rate,
                                            pending), repeats)
    out["overlap_s"] = _mean_s(_overlapped(collect, learn, state, pending), repeats)
    step = tr.make_train_step().lower(state).compile()
    holder = {"s": state}

    def sync() -> Any:
        holder["s"], m = step(holder["s"])
        return m

    metrics = sync()
    out["train_step_s"] = _mean_s(sync, repeats)
    out["host_s"] = _mean_s(lambda: json.dumps({k: float(v) for k, v in
                                                jax.device_get(metrics).items()}), repeats)
    with tempfile.TemporaryDirectory() as tmp:
        saver = Checkpoints(Path(tmp) / "checkpoints", tr.policy_spec(),
                            StepCount(cfg.batch_size), 2)
        count = iter(range(1, 10_000))
        out["checkpoint_s"] = _mean_s(lambda: saver.save(next(count), holder["s"]) or 0,
                                      max(1, repeats // 4))
    return _derived(out, cfg)


def _derived(out: dict[str, Any], cfg: PPOConfig) -> dict[str, Any]:
    """Differences, per-step figures and env-steps/s of the raw timings."""
    n = cfg.batch_size
    out["policy_s"] = out["rollout_s"] - out["env_s"]
    out["gae_normalizer_s"] = out["collect_s"] - out["rollout_s"]
    out["adam_step_s"] = out["update_s"] / (cfg.num_updates_per_batch * cfg.num_minibatches)
    out["checkpoint_per_iter_s"] = out["checkpoint_s"] / max(cfg.checkpoint_every, 1)
    for name in ("physics", "env", "rollout", "collect", "update", "train_step", "overlap"):
        out[f"{name}_sps"] = n / out[f"{name}_s"]
    out["update_share"] = out["update_s"] / out["train_step_s"]
    out["overlap_speedup"] = out["train_step_s"] / out["overlap_s"]
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="climb", choices=("cpu", "climb"))
    parser.add_argument("--num-envs", type=int)
    parser.add_argument("--unroll-length", type=int)
    parser.add_argument("--threads", type=int, help="MuJoCo C pool threads")
    parser.add_argument("--repeats", type=int, default=8)
    args = parser.parse_args(argv)
    cfg = preset(args.preset)
    ppo = cfg.ppo
    for name in ("num_envs", "unroll_length"):
        if getattr(args, name) is not None:
            ppo = dataclasses.replace(ppo, **{name: getattr(args, name)})
    env_cfg = cfg.env
    if args.threads is not None:
        env_cfg = dataclasses.replace(env_cfg, sim=dataclasses.replace(env_cfg.sim,
                                                                       threads=args.threads))
    result = {"preset": args.preset, "num_envs": ppo.num_envs,
              "unroll_length": ppo.unroll_length, "cores": len(os.sched_getaffinity(0)),
              "backend": jax.default_backend(),
              **profile(ppo, BoxClimbEnv(env_cfg), args.repeats)}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
