"""``parkour train``: a preset plus overrides -> one training run (:mod:`parkour.training.run`)."""

from __future__ import annotations

import dataclasses
import sys
from typing import TYPE_CHECKING, Annotated

import tyro

from parkour.cli.launch import DistFlags
from parkour.common.cliargs import first_line
from parkour.common.cliargs import parse as parse_cli

if TYPE_CHECKING:
    from parkour.training.config import TrainConfig


def resume_base(cfg: TrainConfig, argv: list[str]) -> TrainConfig | None:
    """The default config of ``parkour train --resume``: the one the run dir of ``cfg`` saved,
    at ``cfg``'s runs dir and run name (None for a run dir without ``config.json``: the trainer
    reports it). An explicit ``--preset`` / ``--semantics`` other than the run's is a
    ValueError (they pick defaults; the saved config already holds the run's)."""
    from parkour.training.config import split_flag
    from parkour.training.resume import saved_config
    from parkour.training.run import run_dir_for

    run_dir = run_dir_for(cfg)
    saved = saved_config(run_dir)
    if saved is None:
        return None
    for flag, have in (("--preset", saved.preset), ("--semantics", saved.semantics)):
        given, _ = split_flag(argv, flag, have)
        if given != have:
            raise ValueError(f"cannot resume {run_dir}: it was trained with {flag} {have}, "
                             f"not {given} (drop {flag} to continue it)")
    return dataclasses.replace(saved, runs_dir=cfg.runs_dir, run_name=cfg.resolved_run_name())


def launch_workers(argv: list[str], workers: int, launch: DistFlags) -> int:
    """``--workers N``: this run on N local processes (:mod:`parkour.cli.workers`); a bad
    value, or the flag beside ``--coordinator-address``, is one error line (exit code 2)."""
    if launch.coordinator_address is not None:
        print("error: --workers starts its own processes; drop --coordinator-address "
              "(or --workers)", file=sys.stderr)
        return 2
    from parkour.cli.workers import run_workers

    try:
        return run_workers(argv, workers)
    except ValueError as err:
        print(f"error: {first_line(err)}", file=sys.stderr)
        return 2


def resolve_workers(given: int, cfg: TrainConfig, launch: DistFlags, resume: bool) -> int:
    """The process count of this call: ``--workers N`` as given, or for 0 (the default)
    :func:`parkour.cli.workers.auto_workers` (1 inside a run launched with
    ``--coordinator-address``, e.g. a ``--workers`` child). A RunFileError / ValueError for a
    bad value or a resumed run's unreadable config.json."""
    if given < 0:
        raise ValueError(f"--workers must be >= 0 (0: the preset's choice), got {given}")
    if given:
        return given
    if launch.coordinator_address is not None:
        return 1
    from parkour.cli.workers import accelerator_installed, auto_workers
    from parkour.common.cores import allowed_cores

    recorded = None
    if resume:
        from parkour.training.resume import saved_processes
        from parkour.training.run import run_dir_for

        recorded = saved_processes(run_dir_for(cfg))
    return auto_workers(cfg.preset, cfg.env.sim.backend, cfg.ppo.num_envs, cfg.ppo.overlap,
                        len(allowed_cores()), accelerator_installed(), recorded)


def preflight(cfg: TrainConfig, workers: int, resume: bool, launch: DistFlags) -> int | None:
    """The environment checked (:func:`environment_ok`) and the process count of this call
    (:func:`resolve_workers`); None after one ``error:`` line."""
    if not environment_ok():
        return None
    try:
        return resolve_workers(workers, cfg, launch, resume)
    except ValueError as err:
        print(f"error: {first_line(err)}", file=sys.stderr)
        return None


def environment_ok() -> bool:
    """Whether the environment variables a training reads are valid (``PARKOUR_HEAP_TRIM_S``,
    ``PARKOUR_ALLOCATOR``); else one ``error:`` line, before anything is compiled."""
    from parkour.common.allocator import preload
    from parkour.common.heap import trim_period_s

    try:
        trim_period_s()
        preload()
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return False
    return True


def train_main(argv: list[str]) -> int:
    """Train PPO on the box-climbing task and write a run directory."""
    from parkour.training.config import PRESETS, TrainConfig, base_config, expand_shorthands

    try:
        base, rest = base_config(argv)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2

    @dataclasses.dataclass(frozen=True)
    class Flags:
        resume: bool = False
        """Continue the run from its latest checkpoint, under the config it saved: the flags
        given override it, and one that changes the math of the run is an error."""
        overwrite: bool = False
        """Delete an existing run directory of the same name first."""
        no_progress: bool = False
        """Hide the progress bar."""
        init_from: str | None = None
        """Start this new run from the newest checkpoint of another run directory: its
        policy, optimizer, normalizer, envs and curriculum levels and RNG, under the config
        given here (e.g. another learning-rate schedule or DR scale; shapes must agree), its
        metrics rows and clock continued. Ignored with --resume."""
        workers: int = 0
        """Train this run on N local processes, each pinned to its share of the cores
        (docs/distributed.md). 1: this process alone, on every core. 0 (default): 2 for
        ``climb`` on a CPU with >= 2 cores (1.4x one core), else 1; with --resume, as many
        as the run trained on (a seed's numbers depend on the count)."""

    args = expand_shorthands(rest)

    def parse(default: TrainConfig) -> tuple[TrainConfig, Flags, DistFlags]:
        return parse_cli(  # a bad value raises ValueError in the config's __post_init__
            tuple[
                Annotated[TrainConfig, tyro.conf.arg(name="")],
                Annotated[Flags, tyro.conf.arg(name="")],
                Annotated[DistFlags, tyro.conf.arg(name="")],
            ],
            default=(default, Flags(), DistFlags()),
            args=args,
            prog="parkour train",
            description="Train PPO on the Go2 box-climbing task. --preset picks the defaults "
            f"({', '.join(PRESETS)}), --semantics paper turns off every rule the paper does "
            "not state; every field below can be overridden. With --resume the run's saved "
            "config is the default instead.",
        )

    cfg, flags, launch = parse(base)
    if flags.resume:  # the run's own config is the default; the flags given override it
        try:
            saved = resume_base(cfg, argv)
        except ValueError as err:
            print(f"error: {first_line(err)}", file=sys.stderr)
            return 2
        if saved is not None:
            cfg, flags, launch = parse(saved)
    workers = preflight(cfg, flags.workers, flags.resume, launch)
    if workers is None:
        return 2
    if workers != 1:
        return launch_workers(argv, workers, launch)
    from parkour.common import distributed

    distributed.initialize(launch.config())  # before any JAX computation
    from parkour.common.runs import CURVES_FILE
    from parkour.training.run import run_dir_for, train_from_config

    result = distributed.run_or_exit(lambda: train_from_config(
        cfg, resume=flags.resume, overwrite=flags.overwrite, progress=not flags.no_progress,
        init_from=flags.init_from,
    ))
    if not distributed.is_main():
        print(f"process {distributed.process_index()}: done ({result.env_steps} env steps)")
        return 0
    if cfg.plot:
        print(f"curves: {run_dir_for(cfg) / CURVES_FILE}")
    print(f"run directory: {result.run_dir} ({result.env_steps} env steps, policy "
          f"{result.policy_path})")
    return 0
