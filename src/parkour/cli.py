"""The ``parkour`` command: train, eval, ablate, plot, plot-figures, export, sim2sim, play,
rewards.

``parkour train --preset cpu|paper [--variant none|dr|rp|dr_rp] [--seed N] [any config field]``
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Annotated

import tyro

from parkour.cliargs import parse as parse_cli


def train_main(argv: list[str]) -> int:
    """Train PPO on the box-climbing task and write a run directory."""
    from parkour.config import (
        PRESETS,
        TrainConfig,
        expand_shorthands,
        preset,
        split_preset,
    )

    name, rest = split_preset(argv)
    if name not in PRESETS:
        print(f"error: unknown preset {name!r}; valid presets: {', '.join(PRESETS)}",
              file=sys.stderr)
        return 2

    @dataclasses.dataclass(frozen=True)
    class Flags:
        resume: bool = False
        """Continue the run from its latest checkpoint."""
        overwrite: bool = False
        """Delete an existing run directory of the same name first."""
        no_progress: bool = False
        """Hide the progress bar."""

    args = expand_shorthands(rest)
    cfg, flags = parse_cli(  # a bad value raises ValueError in the config's __post_init__
        tuple[  # type: ignore[misc]
            Annotated[TrainConfig, tyro.conf.arg(name="")],
            Annotated[Flags, tyro.conf.arg(name="")],
        ],
        default=(preset(name), Flags()),
        args=args,
        prog="parkour train",
        description="Train PPO on the Go2 box-climbing task. --preset picks the defaults "
        f"({', '.join(PRESETS)}); every field below can be overridden.",
    )
    from parkour.runs import CURVES_FILE
    from parkour.training import run_dir_for, train_from_config

    result = train_from_config(
        cfg, resume=flags.resume, overwrite=flags.overwrite, progress=not flags.no_progress
    )
    if cfg.plot:
        print(f"curves: {run_dir_for(cfg) / CURVES_FILE}")
    print(f"run directory: {result.run_dir} ({result.env_steps} env steps, policy "
          f"{result.policy_path})")
    return 0


def plot_main(argv: list[str]) -> int:
    """Plot a run's training curves (PNG in the run directory), or several runs overlaid."""
    from parkour.plots import plot_compare, plot_curves

    @dataclasses.dataclass(frozen=True)
    class Args:
        runs: tyro.conf.Positional[tuple[str, ...]]
        """One run directory (holding metrics.jsonl), or several to compare."""
        out: str | None = None
        """Output PNG (default RUN/curves.png for one run; needed for several)."""
        window: int = 20
        """Comparison plot: trailing mean over this many iterations."""

    a = parse_cli(Args, args=argv, prog="parkour plot")
    if len(a.runs) > 1 and a.out is None:
        print("error: comparing several runs needs --out FILE.png", file=sys.stderr)
        return 2
    if a.window < 1:
        print(f"error: --window must be >= 1, got {a.window}", file=sys.stderr)
        return 2
    try:
        if len(a.runs) == 1:
            print(plot_curves(a.runs[0], a.out))
        else:
            print(plot_compare(a.runs, a.out, a.window))
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def export_main(argv: list[str]) -> int:
    """Export a trained actor as ONNX + JSON sidecar (runs without JAX)."""
    from parkour.export import export_main as run

    return run(argv)


def sim2sim_main(argv: list[str]) -> int:
    """Box-height and target-speed sweeps in plain MuJoCo through the deployment loop."""
    from parkour.deploy import sim2sim_main as run

    return run(argv)


def eval_main(argv: list[str]) -> int:
    """Success rates vs box height and vs target speed (paper protocol), JSON + CSV."""
    from parkour.evaluate import eval_main as run

    return run(argv)


def ablate_main(argv: list[str]) -> int:
    """Train + evaluate the four variants none / dr / rp / dr_rp over seeds; results table."""
    from parkour.experiments import ablate_main as run

    return run(argv)


def plot_figures_main(argv: list[str]) -> int:
    """The paper's figures 4, 5 and 6 from runs / an ablation directory (PNG)."""
    from parkour.figures import plot_figures_main as run

    return run(argv)


def rewards_main(argv: list[str]) -> int:
    """Per-term reward breakdown (zero / random / trained policy, RP scales, clip on / off)."""
    from parkour.reward_breakdown import rewards_main as run

    return run(argv)


def play_main(argv: list[str]) -> int:
    """Render a rollout of a trained policy (GIF / MP4, headless EGL or OSMesa)."""
    from parkour.play import play_main as run

    return run(argv)


def _user_errors() -> tuple[type[BaseException], ...]:
    """Exceptions the CLI answers with one ``error:`` line and exit code 2."""
    from parkour.ppo.checkpoint import CheckpointError
    from parkour.runs import RunLockedError
    from parkour.versions import VersionMismatch

    return (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, CheckpointError,
            RunLockedError, FloatingPointError, VersionMismatch)


COMMANDS = {
    "train": train_main,
    "eval": eval_main,
    "ablate": ablate_main,
    "plot": plot_main,
    "plot-figures": plot_figures_main,
    "export": export_main,
    "sim2sim": sim2sim_main,
    "play": play_main,
    "rewards": rewards_main,
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: parkour {" + ",".join(COMMANDS) + "} [options]\n")
        print("Go2 box climbing with PPO on MuJoCo MJX and a curriculum over terrain, DR and "
              "reward penalties.\n")
        for name, fn in COMMANDS.items():
            print(f"  {name:8s} {fn.__doc__}")
        print("\nRun 'parkour COMMAND --help' for a command's options.")
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        print(f"error: unknown command {cmd!r}; valid commands: {', '.join(COMMANDS)}",
              file=sys.stderr)
        return 2
    user_errors = _user_errors()
    try:
        return COMMANDS[cmd](rest)
    except user_errors as err:
        # a bad value or file, an existing / locked / missing run, a non-finite loss (the last
        # good state saved), mismatched MuJoCo / MJX: one line, no traceback
        message = " ".join(str(err).split("\n")[0].split()) or type(err).__name__
        print(f"error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"parkour {cmd}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
