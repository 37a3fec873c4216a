"""Stopping a training run by signal: Ctrl-C (SIGINT) and SIGTERM (a scheduler's preemption,
``kill``) are deferred to the next iteration boundary, agreed by every process, and what the
run keeps of an interrupted call.

Rule: a stop signal to any process stops all of them at the same iteration boundary (each
boundary asks :func:`parkour.common.distributed.any_process`), so every process then takes part
in the same checkpoint save."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from parkour.common import distributed
from parkour.ppo import checkpoint as ckpt
from parkour.ppo.rundir import Checkpoints, save_policy
from parkour.ppo.trainer import TrainState


class DeferredInterrupts:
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
        """Put back the handlers that were set before training."""
        for sig, old in self._old.items():
            signal.signal(sig, old)


def save_interrupted(state: TrainState, start: int, run_dir: Path, checkpoints: Checkpoints,
                     policy_spec: dict[str, Any]) -> None:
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
    checkpoints.save_if_newer(it, state)
    save_policy(run_dir, state, policy_spec)
    print(
        f"training interrupted at iteration {it}: checkpoint and {ckpt.POLICY_FILE} saved in "
        f"{run_dir}; continue with --resume",
        file=sys.stderr,
    )
