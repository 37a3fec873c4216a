"""The overlapped host loop (``PPOConfig.overlap``): the rollout of iteration k + 1 runs on a
second host thread beside the update of iteration k.

Schedule (theta_k: the parameters after k updates; B_k: the batch of rollout k)::

    rollout k + 1 with theta_{k-1}   ||   update theta_{k-1} on B_k -> theta_k

so every batch is collected by a policy one update older than the one the synchronous loop
would use, and PPO's ratio pi_theta / pi_old starts from that policy (the one whose log-probs
the batch stores). The two programs share no buffer that either writes (nothing donated), and
XLA releases the GIL while one runs, so on a CPU the MuJoCo C physics of the rollout and the
update's matrix products run on different cores. A seed still fixes the run: which thread
finishes first changes no number.

Drain points: before every checkpoint, evaluation, stop signal and the end, the pending update
runs alone and no rollout is started beside it, so the state handed to the checkpoint / eval /
policy file is a plain :class:`~parkour.ppo.trainer.TrainState` (k rollouts, k updates), and
a run resumed from a checkpoint continues bit for bit as the uninterrupted run did (both start
the next iteration with an empty pipeline). A stop signal's save also drains, so a run resumed
from it differs from an uninterrupted one (by when the drain happened); one from a periodic
checkpoint does not.

Rows: row k holds rollout k's metrics and the losses of the update on B_k, written when that
update finishes; ``perf/sps`` is the batch over the wall-clock since the previous row.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import jax

from parkour.ppo.hostloop import HostLoop
from parkour.ppo.interrupts import DeferredInterrupts
from parkour.ppo.trainer import Pending, TrainState

Collected = tuple[TrainState, Pending, dict[str, Any]]
"""The state after a rollout (its params not yet updated), the batch, rollout k's metrics."""


class OverlapLoop(HostLoop):
    """:class:`parkour.ppo.hostloop.HostLoop` with the rollout of the next iteration beside the
    update of this one (module docstring)."""

    def _compile(self) -> Callable:
        """The compiled collect program, and the learn program of the phase (before the clock
        starts)."""
        s, tr = self.state, self.trainer
        collect = tr.make_collect().lower(s.params, s.normalizer, s.env_state, s.episode,
                                          s.key).compile()
        self._learn()
        return collect

    def _learn(self) -> Callable:
        """The compiled learn program of the current phase ('fixed_then_adaptive_kl' has two;
        the rollout program is the same in both)."""
        key = (0, self.adaptive)
        if key not in self._programs:
            s, tr = self.state, self.phase_trainer()
            self._programs[key] = tr.make_learn().lower(
                s.params, s.opt_state, s.learning_rate, self.trainer.pending_like(s)).compile()
        return self._programs[key]

    def _drain_point(self, n: int) -> bool:
        """Iteration ``n`` ends with an empty pipeline: checkpoint, evaluation or the end."""
        cfg = self.cfg
        return (n >= self.total
                or bool(cfg.checkpoint_every and n % cfg.checkpoint_every == 0)
                or bool(self.eval_fn is not None and cfg.eval_every
                        and n % cfg.eval_every == 0))

    def _collect(self, collect: Callable, s: TrainState) -> Collected:
        """Rollout on ``s`` (its params are the ones used); a non-finite normalizer stops."""
        env_state, episode, normalizer, key, pending, finite, metrics = collect(
            s.params, s.normalizer, s.env_state, s.episode, s.key)
        if not bool(finite):
            raise FloatingPointError(
                f"non-finite observation statistics in the rollout of iteration "
                f"{int(s.iteration) + 1}; the last checkpoint is the last good state")
        rolled = s.replace(env_state=env_state, episode=episode, normalizer=normalizer, key=key)
        return rolled, pending, jax.device_get(metrics)

    def _iterate(self, interrupts: DeferredInterrupts) -> None:
        """Iterations with the next rollout beside each update, drained at the drain points
        (checkpoints there); a stop signal drains first, so the saved state is whole, and so
        does a spent time budget (``cfg.max_minutes``), which then keeps a checkpoint."""
        total = self.total
        if self.start >= total or self.out_of_time(time.perf_counter() - self.time_offset,
                                                   self.start):
            return
        collect = self._compile()
        interrupts.check()
        self._t_prev = time.perf_counter()
        self._t_start = self._t_prev - self.time_offset  # time_s: the run's whole clock
        with self.sinks.rows(), ThreadPoolExecutor(1, thread_name_prefix="rollout") as pool:
            it, ahead = self.start, None
            while it < total:
                if ahead is None:
                    ahead = self._collect(collect, self.state)
                launch = not self._drain_point(it + 1)
                ahead = self._advance(collect, pool, ahead, launch)
                it += 1
                if ahead is None:
                    self._maybe_checkpoint(it, force=it == total)
                try:
                    interrupts.check()
                except KeyboardInterrupt:
                    if ahead is not None:  # drain: update the batch in flight, write its row
                        self._advance(collect, pool, ahead, launch=False)
                    raise
                if self.out_of_time(self._t_start, it):  # drain, keep a checkpoint, stop
                    if ahead is not None:
                        ahead = self._advance(collect, pool, ahead, launch=False)
                        it += 1
                    self._maybe_checkpoint(it, force=True)
                    return

    def _advance(self, collect: Callable, pool: ThreadPoolExecutor,
                 ahead: Collected, launch: bool) -> Collected | None:
        """The update of the batch ``ahead`` holds (iteration n), with the rollout of n + 1
        started beside it when ``launch``; writes row n. ``self.state`` becomes the newest
        state: the next rollout's (if started) with update n applied. Returns the next
        rollout, or None (the pipeline drained)."""
        rolled, pending, roll_metrics = ahead
        nxt: Future[Collected] | None = pool.submit(self._collect, collect, rolled) if launch \
            else None
        params, opt_state, lr, finite, loss_metrics = self._learn()(
            rolled.params, rolled.opt_state, rolled.learning_rate, pending)
        following = nxt.result() if nxt is not None else None
        base = following[0] if following is not None else rolled
        self.state = base.replace(params=params, opt_state=opt_state, learning_rate=lr,
                                  iteration=base.iteration + jax.numpy.int32(bool(finite)))
        n = int(rolled.iteration) + 1
        now = time.perf_counter()
        metrics = {**roll_metrics, **jax.device_get(loss_metrics)}
        self._record(n, metrics, True, self._t_start, 0.0,
                     self.cfg.batch_size / (now - self._t_prev))
        self._t_prev = now
        self.sinks.flush_rows()
        self.heap_trim()
        self.bar.update(self.steps.env_steps(n), self.history[-1])
        return None if following is None else (self.state, following[1], following[2])

    def _maybe_checkpoint(self, it: int, force: bool = False) -> None:
        """The checkpoint of a drained state, when one is due at ``it`` (or ``force``)."""
        cfg = self.cfg
        if force or (cfg.checkpoint_every and it % cfg.checkpoint_every == 0):
            self.checkpoints.save(it, self.state)
            self.sinks.flush()
