"""Full BoxClimbEnv step vs physics-only step, env-steps/s at N envs on this machine.

The physics-only case runs ``Sim.step`` on the same per-env model fields the env carries; the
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
import time

import jax
import jax.numpy as jnp
from bench_timing import time_calls


def _rate(fn, state, steps: int, n: int, repeats: int) -> tuple[float, float]:
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: (fn(c), None), s, None, length=steps)[0])
    t0 = time.perf_counter()
    compiled = run.lower(state).compile()
    compile_s = time.perf_counter() - t0
    _, times = time_calls(compiled, state, repeats)
    return steps * n / min(times), compile_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    from parkour.env import BoxClimbEnv

    env = BoxClimbEnv()
    n = a.envs
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))
    zeros = jnp.zeros((n, env.action_size))

    def physics(s):
        def one(st):
            data, _, _ = env.sim.step(st.params, st.data, jnp.zeros(12), st.pd)
            return st.replace(data=data)

        return jax.vmap(one)(s)

    print(f"physics-only at {n} envs ...", file=sys.stderr)
    phys, c_phys = _rate(physics, state, a.steps, n, a.repeats)
    print(f"full env at {n} envs ...", file=sys.stderr)
    full, c_full = _rate(lambda s: jax.vmap(env.step)(s, zeros), state, a.steps, n, a.repeats)
    print(f"batched env step at {n} envs ...", file=sys.stderr)
    batch, c_batch = _rate(lambda s: env.step_batch(s, zeros), state, a.steps, n, a.repeats)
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
