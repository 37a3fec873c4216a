"""Copy a trained run's final policy into a policy folder (e.g. ``policies/climb-dr_rp``):

    python tools/ship_policy.py RUN DEST --command "parkour train --preset climb ..."

DEST gets ``policy.npz`` + ``policy.json`` (the actor, plain arrays), ``config.json`` (the
resolved config the run trained with), ``metrics.jsonl`` thinned to every ``--every``-th row
and to the columns a reader of its curves needs (iteration, env_steps, time_s, curriculum/*,
episode and curriculum event counts, the per-height counts, return, entropy, env-steps/s),
``COMMAND.txt`` (how it was made) and ``policy.onnx`` + sidecar (``parkour export``). A policy
folder is read by ``parkour eval / play / sim2sim / export`` like a run directory. DEST must not
exist (nothing is overwritten).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from parkour.common.runs import (
    CONFIG_FILE,
    METRICS_FILE,
    POLICY_FILE,
    POLICY_SPEC_FILE,
    read_metrics,
)

KEEP_PREFIXES = ("curriculum/", "by_height/")
KEEP_KEYS = ("iteration", "env_steps", "time_s", "train/episode_return", "train/episode_length",
             "losses/entropy", "perf/sps", "episode/done_count", "episode/success_count",
             "episode/fall_count", "episode/timeout_count", "episode/touched_count",
             "episode/waypoints", "episode/done", "losses/approx_kl", "train/learning_rate")
FILES = (POLICY_FILE, POLICY_SPEC_FILE, CONFIG_FILE)


def thin_row(row: dict) -> dict:
    """The columns of a metrics row that the shipped curves keep."""
    return {k: v for k, v in row.items() if k in KEEP_KEYS or k.startswith(KEEP_PREFIXES)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run")
    p.add_argument("dest")
    p.add_argument("--command", required=True, help="the exact command(s) that made the run")
    p.add_argument("--every", type=int, default=10, help="keep every N-th metrics row")
    p.add_argument("--curves-only", action="store_true",
                   help="config.json, thinned metrics and COMMAND.txt only (a lever run's "
                   "curves for docs/results.md; no policy, no ONNX)")
    a = p.parse_args(argv)
    run, dest = Path(a.run), Path(a.dest)
    files = (CONFIG_FILE,) if a.curves_only else FILES
    missing = [f for f in (*files, METRICS_FILE) if not (run / f).is_file()]
    if missing:
        print(f"error: {run} lacks {', '.join(missing)}", file=sys.stderr)
        return 2
    if dest.exists():
        print(f"error: {dest} exists; choose another folder", file=sys.stderr)
        return 2
    if a.every < 1:
        print(f"error: --every must be >= 1, got {a.every}", file=sys.stderr)
        return 2
    dest.mkdir(parents=True)
    for f in files:
        shutil.copy2(run / f, dest / f)
    rows = read_metrics(run)
    kept = [thin_row(r) for i, r in enumerate(rows) if i % a.every == 0 or i == len(rows) - 1]
    (dest / METRICS_FILE).write_text("".join(json.dumps(r) + "\n" for r in kept))
    (dest / "COMMAND.txt").write_text(a.command.strip() + "\n")
    if a.curves_only:
        print(f"wrote {dest}: {len(kept)} of {len(rows)} metrics rows")
        return 0
    from parkour.export import export_policy

    res = export_policy(dest)
    print(f"wrote {dest}: {len(kept)} of {len(rows)} metrics rows, {res.onnx_path.name} "
          f"(max |onnx - jax| {res.max_abs_diff:.2g})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
