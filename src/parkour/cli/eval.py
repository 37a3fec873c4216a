"""``parkour eval``: the paper's success-rate protocol for a policy
(:mod:`parkour.evaluation.evaluate`)."""

from __future__ import annotations

import sys

from parkour.common.cliargs import parse as parse_cli
from parkour.evaluation.evaluate import EvalConfig, evaluate


def eval_main(argv: list[str]) -> int:
    """Evaluate a policy: success vs box height and vs target velocity (paper protocol)."""
    cfg = parse_cli(EvalConfig, args=argv, prog="parkour eval",
                   description="Success rate of a policy on the box-climbing protocol of the "
                   "paper: a box-height sweep and a target-velocity sweep.")
    from parkour.ppo.checkpoint import CheckpointError

    try:
        written = evaluate(cfg)
    except (FileNotFoundError, ValueError, KeyError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for p in written.values():
        print(f"wrote {p} (+ .csv)")
    return 0
