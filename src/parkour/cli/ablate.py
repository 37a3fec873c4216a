"""``parkour ablate``: the four-variant ablation over seeds (:mod:`parkour.experiments`)."""

from __future__ import annotations

import sys
from typing import Annotated

import tyro

from parkour.cliargs import parse as parse_cli
from parkour.experiments import AblateArgs, ablate


def ablate_main(argv: list[str]) -> int:
    """Train and evaluate the curriculum variants over seeds; results table and figures."""
    from parkour.config import PRESETS, TrainConfig, expand_shorthands, preset, split_preset

    name, rest = split_preset(argv)
    if name not in PRESETS:
        print(f"error: unknown preset {name!r}; valid presets: {', '.join(PRESETS)}",
              file=sys.stderr)
        return 2
    args, cfg = parse_cli(
        tuple[
            Annotated[AblateArgs, tyro.conf.arg(name="")],
            Annotated[TrainConfig, tyro.conf.arg(name="")],
        ],
        default=(AblateArgs(), preset(name)),
        args=expand_shorthands(rest),
        prog="parkour ablate",
        description="Train the curriculum variants (none, dr, rp, dr_rp) over seeds from one "
        "preset (--preset cpu|climb|paper) plus overrides (--total-env-steps, --num-envs, "
        "--unroll-length, --episode-length-s or any --env.* / --ppo.* field), evaluate them and "
        "write ROOT/results.md, results.json and figures/. Finished work is skipped.",
    )
    from parkour.ppo.checkpoint import CheckpointError

    try:
        ablate(cfg, args)
    except (ValueError, FileNotFoundError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
