"""``parkour rewards``: where the step reward comes from, term by term (for tuning coefficients).

For each policy (the zero policy, uniform random actions, a run's trained policy) a batch of
envs is rolled out for a fixed number of control steps (auto-resets included) at one curriculum
level, and every Table III term is averaged over all env-steps. The trajectories do not depend
on the penalty scale s (the policy does not observe it), and every penalty is linear in it, so
ONE rollout at s = 1 gives every scale exactly: per env-step,

    pos   = tracking + goal_reached                 (never scaled)
    neg_s = s * sum_k penalty_k                     (penalty_k the x dt term at s = 1, <= 0)
    raw_s = pos + neg_s                             (the reward without the clip)
    clip_s = max(raw_s, 0)                          (RewardConfig.clip_negative)

Reported per (policy, s): each term's mean per env-step and its share of the total magnitude
(term / sum_k |term|, signed), the means of raw_s and clip_s, the share of env-steps the clip
changes, and what the episodes did (ends, falls, box contacts, time-outs, successes, waypoints
per episode). Output: a table on stdout, ``rewards.json`` and ``rewards.md`` in the output
folder (default ``RUN/rewards``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from parkour.ppo.rollout import policy_step
from parkour.task import config as tc
from parkour.task.config import EnvConfig
from parkour.task.env import BoxClimbEnv

PolicyName = Literal["zero", "random", "trained"]
EVENTS = ("episode/done", "episode/fall", "episode/box_contact", "episode/timeout",
          "episode/success", "episode/waypoints")
"""Env metrics summed over the rollout (per-step 0/1 flags; waypoints counted at episode end)."""


@dataclass(frozen=True)
class RewardsConfig:
    """``parkour rewards`` flags."""

    run: tyro.conf.Positional[str | None] = None
    """Run directory (its env config and policy); optional for the zero / random policies."""
    policies: tuple[PolicyName, ...] = ("zero", "random", "trained")
    """Policies to roll out ('trained' needs RUN and is skipped without one)."""
    penalty_scales: tuple[float, ...] = (0.0, 0.5, 1.0)
    """RP scales s to report (each in [0, 1])."""
    level: int = 0
    """Curriculum level of every episode (sets the box height; and the DR scale unless
    --dr-scale)."""
    dr_scale: float | None = None
    """Force the DR scale (default: the run's variant at --level)."""
    envs: int = 64
    """Parallel envs."""
    steps: int = 500
    """Control steps per env (10 s; episodes auto-reset)."""
    stochastic: bool = False
    """Sample the trained policy's actions (default: its mean c tanh(mu / c))."""
    seed: int = 0
    out: str | None = None
    """Output folder (default RUN/rewards, or runs/rewards without a run)."""

    def __post_init__(self) -> None:
        """Every flag checked on construction, so before any work; one ValueError naming the
        flag (a trained policy without RUN is :func:`run_breakdown`'s check: it is skipped when
        other policies are named)."""
        for flag, n in (("--envs", self.envs), ("--steps", self.steps)):
            if n < 1:
                raise ValueError(f"{flag} must be >= 1, got {n}")
        for flag, n in (("--level", self.level), ("--seed", self.seed)):
            if n < 0:
                raise ValueError(f"{flag} must be >= 0, got {n}")
        if not self.penalty_scales or not all(0.0 <= s <= 1.0 for s in self.penalty_scales):
            raise ValueError(f"--penalty-scales must be values in [0, 1], got "
                             f"{' '.join(map(str, self.penalty_scales))}")
        if self.dr_scale is not None and not 0.0 <= self.dr_scale <= 1.0:  # refuses nan
            raise ValueError(f"--dr-scale must lie in [0, 1], got {self.dr_scale}")
        if not self.policies:
            raise ValueError("--policies must name at least one of zero, random, trained")


def breakdown_env_config(cfg: EnvConfig, level: int, dr_scale: float | None) -> EnvConfig:
    """``cfg`` pinned to ``level`` with penalty scale 1 (the rollout every scale derives from)
    and, optionally, a forced DR scale."""
    top = cfg.curriculum.top_level
    if not 0 <= level <= top:
        raise ValueError(f"--level must lie in [0, {top}] (the run's top level), got {level}")
    return dataclasses.replace(cfg, fixed_level=level, penalty_scale=1.0, dr_scale=dr_scale)


def make_rollout(env: BoxClimbEnv, act: Callable, num_envs: int, steps: int,
                 scales: Sequence[float]) -> Callable:
    """Jitted ``rollout(params, key) -> sums``: ``num_envs`` envs for ``steps`` steps; sums over
    all env-steps of every term (``term/<name>``), of raw_s / clip_s / 1[clip_s != raw_s] per
    scale (``raw/<s>``, ``clipped/<s>``, ``clip_steps/<s>``) and of the episode events."""
    penalties = [f"reward/{k}" for k in tc.term_names("penalty")]
    gains = [f"reward/{k}" for k in tc.term_names("tracking", "goal")]
    s = jnp.asarray(scales, jnp.float32)  # [S]

    def rollout(params: Any, key: jax.Array) -> dict[str, jax.Array]:
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))

        def body(carry: tuple[Any, dict[str, jax.Array]],
                 t: jax.Array) -> tuple[tuple[Any, dict[str, jax.Array]], None]:
            state, sums = carry
            keys = jax.random.split(jax.random.fold_in(k_act, t), num_envs)
            state, _ = policy_step(env, lambda o: (act(params, o["actor"], keys), None), state)
            m = state.metrics
            pos = cast(jax.Array, sum(m[k] for k in gains))  # [B]
            neg = cast(jax.Array, sum(m[k] for k in penalties))  # [B] at scale 1
            raw = pos[None] + s[:, None] * neg[None]  # [S, B]
            clipped = jnp.maximum(raw, 0.0)
            step = {f"term/{k}": jnp.sum(m[f"reward/{k}"]) for k in tc.term_names()}
            step.update({k: jnp.sum(m[k]) for k in EVENTS})
            step["raw"] = raw.sum(-1)
            step["clipped"] = clipped.sum(-1)
            step["clip_steps"] = (raw < 0).astype(jnp.float32).sum(-1)
            return (state, jax.tree.map(jnp.add, sums, step)), None

        zeros = {f"term/{k}": 0.0 for k in tc.term_names()} | {k: 0.0 for k in EVENTS}
        zeros = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), zeros)
        zeros |= {k: jnp.zeros(s.shape, jnp.float32) for k in ("raw", "clipped", "clip_steps")}
        (_, sums), _ = jax.lax.scan(body, (state, zeros), jnp.arange(steps))
        return sums

    return jax.jit(rollout)


def summarize(sums: dict[str, Any], scales: Sequence[float], env_steps: int,
              dt: float) -> list[dict[str, Any]]:
    """One row per scale: term means per env-step at that scale, shares, totals, episodes."""
    sums = {k: np.asarray(v, np.float64) for k, v in sums.items()}
    ends = float(sums["episode/done"])
    rows = []
    for i, sc in enumerate(scales):
        terms = {t.name: float(sums[f"term/{t.name}"]) / env_steps
                 * (sc if t.kind == "penalty" else 1.0) for t in tc.REWARD_TERMS}
        mag = sum(abs(v) for v in terms.values())
        rows.append({
            "penalty_scale": float(sc),
            "terms": terms,
            "shares": {k: (v / mag if mag > 0 else 0.0) for k, v in terms.items()},
            "raw_total": float(sums["raw"][i]) / env_steps,
            "clipped_total": float(sums["clipped"][i]) / env_steps,
            "clipped_steps": float(sums["clip_steps"][i]) / env_steps,
            "episodes": ends,
            "mean_episode_s": env_steps / ends * dt if ends else None,
            **{f"{k.split('/')[1]}_per_episode": (float(sums[k]) / ends if ends else None)
               for k in EVENTS if k != "episode/done"},
        })
    return rows


def format_table(policy: str, rows: list[dict[str, Any]]) -> str:
    """Terms x scales: mean per env-step (x 1e3) and signed share of the total magnitude."""
    head = f"{'term (x1e-3 per step)':<24s}" + "".join(
        f"{'s = ' + format(r['penalty_scale'], 'g'):>20s}" for r in rows)
    lines = [f"policy: {policy}", head]
    for k in tc.term_names():
        lines.append(f"{k:<24s}" + "".join(
            f"{1e3 * r['terms'][k]:>11.3f} ({100 * r['shares'][k]:>5.1f}%)" for r in rows))
    for key, label in (("raw_total", "total, no clip"), ("clipped_total", "total, clipped")):
        lines.append(f"{label:<24s}" + "".join(f"{1e3 * r[key]:>20.3f}" for r in rows))
    lines.append(f"{'steps the clip changes':<24s}" + "".join(
        f"{100 * r['clipped_steps']:>19.1f}%" for r in rows))
    r = rows[0]
    ep = "n/a" if r["mean_episode_s"] is None else f"{r['mean_episode_s']:.2f} s"
    per = lambda k: "n/a" if r[k] is None else f"{r[k]:.2f}"
    lines.append(f"episodes {r['episodes']:.0f}, mean length {ep}; per episode: falls "
                 f"{per('fall_per_episode')}, box contacts {per('box_contact_per_episode')}, "
                 f"time-outs {per('timeout_per_episode')}, successes "
                 f"{per('success_per_episode')}, waypoints {per('waypoints_per_episode')}")
    return "\n".join(lines)


def run_breakdown(cfg: RewardsConfig, log: Callable[[str], None] = print) -> Path:
    """Roll out every policy and write ``rewards.json`` / ``rewards.md``; returns the folder."""
    from parkour.common.runs import run_dir_of
    from parkour.evaluation.policies import baseline_policy, trained_policy
    from parkour.training.config import load_env_config

    run_dir = run_dir_of(cfg.run) if cfg.run is not None else None
    base = load_env_config(run_dir) if run_dir is not None else EnvConfig()
    env_cfg = breakdown_env_config(base, cfg.level, cfg.dr_scale)
    env = BoxClimbEnv(env_cfg)
    policies = [p for p in cfg.policies if p != "trained" or cfg.run is not None]
    if not policies:
        raise ValueError("--policies trained needs a RUN argument")
    out = Path(cfg.out) if cfg.out else (run_dir / "rewards" if run_dir is not None
                                         else Path("runs") / "rewards")
    doc: dict[str, Any] = {
        "source": cfg.run, "level": cfg.level, "envs": cfg.envs, "steps": cfg.steps,
        "seed": cfg.seed, "dr_scale": float(env.cfg.dr_scale) if env.cfg.dr_scale is not None
        else f"variant {env_cfg.curriculum.variant} at level {cfg.level}",
        "clip_in_run_config": base.rewards.clip_negative, "policies": {},
    }
    tables = []
    key = jax.random.PRNGKey(cfg.seed)
    for name in policies:
        policy = (trained_policy(cfg.run, deterministic=not cfg.stochastic)
                  if name == "trained" and cfg.run is not None  # (no run: "trained" dropped)
                  else baseline_policy(name, env.action_size))
        t0 = time.perf_counter()
        rollout = make_rollout(env, policy.act, cfg.envs, cfg.steps, cfg.penalty_scales)
        sums = jax.device_get(rollout(policy.params, key))
        rows = summarize(sums, cfg.penalty_scales, cfg.envs * cfg.steps, env.dt)
        doc["policies"][name] = {"rows": rows, "wall_s": round(time.perf_counter() - t0, 2)}
        tables.append(format_table(name, rows))
        log(tables[-1] + "\n")
    out.mkdir(parents=True, exist_ok=True)
    (out / "rewards.json").write_text(json.dumps(doc, indent=1) + "\n")
    (out / "rewards.md").write_text("```\n" + "\n\n".join(tables) + "\n```\n")
    return out
