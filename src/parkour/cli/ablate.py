"""``parkour ablate``: the four-variant ablation over seeds (:mod:`parkour.ablation.experiments`).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Annotated

import tyro

from parkour.ablation.experiments import AblateArgs, ablate
from parkour.cli.launch import DistFlags
from parkour.common.cliargs import parse as parse_cli

DEFAULT_ROOT = "runs/ablate"
"""Where ``parkour ablate`` writes when ``--runs-dir`` is not given."""


def ablate_main(argv: list[str]) -> int:
    """Train and evaluate the curriculum variants over seeds; results table and figures."""
    from parkour.training.config import TrainConfig, base_config, expand_shorthands

    try:
        base, rest = base_config(argv)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    base = dataclasses.replace(base, runs_dir=DEFAULT_ROOT)
    args, cfg, launch = parse_cli(
        tuple[
            Annotated[AblateArgs, tyro.conf.arg(name="")],
            Annotated[TrainConfig, tyro.conf.arg(name="")],
            Annotated[DistFlags, tyro.conf.arg(name="")],
        ],
        default=(AblateArgs(), base, DistFlags()),
        args=expand_shorthands(rest),
        prog="parkour ablate",
        description="Train the curriculum variants (none, dr, rp, dr_rp) over seeds from one "
        "preset (--preset cpu|climb|paper, --semantics project|paper) plus overrides "
        "(--total-env-steps, --num-envs, --unroll-length, --episode-length-s or any --env.* / "
        "--ppo.* field), evaluate them and "
        f"write RUNS_DIR/results.md, results.json and figures/ (--runs-dir, default "
        f"{DEFAULT_ROOT}: nothing is written outside it). Finished work is skipped. With "
        "--coordinator-address / --num-processes / --process-id every run trains over all "
        "processes (docs/distributed.md).",
    )
    for flag, given, default, instead in (
        ("--run-name", cfg.run_name, base.run_name, "runs are named <variant>-s<seed>"),
        ("--ppo.seed", cfg.ppo.seed, base.ppo.seed, "use --first-seed and --seeds"),
        ("--env.curriculum.variant", cfg.env.curriculum.variant, base.env.curriculum.variant,
         "use --variants"),
        ("--ppo.max-minutes", cfg.ppo.max_minutes, base.ppo.max_minutes,
         "the variants are compared at one env-step budget: use --total-env-steps"),
    ):
        if given != default:
            print(f"error: {flag} is not an ablate option ({instead})", file=sys.stderr)
            return 2
    try:
        dist = launch.config()
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if dist.enabled and args.jobs > 1:
        print("error: --jobs runs one process per run; with --coordinator-address every run "
              "spans all processes: use --jobs 1", file=sys.stderr)
        return 2
    from parkour.common import distributed

    distributed.initialize(dist)  # before any JAX computation
    from parkour.ablation.parallel import JobsFailedError
    from parkour.ppo.checkpoint import CheckpointError

    main = distributed.is_main()
    log = print if main else (lambda _: None)  # one process reports
    try:
        distributed.run_or_exit(lambda: ablate(cfg, args, log=log))
    except (ValueError, FileNotFoundError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except JobsFailedError as err:  # a job's own error lines are above
        print(f"error: {err}", file=sys.stderr)
        return 1
    if main:
        what = "" if args.table_only else " and the run directories"
        print(f"ablate: wrote {cfg.runs_dir}/results.md, results.json{what}")
    return 0
