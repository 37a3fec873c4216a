"""The cost of running JAX's CPU programs inline (``parkour.cpu_dispatch_inline``, the fix of
the MuJoCo C callback hang) against JAX's default async dispatch: env-steps/s of the same
training, alternately with and without ``PARKOUR_CPU_ASYNC_DISPATCH=1``, each in a fresh
process pinned to the same core. Prints one JSON line.

    python benchmarks/async_dispatch.py [--preset climb] [--iterations 30] [--pairs 2]

``inline_vs_async`` < 1 means inline dispatch is slower. Rows after the first ``--warmup``
iterations are averaged (compilation excluded); the cases alternate (A B A B) so a drift in the
machine's load falls on both.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
from pathlib import Path

from bench_timing import run_sps, train_cmd

from parkour import KEEP_ASYNC_ENV


def _train(preset: str, steps: int, runs: Path, name: str, core: int, keep_async: bool) -> float:
    cmd = ["taskset", "-c", str(core), *train_cmd(preset, steps, runs, name)]
    env = {**os.environ, KEEP_ASYNC_ENV: "1" if keep_async else "0"}
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if p.returncode:
        raise RuntimeError(f"training failed: {p.stderr[-2000:]}")
    return run_sps(runs / name, 5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="climb")
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--pairs", type=int, default=2)
    ap.add_argument("--core", type=int, default=sorted(os.sched_getaffinity(0))[-1])
    a = ap.parse_args()
    from parkour.training.config import preset

    steps = a.iterations * preset(a.preset).ppo.batch_size
    inline, default = [], []
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp)
        for i in range(a.pairs):
            inline.append(_train(a.preset, steps, runs, f"inline{i}", a.core, False))
            default.append(_train(a.preset, steps, runs, f"async{i}", a.core, True))
    mean = lambda v: sum(v) / len(v)
    print(json.dumps({
        "bench": "async_dispatch", "preset": a.preset, "iterations": a.iterations,
        "core": a.core, "inline_sps": [round(v, 1) for v in inline],
        "async_sps": [round(v, 1) for v in default],
        "inline_vs_async": round(mean(inline) / mean(default), 3),
    }))


if __name__ == "__main__":
    main()
