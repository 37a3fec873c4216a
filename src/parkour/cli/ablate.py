"""``parkour ablate``: the four-variant ablation over seeds (:mod:`parkour.ablation.experiments`).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Annotated

import tyro

from parkour.ablation.experiments import AblateArgs, ablate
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
    args, cfg = parse_cli(
        tuple[
            Annotated[AblateArgs, tyro.conf.arg(name="")],
            Annotated[TrainConfig, tyro.conf.arg(name="")],
        ],
        default=(AblateArgs(), base),
        args=expand_shorthands(rest),
        prog="parkour ablate",
        description="Train the curriculum variants (none, dr, rp, dr_rp) over seeds from one "
        "preset (--preset cpu|climb|paper, --semantics project|paper) plus overrides "
        "(--total-env-steps, --num-envs, --unroll-length, --episode-length-s or any --env.* / "
        "--ppo.* field), evaluate them and "
        f"write RUNS_DIR/results.md, results.json and figures/ (--runs-dir, default "
        f"{DEFAULT_ROOT}: nothing is written outside it). Finished work is skipped.",
    )
    for flag, given, default, instead in (
        ("--run-name", cfg.run_name, base.run_name, "runs are named <variant>-s<seed>"),
        ("--ppo.seed", cfg.ppo.seed, base.ppo.seed, "use --first-seed and --seeds"),
        ("--env.curriculum.variant", cfg.env.curriculum.variant, base.env.curriculum.variant,
         "use --variants"),
    ):
        if given != default:
            print(f"error: {flag} is not an ablate option ({instead})", file=sys.stderr)
            return 2
    from parkour.ppo.checkpoint import CheckpointError

    try:
        ablate(cfg, args)
        print(f"ablate: wrote {cfg.runs_dir}/results.md, results.json and the run directories")
    except (ValueError, FileNotFoundError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
