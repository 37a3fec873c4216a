"""One training on the whole machine against the same training pinned to one core: env-steps/s
of ``parkour train --preset climb`` for a fixed number of iterations, the cases alternating
(A B C A B C ...) in fresh processes so a drift in the machine's load falls on all of them.
Prints one JSON line.

    python benchmarks/whole_machine.py [--preset climb] [--iterations 60] [--rounds 2]

Cases (each a plain ``parkour train``, flags as a user gives them; the loop and the process
count named explicitly, ``--workers 1`` but where said, so the cases stay what they say
whatever the preset's default):

    one_core          ``taskset -c CORE --ppo.no-overlap`` (the synchronous loop on one core)
    default           the preset as a user runs it: no flag, every core (``climb``: 2
                      processes, parkour.cli.workers.auto_workers)
                      (its processes on mimalloc where installed: parkour.common.allocator)
    default_system    the same with ``PARKOUR_ALLOCATOR=system``: the C library's allocator
                      (glibc's large-bin walks cost process 1 12-14 % of its time,
                      docs/results.md "The slower half"). The heap fragments over minutes:
                      give ``--iterations`` for >= 5 minutes a run (~1,100 of ``climb``) to
                      see the difference.
    sync              ``--ppo.no-overlap`` on every core this process may use, one process
    overlap           ``--ppo.overlap``: the rollout of iteration k + 1 beside the update of k
    overlap_one_core  ``taskset -c CORE --ppo.overlap``
    two_jobs          two one-core synchronous trainings side by side, one per core (``--jobs
                      2``): their sum is the ceiling of two fully independent halves of the
                      work on this machine
    two_jobs_overlap  the same with ``--ppo.overlap --ppo.overlap-clip proximal`` in each (the
                      overlap fills a one-core run's physics waits with its update)
    workers           ``--workers N`` (N = the cores this process may use): one run on N
                      pinned processes, reducing through shared memory
    workers_trimmed   the same with ``PARKOUR_HEAP_TRIM_S=10``: every process trims its C
                      heap every 10 s (parkour.common.heap; off by default); process 0 trims
                      through protobuf anyway when it frees a TensorBoard event
    workers_shared    the same N processes started by hand (``--coordinator-address
                      --num-processes N --process-id i``), none pinned: each may run on every
                      core, so the half that waits at a reduction leaves its core to the other
    workers_shared_1t the same with ``--env.sim.threads 1`` (one physics thread a process, as
                      when pinned, the kernel free to place it)

``*_wait_s`` (workers and default cases): per process, the mean seconds an iteration it
waited for the other in the exchange (``perf/exchange_wait_s/p<r>``): the halves' imbalance.
``*_vs_one_core`` are the ratios of the mean env-steps/s (``perf/sps`` of the rows after
``--warmup``, compilation excluded) to the one-core case's, measured in this run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
from pathlib import Path

from bench_timing import run_sps, train_cmd, wait_all

from parkour.common.allocator import ALLOCATOR_ENV
from parkour.common.heap import TRIM_ENV
from parkour.common.runs import read_metrics

SYNC, OVERLAP = ["--ppo.no-overlap"], ["--ppo.overlap"]
PROXIMAL = [*OVERLAP, "--ppo.overlap-clip", "proximal"]
CASES = {"one_core": (SYNC, True), "default": ([], False), "default_system": ([], False),
         "sync": (SYNC, False),
         "overlap": (OVERLAP, False), "overlap_one_core": (OVERLAP, True),
         "two_jobs": (SYNC, True), "two_jobs_overlap": (PROXIMAL, True), "workers": (SYNC, False),
         "workers_trimmed": (SYNC, False),
         "workers_shared": (SYNC, False), "workers_shared_1t": ([*SYNC, "--env.sim.threads", "1"],
                                                              False)}
"""case: (loop flags, pinned to one core)."""
CASE_ENV = {"workers_trimmed": {TRIM_ENV: "10"}, "default_system": {ALLOCATOR_ENV: "system"}}
"""case: environment variables set for its processes."""


def _waits(run_dir: Path, warmup: int) -> list[float]:
    """[P] mean ``perf/exchange_wait_s/p<r>`` of the rows after ``warmup`` ([] without them)."""
    rows = read_metrics(run_dir)[warmup:]
    keys = sorted(k for k in rows[0] if k.startswith("perf/exchange_wait_s/")) if rows else []
    return [round(sum(r[k] for r in rows) / len(rows), 4) for k in keys]


def _sps(cmds: list[list[str]], runs: Path, names: list[str], warmup: int,
         env: dict[str, str] | None = None) -> float:
    """Run the trainings ``cmds`` at once (into ``runs / names``, with ``env`` added to the
    environment); their summed env-steps/s."""
    full = {**os.environ, **(env or {})}
    wait_all([subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=full)
              for c in cmds])
    return sum(run_sps(runs / n, warmup) for n in names)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="climb")
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    a = ap.parse_args()
    from parkour.cli.workers import peer_commands
    from parkour.training.config import preset

    cpus = sorted(os.sched_getaffinity(0))
    steps = a.iterations * preset(a.preset).ppo.batch_size
    sps: dict[str, list[float]] = {c: [] for c in a.cases}
    waits: dict[str, list[list[float]]] = {c: [] for c in a.cases
                                           if c.startswith(("workers", "default"))}
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp)
        for r in range(a.rounds):
            for case in a.cases:
                extra, one = CASES[case]
                name = f"{case}{r}"
                if case.startswith("two_jobs"):
                    names = [f"{name}-{c}" for c in cpus[:2]]
                    cmds = [["taskset", "-c", str(c), *train_cmd(a.preset, steps, runs, n),
                             *extra] for c, n in zip(cpus[:2], names, strict=True)]
                    sps[case].append(_sps(cmds, runs, names, a.warmup))
                    continue
                workers = (None if case.startswith("default") else len(cpus)
                           if case in ("workers", "workers_trimmed") else 1)
                cmd = [*train_cmd(a.preset, steps, runs, name, workers), *extra]
                if case.startswith("workers_shared"):
                    # the processes --workers starts, without its pinning
                    cmds = peer_commands(cmd, len(cpus))[1]
                    sps[case].append(_sps(cmds, runs, [name], a.warmup))
                    waits[case].append(_waits(runs / name, a.warmup))
                    continue
                if one:
                    cmd = ["taskset", "-c", str(cpus[0]), *cmd]
                sps[case].append(_sps([cmd], runs, [name], a.warmup, CASE_ENV.get(case)))
                if case in waits:
                    waits[case].append(_waits(runs / name, a.warmup))
    mean = {c: sum(v) / len(v) for c, v in sps.items()}
    out: dict[str, object] = {"bench": "whole_machine", "preset": a.preset,
                              "iterations": a.iterations, "cores": len(cpus)}
    out.update({f"{c}_sps": [round(v, 1) for v in vals] for c, vals in sps.items()})
    out.update({f"{c}_wait_s": w for c, w in waits.items()})
    if "one_core" in mean:
        out.update({f"{c}_vs_one_core": round(m / mean["one_core"], 3)
                    for c, m in mean.items() if c != "one_core"})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
