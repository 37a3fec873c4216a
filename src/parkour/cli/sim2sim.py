"""``parkour sim2sim``: an exported policy in plain MuJoCo through the deployment loop
(:func:`parkour.sim2sim.sweep.run_sim2sim`)."""

from __future__ import annotations

import sys

from parkour.common.cliargs import parse as parse_cli
from parkour.sim2sim.sweep import Sim2SimConfig, run_sim2sim


def sim2sim_main(argv: list[str]) -> int:
    """Evaluate an exported policy in plain MuJoCo through the deployment loop."""
    cfg = parse_cli(Sim2SimConfig, args=argv, prog="parkour sim2sim",
                    description="Box-height and target-speed sweeps in plain MuJoCo.")
    try:
        run_sim2sim(cfg)
    except (ValueError, FileNotFoundError) as err:  # ExportError is a ValueError
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
