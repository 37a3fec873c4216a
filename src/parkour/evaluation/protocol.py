"""The paper's evaluation protocol (section IV-A, Fig. 5 right, Fig. 6), one owner for both
``parkour eval`` (the training env) and ``parkour sim2sim`` (plain MuJoCo): the sweep values,
the trial grids (which height / orientation / v_t each trial's first episode gets) and the env
config of an evaluation. numpy and the JAX-free configs only."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from parkour.task.config import EnvConfig

HEIGHT_RANGE_M = (0.02, 0.45)
"""Box heights of the height sweep (m): the curriculum's range."""
VELOCITIES_MPS = (0.4, 0.5, 0.6, 0.7, 0.8)
"""Target speeds of the velocity sweep (m/s), the lab experiment's (Fig. 6)."""
VELOCITY_SWEEP_HEIGHT_M = 0.275
"""Box height of the velocity sweep (m): the lab box of Fig. 1 / Fig. 6."""
ORIENTATIONS = ("width", "length")
"""Box orientations: long side across the path (a hurdle) or along it (balance on top)."""


def height_grid(count: int, lo: float = HEIGHT_RANGE_M[0], hi: float = HEIGHT_RANGE_M[1]) -> list:
    """``count`` evenly spaced box heights (m) from ``lo`` to ``hi`` (both included)."""
    if count < 1:
        raise ValueError(f"the height grid needs >= 1 point, got {count}")
    if not 0 < lo <= hi:
        raise ValueError(f"need 0 < height_min <= height_max, got {lo}, {hi}")
    if count == 1:
        return [round(float(lo), 6)]
    return [round(float(h), 6) for h in np.linspace(lo, hi, count)]

@dataclass(frozen=True)
class TrialGrid:
    """One sweep's trials: the forced first-episode values, one entry per env."""

    group: np.ndarray  # [n] int, index of the grid value (height or velocity)
    height_m: np.ndarray  # [n] float32
    orientation: np.ndarray  # [n] int32 (0 width, 1 length)
    v_target: np.ndarray  # [n] float32 (m/s)

    def __len__(self) -> int:
        return int(self.group.shape[0])


def height_trials(
    heights: Sequence[float], trials: int, v_target: float | None, v_range: tuple[float, float],
    seed: int,
) -> TrialGrid:
    """``trials`` per height, orientation ``i % 2``; v_t fixed or U(v_range) per trial."""
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    n_h = len(heights)
    group = np.repeat(np.arange(n_h), trials)
    orient = np.tile(np.arange(trials) % 2, n_h).astype(np.int32)
    if v_target is None:
        rng = np.random.default_rng(seed)
        v = rng.uniform(v_range[0], v_range[1], size=n_h * trials)
    else:
        v = np.full(n_h * trials, v_target)
    h = np.asarray(heights, np.float32)[group]
    return TrialGrid(group, h, orient, v.astype(np.float32))


def velocity_trials(velocities: Sequence[float], trials: int, height: float) -> TrialGrid:
    """``trials`` per target speed at one box height, orientation ``i % 2``."""
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    n_v = len(velocities)
    group = np.repeat(np.arange(n_v), trials)
    orient = np.tile(np.arange(trials) % 2, n_v).astype(np.int32)
    v = np.asarray(velocities, np.float32)[group]
    return TrialGrid(group, np.full(n_v * trials, height, np.float32), orient, v)


def eval_env_config(
    cfg: EnvConfig, episode_length_s: float | None = None, dr_scale: float | None = None
) -> EnvConfig:
    """``cfg`` for evaluation: variant ``none`` (DR scale 1, penalty scale 1), level pinned to the
    top (beta = 1), trunk / lidar contact with the box ending the episode (a collision is a
    failure, whatever the run trained with); optionally another DR scale (``dr_scale`` in
    [0, 1]; the protocol's is 1) and another time-out (the protocol's is 14 s)."""
    cur = dataclasses.replace(cfg.curriculum, variant="none")
    out = dataclasses.replace(cfg, curriculum=cur, fixed_level=cur.top_level, dr_scale=dr_scale,
                              penalty_scale=None, terminate_on_box_contact=True)
    if episode_length_s is not None:
        out = dataclasses.replace(out, episode_length_s=episode_length_s)
    return out
