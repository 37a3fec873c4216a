"""Training throughput vs. env stepping alone; prints one JSON line.

    python benchmarks/train_throughput.py                       # toy env, ppo_cpu(), Table I net
    python benchmarks/train_throughput.py --env mypkg.envs:make_go2_env --config paper
    python benchmarks/train_throughput.py --num-envs 256 --unroll-length 32 --iterations 5

``--env module:callable`` names a zero-argument callable (a class works) returning a protocol
env (``parkour.ppo.protocol``); ``--env-kwargs`` is a JSON dict passed to it. The default is the
toy point mass with a 28 x 28 height map, so the Table I encoder gets its 784 inputs.

Measured (same batch, same devices, after a compile warm-up, each averaged over
``--iterations`` calls):
    env_only_sps   vmapped env.step under lax.scan with random actions (no policy)
    rollout_sps    the trainer's rollout: policy sampling + value + env.step
    train_sps      a full train_step (rollout + GAE + all epochs/minibatches + normalizer)
    update_share   1 - rollout_time / train_step_time (time in GAE + SGD + normalizer)

``--compare-final-value`` adds one JSON line: the rollout with V(final_obs) evaluated at every
step (the first version) against the trainer's (only in steps where an episode ended), as
rollout env-steps/s of both and their ratio, measured in the same process.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from parkour.ppo import param_count, ppo_cpu, ppo_paper
from parkour.ppo.config import PPOConfig
from parkour.ppo.trainer import make_trainer

DEFAULT_ENV = "parkour.task.toy:PointMassEnv"
DEFAULT_ENV_KWARGS = '{"height_grid": 28, "grid_spacing": 0.05}'


def load_factory(spec: str) -> Callable[..., Any]:
    module, _, attr = spec.partition(":")
    if not attr:
        raise ValueError(f"--env must look like 'package.module:callable', got {spec!r}")
    return getattr(importlib.import_module(module), attr)


def _time(fn: Callable[[], Any], iterations: int) -> float:
    """Mean seconds per call of ``fn`` (which must return something to block on)."""
    jax.block_until_ready(fn())  # warm-up / compile
    t0 = time.perf_counter()
    for _ in range(iterations):
        out = fn()
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / iterations


def measure(env_factory: Callable[[], Any], cfg: PPOConfig, iterations: int = 3) -> dict:
    """Throughput figures (see the module docstring) for ``env_factory()`` under ``cfg``."""
    env = env_factory()
    trainer = make_trainer(env, cfg)
    batch = cfg.batch_size

    # env stepping alone, same env batch and sharding as training
    state = trainer.init_state()
    env_state0 = state.env_state

    @jax.jit
    def env_only(env_state, key):
        def body(s, k):
            a = jax.random.uniform(k, (cfg.num_envs, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, jnp.mean(s.reward)

        s, r = jax.lax.scan(body, env_state, jax.random.split(key, cfg.unroll_length))
        return s, jnp.mean(r)

    key = jax.random.PRNGKey(0)
    t_env = _time(lambda: env_only(env_state0, key), iterations)

    rollout = trainer.make_rollout_fn()
    t_roll = _time(lambda: rollout(state), iterations)

    step = trainer.make_train_step()
    t0 = time.perf_counter()
    compiled = step.lower(state).compile()
    compile_s = time.perf_counter() - t0
    holder = {"s": state}

    def one_iteration():
        holder["s"], m = compiled(holder["s"])  # the state is donated: keep the new one
        return m

    t_train = _time(one_iteration, iterations)
    return {
        "env": type(env).__qualname__,
        "platform": jax.default_backend(),
        "devices": trainer.num_devices,
        "num_envs": cfg.num_envs,
        "unroll_length": cfg.unroll_length,
        "batch_size": batch,
        "minibatch_size": cfg.minibatch_size,
        "num_minibatches": cfg.num_minibatches,
        "epochs": cfg.num_updates_per_batch,
        "params": param_count(holder["s"].params),
        "env_only_sps": batch / t_env,
        "rollout_sps": batch / t_roll,
        "train_sps": batch / t_train,
        "iteration_s": t_train,
        "update_share": max(0.0, 1.0 - t_roll / t_train),
        "adam_step_s": (t_train - t_roll) / (cfg.num_minibatches * cfg.num_updates_per_batch),
        "train_step_compile_s": compile_s,
    }


def final_value_cost(env_factory: Callable[[], Any], cfg: PPOConfig, iterations: int = 3) -> dict:
    """Rollout env-steps/s: V(final_obs) at every step vs only where an episode ended."""
    from parkour.ppo.trainer import Trainer

    class EveryStep(Trainer):
        def _final_values(self, params, normalizer, critic_obs, done):
            return jnp.where(done > 0, self._value(params, normalizer, critic_obs), 0.0)

    trainer = make_trainer(env_factory(), cfg)
    every = EveryStep(**{f.name: getattr(trainer, f.name) for f in dataclasses.fields(trainer)})
    state = trainer.init_state()
    out = {}
    for name, t in (("where_done", trainer), ("every_step", every)):
        rollout = t.make_rollout_fn()
        out[f"rollout_sps_{name}"] = cfg.batch_size / _time(lambda r=rollout: r(state), iterations)
    out["speedup"] = out["rollout_sps_where_done"] / out["rollout_sps_every_step"]
    return {"case": "final_value", "num_envs": cfg.num_envs, **out}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default=DEFAULT_ENV, help="module:callable returning an env")
    parser.add_argument(
        "--env-kwargs", default=None,
        help=f"JSON kwargs of the env callable (default: {DEFAULT_ENV_KWARGS} for the default "
        "env, none for any other)",
    )
    parser.add_argument("--config", choices=("cpu", "paper"), default="cpu")
    parser.add_argument("--num-envs", type=int)
    parser.add_argument("--unroll-length", type=int)
    parser.add_argument("--num-minibatches", type=int)
    parser.add_argument("--epochs", type=int, help="num_updates_per_batch")
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--compare-final-value", action="store_true",
                        help="also time V(final_obs) at every step vs only where done")
    args = parser.parse_args(argv)

    cfg = ppo_cpu() if args.config == "cpu" else ppo_paper()
    overrides = {
        "num_envs": args.num_envs,
        "unroll_length": args.unroll_length,
        "num_minibatches": args.num_minibatches,
        "num_updates_per_batch": args.epochs,
    }
    cfg = dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    factory = load_factory(args.env)
    if args.env_kwargs is None:
        args.env_kwargs = DEFAULT_ENV_KWARGS if args.env == DEFAULT_ENV else ""
    kwargs = json.loads(args.env_kwargs) if args.env_kwargs else {}
    result = measure(lambda: factory(**kwargs), cfg, args.iterations)
    result["config"] = args.config
    print(json.dumps(result))
    if args.compare_final_value:
        print(json.dumps(final_value_cost(lambda: factory(**kwargs), cfg, args.iterations)))
    return result


if __name__ == "__main__":
    main()
