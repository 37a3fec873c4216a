"""The PPO host loop: ``train`` runs the jitted train step of :mod:`parkour.ppo.trainer` and
does the I/O around it: the run directory (config, metrics.jsonl, TensorBoard, checkpoints,
the final policy), resume, the non-finite guard, Ctrl-C / SIGTERM, progress and warnings.

With several processes (:mod:`parkour.common.distributed`) every process runs this loop on the same
replicated state; process 0 alone writes the run directory and holds its lock, all of them take
part in checkpoint saves / restores, and a stop signal to any process stops all of them at the
same iteration boundary."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from parkour.common import distributed, runs
from parkour.ppo import checkpoint as ckpt
from parkour.ppo.config import RESUMABLE_FIELDS, PPOConfig
from parkour.ppo.progress import ProgressBar, UpdateHealth
from parkour.ppo.protocol import Env, MigrateStateEnv
from parkour.ppo.trainer import Trainer, TrainState, make_trainer


@dataclass
class TrainResult:
    run_dir: Path
    state: TrainState
    history: list[dict[str, Any]]  # the metrics rows written by THIS call
    policy_path: Path
    iterations: int  # completed iterations in total
    env_steps: int


def _json_value(x: Any) -> Any:
    x = float(x)
    return x if math.isfinite(x) else None


def _prepare_run_dir(run_dir: Path, resume: bool, overwrite: bool) -> None:
    """Checks that need no lock (nothing is created or deleted here)."""
    if resume and overwrite:
        raise ValueError("resume=True and overwrite=True are mutually exclusive")
    if run_dir.exists() and not run_dir.is_dir():
        raise NotADirectoryError(f"run dir {run_dir} exists and is not a directory")
    if resume and not (run_dir.is_dir() and not runs.only_lock(run_dir)):
        raise FileNotFoundError(f"resume=True but run dir {run_dir} is missing or empty")
    if run_dir.is_dir() and not runs.only_lock(run_dir) and not runs.is_run_dir(run_dir):
        # a folder of other files: refused before the lock file is created in it
        if not (resume or overwrite):
            raise FileExistsError(
                f"run dir {run_dir} is not empty; pass resume=True (--resume) to continue that "
                "run or overwrite=True (--overwrite) to delete it and start over"
            )
        runs.clear_run_dir(run_dir)  # raises: not a run dir of this tool


def _claim_run_dir(run_dir: Path, resume: bool, overwrite: bool) -> None:
    """Under the run's lock: refuse an existing run without resume / overwrite, clear it for
    overwrite (only a run dir of this tool), clean a resumed run's leftover checkpoint folders,
    and mark the directory as a run dir."""
    non_empty = not runs.only_lock(run_dir)
    if resume:
        if not non_empty:
            raise FileNotFoundError(f"resume=True but run dir {run_dir} is missing or empty")
        for path in ckpt.clean_leftovers(run_dir / runs.CHECKPOINT_DIR):
            print(f"removed the unfinished checkpoint folder {path}", file=sys.stderr)
    elif non_empty:
        if not overwrite:
            raise FileExistsError(
                f"run dir {run_dir} is not empty; pass resume=True (--resume) to continue that "
                "run or overwrite=True (--overwrite) to delete it and start over"
            )
        runs.clear_run_dir(run_dir)
    runs.mark_run_dir(run_dir)


def _check_resume_config(run_dir: Path, cfg: PPOConfig) -> dict[str, Any]:
    path = run_dir / runs.CONFIG_FILE
    saved = runs.read_json(path)
    old = dict(runs.get_key(saved, path, "ppo", kind=dict))
    new = json.loads(json.dumps(cfg.to_dict()))
    for d in (old, new):
        d.pop("derived", None)
    changed = sorted(
        k for k in set(old) | set(new) if k not in RESUMABLE_FIELDS and old.get(k) != new.get(k)
    )
    if changed:
        detail = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in changed)
        raise ValueError(
            f"cannot resume {run_dir}: the config differs from the saved one in {detail} "
            f"(only {sorted(RESUMABLE_FIELDS)} may change)"
        )
    return saved


def _truncate_metrics(path: Path, iteration: int) -> None:
    """Drop metrics rows written after the checkpoint we resume from."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["iteration"] <= iteration:
                keep.append(line)
        except (json.JSONDecodeError, KeyError):
            continue  # a torn last line
    path.write_text("".join(k + "\n" for k in keep))


def train(
    env: Env,
    cfg: PPOConfig,
    run_dir: str | Path,
    *,
    resume: bool = False,
    overwrite: bool = False,
    extra_config: dict[str, Any] | None = None,
    progress: bool = True,
    eval_fn: Callable[[TrainState, int], dict[str, float]] | None = None,
    devices: Sequence[jax.Device] | None = None,
    show: Callable[[dict[str, Any]], str] | None = None,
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
    """
    run_dir = Path(run_dir)
    trainer = make_trainer(env, cfg, devices)  # validates before touching the disk
    main = distributed.is_main()
    distributed.agree("config", json.dumps([cfg.to_dict(), str(run_dir), resume, overwrite,
                                            extra_config], sort_keys=True, default=str))
    if main:
        _prepare_run_dir(run_dir, resume, overwrite)
    # one writer per run (process 0), held until this call returns or raises
    with runs.RunLock(run_dir) if main else contextlib.nullcontext():
        if main:
            _claim_run_dir(run_dir, resume, overwrite)
        distributed.barrier("parkour: run dir claimed")
        return _train_claimed(trainer, cfg, run_dir, resume, extra_config, progress, eval_fn,
                              show)


def _migration(env: Env) -> ckpt.Migrate | None:
    """The env's ``migrate_state`` hook applied to a saved TrainState's ``env_state``."""
    if not isinstance(env, MigrateStateEnv):
        return None
    return lambda saved: {**saved, "env_state": env.migrate_state(saved["env_state"])}


def _train_claimed(
    trainer: Trainer,
    cfg: PPOConfig,
    run_dir: Path,
    resume: bool,
    extra_config: dict[str, Any] | None,
    progress: bool,
    eval_fn: Callable[[TrainState, int], dict[str, float]] | None,
    show: Callable[[dict[str, Any]], str] | None = None,
) -> TrainResult:
    """The body of :func:`train`, run while holding the run dir's lock."""
    env = trainer.env
    ckpt_root = run_dir / runs.CHECKPOINT_DIR
    metrics_path = run_dir / runs.METRICS_FILE
    main = distributed.is_main()  # process 0 writes the run dir

    state = trainer.init_state()
    start = 0
    if resume:
        saved = _check_resume_config(run_dir, cfg)

        def consistent(restored: TrainState, meta: dict[str, Any]) -> None:
            if int(restored.iteration) != meta.get("iteration"):
                raise ckpt.CheckpointError("its meta.json and state disagree on the iteration")

        if ckpt.latest_checkpoint(ckpt_root) is None:
            raise ckpt.CheckpointError(f"resume=True but {ckpt_root} holds no complete checkpoint")
        latest, state, meta, skipped = ckpt.restore_newest(ckpt_root, state, consistent,
                                                           _migration(env))
        for line in skipped:
            print(f"{line}; resuming from {latest.name}", file=sys.stderr)
        start = int(meta["iteration"])
        if main:
            _truncate_metrics(metrics_path, start)
        if extra_config is None:
            extra_config = saved.get("extra")
    config_doc = {
        "ppo": cfg.to_dict(),
        "env": {
            "type": f"{type(env).__module__}.{type(env).__qualname__}",
            "action_size": trainer.networks.action_size,
            "obs_layout": {k: list(v) for k, v in trainer.networks.obs_layout.items()},
        },
        "devices": [str(d) for d in trainer.mesh.devices.flat],
        "jax_version": jax.__version__,
        "policy_spec": trainer.policy_spec(),
        "extra": extra_config,
    }
    if main:
        (run_dir / runs.CONFIG_FILE).write_text(
            json.dumps(config_doc, indent=1, default=str) + "\n")

    from tensorboardX import SummaryWriter

    batch = cfg.batch_size
    total_iters = cfg.num_iterations
    writer: Any = (SummaryWriter(str(run_dir / runs.TB_DIR),
                                 purge_step=start * batch if resume else None)
                   if main else _NoWriter())
    bar = ProgressBar(progress and main, total_iters * batch, start * batch, show)
    history: list[dict[str, Any]] = []
    meta_base = {"policy_spec": trainer.policy_spec()}
    health = UpdateHealth(cfg)

    def save(it: int) -> None:
        ckpt.save_checkpoint(
            ckpt_root, it, state, {**meta_base, "env_steps": it * batch}, cfg.keep_checkpoints
        )

    interrupts = _DeferredInterrupts(bar.log)
    per = cfg.iterations_per_dispatch
    programs: dict[int, Callable] = {}

    def program(k: int) -> Callable:
        """The compiled train step of k iterations (one per dispatch size: at most two)."""
        if k not in programs:
            programs[k] = trainer.make_train_step(k).lower(state).compile()
        return programs[k]

    try:
        if start < total_iters:
            program(min(per, total_iters - start))  # compile before the clock starts
        interrupts.check()
        t_start = time.perf_counter()
        with open(metrics_path if main else os.devnull, "a") as mfile:
            it = start
            while it < total_iters:
                k = min(per, total_iters - it)
                t0 = time.perf_counter()
                state, out = program(k)(state)
                out = jax.device_get(out)
                dt = (time.perf_counter() - t0) / k
                rows_metrics = [out] if k == 1 else [
                    {name: v[i] for name, v in out.items()} for i in range(k)]
                for i, metrics in enumerate(rows_metrics):
                    n_done = it + i + 1
                    bad = {
                        name: float(v)
                        for name, v in metrics.items()
                        if name.startswith("losses/") and not np.isfinite(v)
                    }
                    if i == k - 1 and int(state.iteration) != n_done and not bad:
                        bad["parameters"] = float("nan")  # the guard rejected an update
                    if bad:
                        raise FloatingPointError(_save_last_good(
                            state, n_done, batch, bad, ckpt_root, run_dir, save,
                            trainer.policy_spec()))
                    row = {
                        "iteration": n_done,
                        "env_steps": n_done * batch,
                        "time_s": time.perf_counter() - t_start - dt * (k - 1 - i),
                    }
                    row.update({name: _json_value(v) for name, v in metrics.items()})
                    row["perf/sps"] = batch / dt
                    if (i == k - 1 and eval_fn is not None and cfg.eval_every
                            and n_done % cfg.eval_every == 0):
                        row.update({name: _json_value(v)
                                    for name, v in eval_fn(state, n_done).items()})
                    mfile.write(json.dumps(row) + "\n")
                    for name, v in row.items():
                        if name not in ("iteration", "env_steps") and v is not None:
                            writer.add_scalar(name, v, global_step=n_done * batch)
                    history.append(row)
                    warning = health.check(n_done, metrics)
                    if warning is not None:
                        bar.log(warning)
                mfile.flush()
                it += k
                bar.update(it * batch, history[-1])
                is_last = it == total_iters
                if is_last or (cfg.checkpoint_every and it % cfg.checkpoint_every == 0):
                    save(it)
                    writer.flush()
                interrupts.check()
    except KeyboardInterrupt:
        bar.close()
        _save_interrupted(state, start, ckpt_root, run_dir, save, trainer.policy_spec())
        raise
    finally:
        interrupts.restore()
        bar.close()
        writer.close()

    if ckpt.latest_checkpoint(ckpt_root) is None:  # e.g. resumed an already finished run
        save(int(state.iteration))
    policy_path = _save_policy(run_dir, state, trainer.policy_spec())
    done_iters = int(state.iteration)
    return TrainResult(
        run_dir=run_dir,
        state=state,
        history=history,
        policy_path=policy_path,
        iterations=done_iters,
        env_steps=done_iters * batch,
    )


def _save_policy(run_dir: Path, state: TrainState, policy_spec: dict[str, Any]) -> Path:
    """``policy.npz`` of ``state`` (replicated params: every process holds them; process 0
    writes)."""
    if distributed.is_main():
        ckpt.save_policy(run_dir, jax.device_get(state.params), jax.device_get(state.normalizer),
                         policy_spec)
    distributed.barrier("parkour: policy saved")
    return run_dir / ckpt.POLICY_FILE


class _NoWriter:
    """TensorBoard stand-in for the processes that do not write the run (all but process 0)."""

    def add_scalar(self, *args: Any, **kwargs: Any) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def _save_last_good(
    state: TrainState, n_done: int, batch: int, bad: dict[str, float], ckpt_root: Path,
    run_dir: Path, save: Callable[[int], None], policy_spec: dict[str, Any],
) -> str:
    """After a non-finite iteration: ``state`` holds the last good networks (the jitted step
    did not apply the bad update); keep them as a checkpoint (unless the newest one is already
    of that iteration) and ``policy.npz``. Returns the one-line error message."""
    good = int(state.iteration)
    names = ", ".join(f"{k} = {v}" for k, v in sorted(bad.items()))
    head = f"non-finite {names} at iteration {n_done} (env steps {n_done * batch})"
    if good == 0:
        return f"{head}; no iteration finished before it, nothing saved"
    latest = ckpt.latest_checkpoint(ckpt_root)
    if latest is None or int(ckpt.read_meta(latest)["iteration"]) < good:
        save(good)
        latest = ckpt.latest_checkpoint(ckpt_root)
    _save_policy(run_dir, state, policy_spec)
    return (f"{head}; the last good state (iteration {good}) is saved as {latest} and "
            f"{ckpt.POLICY_FILE}; continue with --resume")


class _DeferredInterrupts:
    """While training, Ctrl-C (SIGINT) and SIGTERM (a scheduler's preemption, ``kill``) stop the
    run at the next iteration boundary, where the newest state is whole and gets saved; a second
    signal stops at once. Deferring matters where Python runs inside the train step (the
    MuJoCo C physics callback): an interrupt there would abort the step with its input buffers
    donated. A no-op outside the main thread, where signal handlers cannot be set."""

    def __init__(self, log: Callable[[str], None]):
        self.signum: int | None = None
        self._log = log
        self._old: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt(f"signal {signum}")
        self.signum = signum
        self._log(f"signal {signum}: stopping after this iteration (send it again to stop now)")

    def check(self) -> None:
        """Raise KeyboardInterrupt when a signal came since training started, to this process
        or (several processes) to any of them: all stop at the same iteration boundary."""
        if distributed.any_process(self.signum is not None):
            raise KeyboardInterrupt(f"signal {self.signum}")

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _save_interrupted(
    state: TrainState, start: int, ckpt_root: Path, run_dir: Path, save: Callable[[int], None],
    policy_spec: dict[str, Any],
) -> None:
    """Ctrl-C or SIGTERM during training: keep the newest state as a checkpoint and
    ``policy.npz`` so the run can be evaluated at once and continued with ``--resume`` (the
    metrics row of the iteration that was running may be missing). Nothing is saved when the
    interrupt came while the state was handed to the jitted step (its buffers are donated)."""
    leaves = jax.tree.leaves(state)
    if any(getattr(x, "is_deleted", lambda: False)() for x in leaves):
        print("training interrupted mid-step; latest checkpoint kept as it was", file=sys.stderr)
        return
    it = int(state.iteration)
    if it <= start:  # interrupted before the first iteration of this call (e.g. compiling)
        print(f"training interrupted before iteration {start + 1}; nothing new to save",
              file=sys.stderr)
        return
    latest = ckpt.latest_checkpoint(ckpt_root)
    if latest is None or int(ckpt.read_meta(latest)["iteration"]) < it:
        save(it)
    _save_policy(run_dir, state, policy_spec)
    print(
        f"training interrupted at iteration {it}: checkpoint and {ckpt.POLICY_FILE} saved in "
        f"{run_dir}; continue with --resume",
        file=sys.stderr,
    )
