"""What ``parkour ablate --jobs N`` gives on this machine: env-steps/s of one training alone
(on every core, and pinned to one core) against two trainings side by side, each pinned to its
own core (the layout ``--jobs 2`` uses on a 2-core machine). Prints one JSON line.

    python benchmarks/jobs_pinning.py [--preset climb] [--iterations 40]

Each case runs ``parkour train --preset P --total-env-steps (iterations x batch)`` in a fresh
process (``taskset`` for the pinned cases) into a temporary runs dir, and reads ``perf/sps`` of
its metrics rows after the first ``--warmup`` iterations (compilation excluded). The ratio that
matters is ``two_pinned_total_sps / one_alone_sps``: how many more env steps per hour two jobs
give than one run using the whole machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
from pathlib import Path

from bench_timing import run_sps, train_cmd, wait_all


def _run(cases: list[tuple[str, list[int] | None]], preset: str, steps: int, runs: Path,
         warmup: int) -> list[float]:
    """Start every (name, cores) case at once, wait for all, return their mean env-steps/s."""
    procs = []
    for name, cores in cases:
        cmd = train_cmd(preset, steps, runs, name)
        if cores is not None:
            cmd = ["taskset", "-c", ",".join(map(str, cores)), *cmd]
        procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
    wait_all(procs)
    return [run_sps(runs / name, warmup) for name, _ in cases]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="climb")
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=5)
    a = ap.parse_args()
    from parkour.training.config import preset

    batch = preset(a.preset).ppo.batch_size
    steps = a.iterations * batch
    cores = sorted(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp)
        alone = _run([("alone", None)], a.preset, steps, runs, a.warmup)[0]
        pinned = _run([("pinned", cores[:1])], a.preset, steps, runs, a.warmup)[0]
        two = _run([("job0", cores[:1]), ("job1", cores[1:2])], a.preset, steps, runs,
                   a.warmup) if len(cores) >= 2 else []
    out = {"bench": "jobs_pinning", "preset": a.preset, "cores": len(cores),
           "iterations": a.iterations, "one_alone_sps": round(alone, 1),
           "one_pinned_sps": round(pinned, 1), "two_pinned_sps": [round(v, 1) for v in two],
           "two_pinned_total_sps": round(sum(two), 1),
           "two_vs_alone": round(sum(two) / alone, 3) if two else None}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
