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
``BoxClimbEnv.reset_with`` forces the height / orientation / v_t of each env's first episode
with traced values, so ONE compiled program runs every grid point: all trials of a sweep are
one vmapped batch (chunked to ``batch_size`` envs, the last chunk padded) stepped in a jitted
``lax.while_loop`` for at most ``episode_steps`` (700 = 14 s) control steps, which stops early
once every env has finished its first episode. Later (auto-reset) episodes are ignored.

Randomness: trial ``j`` of a sweep resets with ``fold_in(key(seed, sweep), j)`` and draws its
action noise from ``fold_in(that, t)``, so results do not depend on the batch size.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import tyro
from flax import struct

from parkour.common import runs
from parkour.common.spec import spec_obs_clip
from parkour.common.stats import (  # noqa: F401  (re-exported: the tables' single definition)
    COMMON_COLUMNS,
    HEIGHT_COLUMNS,
    HEIGHT_RANGE_M,
    ORIENTATIONS,
    VELOCITIES_MPS,
    VELOCITY_COLUMNS,
    VELOCITY_SWEEP_HEIGHT_M,
    Z95,
    wilson_interval,
    write_sweep,
)
from parkour.common.stats import summarize as summarize_arrays
from parkour.physics.config import Backend
from parkour.task.config import EnvConfig
from parkour.task.env import BoxClimbEnv
from parkour.training.config import load_env_config

PolicyKind = Literal["trained", "random", "zero"]


# ------------------------------------------------------------------------------------------------
# Statistics
# ------------------------------------------------------------------------------------------------
def height_grid(count: int, lo: float = HEIGHT_RANGE_M[0], hi: float = HEIGHT_RANGE_M[1]) -> list:
    """``count`` evenly spaced box heights (m) from ``lo`` to ``hi`` (both included)."""
    if count < 1:
        raise ValueError(f"the height grid needs >= 1 point, got {count}")
    if not 0 < lo <= hi:
        raise ValueError(f"need 0 < height_min <= height_max, got {lo}, {hi}")
    if count == 1:
        return [round(float(lo), 6)]
    return [round(float(h), 6) for h in np.linspace(lo, hi, count)]


# ------------------------------------------------------------------------------------------------
# Trials and first-episode bookkeeping
# ------------------------------------------------------------------------------------------------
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


class FirstEpisode(struct.PyTreeNode):
    """What each env's first finished episode did ([n] each)."""

    finished: jax.Array  # bool
    success: jax.Array  # float 0/1
    waypoints: jax.Array  # int32
    fell: jax.Array  # float 0/1
    box_contact: jax.Array  # float 0/1
    timeout: jax.Array  # float 0/1
    steps: jax.Array  # int32 control steps of the episode
    height: jax.Array  # float box height of that episode (m)
    orientation: jax.Array  # int32


def empty_record(n: int) -> FirstEpisode:
    """Nothing recorded yet for ``n`` envs."""
    z = jnp.zeros((n,), jnp.float32)
    zi = jnp.zeros((n,), jnp.int32)
    return FirstEpisode(jnp.zeros((n,), bool), z, zi, z, z, z, zi, z, zi)


def record_first(
    rec: FirstEpisode, done: jax.Array, success: jax.Array, waypoints: jax.Array,
    fell: jax.Array, box_contact: jax.Array, timeout: jax.Array, steps: jax.Array,
    height: jax.Array, orientation: jax.Array,
) -> FirstEpisode:
    """Record the envs that finish an episode now and had not finished one before.

    Envs already recorded keep their values: only the first finished episode counts."""
    new = (jnp.asarray(done) > 0) & ~rec.finished

    def pick(old: jax.Array, val: jax.Array) -> jax.Array:
        return jnp.where(new, jnp.asarray(val).astype(old.dtype), old)

    return FirstEpisode(
        finished=rec.finished | new,
        success=pick(rec.success, success),
        waypoints=pick(rec.waypoints, waypoints),
        fell=pick(rec.fell, fell),
        box_contact=pick(rec.box_contact, box_contact),
        timeout=pick(rec.timeout, timeout),
        steps=pick(rec.steps, jnp.broadcast_to(steps, rec.steps.shape)),
        height=pick(rec.height, height),
        orientation=pick(rec.orientation, orientation),
    )


def record_from_state(rec: FirstEpisode, state: Any, t: jax.Array) -> FirstEpisode:
    """:func:`record_first` from a batched env state after step ``t`` (1-based)."""
    m = state.metrics
    return record_first(
        rec, state.done, state.carry.last_success, state.carry.last_waypoints,
        m["episode/fall"], m["episode/box_contact"], m["episode/timeout"], t,
        state.carry.last_height, state.carry.last_orientation,
    )


# ------------------------------------------------------------------------------------------------
# Policies
# ------------------------------------------------------------------------------------------------
ActFn = Callable[[Any, jax.Array, jax.Array], jax.Array]
"""``act(params, actor_obs [B, A_obs], keys [B, 2]) -> actions [B, 12]`` in [-1, 1]."""


@dataclass(frozen=True)
class Policy:
    """A policy for the rollout: a pure ``act`` function and its (array) parameters."""

    name: str
    act: ActFn
    params: Any
    cache_key: tuple
    """Equal keys mean the same ``act`` program (for reusing compiled rollouts)."""


def baseline_policy(kind: str, action_size: int = 12) -> Policy:
    """``random``: a ~ U(-1, 1)^12 every step; ``zero``: a = 0 (hold q_nom).

    Both are ``a = s * U(-1, 1)`` with s = 1 or 0 as a traced parameter, so they share one
    compiled program."""
    if kind not in ("random", "zero"):
        raise ValueError(f"unknown baseline policy {kind!r}; valid: 'random', 'zero'")

    def act(scale: jax.Array, obs: jax.Array, keys: jax.Array) -> jax.Array:
        u = jax.vmap(lambda k: jax.random.uniform(k, (action_size,), minval=-1.0, maxval=1.0))
        return scale * u(keys)

    scale = jnp.asarray(1.0 if kind == "random" else 0.0, jnp.float32)
    return Policy(kind, act, scale, ("uniform", action_size))


def trained_policy(source: str | Path, deterministic: bool = True) -> Policy:
    """A run's (or checkpoint's) policy: c tanh(mu / c) if ``deterministic`` else a sample.
    """
    from parkour.ppo.policy import load_policy, load_policy_spec

    apply_fn, actor, norm = load_policy(source, deterministic=deterministic)

    def act(params: Any, obs: jax.Array, keys: jax.Array) -> jax.Array:
        if deterministic:
            return apply_fn(params["actor"], params["normalizer"], obs)
        one = lambda o, k: apply_fn(params["actor"], params["normalizer"], o, k)
        return jax.vmap(one)(obs, keys)

    shapes = json.dumps(jax.tree.map(lambda x: list(np.shape(x)), actor), sort_keys=True)
    return Policy(str(source), act, {"actor": actor, "normalizer": norm},
                  ("trained", deterministic, shapes, *policy_program_key(load_policy_spec(source))))


def policy_program_key(spec: dict[str, Any]) -> tuple[str, float, float | None, str, int]:
    """What of a policy spec fixes the compiled ``apply_fn`` besides the parameter shapes: the
    network config, the normalizer's std epsilon and bound, the observation layout and the
    action size."""
    dump = lambda x: json.dumps(x, sort_keys=True, default=str)
    return (dump(spec.get("network")), float(spec["normalizer_std_eps"]), spec_obs_clip(spec),
            dump(spec.get("obs_layout")), int(spec.get("action_size", -1)))


# ------------------------------------------------------------------------------------------------
# Env and rollout
# ------------------------------------------------------------------------------------------------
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


def make_rollout(env: BoxClimbEnv, act: ActFn) -> Callable:
    """Jitted ``rollout(params, reset_keys [n, 2], act_keys [n, 2], heights, orientations,
    v_targets) -> FirstEpisode``: reset every env with its forced values and step the batch
    until all have finished their first episode (at most ``env.cfg.episode_steps`` steps)."""
    horizon = env.cfg.episode_steps
    level = env.cfg.curriculum.top_level

    def rollout(params: Any, reset_keys: jax.Array, act_keys: jax.Array, heights: jax.Array,
                orients: jax.Array, v_targets: jax.Array) -> FirstEpisode:
        reset = lambda k, h, o, v: env.reset_with(k, level, h, o, v)
        state = jax.vmap(reset)(reset_keys, heights, orients, v_targets)

        def cond(carry: tuple[jax.Array, Any, FirstEpisode]) -> jax.Array:
            t, _, rec = carry
            return (t < horizon) & ~jnp.all(rec.finished)

        def body(carry: tuple[jax.Array, Any, FirstEpisode]
                 ) -> tuple[jax.Array, Any, FirstEpisode]:
            t, s, rec = carry
            keys = jax.vmap(jax.random.fold_in, (0, None))(act_keys, t)
            s = jax.vmap(env.step)(s, act(params, s.obs["actor"], keys))
            return t + 1, s, record_from_state(rec, s, t + 1)

        init = (jnp.asarray(0, jnp.int32), state, empty_record(heights.shape[0]))
        _, _, rec = jax.lax.while_loop(cond, body, init)
        return rec

    return jax.jit(rollout)


_ROLLOUTS: dict[tuple, Callable] = {}


def _rollout_for(env: BoxClimbEnv, policy: Policy) -> Callable:
    key = (env.cfg, policy.cache_key)
    if key not in _ROLLOUTS:
        _ROLLOUTS[key] = make_rollout(env, policy.act)
    return _ROLLOUTS[key]


def run_trials(
    env: BoxClimbEnv, policy: Policy, grid: TrialGrid, key: jax.Array, batch_size: int
) -> dict[str, np.ndarray]:
    """Run every trial of ``grid`` in chunks of exactly ``batch_size`` envs (one compiled shape;
    the last chunk is padded with copies of its last trial, dropped afterwards). Returns the
    :class:`FirstEpisode` fields as host arrays [n]."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    n = len(grid)
    b = batch_size
    rollout = _rollout_for(env, policy)
    ids = jnp.arange(n)
    reset_keys = jax.vmap(jax.random.fold_in, (None, 0))(jax.random.fold_in(key, 0), ids)
    act_keys = jax.vmap(jax.random.fold_in, (None, 0))(jax.random.fold_in(key, 1), ids)
    parts: list[dict[str, np.ndarray]] = []
    for start in range(0, n, b):
        idx = np.minimum(np.arange(start, start + b), n - 1)
        rec = rollout(
            policy.params, reset_keys[idx], act_keys[idx], jnp.asarray(grid.height_m[idx]),
            jnp.asarray(grid.orientation[idx]), jnp.asarray(grid.v_target[idx]),
        )
        real = min(b, n - start)
        rec = jax.device_get(rec)
        parts.append({f.name: np.asarray(getattr(rec, f.name))[:real]
                      for f in dataclasses.fields(rec)})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


# ------------------------------------------------------------------------------------------------
# Aggregation and files
# ------------------------------------------------------------------------------------------------
def summarize(rec: dict[str, np.ndarray], mask: np.ndarray, dt: float) -> dict[str, Any]:
    """Success statistics over the trials in ``mask``; an unfinished trial counts as failure."""
    ok = rec["success"][mask] * rec["finished"][mask]
    return summarize_arrays(ok, rec["waypoints"][mask], rec["fell"][mask],
                            rec["box_contact"][mask], rec["timeout"][mask], rec["steps"][mask], dt)


def sweep_rows(
    rec: dict[str, np.ndarray], grid: TrialGrid, values: Sequence[float], value_column: str,
    dt: float, extra: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """One row per (grid value, orientation in width / length / all)."""
    rows = []
    for g, value in enumerate(values):
        in_g = grid.group == g
        for name, sel in (("width", grid.orientation == 0), ("length", grid.orientation == 1),
                          ("all", np.ones_like(in_g))):
            row = {value_column: round(float(value), 6), **(extra or {}), "orientation": name}
            row.update(summarize(rec, in_g & sel, dt))
            rows.append(row)
    return rows


def read_sweep(path: str | Path) -> dict[str, Any]:
    """A ``*_sweep.json`` written by :func:`write_sweep` (keys protocol, columns, rows)."""
    return json.loads(Path(path).read_text())


# ------------------------------------------------------------------------------------------------
# The protocol
# ------------------------------------------------------------------------------------------------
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

    def validate(self) -> None:
        """Every flag checked before any work; one ValueError naming the flag."""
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
        if self.policy == "trained" and self.run is None:
            raise ValueError("--policy trained needs a RUN_OR_CHECKPOINT argument")
        if self.episode_length_s is not None and not self.episode_length_s > 0:
            raise ValueError(f"--episode-length-s must be > 0, got {self.episode_length_s}")
        if self.dr_scale is not None and not 0.0 <= self.dr_scale <= 1.0:
            raise ValueError(f"--dr-scale must lie in [0, 1], got {self.dr_scale}")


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
    cfg.validate()
    env_cfg = load_env_config(runs.run_dir_of(cfg.run)) if cfg.run is not None else EnvConfig()
    if cfg.backend is not None:
        env_cfg = dataclasses.replace(env_cfg, sim=dataclasses.replace(env_cfg.sim,
                                                                       backend=cfg.backend))
    env = BoxClimbEnv(eval_env_config(env_cfg, cfg.episode_length_s, cfg.dr_scale))
    if cfg.policy == "trained":
        assert cfg.run is not None  # EvalConfig.__post_init__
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
        written[stem], _ = write_sweep(out, stem, rows, VELOCITY_COLUMNS, proto)
        log(format_table(rows, "v_target_mps", f"velocity sweep ({cfg.policy}, {conditions})"))
    return written


def format_table(rows: list[dict], value_column: str, title: str) -> str:
    """A plain-text table of the 'all' rows plus the per-orientation success rates."""
    by_value: dict[float, dict[str, dict]] = {}
    for r in rows:
        by_value.setdefault(r[value_column], {})[r["orientation"]] = r
    lines = [title, f"{value_column:>12s} {'trials':>6s} {'success':>8s} {'95% CI':>15s} "
             f"{'width':>6s} {'length':>6s} {'waypts':>6s}"]
    for v, d in by_value.items():
        a = d["all"]
        lines.append(
            f"{v:12.3f} {a['trials']:6d} {a['success_rate']:8.2f} "
            f"[{a['ci_low']:.2f}, {a['ci_high']:.2f}]".ljust(44)
            + f" {d['width']['success_rate']:6.2f} {d['length']['success_rate']:6.2f} "
            f"{a['mean_waypoints']:6.2f}"
        )
    return "\n".join(lines)
