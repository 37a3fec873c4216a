"""``parkour plot-figures``: the paper's figures 4, 5 and 6 (:mod:`parkour.figures.ablation`)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import tyro

from parkour.common.cliargs import parse as parse_cli
from parkour.figures.ablation import plot_figures


def plot_figures_main(argv: list[str]) -> int:
    """Draw the paper's figures (4, 5, 6) for a run or an ablation directory."""

    @dataclasses.dataclass(frozen=True)
    class Args:
        path: tyro.conf.Positional[str | None] = None
        """A run directory or an ablation root (runs/ablate); none: only Fig. 4."""
        out: str | None = None
        """Output folder (default PATH/figures, or ./figures without PATH)."""

    a = parse_cli(Args, args=argv, prog="parkour plot-figures",
                 description="Figures 4, 5 and 6 of the paper as PNGs.")
    if a.path is not None and not Path(a.path).is_dir():
        print(f"error: {a.path} is not a directory", file=sys.stderr)
        return 2
    try:
        for p in plot_figures(a.path, a.out):
            print(p)
    except (FileNotFoundError, ValueError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
