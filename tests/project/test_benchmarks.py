"""The CPU benchmark scripts run and print one JSON line per case (subprocesses, tiny sizes).

Both under ``-m slow`` (a subprocess that imports JAX and compiles, 1-2 min each on 2 cores).
``gpu_bench.py`` has its own smoke test (tests/project/test_gpu_smoke.py); ``env_throughput.py``
is not run here (three MJX compiles at 1,024 envs), only by hand.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, *args: str) -> list[dict]:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *args],
        capture_output=True, text=True, timeout=600, env=env, cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    return [json.loads(ln) for ln in lines]  # every stdout line is JSON


def test_train_throughput_toy_env() -> None:
    (r,) = _run("train_throughput.py", "--num-envs", "8", "--unroll-length", "4",
                "--num-minibatches", "2", "--epochs", "1", "--iterations", "1")
    assert r["batch_size"] == 32 and r["minibatch_size"] == 16
    assert r["train_sps"] > 0 and r["rollout_sps"] >= r["train_sps"]
    assert 0.0 <= r["update_share"] < 1.0


def test_sim_throughput_smoke_reports_leg_collision() -> None:
    (r,) = _run("sim_throughput.py", "--smoke", "--case", "physics", "--leg-collision", "off")
    assert r["case"] == "physics" and r["leg_collision"] == "off"
    assert r["num_envs"] == 8 and r["steps_per_s"] > 0
