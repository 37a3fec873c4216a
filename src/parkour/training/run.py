"""Train one run from a :class:`parkour.training.config.TrainConfig`: the path shared by ``parkour
train`` and ``parkour ablate``."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

from parkour.common import distributed
from parkour.common.runs import run_dir_in
from parkour.figures.curves import plot_curves
from parkour.ppo.loop import TrainResult, train
from parkour.task.env import BoxClimbEnv
from parkour.training.config import TrainConfig, to_dict
from parkour.training.resume import check_resume_env


def run_dir_for(cfg: TrainConfig) -> Path:
    """``runs_dir / run_name`` of a config, checked to lie inside the runs dir
    (:func:`parkour.common.runs.run_dir_in`)."""
    return run_dir_in(cfg.runs_dir, cfg.resolved_run_name())


def progress_text(cfg: TrainConfig) -> Callable[[dict[str, Any]], str]:
    """What the progress bar shows of a metrics row: mean / max beta and the highest box in
    cm (h_max = min_height + beta_max * height_range, the most advanced env's max height)."""
    terrain = cfg.env.terrain

    def text(row: dict[str, Any]) -> str:
        mean, top = row.get("curriculum/beta_mean"), row.get("curriculum/beta_max")
        if mean is None or top is None:
            return ""
        box_cm = 100.0 * (terrain.min_height + top * terrain.height_range)
        return f"beta {mean:.3f}/{top:.3f} box {box_cm:.1f}cm"

    return text


def train_from_config(
    cfg: TrainConfig, *, resume: bool = False, overwrite: bool = False, progress: bool = True,
    init_from: str | Path | None = None,
) -> TrainResult:
    """Build the env, train (the run directory records the whole config under ``extra.train``),
    and plot ``curves.png`` when ``cfg.plot``. Raises what :func:`parkour.ppo.loop.train`
    raises (existing run, missing / corrupt checkpoint, changed config on resume), and a
    ValueError naming the env fields a resume would change (:func:`check_resume_env`).
    ``init_from``: start from another run's newest checkpoint (:func:`parkour.ppo.loop.train`)."""
    run_dir = run_dir_for(cfg)
    env = BoxClimbEnv(cfg.env)
    cfg = dataclasses.replace(cfg, env=env.cfg)  # the physics backend 'auto' resolved
    if resume:  # the same task as the saved run (the trainer checks the PPO half)
        check_resume_env(run_dir, cfg.env)
    result = train(
        env, cfg.ppo, run_dir, resume=resume, overwrite=overwrite,
        extra_config={"train": to_dict(cfg) | {"ppo": None}}, progress=progress,
        show=progress_text(cfg), init_from=init_from,
    )
    if cfg.plot and distributed.is_main():
        plot_curves(run_dir)
    return result
