"""Copy the finished runs of a ``parkour ablate`` root into a folder the repository can hold
(e.g. ``docs/ablation/climb-18M``), so the claims rest on committed data and a later machine
can continue the ablation from it:

    python tools/archive_ablation.py ROOT DEST --command "parkour ablate ..." [--every 10]

Per finished run (policy.npz and its last metrics row at the budget of its config.json):
``policy.npz``, ``policy.json``, ``config.json``, every file under ``eval/`` and
``metrics.jsonl`` thinned to every ``--every``-th row plus the first ``--head`` rows (the
early thresholds, e.g. the first iteration that walks, stay exact) and the last ``--tail``
rows (so the ablation's final beta, the mean of the last rows, is the full run's), with the
columns the results and figures read (:data:`KEEP_KEYS`). A run already in DEST is left as it is;
unfinished runs are named and skipped. ROOT's ``results.md``, ``results.json`` and
``figures/`` are copied over DEST's (they are regenerated from the runs), with COMMAND.txt.

To continue on another machine: ``cp -r DEST/. NEW_ROOT/`` and the same ``parkour ablate``
command with ``--runs-dir NEW_ROOT`` skips the archived runs (trained, evaluations current).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from parkour.ablation.experiments import run_status
from parkour.ablation.results import parse_run_name
from parkour.common.runs import (
    CONFIG_FILE,
    METRICS_FILE,
    POLICY_FILE,
    POLICY_SPEC_FILE,
    read_metrics,
)
from parkour.training.resume import saved_config

KEEP_KEYS = ("iteration", "env_steps", "time_s", "curriculum/beta", "curriculum/beta_mean",
             "curriculum/beta_max", "env/dr_scale", "episode/waypoints", "episode/done",
             "episode/success_count", "episode/fall_count", "episode/done_count",
             "train/episode_return", "losses/entropy", "losses/approx_kl",
             "train/learning_rate", "perf/sps")
"""The columns of an archived metrics row (what ``parkour.ablation.results`` and the figures
read, and the learner's state)."""
RUN_FILES = (POLICY_FILE, POLICY_SPEC_FILE, CONFIG_FILE)
ROOT_FILES = ("results.md", "results.json")


def finished(run: Path) -> bool:
    """policy.json and config.json present, and ``parkour ablate`` counts the run as trained
    to the budget its config.json records (:func:`parkour.ablation.experiments.run_status`)."""
    if not all((run / f).is_file() for f in RUN_FILES):
        return False
    cfg = saved_config(run)
    return cfg is not None and run_status(run, cfg.ppo.num_iterations) == "done"


def thin(rows: list[dict], every: int, head: int, tail: int) -> list[dict]:
    """The first ``head`` rows, every ``every``-th row, the last ``tail`` rows;
    :data:`KEEP_KEYS` columns only."""
    n = len(rows)
    return [{k: r[k] for k in KEEP_KEYS if k in r} for i, r in enumerate(rows)
            if i < head or i % every == 0 or i >= n - tail]


def archive_run(run: Path, dest: Path, every: int, head: int, tail: int) -> int:
    """Copy one finished run into ``dest`` (which must not exist); returns the rows kept."""
    dest.mkdir(parents=True)
    for f in RUN_FILES:
        shutil.copy2(run / f, dest / f)
    if (run / "eval").is_dir():
        shutil.copytree(run / "eval", dest / "eval")
    kept = thin(read_metrics(run), every, head, tail)
    (dest / METRICS_FILE).write_text("".join(json.dumps(r) + "\n" for r in kept))
    return len(kept)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root")
    p.add_argument("dest")
    p.add_argument("--command", required=True, help="the parkour ablate command of ROOT")
    p.add_argument("--every", type=int, default=10, help="keep every N-th metrics row")
    p.add_argument("--head", type=int, default=1000, help="keep the first N rows")
    p.add_argument("--tail", type=int, default=50, help="keep the last N rows (>= --last-rows)")
    a = p.parse_args(argv)
    root, dest = Path(a.root), Path(a.dest)
    if not root.is_dir():
        print(f"error: {root} is not a folder", file=sys.stderr)
        return 2
    if a.every < 1 or a.tail < 1 or a.head < 0:
        print(f"error: --every and --tail must be >= 1 and --head >= 0, got {a.every}, "
              f"{a.tail}, {a.head}", file=sys.stderr)
        return 2
    dest.mkdir(parents=True, exist_ok=True)
    for run in sorted(d for d in root.iterdir() if d.is_dir() and parse_run_name(d.name)):
        if (dest / run.name).exists():
            print(f"kept {dest / run.name}: already archived")
        elif not finished(run):
            print(f"skipped {run}: not finished")
        else:
            n = archive_run(run, dest / run.name, a.every, a.head, a.tail)
            print(f"archived {run} -> {dest / run.name} ({n} metrics rows)")
    for f in ROOT_FILES:
        if (root / f).is_file():
            shutil.copy2(root / f, dest / f)
    if (root / "figures").is_dir():
        shutil.copytree(root / "figures", dest / "figures", dirs_exist_ok=True)
    (dest / "COMMAND.txt").write_text(a.command.strip() + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
