"""Simulation throughput benchmark: env-steps/s of the MJX Go2 simulation on the 'jax' backend.

An env-step is one 0.02 s control step (``MjxSim.step``: 4 physics substeps with the PD law) of one
environment; steps_per_s = num_envs * control steps / wall seconds. Two cases per terrain backend
('box' geom or 'hfield' heightfield) and env count:

* ``physics``: the vmapped ``MjxSim.step`` with random actions U(-1, 1) * 0.3 (fresh every step), on
  fixed per-env ``PhysicsParams`` written into the model with ``MjxSim.model_for``.
* ``physics+terrain``: the same, plus every step each env re-samples its box (``sample_box`` with
  a per-env beta), writes it into its params (box geom size/pos, or the rendered heightfield
  data) and computes its 784-point height map at the lidar site.

Each timed call is one jitted ``lax.scan`` over ``--steps`` control steps for all envs. The robot
starts standing at q_nom 2 m in front of the box (x = -2, trunk z = 0.3). Compile time (lowering
plus XLA compilation) is reported separately as compile_s; after one warm-up call the best of
``--repeats`` calls (timed with block_until_ready) gives steps_per_s. Setting
JAX_COMPILATION_CACHE_DIR (read by JAX itself) enables the persistent cache, which then makes
compile_s small on reruns.

Output: one JSON line per case on stdout; progress on stderr. Example:

    python benchmarks/sim_throughput.py --envs 64 256 1024 --terrain box hfield
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from importlib import metadata
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from bench_timing import time_calls

from parkour.physics import config as pc
from parkour.physics import terrain as tr
from parkour.physics.config import SimConfig
from parkour.physics.interface import PDParams, PhysicsParams
from parkour.physics.mjx import MjxSim  # imports mjx quietly

ACTION_SCALE = 0.3  # random actions U(-1, 1) * 0.3, on top of the PD law's own action scale
START_X = -2.0  # m, in front of the box at the arena centre
START_Z = 0.3  # m, trunk height at reset

Carry = tuple[Any, ...]


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def yaw_from_quat(quat: jax.Array) -> jax.Array:
    """Yaw (rad) of a (w, x, y, z) quaternion."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def write_box(sim: MjxSim, params: PhysicsParams, box: tr.Box, grid: jax.Array) -> PhysicsParams:
    """One env's params with its box written in (box geom fields, or heightfield data)."""
    if sim.cfg.terrain == "hfield":
        return params.replace(hfield_data=tr.render_hfield(box, grid, sim.terrain_cfg))
    size, pos = tr.box_geom_fields(box, params.geom_size, params.geom_pos, sim.ids.box_geom)
    return params.replace(geom_size=size, geom_pos=pos)


def make_initial_carry(sim: MjxSim, num_envs: int, seed: int) -> Carry:
    """(data, params, beta, key, height map) for num_envs envs, standing at x = -2."""
    m = sim.mj_model
    grid = jnp.asarray(tr.hfield_grid(sim.terrain_cfg))
    key = jax.random.PRNGKey(seed)
    k_beta, k_box, key = jax.random.split(key, 3)
    beta = jax.random.uniform(k_beta, (num_envs,))
    base = sim.default_params()
    qpos0 = jnp.asarray(m.qpos0, jnp.float32).at[0].set(START_X).at[2].set(START_Z)
    qpos0 = qpos0.at[7:].set(sim.q_nom)

    def init_one(k: jax.Array, b: jax.Array) -> tuple[Any, PhysicsParams]:
        box = tr.sample_box(k, b, sim.terrain_cfg)
        params = write_box(sim, base, box, grid)
        data = sim.init_data(params, qpos0, jnp.zeros(m.nv, jnp.float32))
        return data, params

    data, params = jax.jit(jax.vmap(init_one))(jax.random.split(k_box, num_envs), beta)
    hmap = jnp.zeros((num_envs, sim.terrain_cfg.num_map_points), jnp.float32)
    return data, params, beta, key, hmap


def make_rollout(sim: MjxSim, num_envs: int, steps: int, with_terrain: bool) -> Callable:
    """A function carry -> carry running `steps` control steps of all envs in one lax.scan."""
    pd = PDParams.nominal()
    cfg = sim.terrain_cfg
    grid = jnp.asarray(tr.hfield_grid(cfg))
    lidar = sim.ids.lidar_site

    def physics_one(params: PhysicsParams, data: Any, action: jax.Array) -> Any:
        data, _, _ = sim.step(params, data, action, pd)
        return data

    def terrain_one(
        params: PhysicsParams, data: Any, action: jax.Array, key: jax.Array, beta: jax.Array
    ) -> tuple[Any, PhysicsParams, jax.Array]:
        box = tr.sample_box(key, beta, cfg)
        params = write_box(sim, params, box, grid)
        data, _, _ = sim.step(params, data, action, pd)
        lidar_xy = data.site_xpos[lidar, :2]
        hmap = tr.height_map(box, lidar_xy, yaw_from_quat(data.qpos[3:7]), data.qpos[2], cfg)
        return data, params, hmap

    def body(carry: Carry, _: None) -> tuple[Carry, None]:
        data, params, beta, key, hmap = carry
        key, k_act, k_box = jax.random.split(key, 3)
        action = ACTION_SCALE * jax.random.uniform(
            k_act, (num_envs, 12), minval=-1.0, maxval=1.0
        )
        if with_terrain:
            keys = jax.random.split(k_box, num_envs)
            data, params, hmap = jax.vmap(terrain_one)(params, data, action, keys, beta)
        else:
            data = jax.vmap(physics_one)(params, data, action)
        return (data, params, beta, key, hmap), None

    def rollout(carry: Carry) -> Carry:
        carry, _ = jax.lax.scan(body, carry, None, length=steps)
        return carry

    return jax.jit(rollout, donate_argnums=0)


def versions() -> dict[str, Any]:
    def dist(name: str) -> str | None:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    return {
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "mujoco_mjx": dist("mujoco-mjx"),
        "cpu_count": os.cpu_count(),
        "backend": "jax",
        "device": jax.devices()[0].platform,
    }


def run_case(
    sim: MjxSim, num_envs: int, steps: int, repeats: int, with_terrain: bool, seed: int
) -> dict[str, Any]:
    case = "physics+terrain" if with_terrain else "physics"
    log(f"[{case} / {sim.cfg.terrain} / {num_envs} envs] compiling ...")
    carry = make_initial_carry(sim, num_envs, seed)
    jax.block_until_ready(carry)
    rollout = make_rollout(sim, num_envs, steps, with_terrain)
    t0 = time.perf_counter()
    compiled = rollout.lower(carry).compile()
    compile_s = time.perf_counter() - t0
    carry, times = time_calls(compiled, carry, repeats)
    qpos = np.asarray(carry[0].qpos)
    if not np.isfinite(qpos).all():
        log("  warning: non-finite qpos after the rollout")
    best = min(times)
    log(
        f"  compile {compile_s:.1f} s, call best {best:.3f} s / median {np.median(times):.3f} s,"
        f" trunk z mean {qpos[:, 2].mean():.3f} m"
    )
    return {
        "case": case,
        "terrain": sim.cfg.terrain,
        "num_envs": num_envs,
        "steps": steps,
        "repeats": repeats,
        "steps_per_s": num_envs * steps / best,
        "steps_per_s_median": num_envs * steps / float(np.median(times)),
        "compile_s": compile_s,
        **versions(),
    }


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", type=int, nargs="+", default=[64, 256, 1024], help="env counts")
    p.add_argument(
        "--hfield-envs",
        type=int,
        nargs="+",
        default=None,
        help="env counts for the hfield backend (default: same as --envs)",
    )
    p.add_argument("--steps", type=int, default=20, help="control steps per timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per case (best reported)")
    p.add_argument(
        "--terrain", nargs="+", choices=["box", "hfield"], default=["box", "hfield"]
    )
    p.add_argument(
        "--case", nargs="+", choices=["physics", "physics+terrain"],
        default=["physics", "physics+terrain"],
    )
    p.add_argument(
        "--leg-collision", nargs="+", choices=["off", "box", "all"], default=["box"],
        help="SimConfig.leg_collision values to compare (thigh / shin capsules)",
    )
    p.add_argument(
        "--foot-condim", type=int, nargs="+", choices=[3, 4, 6], default=[3],
        help="SimConfig.foot_condim values to compare",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoke", action="store_true", help="8 envs, 2 steps, box only, 1 repeat")
    args = p.parse_args(argv)
    if args.smoke:
        args.envs, args.hfield_envs, args.steps, args.repeats = [8], None, 2, 1
        args.terrain = ["box"]
    if min(args.envs) < 1 or args.steps < 1 or args.repeats < 1:
        p.error("--envs, --steps and --repeats must be >= 1")
    return args


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    log(f"jax {jax.__version__} on {jax.devices()[0]}, {os.cpu_count()} CPUs")
    for terrain_name in args.terrain:
        env_counts = args.envs
        if terrain_name == "hfield" and args.hfield_envs is not None:
            env_counts = args.hfield_envs
        for legs, condim in itertools.product(args.leg_collision, args.foot_condim):
            sim_cfg = SimConfig(
                backend="jax", terrain=terrain_name, leg_collision=legs, foot_condim=condim
            )
            sim = MjxSim(sim_cfg, pc.TerrainConfig())
            for num_envs in env_counts:
                for case in args.case:
                    result = run_case(
                        sim, num_envs, args.steps, args.repeats, case == "physics+terrain",
                        args.seed,
                    )
                    extra = {"leg_collision": legs, "foot_condim": condim}
                    print(json.dumps({**result, **extra}), flush=True)


if __name__ == "__main__":
    main()
