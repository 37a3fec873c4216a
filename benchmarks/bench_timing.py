"""Timing helper shared by the benchmark scripts (imported from their own folder)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax


def time_calls(compiled: Callable, carry: Any, repeats: int) -> tuple[Any, list[float]]:
    """One warm-up call, then ``repeats`` timed calls of ``carry = compiled(carry)``.

    Returns the last carry and the wall times (s), each measured to ``block_until_ready``.
    """
    carry = jax.block_until_ready(compiled(carry))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        carry = jax.block_until_ready(compiled(carry))
        times.append(time.perf_counter() - t0)
    return carry, times


def scan_rate(fn: Callable, state: Any, steps: int, n: int, repeats: int) -> tuple[float, float]:
    """(env-steps/s, compile s) of ``steps`` calls of ``state = fn(state)`` for ``n`` envs in
    one jitted ``lax.scan``: best of ``repeats`` timed calls after a warm-up."""
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: (fn(c), None), s, None, length=steps)[0])
    t0 = time.perf_counter()
    compiled = run.lower(state).compile()
    compile_s = time.perf_counter() - t0
    _, times = time_calls(compiled, state, repeats)
    return steps * n / min(times), compile_s


def physics_only(env: Any) -> Callable:
    """The batched env state -> the same state with only its physics stepped (``sim.step`` on
    each env's own model fields and PD hooks, zero actions)."""
    import jax.numpy as jnp

    def one(st: Any) -> Any:
        data, _, _ = env.sim.step(st.params, st.data, jnp.zeros(env.action_size), st.pd)
        return st.replace(data=data)

    return jax.vmap(one)


def run_sps(run_dir: Path, warmup: int) -> float:
    """Mean ``perf/sps`` of a run's metrics rows after the first ``warmup`` (compilation
    excluded), for the benchmarks that time whole ``parkour train`` processes."""
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    vals = [r["perf/sps"] for r in rows[warmup:]]
    if not vals:
        raise RuntimeError(f"{run_dir}: fewer than {warmup + 1} metrics rows")
    return sum(vals) / len(vals)


def train_cmd(preset: str, steps: int, runs: Path, name: str,
              workers: int | None = 1) -> list[str]:
    """``parkour train`` of ``steps`` env steps of ``preset`` into ``runs/name`` (overwritten),
    without plot or progress bar: the run the process-level benchmarks time; on ``workers``
    processes (None: no ``--workers`` flag, the preset's choice as a user gets it)."""
    return [sys.executable, "-m", "parkour.cli", "train", "--preset", preset, "--run-name", name,
            "--runs-dir", str(runs), "--total-env-steps", str(steps), "--no-plot",
            "--no-progress", "--overwrite",
            *([] if workers is None else ["--workers", str(workers)])]


def wait_all(procs: list[subprocess.Popen]) -> None:
    """Wait for every training process; a RuntimeError with the tail of a failed one's stderr
    (opened with ``stderr=subprocess.PIPE``)."""
    for p in procs:
        _, err = p.communicate()
        if p.returncode:
            raise RuntimeError(f"training failed: {err.decode()[-2000:]}")
