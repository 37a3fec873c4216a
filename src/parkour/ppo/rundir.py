"""The learner's side of a run directory (its layout is :mod:`parkour.common.runs`'): claiming it,
the resume checks, the config document, checkpoints and the policy kept when training ends.

Rule: process 0 alone writes the run directory and holds its lock; every process takes part in
checkpoint saves / restores (orbax) and in the policy save's barrier, so the functions below
that write say which of the two they are."""

from __future__ import annotations

import contextlib
import json
import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax

from parkour.common import distributed, runs
from parkour.common.allocator import allocator_in_use
from parkour.ppo import checkpoint as ckpt
from parkour.ppo.config import RESUMABLE_FIELDS, PPOConfig
from parkour.ppo.trainer import Trainer, TrainState

_NOT_EMPTY = ("run dir {} is not empty; pass resume=True (--resume) to continue that run or "
              "overwrite=True (--overwrite) to delete it and start over")


def _prepare(run_dir: Path, resume: bool, overwrite: bool) -> None:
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
            raise FileExistsError(_NOT_EMPTY.format(run_dir))
        runs.clear_run_dir(run_dir)  # raises: not a run dir of this tool


def _claim(run_dir: Path, resume: bool, overwrite: bool) -> None:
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
            raise FileExistsError(_NOT_EMPTY.format(run_dir))
        runs.clear_run_dir(run_dir)
    runs.mark_run_dir(run_dir)


@contextlib.contextmanager
def claimed(run_dir: Path, resume: bool, overwrite: bool) -> Iterator[None]:
    """Hold ``run_dir`` for one training call: process 0 checks it, takes its lock (one writer
    per run, held until the block returns or raises) and claims it; every process then meets
    at a barrier, so none starts on a run dir that is not ready."""
    main = distributed.is_main()
    if main:
        _prepare(run_dir, resume, overwrite)
    with runs.RunLock(run_dir) if main else contextlib.nullcontext():
        if main:
            _claim(run_dir, resume, overwrite)
        distributed.barrier("parkour: run dir claimed")
        yield


def check_resume_config(run_dir: Path, cfg: PPOConfig) -> dict[str, Any]:
    """The saved ``config.json`` of ``run_dir``, after checking that ``cfg`` differs from its
    PPO config only in :data:`RESUMABLE_FIELDS` (a resumed run continues the same experiment).

    A field the saved config lacks was added after the run started; it counts as its default
    (a new field's default keeps the behaviour the run had), so an older run resumes unless
    ``cfg`` sets that field to something else."""
    path = run_dir / runs.CONFIG_FILE
    saved = runs.read_json(path)
    defaults = json.loads(json.dumps(PPOConfig().to_dict()))
    old = defaults | dict(runs.get_key(saved, path, "ppo", kind=dict))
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


def truncate_metrics(path: Path, iteration: int, source: Path | None = None) -> None:
    """Drop metrics rows written after the checkpoint we resume from (process 0); with
    ``source``, ``path`` gets that file's rows up to ``iteration`` instead (a fork's copy of
    its parent's rows)."""
    source = path if source is None else source
    if not source.exists():
        return
    keep = []
    for line in source.read_text().splitlines():
        try:
            if json.loads(line)["iteration"] <= iteration:
                keep.append(line)
        except (json.JSONDecodeError, KeyError):
            continue  # a torn last line
    path.write_text("".join(k + "\n" for k in keep))


def restore(run_dir: Path, cfg: PPOConfig, like: TrainState,
            migrate: ckpt.Migrate | None) -> tuple[TrainState, int, dict[str, Any]]:
    """Resume ``run_dir`` (every process): check the config, restore the newest complete
    checkpoint shaped like ``like`` (an older one where the newest does not restore), and
    drop the metrics rows after it. Returns the state, its iteration and the saved config."""
    saved = check_resume_config(run_dir, cfg)
    ckpt_root = run_dir / runs.CHECKPOINT_DIR

    def consistent(restored: TrainState, meta: dict[str, Any]) -> None:
        if int(restored.iteration) != meta.get("iteration"):
            raise ckpt.CheckpointError("its meta.json and state disagree on the iteration")

    if ckpt.latest_checkpoint(ckpt_root) is None:
        raise ckpt.CheckpointError(f"resume=True but {ckpt_root} holds no complete checkpoint")
    latest, state, meta, skipped = ckpt.restore_newest(ckpt_root, like, consistent, migrate)
    for line in skipped:
        print(f"{line}; resuming from {latest.name}", file=sys.stderr)
    start = int(meta["iteration"])
    if distributed.is_main():
        truncate_metrics(run_dir / runs.METRICS_FILE, start)
    return state, start, saved


def elapsed_s(run_dir: Path) -> float:
    """Training seconds a run already has: the ``time_s`` of its last metrics row (0 without
    one). A resumed or forked run's clock starts there, so ``time_s`` is the run's whole
    training time (process 0 reads it; the others write no rows)."""
    path = run_dir / runs.METRICS_FILE
    if not distributed.is_main() or not path.is_file():
        return 0.0
    for line in reversed(path.read_text().splitlines()):  # the last whole row
        try:
            return float(json.loads(line)["time_s"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue  # a torn line
    return 0.0


def reached(run_dir: Path, metric: str, value: float) -> bool:
    """Whether a metrics row of the run already has ``metric >= value`` (the latch of
    'fixed_then_adaptive_kl' on resume / fork). Process 0 reads the rows and every process
    gets its answer (a collective: all processes call it)."""
    path = run_dir / runs.METRICS_FILE
    hit = False
    if distributed.is_main() and path.is_file():
        for line in path.read_text().splitlines():
            try:
                x = json.loads(line).get(metric)
            except json.JSONDecodeError:
                continue  # a torn line
            if isinstance(x, (int, float)) and x >= value:
                hit = True
                break
    return bool(distributed.main_value(int(hit)))


def fork(parent: Path, run_dir: Path, like: TrainState,
         migrate: ckpt.Migrate | None) -> tuple[TrainState, int, dict[str, Any]]:
    """Start ``run_dir`` from the newest complete checkpoint of another run, ``parent``
    (every process restores; process 0 copies the parent's metrics rows up to it, so the new
    run's curves and clock continue the parent's). Everything comes from the parent (params,
    Adam moments, normalizer, envs and curriculum levels, episode statistics, RNG key,
    iteration) but the learning rate, which is ``like``'s: the new config's starting rate.
    The configs may differ wherever the state's shapes agree (a changed number of envs or
    network widths is a CheckpointError naming the difference); a changed unroll length counts
    its env steps on from the parent's (:class:`StepCount`). Returns (state, iteration, the
    ``init_from`` record for config.json)."""
    root = parent / runs.CHECKPOINT_DIR
    if not runs.is_run_dir(parent) or ckpt.latest_checkpoint(root) is None:
        raise FileNotFoundError(f"--init-from {parent}: not a run directory with a complete "
                                "checkpoint")
    latest, state, meta, skipped = ckpt.restore_newest(root, like, None, migrate)
    for line in skipped:
        print(f"{line}; starting from {latest.name}", file=sys.stderr)
    start = int(meta["iteration"])
    if distributed.is_main():
        truncate_metrics(run_dir / runs.METRICS_FILE, start, source=parent / runs.METRICS_FILE)
    record = {"run": str(parent.resolve()), "checkpoint": latest.name, "iteration": start,
              "env_steps": int(meta["env_steps"])}
    had, new = float(state.learning_rate), float(like.learning_rate)
    if distributed.is_main() and not math.isclose(had, new, rel_tol=1e-6):
        print(f"--init-from: the learning rate starts at {new:.3g} (this config's), not at the "
              f"parent's {had:.3g}; pass --ppo.learning-rate {had:.3g} to continue it",
              file=sys.stderr)
    return state.replace(learning_rate=like.learning_rate), start, record


def config_document(trainer: Trainer, extra: dict[str, Any] | None) -> dict[str, Any]:
    """What ``config.json`` holds: the resolved PPO config, the env's type and shapes, the
    devices and the processes they span (``parkour train --resume`` starts as many), the C
    allocator (:mod:`parkour.common.allocator`: the speed depends on it, no number), the JAX
    version, the policy spec and the caller's ``extra``."""
    env = trainer.env
    return {
        "ppo": trainer.cfg.to_dict(),
        "env": {
            "type": f"{type(env).__module__}.{type(env).__qualname__}",
            "action_size": trainer.networks.action_size,
            "obs_layout": {k: list(v) for k, v in trainer.networks.obs_layout.items()},
        },
        "devices": [str(d) for d in trainer.mesh.devices.flat],
        "processes": jax.process_count(),
        "allocator": allocator_in_use(),
        "jax_version": jax.__version__,
        "policy_spec": trainer.policy_spec(),
        "extra": extra,
    }


def write_config(run_dir: Path, doc: dict[str, Any]) -> None:
    """Write ``config.json`` (process 0)."""
    (run_dir / runs.CONFIG_FILE).write_text(json.dumps(doc, indent=1, default=str) + "\n")


@dataclass(frozen=True)
class StepCount:
    """Env steps against iterations: a run counts ``batch`` env steps an iteration from
    ``(iter0, steps0)``, where its batch size began (0, 0; a fork: the parent's checkpoint,
    whose batch may differ)::

        env_steps(n) = steps0 + (n - iter0) * batch
        last = iter0 + ceil((total_env_steps - steps0) / batch)
    """

    batch: int
    iter0: int = 0
    steps0: int = 0

    def env_steps(self, iteration: int) -> int:
        return self.steps0 + (iteration - self.iter0) * self.batch

    def last_iteration(self, total_env_steps: int) -> int:
        """The iteration at which ``total_env_steps`` is reached (rounded up)."""
        return self.iter0 + max(0, -(-(total_env_steps - self.steps0) // self.batch))


def step_count(cfg: PPOConfig, origin: dict[str, Any] | None) -> StepCount:
    """The run's :class:`StepCount`: from its fork record (``init_from`` in config.json, with
    the parent's ``env_steps`` at the checkpoint forked from), else from iteration 0. A fork
    recorded before the record had ``env_steps`` kept its parent's batch."""
    if origin is None or "env_steps" not in origin:
        return StepCount(cfg.batch_size)
    return StepCount(cfg.batch_size, int(origin["iteration"]), int(origin["env_steps"]))


@dataclass(frozen=True)
class Checkpoints:
    """The run's orbax checkpoints: where, what their meta holds, how many are kept."""

    root: Path  # RUN/checkpoints
    policy_spec: dict[str, Any]
    steps: StepCount
    keep: int

    def save(self, iteration: int, state: TrainState) -> None:
        """Checkpoint ``state`` as of ``iteration`` (every process)."""
        meta = {"policy_spec": self.policy_spec, "env_steps": self.steps.env_steps(iteration)}
        ckpt.save_checkpoint(self.root, iteration, state, meta, self.keep)

    def save_if_newer(self, iteration: int, state: TrainState) -> None:
        """Checkpoint ``state`` unless the newest checkpoint is already of ``iteration`` (or
        later): what a run that stops early keeps (every process)."""
        latest = ckpt.latest_checkpoint(self.root)
        if latest is None or int(ckpt.read_meta(latest)["iteration"]) < iteration:
            self.save(iteration, state)


def save_policy(run_dir: Path, state: TrainState, policy_spec: dict[str, Any]) -> Path:
    """``policy.npz`` of ``state`` (replicated params: every process holds them; process 0
    writes, every process waits at the barrier)."""
    if distributed.is_main():
        ckpt.save_policy(run_dir, jax.device_get(state.params), jax.device_get(state.normalizer),
                         policy_spec)
    distributed.barrier("parkour: policy saved")
    return run_dir / ckpt.POLICY_FILE
