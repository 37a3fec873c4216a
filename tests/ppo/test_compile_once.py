"""The jitted PPO train step compiles once, keeps a 32-bit state and donates its input.

What a GPU run depends on, checked on CPU:

* one XLA compilation of ``train_step`` over several iterations (counted from JAX's own
  ``jax_log_compiles`` records: a retrace or recompile of a later iteration makes it 2);
* every leaf of the TrainState is float32 / int32 / uint32 / bool (no float64, no weak types,
  which would retrigger compilation when the first output replaces the initial state);
* the input state is donated: after a call every array of the old state is deleted, and JAX
  reports no donated buffer it could not use.

The toy point mass runs the whole loop in the default suite. For ``BoxClimbEnv`` the default suite
checks, by tracing only (no XLA compile), that one iteration maps the state's abstract values onto
themselves (so the second iteration hits the cache); the full 3-iteration run on the real env
is under ``-m slow`` (one MJX train-step compile, ~1 min on the 2-core CPU).
"""

from __future__ import annotations

import dataclasses
import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import jax
import jax.numpy as jnp
import pytest

from parkour.ppo.trainer import Trainer, TrainState, make_trainer
from parkour.task.toy import PointMassEnv, toy_ppo_config

OK_DTYPES = {"float32", "int32", "uint32", "bool"}
STEP_NAME = "_local_train_step"  # the jitted function's name in JAX's compile log


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


@contextmanager
def compile_log() -> Iterator[list[str]]:
    """Collect JAX's compile / trace log messages (``jax_log_compiles``) inside the block."""
    handler = _Records()
    logger = logging.getLogger("jax")
    old_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    try:
        with jax.log_compiles(True):
            yield handler.messages
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)


def xla_compiles(messages: list[str], name: str) -> int:
    """Number of XLA compilations of ``jit(name)`` in the collected messages (a persistent
    compilation-cache hit still logs one: the count is the number of cache misses of jit)."""
    return sum(m.startswith(f"Compiling jit({name})") for m in messages)


def traces(messages: list[str], name: str) -> int:
    return sum(m.startswith(f"Finished tracing {name} ") for m in messages)


def non_32bit(tree: Any) -> list[str]:
    """'path: dtype' of every leaf that is not float32 / int32 / uint32 / bool, or is weak."""
    bad = []
    for path, x in jax.tree_util.tree_leaves_with_path(tree):
        if str(x.dtype) not in OK_DTYPES or getattr(x, "weak_type", False):
            weak = " (weak)" if getattr(x, "weak_type", False) else ""
            bad.append(f"{jax.tree_util.keystr(path)}: {x.dtype}{weak}")
    return bad


def avals(tree: Any) -> list[tuple[tuple[int, ...], str, bool]]:
    return [
        (tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False)))
        for x in jax.tree.leaves(tree)
    ]


def run_iterations(trainer: Trainer, iterations: int) -> tuple[TrainState, list[str], int]:
    """Run ``iterations`` train steps, checking donation at each. Returns the final state, the
    compile log and the jit's dispatch-cache size after the last call."""
    state = trainer.init_state()
    assert non_32bit(state) == []
    step = trainer.make_train_step()
    sizes = []
    with compile_log() as messages, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(iterations):
            old = jax.tree.leaves(state)
            state, metrics = step(state)
            jax.block_until_ready((state, metrics))
            alive = [i for i, x in enumerate(old) if not x.is_deleted()]
            assert alive == [], f"{len(alive)} of {len(old)} input leaves were not donated"
            assert non_32bit(state) == []
            assert all(jnp.isfinite(v) for k, v in metrics.items() if k.startswith("losses/"))
            if hasattr(step, "_cache_size"):
                sizes.append(step._cache_size())
    unusable = [str(w.message) for w in caught if "donated" in str(w.message).lower()]
    assert unusable == [], unusable
    # On one device the first output's env-axis shardings read P() instead of P('data')
    # (equivalent on a 1-device mesh; no recompilation), which may add one dispatch-cache
    # entry; after that the cache must not grow.
    if len(sizes) >= 3:
        assert sizes[-1] == sizes[1], f"dispatch cache kept growing: {sizes}"
    return state, messages, sizes[-1] if sizes else -1


def test_compile_counter_sees_a_recompile() -> None:
    """Control: the counting used below does see a second compilation of a jitted function."""
    f = jax.jit(lambda x: x * 2.0 + 1.0)
    with compile_log() as messages:
        f(jnp.ones(3, jnp.float32))
        f(jnp.ones(3, jnp.float32))
        assert xla_compiles(messages, "<lambda>") == 1
        f(jnp.ones(4, jnp.float32))  # new shape: compiles again
    assert xla_compiles(messages, "<lambda>") == 2
    assert traces(messages, "<lambda>") == 2


def test_toy_train_step_compiles_once_and_donates() -> None:
    trainer = make_trainer(PointMassEnv(), toy_ppo_config())
    state, messages, _ = run_iterations(trainer, 3)
    assert int(state.iteration) == 3
    assert xla_compiles(messages, STEP_NAME) == 1, [m[:120] for m in messages]
    assert traces(messages, STEP_NAME) == 1


def _tiny_box_trainer(backend: str = "jax") -> Trainer:
    """The paper preset (task + Table I networks) at 8 envs x 4 steps, 2 minibatches, 2 epochs:
    the same sizes as ``benchmarks/gpu_bench.py --smoke``; MJX physics unless told."""
    from parkour.task.env import BoxClimbEnv
    from parkour.training.config import preset

    cfg = preset("paper")
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(
        cfg.env, sim=dataclasses.replace(cfg.env.sim, backend=backend)))
    ppo = dataclasses.replace(
        cfg.ppo, num_envs=8, unroll_length=4, num_minibatches=2, num_updates_per_batch=2
    )
    return make_trainer(BoxClimbEnv(cfg.env), ppo)


def test_box_climb_train_step_is_a_fixed_point_of_avals() -> None:
    """Tracing only: the state after one iteration has exactly the initial state's shapes,
    dtypes and weak types, all 32-bit, so iteration 2 reuses iteration 1's program."""
    trainer = _tiny_box_trainer()
    state = jax.eval_shape(trainer._init, jax.random.PRNGKey(0))
    assert non_32bit(state) == []
    with compile_log() as messages:
        new_state, metrics = jax.eval_shape(trainer.make_train_step(), state)
    assert xla_compiles(messages, STEP_NAME) == 0  # eval_shape compiles nothing
    assert avals(new_state) == avals(state)
    assert jax.tree.structure(new_state) == jax.tree.structure(state)
    assert non_32bit(new_state) == [] and non_32bit(metrics) == []


@pytest.mark.slow
def test_box_climb_train_step_compiles_once_and_donates() -> None:
    trainer = _tiny_box_trainer()
    state, messages, _ = run_iterations(trainer, 3)
    assert int(state.iteration) == 3
    assert xla_compiles(messages, STEP_NAME) == 1, [m[:120] for m in messages]
    assert traces(messages, STEP_NAME) == 1


HOST_PRIMITIVES = ("callback", "infeed", "outfeed")  # pure/io/debug callbacks, in/outfeed


def primitives(jaxpr: Any) -> set[str]:
    """Names of every primitive in a (closed) jaxpr, nested ones (scan, cond, shard_map,
    custom_vjp, pjit bodies) included."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    names: set[str] = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                if hasattr(sub, "eqns") or hasattr(getattr(sub, "jaxpr", None), "eqns"):
                    names |= primitives(sub)
    return names


def host_round_trips(names: set[str]) -> list[str]:
    return sorted(n for n in names if any(h in n for h in HOST_PRIMITIVES))


def test_host_primitive_finder_sees_a_callback() -> None:
    """Control: a debug callback nested in a scan inside a jit is found."""

    def body(c: jax.Array, _: None) -> tuple[jax.Array, None]:
        jax.debug.callback(lambda v: None, c)
        return c + 1.0, None

    f = jax.jit(lambda x: jax.lax.scan(body, x, None, length=2)[0])
    assert host_round_trips(primitives(jax.make_jaxpr(f)(jnp.zeros(())))) == ["debug_callback"]


def test_box_climb_train_step_has_no_host_round_trips() -> None:
    """The whole iteration (rollout scan over MJX physics, GAE, epochs of minibatch updates)
    is one device program: no callback, infeed or outfeed anywhere in it."""
    trainer = _tiny_box_trainer()
    state = jax.eval_shape(trainer._init, jax.random.PRNGKey(0))
    names = primitives(jax.make_jaxpr(trainer.make_train_step())(state))
    assert "scan" in names and "while" in names  # the rollout and MJX's solver loops are in it
    assert host_round_trips(names) == []


def test_mujoco_backend_train_step_leaves_xla_only_for_the_physics() -> None:
    """With MuJoCo C physics the iteration is still one jitted program; its only host round
    trip is the physics call (one pure_callback inside the rollout scan)."""
    trainer = _tiny_box_trainer("mujoco")
    state = jax.eval_shape(trainer._init, jax.random.PRNGKey(0))
    jaxpr = jax.make_jaxpr(trainer.make_train_step())(state)
    assert host_round_trips(primitives(jaxpr)) == ["pure_callback"]
    assert str(jaxpr).count("pure_callback") == 1


def test_toy_train_step_runs_under_disallowed_transfers() -> None:
    """Two iterations with implicit host <-> device transfers disallowed."""
    trainer = make_trainer(PointMassEnv(), toy_ppo_config())
    state = trainer.init_state()
    step = trainer.make_train_step()
    state, _ = step(state)  # compile outside the guard (constants may be transferred then)
    with jax.transfer_guard("disallow"):
        state, metrics = step(state)
        jax.block_until_ready((state, metrics))
    assert int(state.iteration) == 2
