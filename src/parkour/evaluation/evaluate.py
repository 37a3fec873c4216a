"""``parkour eval``: the paper's simulation protocol (section IV-A, Fig. 5 right, Fig. 6).

Box-height sweep
    For each height of a grid over [0.02, 0.45] m, ``trials`` episodes; trial ``i`` uses box
    orientation ``i % 2`` (0 = width / hurdle, 1 = length / balance on top), so both
    orientations are reported separately and together. A trial succeeds when its FIRST episode
    reaches all 3 waypoints within the time-out (14 s) without falling and without trunk/lidar
    contact with the box: the env's ``carry.last_success`` of that episode.
Target-velocity sweep
    v_t in {0.4, 0.5, 0.6, 0.7, 0.8} m/s at a 0.275 m box (the lab box of Fig. 1 / Fig. 6).

The env is built from the run's ``EnvConfig`` with the curriculum variant forced to ``"none"``
and the level pinned to the top (beta = 1): domain randomization at its full range (scale 1),
penalties at full weight (they do not change success) and the observation noise as in training.

The trials run in :mod:`parkour.evaluation.trials`; the grids and the env config are
:mod:`parkour.evaluation.protocol`'s, the statistics and files :mod:`parkour.evaluation.tables`'.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import jax
import tyro

from parkour.common import distributed, runs
from parkour.evaluation.policies import baseline_policy, trained_policy
from parkour.evaluation.protocol import (
    HEIGHT_RANGE_M,
    VELOCITIES_MPS,
    VELOCITY_SWEEP_HEIGHT_M,
    eval_env_config,
    height_grid,
    height_trials,
    velocity_trials,
)
from parkour.evaluation.tables import (
    HEIGHT_COLUMNS,
    VELOCITY_COLUMNS,
    format_table,
    sweep_rows,
    write_sweep,
)
from parkour.evaluation.trials import run_trials
from parkour.physics.config import Backend
from parkour.task.config import EnvConfig
from parkour.task.env import BoxClimbEnv
from parkour.training.config import load_env_config

PolicyKind = Literal["trained", "random", "zero"]


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation settings (``parkour eval`` flags)."""

    run: tyro.conf.Positional[str | None] = None
    """Run directory or checkpoint (``RUN/checkpoints/step_N``); optional for random / zero."""
    policy: PolicyKind = "trained"
    """trained: the run's policy; random: uniform actions; zero: hold the nominal pose."""
    sweeps: Literal["both", "height", "velocity"] = "both"
    """Which sweeps to run."""
    trials: int = 100
    """Trials per box height (height sweep; orientations alternate) and per target speed."""
    heights: int = 10
    """Number of box heights on the grid from height_min to height_max."""
    height_min: float = HEIGHT_RANGE_M[0]
    """Lowest box height (m)."""
    height_max: float = HEIGHT_RANGE_M[1]
    """Highest box height (m)."""
    height_v_target: float | None = None
    """Target speed of the height sweep (m/s); None: U(v_min, v_max) per trial (no standing)."""
    velocities: tuple[float, ...] = VELOCITIES_MPS
    """Target speeds of the velocity sweep (m/s)."""
    velocity_height: float = VELOCITY_SWEEP_HEIGHT_M
    """Box height of the velocity sweep (m)."""
    stochastic: bool = False
    """Sample actions from the policy distribution (default: its mean, c tanh(mu / c))."""
    seed: int = 0
    """Seed of the env resets, v_t draws and action noise."""
    batch_size: int = 1000
    """Envs per compiled batch (bounds memory; results do not depend on it)."""
    episode_length_s: float | None = None
    """Override the time-out (s); the protocol's is the run's (14 s). For quick checks only."""
    dr_scale: float | None = None
    """Domain randomization scale in [0, 1] of every episode (0: nominal robot, no pushes; 1:
    Table V's full ranges). Default: 1, the protocol's (the paper does not state the
    conditions of its Fig. 5)."""
    out: str | None = None
    """Output folder (default RUN/eval, RUN/eval/<checkpoint> for a checkpoint, or
    runs/eval-<policy> without a run)."""
    backend: Backend | None = None
    """Physics backend (``SimConfig.backend``); default: the one the run trained with ('auto'
    picks for this machine: MuJoCo C on a CPU, MJX on a GPU)."""

    def __post_init__(self) -> None:
        """Every flag checked on construction, so before any work; one ValueError naming the
        flag. Whether the trained policy has a run to load is :meth:`check_run_given`."""
        for flag, n in (("--trials", self.trials), ("--batch-size", self.batch_size),
                        ("--heights", self.heights)):
            if n < 1:
                raise ValueError(f"{flag} must be >= 1, got {n}")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        finite = lambda x: x is None or math.isfinite(x)
        for flag, x in (("--height-min", self.height_min), ("--height-max", self.height_max),
                        ("--velocity-height", self.velocity_height),
                        ("--height-v-target", self.height_v_target),
                        ("--episode-length-s", self.episode_length_s),
                        ("--dr-scale", self.dr_scale)):
            if not finite(x):
                raise ValueError(f"{flag} must be a finite number, got {x}")
        if not 0 < self.height_min <= self.height_max:
            raise ValueError(f"--height-min / --height-max: need 0 < height_min <= height_max, "
                             f"got {self.height_min}, {self.height_max}")
        if not self.velocities or not all(math.isfinite(v) and v >= 0 for v in self.velocities):
            raise ValueError(f"--velocities must be a non-empty list of finite speeds >= 0 "
                             f"(m/s), got {' '.join(map(str, self.velocities))}")
        if self.height_v_target is not None and self.height_v_target < 0:
            raise ValueError(f"--height-v-target must be >= 0, got {self.height_v_target}")
        if self.velocity_height <= 0:
            raise ValueError(f"--velocity-height must be > 0, got {self.velocity_height}")
        if self.episode_length_s is not None and not self.episode_length_s > 0:
            raise ValueError(f"--episode-length-s must be > 0, got {self.episode_length_s}")
        if self.dr_scale is not None and not 0.0 <= self.dr_scale <= 1.0:
            raise ValueError(f"--dr-scale must lie in [0, 1], got {self.dr_scale}")

    def check_run_given(self) -> None:
        """``--policy trained`` has a RUN_OR_CHECKPOINT to load: a check of what the command
        acts on, made where it starts (:func:`evaluate`), not on construction, so that the
        defaults ``EvalConfig()`` (the trained policy, its run still to be named) stay a
        value."""
        if self.policy == "trained" and self.run is None:
            raise ValueError("--policy trained needs a RUN_OR_CHECKPOINT argument")


def default_out_dir(cfg: EvalConfig) -> Path:
    if cfg.out is not None:
        return Path(cfg.out)
    if cfg.run is None:
        return Path("runs") / f"eval-{cfg.policy}"
    run_dir = runs.run_dir_of(cfg.run)
    src = Path(cfg.run)
    out = run_dir / runs.EVAL_DIR
    return out if src.resolve() == run_dir.resolve() else out / src.name


def evaluate(cfg: EvalConfig, log: Callable[[str], None] = print) -> dict[str, Path]:
    """Run the configured sweeps and write their files; returns {stem: json path}."""
    cfg.check_run_given()
    env_cfg = load_env_config(runs.run_dir_of(cfg.run)) if cfg.run is not None else EnvConfig()
    if cfg.backend is not None:
        env_cfg = dataclasses.replace(env_cfg, sim=dataclasses.replace(env_cfg.sim,
                                                                       backend=cfg.backend))
    env = BoxClimbEnv(eval_env_config(env_cfg, cfg.episode_length_s, cfg.dr_scale))
    if cfg.policy == "trained":
        assert cfg.run is not None  # EvalConfig.check_run_given
        policy = trained_policy(cfg.run, deterministic=not cfg.stochastic)
    else:
        policy = baseline_policy(cfg.policy, env.action_size)
    out = default_out_dir(cfg)
    base = {
        "source": cfg.run, "policy": cfg.policy,
        "actions": (cfg.policy if cfg.policy != "trained" else
                    "stochastic" if cfg.stochastic else "deterministic (c tanh(mu / c))"),
        "seed": cfg.seed, "episode_length_s": env.cfg.episode_length_s,
        "max_steps": env.cfg.episode_steps, "trials": cfg.trials,
        "success": "first episode reaches all 3 waypoints before the time-out without fall or "
                   "trunk/lidar-box contact",
        "domain_randomization": ("full range (variant 'none', level pinned to beta = 1)"
                                 if cfg.dr_scale is None else
                                 f"scale {cfg.dr_scale:g} of every Table V range (--dr-scale)"),
        "dr_scale": 1.0 if cfg.dr_scale is None else cfg.dr_scale,
        "orientations": "trial i uses orientation i % 2 (0 width, 1 length)",
        "env_steps_trained": runs.trained_env_steps(cfg.run),
        "physics": env.cfg.sim.backend,
    }
    conditions = f"DR scale {base['dr_scale']:g}"
    written: dict[str, Path] = {}
    key = jax.random.PRNGKey(cfg.seed)
    heights = height_grid(cfg.heights, cfg.height_min, cfg.height_max)
    c = env_cfg.commands
    h_grid = height_trials(heights, cfg.trials, cfg.height_v_target, (c.v_min, c.v_max), cfg.seed)
    v_grid = velocity_trials(cfg.velocities, cfg.trials, cfg.velocity_height)
    # one chunk size for both sweeps: one compiled program
    sizes = [len(g) for g, on in ((h_grid, cfg.sweeps != "velocity"),
                                  (v_grid, cfg.sweeps != "height")) if on]
    chunk = min(cfg.batch_size, max(sizes))
    if cfg.sweeps in ("both", "height"):
        grid = h_grid
        t0 = time.perf_counter()
        rec = run_trials(env, policy, grid, jax.random.fold_in(key, 0), chunk)
        vt = (f"U({c.v_min},{c.v_max})" if cfg.height_v_target is None
              else cfg.height_v_target)
        rows = sweep_rows(rec, grid, heights, "height_m", env.dt, {"v_target": vt})
        proto = {**base, "sweep": "box height", "heights_m": heights, "v_target": vt,
                 "wall_s": round(time.perf_counter() - t0, 2)}
        stem = runs.HEIGHT_SWEEP
        if distributed.is_main():  # several processes: process 0 writes
            written[stem], _ = write_sweep(out, stem, rows, HEIGHT_COLUMNS, proto)
        log(format_table(rows, "height_m", f"height sweep ({cfg.policy}, {conditions})"))
    if cfg.sweeps in ("both", "velocity"):
        grid = v_grid
        t0 = time.perf_counter()
        rec = run_trials(env, policy, grid, jax.random.fold_in(key, 1), chunk)
        rows = sweep_rows(rec, grid, cfg.velocities, "v_target_mps", env.dt,
                          {"height_m": cfg.velocity_height})
        proto = {**base, "sweep": "target velocity", "velocities_mps": list(cfg.velocities),
                 "height_m": cfg.velocity_height, "wall_s": round(time.perf_counter() - t0, 2)}
        stem = runs.VELOCITY_SWEEP
        if distributed.is_main():  # several processes: process 0 writes
            written[stem], _ = write_sweep(out, stem, rows, VELOCITY_COLUMNS, proto)
        log(format_table(rows, "v_target_mps", f"velocity sweep ({cfg.policy}, {conditions})"))
    return written
