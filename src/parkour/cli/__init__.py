"""The ``parkour`` command: train, eval, ablate, plot, plot-figures, export, sim2sim, play,
rewards. One module per command (``parkour.cli.<command>``) parses its argv and calls plain
library functions; this one dispatches and turns user errors into one ``error:`` line.
(export, sim2sim and play still keep their argv parsing in their library modules.)

``parkour train --preset cpu|paper [--variant none|dr|rp|dr_rp] [--seed N] [any config field]``
"""

from __future__ import annotations

import sys


def train_main(argv: list[str]) -> int:
    """Train PPO on the box-climbing task and write a run directory."""
    from parkour.cli.train import train_main as run

    return run(argv)


def plot_main(argv: list[str]) -> int:
    """Plot a run's training curves (PNG in the run directory), or several runs overlaid."""
    from parkour.cli.plot import plot_main as run

    return run(argv)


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
    from parkour.cli.eval import eval_main as run

    return run(argv)


def ablate_main(argv: list[str]) -> int:
    """Train + evaluate the four variants none / dr / rp / dr_rp over seeds; results table."""
    from parkour.cli.ablate import ablate_main as run

    return run(argv)


def plot_figures_main(argv: list[str]) -> int:
    """The paper's figures 4, 5 and 6 from runs / an ablation directory (PNG)."""
    from parkour.cli.figures import plot_figures_main as run

    return run(argv)


def rewards_main(argv: list[str]) -> int:
    """Per-term reward breakdown (zero / random / trained policy, RP scales, clip on / off)."""
    from parkour.cli.rewards import rewards_main as run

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
