"""The synchronous host loop of :func:`parkour.ppo.loop.train`: dispatch the compiled train
step, write each iteration's metrics row, checkpoint, stop at a non-finite iteration or a stop
signal (:mod:`parkour.ppo.overlap` is the overlapped variant)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from parkour.common import distributed, runs
from parkour.common.heap import HeapTrimmer
from parkour.ppo import checkpoint as ckpt
from parkour.ppo import rundir
from parkour.ppo.collectives import HostCollectives
from parkour.ppo.interrupts import DeferredInterrupts, save_interrupted
from parkour.ppo.progress import ProgressBar, UpdateHealth
from parkour.ppo.sinks import MetricsSinks, json_value
from parkour.ppo.trainer import Trainer, TrainState

EvalFn = Callable[[TrainState, int], dict[str, float]]
"""``eval_fn(state, iteration) -> {name: value}``, logged with the iteration's metrics."""


def _per_iteration(out: dict[str, Any], k: int) -> list[dict[str, Any]]:
    """The metrics of one dispatch of ``k`` iterations ({name: [k]}, or {name: []} when
    ``k == 1``) as one {name: value} per iteration."""
    return [out] if k == 1 else [{name: v[i] for name, v in out.items()} for i in range(k)]


def _non_finite(metrics: dict[str, Any]) -> dict[str, float]:
    """The losses of one iteration that are NaN or infinite."""
    return {
        name: float(v)
        for name, v in metrics.items()
        if name.startswith("losses/") and not np.isfinite(v)
    }


class HostLoop:
    """The iterations of one :func:`train` call: dispatch the compiled train step, write each
    iteration's metrics row, checkpoint, and stop at a non-finite iteration or a stop signal
    keeping the newest good state. ``state`` is always the newest state on the host side (the
    one handed to the jitted step is donated)."""

    def __init__(self, trainer: Trainer, run_dir: Path, state: TrainState, start: int,
                 sinks: MetricsSinks, bar: ProgressBar, eval_fn: EvalFn | None,
                 time_offset: float = 0.0, steps: rundir.StepCount | None = None):
        self.trainer, self.cfg = trainer, trainer.cfg
        self.steps = rundir.StepCount(self.cfg.batch_size) if steps is None else steps
        self.total = self.steps.last_iteration(self.cfg.total_env_steps)  # the last iteration
        self.time_offset = time_offset  # training seconds before this call (resume / fork)
        self.run_dir = run_dir
        self.state = state
        self.start = start  # completed iterations before this call
        self.sinks, self.bar = sinks, bar
        self.eval_fn = eval_fn
        self.history: list[dict[str, Any]] = []
        self.health = UpdateHealth(self.cfg)
        self.heap_trim = HeapTrimmer()  # between dispatches (parkour.common.heap: why)
        self.policy_spec = trainer.policy_spec()
        self.checkpoints = rundir.Checkpoints(run_dir / runs.CHECKPOINT_DIR, self.policy_spec,
                                              self.steps, self.cfg.keep_checkpoints)
        self._programs: dict[tuple[int, bool], Callable] = {}
        # 'fixed_then_adaptive_kl': the phase; a run whose rows reached the switch stays adaptive
        self.switching = self.cfg.lr_schedule == "fixed_then_adaptive_kl"
        self.adaptive = self.switching and rundir.reached(
            run_dir, self.cfg.adaptive_from_metric, self.cfg.adaptive_from)

    def phase_trainer(self) -> Trainer:
        """The trainer of the current phase (the adaptive one after a switch)."""
        return self.trainer.adaptive() if self.adaptive else self.trainer

    def _program(self, k: int) -> Callable:
        """The compiled train step of k iterations (one per dispatch size and phase)."""
        key = (k, self.adaptive)
        if key not in self._programs:
            step = self.phase_trainer().make_train_step(k)
            self._programs[key] = step.lower(self.state).compile()
        return self._programs[key]

    def _maybe_switch(self, n_done: int, row: dict[str, Any]) -> None:
        """'fixed_then_adaptive_kl': turn adaptive once row ``n_done`` reaches the switch
        (from the next dispatch on); a metric the rows lack is a ValueError naming it."""
        cfg = self.cfg
        if not self.switching or self.adaptive:
            return
        value = row.get(cfg.adaptive_from_metric)
        if not isinstance(value, (int, float)):
            raise ValueError(f"--ppo.adaptive-from-metric {cfg.adaptive_from_metric!r} is not a "
                             f"metric of this run (its rows have e.g. "
                             f"{', '.join(sorted(row)[:6])})")
        if value >= cfg.adaptive_from:
            self.adaptive = True
            self.bar.log(f"iteration {n_done}: {cfg.adaptive_from_metric} {value:.4g} >= "
                         f"{cfg.adaptive_from:g}: the learning rate adapts to KL "
                         f"{cfg.desired_kl:g} from here on")

    def run(self) -> None:
        """Train up to ``self.total`` iterations. A stop signal keeps the newest state (checkpoint
        and policy) and raises KeyboardInterrupt; the sinks and the bar are closed either way."""
        interrupts = DeferredInterrupts(self.bar.log)
        try:
            self._iterate(interrupts)
        except KeyboardInterrupt:
            self.bar.close()
            save_interrupted(self.state, self.start, self.run_dir, self.checkpoints,
                             self.policy_spec)
            raise
        finally:
            interrupts.restore()
            self.bar.close()
            self.sinks.close()

    def _iterate(self, interrupts: DeferredInterrupts) -> None:
        """Dispatches of ``cfg.iterations_per_dispatch`` iterations (the last one shorter);
        after each: flush the rows, update the bar, checkpoint every ``cfg.checkpoint_every``
        iterations and at the end, and stop here if a signal came or the time budget is
        spent (``cfg.max_minutes``, checked after each dispatch; a checkpoint first)."""
        cfg = self.cfg
        total, per, batch = self.total, cfg.iterations_per_dispatch, cfg.batch_size
        if self.out_of_time(time.perf_counter() - self.time_offset, self.start):
            return  # a resumed run already past its budget
        if self.start < total:
            self._program(min(per, total - self.start))  # compile before the clock starts
        interrupts.check()
        t_start = time.perf_counter() - self.time_offset  # time_s: the run's whole clock
        waited = self._waited()
        with self.sinks.rows():
            it, stop = self.start, False
            while it < total and not stop:
                k = min(per, total - it)
                t0 = time.perf_counter()
                self.state, out = self._program(k)(self.state)
                out = jax.device_get(out)
                dt = (time.perf_counter() - t0) / k  # seconds per iteration
                waits, waited = self._wait_row(waited, k)
                for i, metrics in enumerate(_per_iteration(out, k)):
                    # row i of k ends dt * (k - 1 - i) before the dispatch does
                    self._record(it + i + 1, {**metrics, **waits}, i == k - 1, t_start,
                                 dt * (k - 1 - i), batch / dt)
                self.sinks.flush_rows()
                self.heap_trim()
                it += k
                self.bar.update(self.steps.env_steps(it), self.history[-1])
                stop = self.out_of_time(t_start, it)
                if it == total or stop or (cfg.checkpoint_every
                                           and it % cfg.checkpoint_every == 0):
                    self.checkpoints.save(it, self.state)
                    self.sinks.flush()
                interrupts.check()

    def out_of_time(self, t_start: float, it: int) -> bool:
        """Whether the run's clock (``now - t_start``) has reached ``cfg.max_minutes`` after
        ``it`` iterations; agreed by every process (a collective when a budget is set), and said
        on the bar (once: every caller stops at the first True)."""
        if self.cfg.max_minutes is None:
            return False
        limit_s = 60.0 * self.cfg.max_minutes
        if not distributed.any_process(time.perf_counter() - t_start >= limit_s):
            return False
        self.bar.log(f"--ppo.max-minutes {self.cfg.max_minutes:g} reached at iteration {it} "
                     f"(env steps {self.steps.env_steps(it)}): stopping; a larger value with "
                     "--resume goes on")
        return True

    def _waited(self) -> np.ndarray | None:
        """[P] seconds each process has waited in the host exchange so far (None without
        one: a single process, or JAX's collectives)."""
        collectives = self.trainer.collectives
        return collectives.exchange.waited_s() if isinstance(collectives, HostCollectives) \
            else None

    def _wait_row(self, before: np.ndarray | None, k: int
                  ) -> tuple[dict[str, float], np.ndarray | None]:
        """The metrics ``perf/exchange_wait_s/p<r>``: the seconds process r waited for its
        peers per iteration of the last dispatch of ``k``, (after - before) / k; and ``after``.
        A process that waits w of an iteration's t seconds was idle for w (the halves'
        imbalance)."""
        after = self._waited()
        if before is None or after is None:
            return {}, after
        per = (after - before) / k  # [P]
        return {f"perf/exchange_wait_s/p{r}": float(w) for r, w in enumerate(per)}, after

    def _record(self, n_done: int, metrics: dict[str, Any], last: bool, t_start: float,
                lag: float, sps: float) -> None:
        """The metrics row of iteration ``n_done`` (``last``: the dispatch's last, the one
        ``state`` is of): raise FloatingPointError when it is not finite, else write it, run
        ``eval_fn`` when due and log the update-health warning."""
        cfg, env_steps = self.cfg, self.steps.env_steps(n_done)
        bad = _non_finite(metrics)
        if last and int(self.state.iteration) != n_done and not bad:
            bad["parameters"] = float("nan")  # the guard rejected an update
        if bad:
            raise FloatingPointError(self._save_last_good(n_done, bad))
        row: dict[str, Any] = {
            "iteration": n_done,
            "env_steps": env_steps,
            "time_s": time.perf_counter() - t_start - lag,
        }
        row.update({name: json_value(v) for name, v in metrics.items()})
        row["perf/sps"] = sps
        if (last and self.eval_fn is not None and cfg.eval_every
                and n_done % cfg.eval_every == 0):
            evaluated = self.eval_fn(self.state, n_done)
            row.update({name: json_value(v) for name, v in evaluated.items()})
        self.sinks.write(row, step=env_steps)
        self.history.append(row)
        self._maybe_switch(n_done, row)
        warning = self.health.check(n_done, metrics)
        if warning is not None:
            self.bar.log(warning)

    def _save_last_good(self, n_done: int, bad: dict[str, float]) -> str:
        """After a non-finite iteration: ``state`` holds the last good networks (the jitted step
        did not apply the bad update); keep them as a checkpoint (unless the newest one is
        already of that iteration) and ``policy.npz``. Returns the one-line error message."""
        good = int(self.state.iteration)
        names = ", ".join(f"{k} = {v}" for k, v in sorted(bad.items()))
        env_steps = self.steps.env_steps(n_done)
        head = f"non-finite {names} at iteration {n_done} (env steps {env_steps})"
        if good == 0:
            return f"{head}; no iteration finished before it, nothing saved"
        self.checkpoints.save_if_newer(good, self.state)
        latest = ckpt.latest_checkpoint(self.checkpoints.root)
        rundir.save_policy(self.run_dir, self.state, self.policy_spec)
        return (f"{head}; the last good state (iteration {good}) is saved as {latest} and "
                f"{ckpt.POLICY_FILE}; continue with --resume")
