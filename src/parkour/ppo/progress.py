"""What the host loop shows while training: the rich progress bar over env steps (the caller
names the metric it shows besides the reward) and the one-line update-health warning."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

from parkour.ppo.config import PPOConfig


def _si(x: float) -> str:
    """1234567 -> '1.23M' (compact numbers for the progress bar)."""
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{unit}"
    return f"{x:.0f}"


class ProgressBar:
    """A rich progress bar over env steps (no-op when disabled). ``show(row) -> text`` adds
    what the task wants shown of each metrics row (e.g. the curriculum's beta); the trainer
    itself knows no task metric."""

    def __init__(self, enabled: bool, total: int, start: int,
                 show: Callable[[dict[str, Any]], str] | None = None):
        self._progress = None
        self._show = show
        if not enabled:
            return
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self._progress = Progress(
            TextColumn("[bold]PPO"),
            BarColumn(bar_width=20),
            TextColumn("{task.fields[steps]} steps"),
            TextColumn("{task.fields[sps]}/s"),
            TextColumn("r {task.fields[reward]}"),
            TextColumn("{task.fields[extra]}"),
            TimeRemainingColumn(),
        )
        self._progress.start()
        self._task = self._progress.add_task(
            "train", total=total, completed=start, steps=_si(start), sps="-", reward="-", extra=""
        )

    def update(self, env_steps: int, row: dict[str, Any]) -> None:
        if self._progress is None:
            return
        self._progress.update(
            self._task,
            completed=env_steps,
            steps=_si(env_steps),
            sps=_si(row["perf/sps"]),
            reward=f"{row['train/reward']:.4f}",
            extra=self._show(row) if self._show is not None else "",
        )

    def log(self, message: str) -> None:
        """One line above the bar (stderr when the bar is off)."""
        if self._progress is None:
            print(message, file=sys.stderr)
        else:
            self._progress.console.print(message, markup=False, highlight=False)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


WARN_EVERY = 50
"""Iterations between two update-health warnings (the first one is printed at once)."""


class UpdateHealth:
    """The one-line warning when an update leaves the sane band: approx KL above
    ``cfg.warn_kl`` or clip fraction above ``cfg.warn_clip_frac`` (a runaway step)."""

    def __init__(self, cfg: PPOConfig):
        self.cfg = cfg
        self.last_warned: int | None = None
        self.unreported = 0

    def check(self, iteration: int, metrics: dict[str, Any]) -> str | None:
        kl = float(metrics.get("losses/approx_kl", 0.0))
        clip = float(metrics.get("losses/clip_frac", 0.0))
        out = []
        if self.cfg.warn_kl > 0 and not kl <= self.cfg.warn_kl:
            out.append(f"approx KL {kl:.3g} > {self.cfg.warn_kl:g}")
        if self.cfg.warn_clip_frac > 0 and not clip <= self.cfg.warn_clip_frac:
            out.append(f"clip fraction {clip:.3g} > {self.cfg.warn_clip_frac:g}")
        if not out:
            return None
        if self.last_warned is not None and iteration - self.last_warned < WARN_EVERY:
            self.unreported += 1
            return None
        more = f" (and {self.unreported} more since iteration {self.last_warned})" if (
            self.unreported) else ""
        self.last_warned, self.unreported = iteration, 0
        hint = ("" if self.cfg.lr_schedule != "fixed" else
                "; --ppo.lr-schedule adaptive_kl or a lower --ppo.learning-rate bounds it")
        return f"warning: iteration {iteration}: {', '.join(out)}{more}: the policy update is " \
               f"too large{hint}"
