"""Full BoxClimbEnv step vs physics-only step, env-steps/s at N envs on this machine.

The physics-only case runs ``MjxSim.step`` on the same per-env model fields the env carries; the
full case runs ``BoxClimbEnv.step`` (DR-delayed action, physics, pushes, contacts, commands,
rewards, terminations, curriculum, observations with noise and both height maps, auto-reset)
vmapped (a new episode drawn for every env every step), and ``BoxClimbEnv.step_batch`` (the
trainer's path: new episodes drawn for the done envs only). Prints one JSON line with the rates
and the cost ratios (goal: full / physics cost <= 1.3).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
from bench_timing import physics_only, scan_rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    from parkour.task.env import BoxClimbEnv

    env = BoxClimbEnv()
    n = a.envs
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    zeros = jnp.zeros((n, env.action_size))

    print(f"physics-only at {n} envs ...", file=sys.stderr)
    phys, c_phys = scan_rate(physics_only(env), state, a.steps, n, a.repeats)
    print(f"full env at {n} envs ...", file=sys.stderr)
    full, c_full = scan_rate(lambda s: jax.vmap(env.step)(s, zeros), state, a.steps, n, a.repeats)
    print(f"batched env step at {n} envs ...", file=sys.stderr)
    batch, c_batch = scan_rate(lambda s: env.step_batch(s, zeros), state, a.steps, n, a.repeats)
    print(json.dumps({
        "bench": "env_throughput", "num_envs": n, "physics_steps_per_s": round(phys, 1),
        "env_steps_per_s": round(full, 1), "env_cost_ratio": round(phys / full, 3),
        "env_batch_steps_per_s": round(batch, 1), "env_batch_cost_ratio": round(phys / batch, 3),
        "leg_collision": env.cfg.sim.leg_collision,
        "compile_s": {"physics": round(c_phys, 1), "env": round(c_full, 1),
                      "env_batch": round(c_batch, 1)},
        "jax": jax.__version__, "cpu_count": os.cpu_count(),
        "device": jax.devices()[0].platform,
    }))


if __name__ == "__main__":
    main()
