"""MJX ('jax') against MuJoCo C ('mujoco') physics behind the same env, in one process.

For each case the two backends run the same program on the same batch, one after the other;
one JSON line per case gives both rates (env-steps/s, best of ``--repeats`` after a warm-up)
and ``ratio`` = mujoco / jax:

* ``physics``  the vmapped ``sim.step`` (4 substeps with the PD law) at N envs, zero actions;
* ``env``      the trainer's batched env step (``BoxClimbEnv.step_batch``: physics, contacts,
               rewards, terminations, curriculum, observations, auto-reset) at N envs;
* ``train``    a full PPO iteration of the ``cpu`` preset (rollout, GAE, the epochs of Adam
               steps) with its own env count, and with N envs where ``--train-envs`` asks.

Goal of the MuJoCo C backend on 2 cores (issue 15): env >= 4x, train >= 3x.

    python benchmarks/backend_compare.py                      # 256 and 1,024 envs, cpu preset
    python benchmarks/backend_compare.py --envs 256 --train-envs --steps 10
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import jax
import jax.numpy as jnp
from bench_timing import physics_only, scan_rate

BACKENDS = ("jax", "mujoco")


def _env(backend: str, threads: int):
    from parkour.task.env import BoxClimbEnv
    from parkour.training.config import preset

    cfg = preset("cpu").env
    return BoxClimbEnv(dataclasses.replace(
        cfg, sim=dataclasses.replace(cfg.sim, backend=backend, threads=threads)))


def env_cases(backend: str, n: int, steps: int, repeats: int, threads: int) -> dict:
    env = _env(backend, threads)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    zeros = jnp.zeros((n, env.action_size))

    phys, c_phys = scan_rate(physics_only(env), state, steps, n, repeats)
    full, c_full = scan_rate(lambda s: env.step_batch(s, zeros), state, steps, n, repeats)
    return {"physics": phys, "env": full, "compile_s": {"physics": c_phys, "env": c_full}}


def train_case(backend: str, num_envs: int | None, iterations: int, threads: int) -> dict:
    from train_throughput import measure

    from parkour.training.config import preset

    ppo = preset("cpu").ppo
    if num_envs is not None:
        ppo = dataclasses.replace(ppo, num_envs=num_envs)
    r = measure(lambda: _env(backend, threads), ppo, iterations)
    return {"train": r["train_sps"], "rollout": r["rollout_sps"],
            "update_share": r["update_share"], "num_envs": r["num_envs"],
            "compile_s": r["train_step_compile_s"]}


def _line(case: str, n: int, out: dict[str, dict], key: str, **extra) -> None:
    rates = {b: round(out[b][key], 1) for b in BACKENDS}
    print(json.dumps({
        "bench": "backend_compare", "case": case, "num_envs": n,
        **{f"{b}_steps_per_s": rates[b] for b in BACKENDS},
        "ratio": round(rates["mujoco"] / rates["jax"], 2), **extra,
        "cpu_count": len(os.sched_getaffinity(0)), "jax": jax.__version__,
        "device": jax.devices()[0].platform,
    }), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", type=int, nargs="*", default=[256, 1024])
    ap.add_argument("--train-envs", type=int, nargs="*", default=[],
                    help="env counts for extra train cases (the cpu preset's always runs)")
    ap.add_argument("--steps", type=int, default=20, help="control steps per timed call")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=3, help="timed PPO iterations")
    ap.add_argument("--threads", type=int, default=0, help="mujoco pool threads (0 = cores)")
    a = ap.parse_args()
    for n in a.envs:
        out = {}
        for b in BACKENDS:
            print(f"{b}: physics and env at {n} envs ...", file=sys.stderr, flush=True)
            out[b] = env_cases(b, n, a.steps, a.repeats, a.threads)
        for key in ("physics", "env"):
            _line(key, n, out, key, compile_s={b: round(out[b]["compile_s"][key], 1)
                                               for b in BACKENDS})
    for n in [None, *a.train_envs]:
        out = {}
        for b in BACKENDS:
            print(f"{b}: PPO iteration ({n or 'cpu preset'} envs) ...", file=sys.stderr,
                  flush=True)
            out[b] = train_case(b, n, a.iterations, a.threads)
        _line("train", out["jax"]["num_envs"], out, "train",
              preset="cpu", update_share={b: round(out[b]["update_share"], 3) for b in BACKENDS},
              rollout_ratio=round(out["mujoco"]["rollout"] / out["jax"]["rollout"], 2))


if __name__ == "__main__":
    main()
