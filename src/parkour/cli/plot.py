"""``parkour plot``: training curves of one run, or several overlaid
(:mod:`parkour.figures.curves`); or a ``parkour deploy`` log (its folder or its
``deploy.jsonl``): joint tracking, pose age, loop timing (:mod:`parkour.figures.deploy`)."""

from __future__ import annotations

import dataclasses
import sys

import tyro

from parkour.common.cliargs import parse as parse_cli


def plot_main(argv: list[str]) -> int:
    """Plot a run's training curves (PNG in the run directory), or several runs overlaid, or
    a deploy log."""
    from parkour.figures.curves import plot_beta_study, plot_compare, plot_curves
    from parkour.figures.deploy import is_deploy_log, plot_deploy_log

    @dataclasses.dataclass(frozen=True)
    class Args:
        runs: tyro.conf.Positional[tuple[str, ...]]
        """One run directory (holding metrics.jsonl), or several to compare; or one deploy
        log (a parkour deploy session's folder or its deploy.jsonl)."""
        out: str | None = None
        """Output PNG (default RUN/curves.png for one run; needed for several)."""
        window: int = 20
        """Comparison plot: trailing mean over this many iterations."""
        beta: bool = False
        """Plot mean / max curriculum beta against env steps and wall-clock hours instead
        (one or several runs; needs --out)."""
        max_env_steps: int | None = None
        """Comparison and --beta plots: only the rows up to this many env steps (runs of
        different lengths over their common budget)."""

    a = parse_cli(Args, args=argv, prog="parkour plot")
    if (len(a.runs) > 1 or a.beta) and a.out is None:
        print("error: comparing several runs (or --beta) needs --out FILE.png", file=sys.stderr)
        return 2
    if a.window < 1:
        print(f"error: --window must be >= 1, got {a.window}", file=sys.stderr)
        return 2
    if a.max_env_steps is not None and a.max_env_steps < 1:
        print(f"error: --max-env-steps must be >= 1, got {a.max_env_steps}", file=sys.stderr)
        return 2
    try:
        if len(a.runs) == 1 and not a.beta and is_deploy_log(a.runs[0]):
            print(plot_deploy_log(a.runs[0], a.out))
        elif a.beta:
            print(plot_beta_study(a.runs, a.out, a.max_env_steps))
        elif len(a.runs) == 1:
            print(plot_curves(a.runs[0], a.out))
        else:
            print(plot_compare(a.runs, a.out, a.window, max_env_steps=a.max_env_steps))
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0
