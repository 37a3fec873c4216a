"""The PPO host loop: ``train`` runs the jitted train step of :mod:`parkour.ppo.trainer` over
the iterations and logs, checkpoints and guards each of them; the run directory
(:mod:`parkour.ppo.rundir`), the metrics sinks (:mod:`parkour.ppo.sinks`) and the stop signals
(:mod:`parkour.ppo.interrupts`) live in their own modules.

With several processes (:mod:`parkour.common.distributed`) every process runs this loop on the same
replicated state; process 0 alone writes the run directory and holds its lock, all of them take
part in checkpoint saves / restores, and a stop signal to any process stops all of them at the
same iteration boundary."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax

from parkour.common import distributed
from parkour.ppo import checkpoint as ckpt
from parkour.ppo import rundir
from parkour.ppo.config import PPOConfig
from parkour.ppo.hostloop import EvalFn, HostLoop
from parkour.ppo.overlap import OverlapLoop
from parkour.ppo.progress import ProgressBar
from parkour.ppo.protocol import Env, MigrateStateEnv
from parkour.ppo.sinks import MetricsSinks
from parkour.ppo.trainer import Trainer, TrainState, make_trainer


@dataclass
class TrainResult:
    run_dir: Path
    state: TrainState
    history: list[dict[str, Any]]  # the metrics rows written by THIS call
    policy_path: Path
    iterations: int  # completed iterations in total
    env_steps: int


def train(
    env: Env,
    cfg: PPOConfig,
    run_dir: str | Path,
    *,
    resume: bool = False,
    overwrite: bool = False,
    extra_config: dict[str, Any] | None = None,
    progress: bool = True,
    eval_fn: EvalFn | None = None,
    devices: Sequence[jax.Device] | None = None,
    show: Callable[[dict[str, Any]], str] | None = None,
    init_from: str | Path | None = None,
) -> TrainResult:
    """Train PPO on ``env`` and write a run directory.

    ``run_dir`` gets ``config.json`` (resolved config + ``extra_config``), ``metrics.jsonl``
    (one JSON object per iteration, with ``iteration`` and ``env_steps``), TensorBoard events
    under ``tb/``, orbax checkpoints under ``checkpoints/`` (every ``cfg.checkpoint_every``
    iterations and at the end) and the final policy ``policy.npz`` + ``policy.json``.

    ``resume=True`` continues from the latest complete checkpoint (bitwise identical to an
    uninterrupted run on CPU); an existing non-empty ``run_dir`` without ``resume`` or
    ``overwrite`` raises ``FileExistsError``. A non-finite loss raises ``FloatingPointError``
    naming the iteration. ``eval_fn(state, iteration) -> {name: value}`` is called every
    ``cfg.eval_every`` iterations and its values are logged with the iteration's metrics.
    ``show(row) -> text``: what the progress bar shows of the task's metrics row.
    ``init_from`` (a new run only; ignored with ``resume``): start from the newest checkpoint
    of that other run, under this call's config (:func:`parkour.ppo.rundir.fork`); its
    config.json records the parent under ``init_from``. ``time_s`` counts the run's whole
    training time: a resumed or forked run's clock continues from its last row.
    """
    run_dir = Path(run_dir)
    parent = None if resume or init_from is None else Path(init_from)
    if parent is not None and parent.resolve() == run_dir.resolve():
        raise ValueError(f"--init-from {parent} is the run being written; use --resume to "
                         "continue a run")
    trainer = make_trainer(env, cfg, devices)  # validates before touching the disk
    distributed.agree("config", json.dumps([cfg.to_dict(), str(run_dir), resume, overwrite,
                                            extra_config, str(parent)], sort_keys=True,
                                           default=str))
    with rundir.claimed(run_dir, resume, overwrite):
        return _train_claimed(trainer, run_dir, resume, extra_config, progress, eval_fn, show,
                              parent)


def _migration(env: Env) -> ckpt.Migrate | None:
    """The env's ``migrate_state`` hook applied to a saved TrainState's ``env_state``."""
    if not isinstance(env, MigrateStateEnv):
        return None
    return lambda saved: {**saved, "env_state": env.migrate_state(saved["env_state"])}


def _train_claimed(
    trainer: Trainer,
    run_dir: Path,
    resume: bool,
    extra_config: dict[str, Any] | None,
    progress: bool,
    eval_fn: EvalFn | None,
    show: Callable[[dict[str, Any]], str] | None,
    parent: Path | None,
) -> TrainResult:
    """The body of :func:`train`, run while holding the run dir's lock: start (or resume, or
    fork from ``parent``), write ``config.json``, run the loop, then keep a final checkpoint
    and the policy."""
    cfg = trainer.cfg
    main = distributed.is_main()  # process 0 writes the run dir
    state, start, origin = trainer.init_state(), 0, None
    if resume:
        state, start, saved = rundir.restore(run_dir, cfg, state, _migration(trainer.env))
        if extra_config is None:
            extra_config = saved.get("extra")
        origin = saved.get("init_from")
    elif parent is not None:
        state, start, origin = rundir.fork(parent, run_dir, state, _migration(trainer.env))
    if main:
        doc = rundir.config_document(trainer, extra_config)
        rundir.write_config(run_dir, doc if origin is None else doc | {"init_from": origin})

    steps = rundir.step_count(cfg, origin)
    sinks = MetricsSinks(run_dir, main, purge_step=steps.env_steps(start) if resume else None)
    bar = ProgressBar(progress and main, steps.env_steps(steps.last_iteration(cfg.total_env_steps)),
                      steps.env_steps(start), show)
    loop_type = OverlapLoop if cfg.overlap else HostLoop
    loop = loop_type(trainer, run_dir, state, start, sinks, bar, eval_fn,
                     rundir.elapsed_s(run_dir), steps)
    loop.run()

    state = loop.state
    if ckpt.latest_checkpoint(loop.checkpoints.root) is None:  # e.g. resumed a finished run
        loop.checkpoints.save(int(state.iteration), state)
    policy_path = rundir.save_policy(run_dir, state, loop.policy_spec)
    done_iters = int(state.iteration)
    return TrainResult(
        run_dir=run_dir,
        state=state,
        history=loop.history,
        policy_path=policy_path,
        iterations=done_iters,
        env_steps=steps.env_steps(done_iters),
    )
