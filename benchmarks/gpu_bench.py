"""GPU check of the box-climbing task: env and training throughput, one JSON line per case.

    python benchmarks/gpu_bench.py                      # on a GPU: the full check (docs/gpu.md)
    python benchmarks/gpu_bench.py --smoke              # tiny sizes, on a CPU in ~2 min
    python benchmarks/gpu_bench.py --out gpu_bench.jsonl --benches train

Cases (in this order, so that a run cut short by a timeout still has the most important lines):

* ``train``: the ``paper`` preset (Table II: 8,000 envs x unroll 60 = 480,000 env steps per
  iteration, 10 minibatches x 10 epochs; Table I networks) on ``BoxClimbEnv``. The jitted,
  state-donating ``train_step`` is lowered and compiled first (``compile_s``), then run for
  1 + ``--train-iterations`` iterations; the first iteration is reported apart
  (``first_iteration_s``) and excluded; ``value`` is batch_size / mean(timed iteration s).
  Goal: >= 300,000 env steps/s on one H100 (3e9 env steps in < 3 h).
* ``rollout`` (only with ``--rollout``): the trainer's rollout alone (policy + env, no update).
* ``physics`` / ``env`` per MJX backend (``jax``; ``warp`` when MJX's warp backend is usable, else
  one ``skipped`` line saying why) and per env count: ``physics`` is the vmapped ``MjxSim.step``
  (4 substeps of the PD law) on the env's per-env model fields, ``env`` is the full
  ``BoxClimbEnv.step_batch`` as the trainer runs it (delay, physics, pushes, rewards,
  curriculum, observations, batched auto-reset).
  Random actions U(-1, 1), one jitted ``lax.scan`` of ``--steps`` control steps per call, the
  carry donated; ``value`` is the median over ``--repeats`` calls after one warm-up call.
* ``memory``: the device's ``memory_stats()['peak_bytes_in_use']`` (null where the backend has
  no memory stats, e.g. CPU). Every line also carries ``peak_bytes_in_use`` so far.

Every JSON line has: bench, backend, num_envs, value, values, units, device, platform,
num_devices, versions (jax, jaxlib, mujoco, mujoco_mjx, mujoco_warp, warp), smoke. A case that
raises gives a line with ``error`` and ``value: null`` and the script goes on (exit code 1 at
the end). JSON goes to stdout (and is appended to ``--out``); progress and library chatter go
to stderr. Everything runs in float32 (``jax_enable_x64`` is forced off).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import platform
import statistics
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from importlib import metadata
from typing import Any, TextIO

import jax
import jax.numpy as jnp
import numpy as np
from bench_timing import time_calls

jax.config.update("jax_enable_x64", False)

GOAL_TRAIN_SPS = 300_000.0  # paper preset on one H100: 3e9 env steps in < 3 h
PAPER_TOTAL_STEPS = 3_000_000_000
OK_DTYPES = frozenset({"float32", "int32", "uint32", "bool"})

SMOKE_XLA_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
SMOKE = {
    "envs": [8],
    "steps": 2,
    "repeats": 1,
    "train_iterations": 1,  # + 1 excluded first iteration = 2 iterations
    "train_num_envs": 8,
    "train_unroll_length": 4,
    "train_num_minibatches": 2,
    "train_epochs": 2,
}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _dist_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def warp_status() -> tuple[bool, str]:
    """(usable, reason) of MJX's warp implementation (``parkour.physics.mjx.warp_available``:
    warp-lang,
    the optional GPU extra, and the MuJoCo Warp that mujoco-mjx ships)."""
    from parkour.physics.mjx import WARP_IMPORT_MESSAGE, warp_available

    if warp_available():
        return True, "ok"
    said = "; ".join(WARP_IMPORT_MESSAGE.splitlines()) or "no import message"
    return False, f"MJX's warp backend is not usable ({said})"


def device_info() -> dict[str, Any]:
    devs = jax.devices()
    d0 = devs[0]
    return {
        "device": str(getattr(d0, "device_kind", d0)),
        "device_repr": str(d0),
        "platform": d0.platform,
        "num_devices": len(devs),
        "local_devices": [str(d) for d in jax.local_devices()],
    }


def versions() -> dict[str, Any]:
    import mujoco

    return {
        "jax": jax.__version__,
        "jaxlib": _dist_version("jaxlib"),
        "mujoco": mujoco.__version__,
        "mujoco_mjx": _dist_version("mujoco-mjx"),
        "mujoco_warp": "vendored in mujoco-mjx " + str(_dist_version("mujoco-mjx")),
        "warp": _dist_version("warp-lang"),
        "python": platform.python_version(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def _device_peak(device: Any) -> int | None:
    try:
        stats = device.memory_stats()
    except Exception:
        return None
    value = (stats or {}).get("peak_bytes_in_use")
    return None if value is None else int(value)


def peak_bytes() -> int | None:
    """Peak bytes in use on device 0 so far (None where the backend keeps no stats)."""
    return _device_peak(jax.devices()[0])


class Reporter:
    """Writes one JSON line per case with the common keys, to stdout and ``--out``."""

    def __init__(self, stream: TextIO, out_path: str | None, smoke: bool):
        self.stream = stream
        self.out_path = out_path
        self.common = {**device_info(), **versions(), "smoke": smoke}
        self.errors = 0

    def emit(
        self,
        bench: str,
        backend: str | None,
        num_envs: int | None,
        value: float | None,
        units: str,
        values: Sequence[float] | None = None,
        **extra: Any,
    ) -> dict[str, Any]:
        if "error" in extra:
            self.errors += 1
        row: dict[str, Any] = {
            "bench": bench,
            "backend": backend,
            "num_envs": num_envs,
            "value": value,
            "values": None if values is None else [float(v) for v in values],
            "units": units,
            **extra,
            "peak_bytes_in_use": peak_bytes(),
            **self.common,
        }
        line = json.dumps(row, default=str)
        print(line, file=self.stream, flush=True)
        if self.out_path:
            with open(self.out_path, "a") as f:
                f.write(line + "\n")
        return row


def _error_extra(err: BaseException) -> dict[str, str]:
    log(traceback.format_exc())
    return {"error": f"{type(err).__name__}: {err}"[:2000]}


def bad_dtypes(tree: Any) -> list[str]:
    """Dtypes in ``tree`` other than float32 / int32 / uint32 / bool (float64 would be here)."""
    return sorted({str(x.dtype) for x in jax.tree.leaves(tree)} - OK_DTYPES)


# ------------------------------------------------------------------------------------------------
# env / physics throughput
# ------------------------------------------------------------------------------------------------
def make_env(backend: str, leg_collision: str | None = None) -> Any:
    """The paper preset's env on ``backend`` (leg capsules as the preset, or ``leg_collision``)."""
    from parkour.task.env import BoxClimbEnv
    from parkour.training.config import preset

    env_cfg = preset("paper").env
    sim = dataclasses.replace(env_cfg.sim, backend=backend)
    if leg_collision is not None:
        sim = dataclasses.replace(sim, leg_collision=leg_collision)
    return BoxClimbEnv(dataclasses.replace(env_cfg, sim=sim))


def make_scan(env: Any, num_envs: int, steps: int, physics_only: bool) -> Callable:
    """carry (env_state, key) -> carry after ``steps`` control steps of all envs (jitted)."""
    a_size = int(env.action_size)

    def physics(state: Any, action: jax.Array) -> Any:
        def one(st: Any, a: jax.Array) -> Any:
            data, _, _ = env.sim.step(st.params, st.data, a, st.pd)
            return st.replace(data=data)

        return jax.vmap(one)(state, action)

    def full(state: Any, action: jax.Array) -> Any:
        return env.step_batch(state, action)  # the trainer's path (batched auto-reset)

    step_fn = physics if physics_only else full

    def body(carry: tuple[Any, jax.Array], _: None) -> tuple[tuple[Any, jax.Array], None]:
        state, key = carry
        key, k_act = jax.random.split(key)
        action = jax.random.uniform(k_act, (num_envs, a_size), jnp.float32, -1.0, 1.0)
        return (step_fn(state, action), key), None

    def run(carry: tuple[Any, jax.Array]) -> tuple[Any, jax.Array]:
        return jax.lax.scan(body, carry, None, length=steps)[0]

    return jax.jit(run, donate_argnums=0)


def bench_env(
    rep: Reporter, backend: str, num_envs: int, steps: int, repeats: int, legs: str
) -> None:
    log(f"[env/{backend}/legs {legs}] building env ...")
    env = make_env(backend, legs)
    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    state0 = jax.block_until_ready(jax.jit(jax.vmap(env.reset))(keys))
    reset_s = time.perf_counter() - t0
    for bench, physics_only in (("physics", True), ("env", False)):
        try:
            log(f"[{bench}/{backend}/{num_envs} envs] compiling ...")
            carry = (jax.tree.map(jnp.copy, state0), jax.random.PRNGKey(1))
            fn = make_scan(env, num_envs, steps, physics_only)
            t0 = time.perf_counter()
            compiled = fn.lower(carry).compile()
            compile_s = time.perf_counter() - t0
            carry, times = time_calls(compiled, carry, repeats)
            qpos = np.asarray(carry[0].data.qpos)
            rates = [num_envs * steps / t for t in times]
            log(f"  compile {compile_s:.1f} s, median {statistics.median(times):.4f} s/call")
            rep.emit(
                bench, backend, num_envs, statistics.median(rates), "env_steps/s", rates,
                best=max(rates), steps=steps, repeats=repeats, compile_s=compile_s,
                reset_compile_s=reset_s, finite_fraction=float(np.isfinite(qpos).all(-1).mean()),
                bad_dtypes=bad_dtypes(carry[0]), leg_collision=legs,
            )
            del carry, compiled
        except Exception as err:  # report and go on with the other cases
            rep.emit(
                bench, backend, num_envs, None, "env_steps/s", leg_collision=legs,
                **_error_extra(err),
            )


# ------------------------------------------------------------------------------------------------
# training throughput
# ------------------------------------------------------------------------------------------------
def paper_ppo(args: argparse.Namespace) -> Any:
    """The paper preset's PPOConfig, with the size overrides of the command line."""
    from parkour.training.config import preset

    ppo = preset("paper").ppo
    overrides = {
        "num_envs": args.train_num_envs,
        "unroll_length": args.train_unroll_length,
        "num_minibatches": args.train_num_minibatches,
        "num_updates_per_batch": args.train_epochs,
    }
    return dataclasses.replace(ppo, **{k: v for k, v in overrides.items() if v is not None})


def bench_train(rep: Reporter, args: argparse.Namespace) -> None:
    from parkour.ppo import param_count
    from parkour.ppo.trainer import make_trainer

    backend = args.train_backend
    cfg = paper_ppo(args)
    batch = cfg.batch_size
    shape = {
        "unroll_length": cfg.unroll_length,
        "batch_size": batch,
        "num_minibatches": cfg.num_minibatches,
        "minibatch_size": cfg.minibatch_size,
        "epochs": cfg.num_updates_per_batch,
        "network": dataclasses.asdict(cfg.network),
        "preset": "paper",
    }
    try:
        log(f"[train/{backend}] paper preset, {cfg.num_envs} envs x {cfg.unroll_length} ...")
        env = make_env(backend)
        trainer = make_trainer(env, cfg)
        t0 = time.perf_counter()
        state = jax.block_until_ready(trainer.init_state())
        init_s = time.perf_counter() - t0
        dtypes = bad_dtypes(state)
        n_params = param_count(state.params)

        if args.rollout:
            rollout = trainer.make_rollout_fn()
            t0 = time.perf_counter()
            r_compiled = rollout.lower(state).compile()
            r_compile_s = time.perf_counter() - t0
            jax.block_until_ready(r_compiled(state))
            r_times = []
            for _ in range(args.train_iterations):
                t0 = time.perf_counter()
                jax.block_until_ready(r_compiled(state))
                r_times.append(time.perf_counter() - t0)
            r_rates = [batch / t for t in r_times]
            rep.emit(
                "rollout", backend, cfg.num_envs, batch / statistics.mean(r_times),
                "env_steps/s", r_rates, compile_s=r_compile_s, **shape,
            )
            del r_compiled

        log(f"[train/{backend}] compiling the train step ...")
        t0 = time.perf_counter()
        compiled = trainer.make_train_step().lower(state).compile()
        compile_s = time.perf_counter() - t0
        log(f"  compile {compile_s:.1f} s")
        times: list[float] = []
        finite = True
        for i in range(1 + args.train_iterations):
            t0 = time.perf_counter()
            state, metrics = compiled(state)  # the old state is donated
            jax.block_until_ready((state, metrics))
            times.append(time.perf_counter() - t0)
            metrics = jax.device_get(metrics)
            finite &= all(
                math.isfinite(float(v)) for k, v in metrics.items() if k.startswith("losses/")
            )
            log(f"  iteration {i + 1}: {times[-1]:.3f} s ({batch / times[-1]:,.0f} env steps/s)")
        timed = times[1:]
        rates = [batch / t for t in timed]
        sps = batch / statistics.mean(timed)
        rep.emit(
            "train", backend, cfg.num_envs, sps, "env_steps/s", rates,
            compile_s=compile_s, init_s=init_s, first_iteration_s=times[0],
            iteration_s=statistics.mean(timed), timed_iterations=len(timed),
            goal=GOAL_TRAIN_SPS, meets_goal=bool(sps >= GOAL_TRAIN_SPS),
            hours_for_3e9=PAPER_TOTAL_STEPS / sps / 3600.0,
            losses_finite=bool(finite), bad_dtypes=dtypes, params=n_params,
            reward=float(metrics["train/reward"]), devices_used=trainer.num_devices, **shape,
        )
    except Exception as err:
        rep.emit("train", backend, cfg.num_envs, None, "env_steps/s", **shape, **_error_extra(err))


# ------------------------------------------------------------------------------------------------
# main
# ------------------------------------------------------------------------------------------------
FULL = {
    "envs": [8000, 1024, 4096],
    "steps": 20,
    "repeats": 5,
    "train_iterations": 3,
}
SIZE_KEYS = tuple(SMOKE)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--smoke", action="store_true",
                   help="tiny sizes for a CPU: 8 envs, 2 steps, paper preset at 8 envs x 4")
    p.add_argument("--envs", type=int, nargs="+", default=None,
                   help="env counts of the physics / env cases (default 8000 1024 4096)")
    p.add_argument("--backends", nargs="+", choices=["jax", "warp"], default=["jax", "warp"],
                   help="MJX backends of the physics / env cases")
    p.add_argument("--benches", nargs="+", choices=["train", "env"], default=["train", "env"])
    p.add_argument("--leg-collision", nargs="+", choices=["off", "box", "all"], default=["box"],
                   help="SimConfig.leg_collision values of the physics / env cases (the train "
                   "case uses the preset's, 'box')")
    p.add_argument("--steps", type=int, default=None,
                   help="control steps per timed env call (default 20)")
    p.add_argument("--repeats", type=int, default=None, help="timed env calls (default 5)")
    p.add_argument("--train-iterations", type=int, default=None,
                   help="timed training iterations after one excluded first one (default 3)")
    p.add_argument("--train-backend", choices=["jax", "warp"], default="jax")
    p.add_argument("--train-num-envs", type=int, default=None, help="default: preset (8000)")
    p.add_argument("--train-unroll-length", type=int, default=None, help="default: preset (60)")
    p.add_argument("--train-num-minibatches", type=int, default=None,
                   help="default: preset (10)")
    p.add_argument("--train-epochs", type=int, default=None, help="default: preset (10)")
    p.add_argument("--rollout", action="store_true",
                   help="also time the rollout alone (one more compiled program)")
    p.add_argument("--out", default=None, help="append the JSON lines to this file too")
    args = p.parse_args(argv)
    defaults = SMOKE if args.smoke else FULL
    for k in SIZE_KEYS:  # an explicit value wins over the (smoke) default
        if getattr(args, k) is None:
            setattr(args, k, defaults.get(k))
    if min(args.envs) < 1 or args.steps < 1 or args.repeats < 1 or args.train_iterations < 1:
        p.error("--envs, --steps, --repeats and --train-iterations must be >= 1")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.smoke and "XLA_FLAGS" not in os.environ:
        # Tiny sizes only test the plumbing: compile fast (MJX programs compile ~2x faster on
        # a CPU). Read when the backend starts, i.e. at the first jax.devices() below.
        os.environ["XLA_FLAGS"] = SMOKE_XLA_FLAGS
    json_stream = sys.stdout
    # Libraries print to stdout; keep stdout JSON-only. parkour.physics.mjx imports MJX and keeps
    # its
    # "Failed to import warp" lines for the warp case's skip reason.
    with contextlib.redirect_stdout(sys.stderr):
        import parkour.physics.mjx  # noqa: F401

        log(f"jax.devices(): {jax.devices()}")
        log(f"jax {jax.__version__}, backend {jax.default_backend()}, {os.cpu_count()} CPUs")
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        rep = Reporter(json_stream, args.out, args.smoke)
        rep.emit("device", jax.default_backend(), None, float(len(jax.devices())), "devices",
                 cpu_count=os.cpu_count(), host=platform.node(),
                 x64=bool(jax.config.jax_enable_x64))
        t_start = time.perf_counter()
        if "train" in args.benches:
            bench_train(rep, args)
        if "env" in args.benches:
            for backend in args.backends:
                if backend == "warp":
                    ok, why = warp_status()
                    if not ok:
                        rep.emit("physics+env", "warp", None, None, "env_steps/s", skipped=why)
                        continue
                for legs in args.leg_collision:
                    for n in args.envs:
                        bench_env(rep, backend, n, args.steps, args.repeats, legs)
        peak = peak_bytes()
        stats: dict[str, Any] | None = None
        with contextlib.suppress(Exception):
            stats = jax.devices()[0].memory_stats()
        rep.emit(
            "memory", jax.default_backend(), None, None if peak is None else float(peak),
            "bytes", bytes_limit=(stats or {}).get("bytes_limit"),
            per_device_peak=[_device_peak(d) for d in jax.devices()],
            wall_s=time.perf_counter() - t_start,
        )
    return 1 if rep.errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
