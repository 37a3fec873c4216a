"""One config tree for a training run, and the presets.

``TrainConfig`` = the task (:class:`parkour.task.config.EnvConfig`) + PPO
(:class:`parkour.ppo.config.PPOConfig`) + run bookkeeping; all JAX-free. Presets are small
factory functions:

- ``paper``: Table II on a GPU (8,000 envs, unroll 60, 3e9 env steps) on the full task, with
  the action bound :data:`CLIMB_ACTION_BOUND` (the paper states none).
- ``cpu``: a small setup that trains for a few minutes on a 2-core CPU and shows learning
  (64 envs x 24 steps, entropy bonus :data:`CPU_ENTROPY_COST`).
- ``climb``: ``cpu`` with the wider action bound :data:`CLIMB_ACTION_BOUND`, half Table I's
  widths, Table II's entropy bonus, the adaptive-KL rate from mean beta 0.5 on
  (:data:`CLIMB_LR_SCHEDULE`) and a budget long enough to climb the curriculum
  (docs/results.md).

Every field can be overridden on the command line (``parkour train --preset cpu
--ppo.learning-rate 1e-4 --env.curriculum.variant rp``). ``--semantics paper`` turns off, on top
of any preset, every task and trainer rule the paper does not state (:func:`paper_semantics`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from parkour.common.runs import (
    CONFIG_FILE,
    RunFileError,
    check_run_name,
    config_from_dict,
    env_config_dict,
)
from parkour.ppo.config import PPOConfig, ppo_cpu, ppo_paper
from parkour.task.config import EnvConfig

CPU_ENTROPY_COST = 0.01
"""Entropy bonus of the ``cpu`` preset: the value of both code lineages (rsl_rl / legged_gym and
MuJoCo Playground's locomotion PPO), not Table II's 7e-4 (the ``paper`` preset keeps that).
With 1,536-sample batches 7e-4 lets the ``none`` variant's exploration collapse onto a
lunge-and-fall policy (0 waypoints in 1.7M steps, entropy -12); with 0.01 ``none`` walks to the
waypoints from ~1.5M steps, and ``dr_rp`` learns as fast as with 7e-4 (docs/results.md)."""

CLIMB_ACTION_BOUND = 4.0
"""Action bound c of the ``climb`` and ``paper`` presets: joint targets within q_nom +- 0.3 * 4
= +- 1.2 rad (Extreme Parkour's clip), inside which a front foot rises 40.4 cm above its
stance; the default c = 1 (+- 0.3 rad) caps that at 10.6 cm, and a c = 1 run's curriculum
stops there (docs/results.md, "Climbing (issue 24)" and "The whole climb": the c = 1 pair)."""

CLIMB_NETWORK: dict[str, Any] = {
    "encoder_hidden": (128, 64), "encoder_latent": 64,
    "actor_hidden": (256, 128, 64), "critic_hidden": (256, 128, 64),
}
"""Network widths of the ``climb`` preset (Table I's layout, half the widths; the ``paper``
preset keeps Table I): 1.9x the env-steps/s of the Table I nets on one core of the 2-core
machine (1,595 vs 841, the PPO update being most of an iteration there), learning as fast per
env step (docs/results.md, "Climbing")."""

CLIMB_ENTROPY_COST = 7e-4
"""Entropy bonus of the ``climb`` preset: Table II's value. With the wide bound the squashed
policy's entropy is no longer capped near the tanh's (-1, 1), and the ``cpu`` preset's 0.01
drove the exploration std up through training while the penalties are scaled to ~0 (entropy
16 -> 19.5 nats in 1.9M steps, falls 0.44-0.62 per episode); 7e-4 kept it falling and the
policy walking (docs/results.md)."""

CLIMB_LR_SCHEDULE: Literal["fixed_then_adaptive_kl"] = "fixed_then_adaptive_kl"
"""Learning-rate schedule of the ``climb`` preset: Table II's fixed rate until mean beta 0.5
(``PPOConfig.adaptive_from``), the adaptive-KL rule after. A fork of each of two 81-minute
fixed-rate runs at mean beta 0.51-0.52 to 'adaptive_kl' was ahead of the fixed rate by +0.07 to
+0.11 mean beta from 5 minutes on (docs/results.md, "Lever: a KL-bounded step from beta 0.5
on"); from the first step the adaptive rate learned nothing (docs/choices.md). The switch is
that fork, bit for bit."""

CLIMB_ENV_STEPS = 12_000_000
"""Budget of the ``climb`` preset: ~2 h of one process on the 2-core machine (1,427 env-steps/s
on both cores, 1,532 pinned to one; ``benchmarks/jobs_pinning.py``)."""

Preset = Literal["cpu", "climb", "paper"]
PRESETS: tuple[str, ...] = ("cpu", "climb", "paper")
SEMANTICS: tuple[str, ...] = ("project", "paper")
"""``project``: the paper plus the project's documented task rules (docs/choices.md);
``paper``: the paper's text alone (:func:`paper_semantics`)."""


@dataclass(frozen=True)
class TrainConfig:
    """A training run: task, PPO and where it is written."""

    env: EnvConfig = field(default_factory=EnvConfig)
    ppo: PPOConfig = field(default_factory=ppo_cpu)
    preset: str = "cpu"
    """Name of the preset this config started from (recorded in the run directory)."""
    run_name: str | None = None
    """Run directory name under ``runs_dir``; default ``<preset>-<variant>-s<seed>``."""
    runs_dir: str = "runs"
    """Parent folder of run directories."""
    plot: bool = True
    """Write ``curves.png`` into the run directory at the end."""
    semantics: Literal["project", "paper"] = "project"
    """Task semantics (set with ``--semantics``, applied before the other flags): ``project``,
    the paper plus the project's documented rules; ``paper``, every rule the paper does not
    state turned off (reward clip, footprint fall rule, non-terminal box contact, staggered
    starts, stand-still episodes, observation bound; docs/choices.md)."""

    def __post_init__(self) -> None:
        if self.run_name is not None:
            check_run_name(self.run_name)
        if self.semantics not in SEMANTICS:
            raise ValueError(f"unknown semantics {self.semantics!r}; valid: "
                             f"{', '.join(SEMANTICS)}")

    def resolved_run_name(self) -> str:
        return self.run_name or f"{self.preset}-{self.env.curriculum.variant}-s{self.ppo.seed}"


def preset(name: str) -> TrainConfig:
    """The named preset; an unknown name is a ValueError listing the valid ones."""
    if name == "paper":  # Table II; the paper bounds no action: c = CLIMB_ACTION_BOUND
        table = ppo_paper()
        net = dataclasses.replace(table.network, action_bound=CLIMB_ACTION_BOUND)
        return TrainConfig(env=EnvConfig(), ppo=dataclasses.replace(table, network=net),
                           preset="paper")
    if name == "cpu":
        ppo = dataclasses.replace(ppo_cpu(), num_envs=64, unroll_length=24, total_env_steps=300_000,
                                  checkpoint_every=25, entropy_cost=CPU_ENTROPY_COST)
        return TrainConfig(env=EnvConfig(), ppo=ppo, preset="cpu")
    if name == "climb":
        base = preset("cpu").ppo
        net = dataclasses.replace(base.network, action_bound=CLIMB_ACTION_BOUND,
                                  **CLIMB_NETWORK)
        ppo = dataclasses.replace(base, network=net, entropy_cost=CLIMB_ENTROPY_COST,
                                  total_env_steps=CLIMB_ENV_STEPS, checkpoint_every=50,
                                  lr_schedule=CLIMB_LR_SCHEDULE)
        return TrainConfig(env=EnvConfig(), ppo=ppo, preset="climb")
    raise ValueError(f"unknown preset {name!r}; valid presets: {', '.join(PRESETS)}")


def paper_semantics(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with every addition the paper does not state turned off, each through its own
    switch (docs/choices.md, "Paper semantics"):

    - ``env.rewards.clip_negative`` False: the step reward may be negative (no clip at 0);
    - ``env.fall_reference`` "terrain": trunk height over the terrain under its centre, not the
      lowest terrain under its footprint;
    - ``env.terminate_on_box_contact`` True: a trunk / lidar contact with the box ends a training
      episode, as it fails an evaluation trial;
    - ``env.commands.stand_prob`` 0: no v_t = 0 episodes (the paper's curriculum gate implies
      some, but states no share);
    - ``ppo.stagger_start`` False: every first episode runs the full 14 s;
    - ``ppo.obs_clip`` None: the normalized observations are unbounded.
    """
    env = cfg.env
    env = dataclasses.replace(
        env,
        rewards=dataclasses.replace(env.rewards, clip_negative=False),
        fall_reference="terrain",
        terminate_on_box_contact=True,
        commands=dataclasses.replace(env.commands, stand_prob=0.0),
    )
    ppo = dataclasses.replace(cfg.ppo, stagger_start=False, obs_clip=None)
    return dataclasses.replace(cfg, env=env, ppo=ppo, semantics="paper")


def with_semantics(cfg: TrainConfig, semantics: str) -> TrainConfig:
    """``cfg`` under the named semantics (:data:`SEMANTICS`); an unknown name is
    TrainConfig's ValueError naming the valid ones."""
    if semantics == "paper":
        return paper_semantics(cfg)
    return dataclasses.replace(cfg, semantics=semantics)  # type: ignore[arg-type]


def to_dict(cfg: Any) -> Any:
    """A JSON-ready dict of any (nested) dataclass config."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (tuple, list)):
        return [to_dict(v) for v in cfg]
    return cfg


# Short flags of the training commands (train, ablate) for the most used config fields.
SHORTHANDS: dict[str, str] = {
    "--variant": "--env.curriculum.variant",
    "--seed": "--ppo.seed",
    "--total-env-steps": "--ppo.total-env-steps",
    "--num-envs": "--ppo.num-envs",
    "--unroll-length": "--ppo.unroll-length",
    "--num-minibatches": "--ppo.num-minibatches",
    "--num-updates-per-batch": "--ppo.num-updates-per-batch",
    "--learning-rate": "--ppo.learning-rate",
    "--checkpoint-every": "--ppo.checkpoint-every",
    "--episode-length-s": "--env.episode-length-s",
}


def expand_shorthands(argv: Sequence[str]) -> list[str]:
    """``--num-envs 8`` -> ``--ppo.num-envs 8`` etc. (underscores accepted too)."""
    out = []
    for a in argv:
        key, eq, val = a.partition("=")
        full = SHORTHANDS.get(key.replace("_", "-"), key) if key.startswith("--") else key
        out.append(full + (eq + val if eq else ""))
    return out


def split_flag(argv: Sequence[str], flag: str, default: str) -> tuple[str, list[str]]:
    """Pull ``FLAG VALUE`` (or ``FLAG=VALUE``) out of argv: (its value or ``default``, the rest)."""
    value, rest, i = default, [], 0
    argv = list(argv)
    while i < len(argv):
        a = argv[i]
        if a == flag and i + 1 < len(argv):
            value, i = argv[i + 1], i + 2
            continue
        if a.startswith(flag + "="):
            value = a.split("=", 1)[1]
        else:
            rest.append(a)
        i += 1
    return value, rest


def split_preset(argv: Sequence[str]) -> tuple[str, list[str]]:
    """Pull ``--preset NAME`` out of argv (default cpu): it picks the defaults the rest
    override."""
    return split_flag(argv, "--preset", "cpu")


def base_config(argv: Sequence[str]) -> tuple[TrainConfig, list[str]]:
    """The defaults that argv's ``--preset`` and ``--semantics`` pick (in that order: the
    semantics apply to the preset), and the rest of argv, which overrides them. A ValueError
    names an unknown preset or semantics."""
    name, rest = split_preset(argv)
    semantics, rest = split_flag(rest, "--semantics", "project")
    return with_semantics(preset(name), semantics), rest


def load_env_config(run_dir: str | Path) -> EnvConfig:
    """The ``EnvConfig`` a run was trained with (:func:`parkour.common.runs.env_config_dict`, the
    inverse of :func:`to_dict`); a RunFileError naming ``config.json`` when it is not valid."""
    env = env_config_dict(run_dir)
    try:
        return config_from_dict(EnvConfig(), env)
    except (TypeError, ValueError) as err:
        raise RunFileError(Path(run_dir) / CONFIG_FILE,
                           f"extra.train.env is not a valid env config: {err}") from None
