"""The ``parkour`` command: train, eval, ablate, compare, plot, plot-figures, export, sim2sim, play,
rewards, deploy. One module per command (``parkour.cli.<command>``) parses its argv and calls plain
library functions; this one dispatches and turns user errors into one ``error:`` line.

``parkour train --preset cpu|climb|paper [--variant none|dr|rp|dr_rp] [--seed N] [any field]``
"""

from __future__ import annotations

import importlib
import sys


def _user_errors(light: bool = False) -> tuple[type[BaseException], ...]:
    """Exceptions the CLI answers with one ``error:`` line and exit code 2 (``light``: those
    of a command that runs without JAX)."""
    if light:
        return ValueError, FileNotFoundError, FileExistsError, NotADirectoryError
    from parkour.common.distributed import DistributedError
    from parkour.common.runs import RunLockedError
    from parkour.common.versions import VersionMismatch
    from parkour.ppo.checkpoint import CheckpointError

    return (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, CheckpointError,
            RunLockedError, FloatingPointError, VersionMismatch, DistributedError)


# command -> (module, function, one-line summary); modules load only when their command runs
COMMANDS: dict[str, tuple[str, str, str]] = {
    "train": ("parkour.cli.train", "train_main",
              "Train PPO on the box-climbing task and write a run directory."),
    "eval": ("parkour.cli.eval", "eval_main",
             "Success rates vs box height and vs target speed (paper protocol), JSON + CSV."),
    "ablate": ("parkour.cli.ablate", "ablate_main",
               "Train + evaluate the four variants none / dr / rp / dr_rp over seeds; results "
               "table."),
    "compare": ("parkour.cli.compare", "compare_main",
                "Arms of runs side by side at an equal env-step budget, with intervals over "
                "seeds."),
    "plot": ("parkour.cli.plot", "plot_main",
             "Plot a run's training curves (PNG in the run directory), or several runs overlaid."),
    "plot-figures": ("parkour.cli.figures", "plot_figures_main",
                     "The paper's figures 4, 5 and 6 from runs / an ablation directory (PNG)."),
    "export": ("parkour.cli.export", "export_main",
               "Export a trained actor as ONNX + JSON sidecar (runs without JAX)."),
    "sim2sim": ("parkour.cli.sim2sim", "sim2sim_main",
                "Box-height and target-speed sweeps in plain MuJoCo through the deployment "
                "loop."),
    "play": ("parkour.cli.play", "play_main",
             "Render a rollout of a trained policy (GIF / MP4, headless EGL or OSMesa)."),
    "rewards": ("parkour.cli.rewards", "rewards_main",
                "Per-term reward breakdown (zero / random / trained policy, RP scales, clip on / "
                "off)."),
    "deploy": ("parkour.cli.deploy", "deploy_main",
               "Run an exported policy on the Go2 (or --sim): stand up, climb, lie down, e-stop."),
}

JAX_FREE = frozenset({"deploy"})
"""Commands that run without JAX (the robot's computer has none): no JAX import on the way."""


def _run(cmd: str, argv: list[str]) -> int:
    """Import the command's module and run its main on ``argv``."""
    module, function, _ = COMMANDS[cmd]
    return getattr(importlib.import_module(module), function)(argv)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: parkour {" + ",".join(COMMANDS) + "} [options]\n")
        print("Go2 box climbing with PPO on MuJoCo MJX and a curriculum over terrain, DR and "
              "reward penalties.\n")
        for name, (_, _, summary) in COMMANDS.items():
            print(f"  {name:8s} {summary}")
        print("\nRun 'parkour COMMAND --help' for a command's options.")
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        print(f"error: unknown command {cmd!r}; valid commands: {', '.join(COMMANDS)}",
              file=sys.stderr)
        return 2
    try:
        return _dispatch(cmd, rest)
    except ModuleNotFoundError as err:  # the base install lacks the command's extra
        from parkour.common.versions import missing_extra

        line = missing_extra(cmd, err)
        if line is None:
            raise
        print(f"error: {line}", file=sys.stderr)
        return 2


def _dispatch(cmd: str, rest: list[str]) -> int:
    """Run command ``cmd`` on ``rest``; a user error is one ``error:`` line and exit code 2."""
    user_errors = _user_errors(light=cmd in JAX_FREE)
    if cmd not in JAX_FREE:
        from parkour import cpu_dispatch_inline

        cpu_dispatch_inline()  # before any JAX work (see parkour.CPU_ASYNC_DISPATCH_FLAG)
    try:
        return _run(cmd, rest)
    except user_errors as err:
        # a bad value or file, an existing / locked / missing run, a non-finite loss (the last
        # good state saved), mismatched MuJoCo / MJX: one line, no traceback
        from parkour.common.cliargs import first_line

        print(f"error: {first_line(err)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"parkour {cmd}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
