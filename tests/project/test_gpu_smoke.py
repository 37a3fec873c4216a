"""The GPU check runs end to end at tiny sizes on CPU: ``benchmarks/gpu_bench.py --smoke`` (in a
subprocess, as ``benchmarks/gpu.sh`` runs it) prints only JSON lines with the common keys and
positive finite rates, and ``benchmarks/gpu.sh`` parses. Only the parse check runs by default:
the bench smoke and the whole ``gpu.sh --smoke`` (venv detection + bench + a 3-iteration
``parkour train``) are under ``-m slow`` (run them before a GPU session).

Cost: three MJX programs (train step, physics scan, env scan) compiled at
``--xla_backend_optimization_level=0``: ~1.5-2 min on the shared 2-core CPU, seconds on reruns
with the persistent compile cache (tests/conftest.py sets JAX_COMPILATION_CACHE_DIR, which the
subprocess inherits).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "benchmarks" / "gpu_bench.py"
SCRIPT = ROOT / "benchmarks" / "gpu.sh"
KEYS = {"bench", "backend", "num_envs", "value", "values", "units", "device", "platform",
        "num_devices", "jax", "jaxlib", "mujoco", "mujoco_mjx", "smoke", "peak_bytes_in_use"}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    env.pop("XLA_FLAGS", None)  # let --smoke pick its fast-compile flags
    return env


def _positive_finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> tuple[list[dict[str, Any]], Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("gpu_bench") / "gpu_bench.jsonl"
    proc = subprocess.run(
        [sys.executable, str(BENCH), "--smoke", "--out", str(out)],
        cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    rows = [json.loads(line) for line in lines]  # stdout holds JSON lines only
    return rows, out, proc


@pytest.mark.slow
def test_smoke_lines_have_the_keys(smoke) -> None:
    rows, out, _ = smoke
    for row in rows:
        missing = KEYS - set(row)
        assert not missing, (row["bench"], missing)
        assert row["smoke"] is True and row["platform"] == "cpu"
        assert "error" not in row, row
    assert [json.loads(line) for line in out.read_text().splitlines()] == rows
    assert rows[0]["bench"] == "device" and rows[0]["value"] >= 1
    assert rows[-1]["bench"] == "memory"
    # CPU keeps no memory stats: null, never a made-up number
    assert rows[-1]["value"] is None or _positive_finite(rows[-1]["value"])


@pytest.mark.slow
def test_smoke_rates_are_positive_and_finite(smoke) -> None:
    rows, _, _ = smoke
    rates = [r for r in rows if r["units"] == "env_steps/s" and "skipped" not in r]
    got = {(r["bench"], r["backend"], r["num_envs"]) for r in rates}
    assert {("train", "jax", 8), ("physics", "jax", 8), ("env", "jax", 8)} <= got
    for r in rates:
        assert _positive_finite(r["value"]), r
        assert r["values"] and all(_positive_finite(v) for v in r["values"]), r
        assert _positive_finite(r["compile_s"]), r
        assert r["bad_dtypes"] == [], r  # float32 / int32 / uint32 / bool only
    for r in (r for r in rates if r["bench"] in ("physics", "env")):
        assert r["finite_fraction"] == 1.0, r


@pytest.mark.slow
def test_smoke_train_line(smoke) -> None:
    rows, _, _ = smoke
    (train,) = [r for r in rows if r["bench"] == "train"]
    assert train["preset"] == "paper" and train["batch_size"] == 8 * 4
    assert train["timed_iterations"] == 1 and _positive_finite(train["first_iteration_s"])
    assert train["losses_finite"] is True
    assert train["goal"] == 300_000 and isinstance(train["meets_goal"], bool)
    assert train["network"]["actor_hidden"] == [512, 256, 128]  # Table I networks


@pytest.mark.slow
def test_smoke_warp_line(smoke) -> None:
    """Warp is measured where MJX's warp backend is usable, else one line says why it was
    skipped."""
    from parkour.physics.mjx import warp_available

    rows, _, _ = smoke
    warp = [r for r in rows if r["backend"] == "warp"]
    assert warp
    if not warp_available():
        assert len(warp) == 1 and "warp backend is not usable" in warp[0]["skipped"]
        assert warp[0]["value"] is None


def test_gpu_sh_parses_and_answers() -> None:
    assert subprocess.run(["bash", "-n", str(SCRIPT)], capture_output=True).returncode == 0
    helped = subprocess.run(["bash", str(SCRIPT), "--help"], capture_output=True, text=True)
    assert helped.returncode == 0 and "--smoke" in helped.stdout
    bad = subprocess.run(["bash", str(SCRIPT), "--nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown argument" in bad.stderr


@pytest.mark.slow
def test_gpu_sh_smoke_end_to_end(tmp_path) -> None:
    env = _env()
    env.update(OUT=str(tmp_path / "out"), WORK=str(tmp_path / "work"))
    proc = subprocess.run(
        ["bash", str(SCRIPT), "--smoke"], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=1500,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    out = tmp_path / "out"
    names = {p.name for p in out.iterdir()}
    assert {"gpu_bench.jsonl", "gpu_bench.log", "train.log", "train_metrics.jsonl",
            "train_config.json", "env.txt"} <= names
    assert len(names) <= 8  # what the device tool returns from $OUT
    metrics = [json.loads(line) for line in (out / "train_metrics.jsonl").read_text().splitlines()]
    assert [m["iteration"] for m in metrics] == [1, 2, 3]  # TRAIN_ITERS=3
    assert all(_positive_finite(m["perf/sps"]) for m in metrics)
