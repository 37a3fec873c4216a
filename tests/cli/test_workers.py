"""``parkour train --workers N`` (parkour.cli.workers): the flag stripped from the children's
command (the cores split as ``--jobs`` splits them: tests/ablation), bad values one ``error:``
line; under ``-m
slow`` a real two-process run of the box task, reducing through shared memory, equal bit for
bit to a second one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from parkour import cli
from parkour.cli.workers import strip_flag


def test_strip_flag_removes_both_spellings_and_nothing_else() -> None:
    argv = ["--preset", "climb", "--workers", "2", "--seed", "3", "--workers=4", "--resume"]
    assert strip_flag(argv) == ["--preset", "climb", "--seed", "3", "--resume"]
    assert strip_flag(["--workers-x", "1"]) == ["--workers-x", "1"]


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    try:
        code = cli.main(argv)
    except SystemExit as stop:
        code = int(stop.code or 0)
    return code, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def test_bad_workers_are_one_line(tmp_path, capsys) -> None:
    """More workers than cores, or --workers beside --coordinator-address: one line, exit 2,
    nothing written."""
    many = len(os.sched_getaffinity(0)) + 1
    code, err = _cli(["train", "--preset", "cpu", "--runs-dir", str(tmp_path), "--workers",
                      str(many)], capsys)
    cores = sorted(os.sched_getaffinity(0))
    assert code == 2 and err == [f"error: --workers {many} exceeds the {many - 1} cores this "
                                 f"process may use ({cores}): each process needs a core of its "
                                 "own"]
    code, err = _cli(["train", "--preset", "cpu", "--runs-dir", str(tmp_path), "--workers", "2",
                      "--coordinator-address", "127.0.0.1:1234", "--num-processes", "2"], capsys)
    assert code == 2 and err == ["error: --workers starts its own processes; drop "
                                 "--coordinator-address (or --workers)"]
    assert list(tmp_path.iterdir()) == []


def _train(runs: Path, name: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "parkour.cli", "train", "--preset", "cpu", "--num-envs", "8",
         "--unroll-length", "8", "--num-minibatches", "2", "--num-updates-per-batch", "1",
         "--total-env-steps", "192", "--episode-length-s", "1", "--no-plot", "--no-progress",
         "--env.sim.backend", "mujoco", "--runs-dir", str(runs), "--run-name", name,
         "--workers", "2"],
        capture_output=True, text=True, timeout=900, env={**os.environ, "JAX_PLATFORMS": "cpu"})


@pytest.mark.slow  # two runs of two processes compile the box task (~3-5 min on 2 cores)
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_two_workers_train_the_box_task_through_shared_memory(tmp_path) -> None:
    """3 iterations of 8 envs on 2 pinned processes: one run directory (process 0's), the
    trainer on the shared-memory exchange, nothing left in /dev/shm, and a second run of the
    same command equal bit for bit (a seed fixes a multi-process run too)."""
    before = set(Path("/dev/shm").glob("parkour-*")) if Path("/dev/shm").is_dir() else set()
    outs = [_train(tmp_path, name) for name in ("a", "b")]
    for out in outs:
        assert out.returncode == 0, out.stderr[-3000:]
        assert "2 processes on this host: the trainer reduces through shared memory" in out.stderr
        assert "2 processes, cores " in out.stderr
    assert "run directory:" in outs[0].stdout and "process 1" not in outs[0].stdout
    rows = [[json.loads(x) for x in (tmp_path / n / "metrics.jsonl").read_text().splitlines()]
            for n in ("a", "b")]
    drop = lambda r: {k: v for k, v in r.items() if not k.startswith(("time_s", "perf/"))}
    assert len(rows[0]) == 3
    for r in rows[0]:  # each process's wait for its peer: within the iteration's 64 / sps s
        waits = [r[f"perf/exchange_wait_s/p{p}"] for p in (0, 1)]  # (p1's read while it runs)
        assert all(0 <= w <= 1.5 * 64 / r["perf/sps"] for w in waits), (waits, r["perf/sps"])
    for ra, rb in zip(rows[0], rows[1], strict=True):
        a_, b_ = drop(ra), drop(rb)
        diff = {k: (a_[k], b_.get(k)) for k in a_ if a_[k] != b_.get(k)}
        assert not diff, (ra["iteration"], diff)
    assert len(json.loads((tmp_path / "a" / "config.json").read_text())["devices"]) == 2
    with np.load(tmp_path / "a" / "policy.npz") as a, np.load(tmp_path / "b" / "policy.npz") as b:
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    after = set(Path("/dev/shm").glob("parkour-*")) if Path("/dev/shm").is_dir() else set()
    assert after <= before
