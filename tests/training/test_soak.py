"""Soak (``-m slow``, ~30 min on 2 cores): a >= 20-minute training run on the box task with
pushes at 10x Table V, killed with SIGKILL at a random moment and resumed with the same command,
ends bitwise equal to the same run left alone.

Both runs go at once, each pinned to its own core (``taskset``), so the soak costs the wall time
of one run. The moment of the kill is drawn from the clock (printed, so a failure can be
replayed with ``PARKOUR_SOAK_KILL_AT_S``); ``PARKOUR_SOAK_ITERATIONS`` shortens the run for a
quick try (the default, 400 iterations of the ``cpu`` preset = 614k env steps, is ~21 min per
core on the 2-core machine: ~500 env steps/s, the update of the Table I networks dominating)."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from parkour.common import runs
from parkour.ppo import list_checkpoints

pytestmark = pytest.mark.slow

ITER_STEPS = 64 * 24  # the cpu preset: 64 envs x 24 steps
ITERATIONS = int(os.environ.get("PARKOUR_SOAK_ITERATIONS", "400"))
SECONDS_PER_ITERATION = 3.0  # measured: ~500 env steps/s for the cpu preset on one core
PUSH = 7.0  # m/s: 10 x Table V's 0.7 on every axis
TIMING_KEYS = ("time_s", "perf/")


def _argv(run_dir: Path) -> list[str]:
    push = [f"--env.dr.push-vel-{ax}.{end}={sign}{PUSH}" for ax in "xyz"
            for end, sign in (("lo", "-"), ("hi", ""))]
    # variant none: full DR (and so the 10x pushes) from the first step, not scaled by a level
    return [sys.executable, "-m", "parkour.cli", "train", "--preset", "cpu", "--variant", "none",
            "--total-env-steps", str(ITERATIONS * ITER_STEPS), "--no-plot", "--no-progress",
            "--runs-dir", str(run_dir.parent), "--run-name", run_dir.name, *push]


def _start(run_dir: Path, core: int, extra: tuple[str, ...] = ()) -> subprocess.Popen:
    cmd = _argv(run_dir) + list(extra)
    if shutil.which("taskset") and (os.cpu_count() or 1) > 1:
        cmd = ["taskset", "-c", str(core)] + cmd
    log = open(run_dir.parent / f"{run_dir.name}-{len(extra)}.log", "a")  # noqa: SIM115
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)


def _rows(run_dir: Path) -> list[dict]:
    rows = [json.loads(x) for x in (run_dir / runs.METRICS_FILE).read_text().splitlines()]
    return [{k: v for k, v in r.items() if not k.startswith(TIMING_KEYS)} for r in rows]


def test_killed_soak_run_with_10x_pushes_resumes_bitwise(tmp_path) -> None:
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    t0 = time.monotonic()
    a = _start(straight, 0)
    b = _start(killed, 1)
    expected_s = 60.0 + SECONDS_PER_ITERATION * ITERATIONS  # compile, then the iterations
    kill_at = float(os.environ.get("PARKOUR_SOAK_KILL_AT_S",
                                   random.Random().uniform(0.25, 0.75) * expected_s))
    print(f"\nsoak: {ITERATIONS} iterations, kill -9 at {kill_at:.0f} s", flush=True)
    try:
        while time.monotonic() - t0 < kill_at or not list_checkpoints(killed / "checkpoints"):
            assert b.poll() is None, f"the run to be killed ended first (exit {b.returncode})"
            time.sleep(1.0)
        b.send_signal(signal.SIGKILL)  # no handler runs: the newest checkpoint is all there is
        b.wait()
        done = [r["iteration"] for r in _rows(killed)]
        ckpt = list_checkpoints(killed / "checkpoints")[-1][0]
        print(f"soak: killed at {time.monotonic() - t0:.0f} s after iteration {done[-1]} "
              f"(newest checkpoint {ckpt})", flush=True)
        assert done[-1] < ITERATIONS
        c = _start(killed, 1, ("--resume",))
        assert c.wait() == 0, (killed.parent / "killed-1.log").read_text()[-3000:]
        assert a.wait() == 0, (straight.parent / "straight-0.log").read_text()[-3000:]
    finally:
        for p in (a, b):
            if p.poll() is None:
                p.kill()
                p.wait()
    wall = time.monotonic() - t0
    rows_a, rows_b = _rows(straight), _rows(killed)
    assert len(rows_a) == ITERATIONS and rows_b == rows_a
    with np.load(straight / runs.POLICY_FILE) as pa, np.load(killed / runs.POLICY_FILE) as pb:
        assert sorted(pa.files) == sorted(pb.files)
        for k in pa.files:
            np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
    resets = sum(r.get("env/nan_resets", 0.0) for r in rows_a)
    last = rows_a[-10:]  # per-step means: their ratio is the share of episodes ending in a fall
    falls = sum(r["episode/fall"] for r in last) / max(1e-9, sum(r["episode/done"] for r in last))
    print(f"soak: {wall:.0f} s wall, {len(rows_a)} iterations equal bit for bit, "
          f"{len(pa.files)} policy arrays equal; env/nan_resets summed {resets:g}; "
          f"share of episodes ending in a fall over the last 10 iterations {falls:.2f}", flush=True)
