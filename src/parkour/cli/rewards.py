"""``parkour rewards``: the per-term reward breakdown (:mod:`parkour.evaluation.reward_breakdown`).
"""

from __future__ import annotations

import sys

from parkour.common.cliargs import parse as parse_cli
from parkour.evaluation.reward_breakdown import RewardsConfig, run_breakdown


def rewards_main(argv: list[str]) -> int:
    """Per-term reward breakdown of the zero, random and trained policies at several RP
    scales, before and after the clip."""
    cfg = parse_cli(RewardsConfig, args=argv, prog="parkour rewards",
                   description="Where the step reward comes from: every Table III term's mean "
                   "per env-step and share, at several penalty scales, with and without the "
                   "clip at zero, for the zero, random and trained policies.")
    from parkour.ppo.checkpoint import CheckpointError

    try:
        out = run_breakdown(cfg)
    except (FileNotFoundError, ValueError, KeyError, CheckpointError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out / 'rewards.json'} and {out / 'rewards.md'}")
    return 0
