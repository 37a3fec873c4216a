"""``parkour train --workers N`` (parkour.cli.workers): the flag stripped from the children's
command (the cores split as ``--jobs`` splits them: tests/ablation), bad values one ``error:``
line; under ``-m
slow`` a real two-process run of the box task, reducing through shared memory, equal bit for
bit to a second one."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from parkour import cli
from parkour.cli.launch import DistFlags
from parkour.cli.train import resolve_workers
from parkour.cli.workers import (
    AUTO_MAX,
    accelerator_installed,
    auto_workers,
    first_failure,
    strip_flag,
)
from parkour.common.allocator import ALLOCATOR_ENV, mimalloc_library
from parkour.common.runs import RunFileError
from parkour.training.config import preset
from parkour.training.resume import saved_processes


def test_strip_flag_removes_both_spellings_and_nothing_else() -> None:
    argv = ["--preset", "climb", "--workers", "2", "--seed", "3", "--workers=4", "--resume"]
    assert strip_flag(argv) == ["--preset", "climb", "--seed", "3", "--resume"]
    assert strip_flag(["--workers-x", "1"]) == ["--workers-x", "1"]


@pytest.mark.parametrize("preset_name, backend, envs, overlap, cores, accel, recorded, want", [
    ("climb", "auto", 64, False, 2, False, None, 2),  # the default on the 2-core machine
    ("climb", "mujoco", 64, False, 16, False, None, AUTO_MAX),  # at most the count measured
    ("climb", "auto", 64, False, 1, False, None, 1),  # one core: one process
    ("climb", "auto", 63, False, 2, False, None, 1),  # the envs do not split evenly
    ("climb", "auto", 64, True, 2, False, None, 1),  # the overlap: JAX's collectives
    ("climb", "jax", 64, False, 2, False, None, 1),  # MJX physics: not measured
    ("climb", "auto", 64, False, 2, True, None, 1),  # a GPU plugin: one process owns it
    ("cpu", "auto", 64, False, 2, False, None, 1),  # the README's 2-minute job
    ("paper", "auto", 4096, False, 2, False, None, 1),
    ("climb", "auto", 64, False, 2, False, 1, 1),  # a resumed run keeps its own count
    ("cpu", "auto", 64, False, 2, False, 2, 2),
])
def test_auto_workers(preset_name, backend, envs, overlap, cores, accel, recorded, want) -> None:
    assert auto_workers(preset_name, backend, envs, overlap, cores, accel, recorded) == want


def test_an_installed_gpu_plugin_keeps_one_process(tmp_path, monkeypatch) -> None:
    """A jax-cuda plugin's metadata on the path counts as an accelerator, unless
    JAX_PLATFORMS=cpu says JAX will not use it."""
    monkeypatch.delenv("JAX_PLATFORMS", raising=False)
    assert not accelerator_installed()  # this machine: no plugin installed
    info = tmp_path / "jax_cuda12_plugin-0.7.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: jax-cuda12-plugin\n"
                                   "Version: 0.7.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert accelerator_installed()
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert not accelerator_installed()


def test_resolve_workers_and_the_recorded_count(tmp_path, monkeypatch) -> None:
    """--workers N as given; 0 picks by the preset (1 inside a launched run); --resume reads
    the run's config.json (a run from before the field: 1; a bad value: one line)."""
    climb = dataclasses.replace(preset("climb"), runs_dir=str(tmp_path), run_name="r")
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert resolve_workers(3, climb, DistFlags(), False) == 3
    assert resolve_workers(0, climb, DistFlags(), False) == 2
    assert resolve_workers(0, preset("cpu"), DistFlags(), False) == 1
    assert resolve_workers(0, climb, DistFlags("127.0.0.1:1", 2, 1), False) == 1
    with pytest.raises(ValueError, match="--workers must be >= 0"):
        resolve_workers(-1, climb, DistFlags(), False)
    run = tmp_path / "r"
    assert saved_processes(run) is None and resolve_workers(0, climb, DistFlags(), True) == 2
    run.mkdir()
    for doc, want in (({"devices": ["cpu:0"]}, 1), ({"processes": 1}, 1), ({"processes": 2}, 2)):
        (run / "config.json").write_text(json.dumps(doc))
        assert saved_processes(run) == want
        assert resolve_workers(0, climb, DistFlags(), True) == want
    (run / "config.json").write_text(json.dumps({"processes": "two"}))
    with pytest.raises(RunFileError, match="'processes' must be a positive integer, got 'two'"):
        saved_processes(run)


def test_first_failure_is_the_first_to_exit_non_zero() -> None:
    assert first_failure([0, 1], [0, 0]) is None
    assert first_failure([0, 1], [2, 1]) == 0  # process 0 refused; 1 lost its peer after
    assert first_failure([1, 0], [1, 3]) == 1  # process 1 died first; 0's error follows
    assert first_failure([0, 1], [0, 1]) == 1  # 0 finished, then 1 failed


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_the_climb_default_starts_two_processes_and_a_refusal_is_one_line(tmp_path) -> None:
    """``parkour train --preset climb`` with no --workers: 2 pinned processes on a CPU with 2
    cores; a run dir that is not empty (no --resume / --overwrite) is refused by process 0 in
    one line, its peer's lost connection not repeated, the folder untouched."""
    run = tmp_path / "r"
    run.mkdir()
    (run / "notes.txt").write_text("mine")
    out = subprocess.run(
        [sys.executable, "-m", "parkour.cli", "train", "--preset", "climb", "--runs-dir",
         str(tmp_path), "--run-name", "r", "--no-progress"],
        capture_output=True, text=True, timeout=300, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 2, out.stderr[-3000:]
    cores = sorted(os.sched_getaffinity(0))
    assert f"{AUTO_MAX} processes, cores " in out.stderr and str(cores[0]) in out.stderr
    errors = [ln for ln in out.stderr.splitlines() if ln.startswith("error:")]
    assert errors == [f"error: process 0 of 2: run dir {run} is not empty; pass resume=True "
                      "(--resume) to continue that run or overwrite=True (--overwrite) to "
                      "delete it and start over"], out.stderr[-3000:]
    assert [p.name for p in run.iterdir()] == ["notes.txt"]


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


def _train(runs: Path, name: str, allocator: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "parkour.cli", "train", "--preset", "cpu", "--num-envs", "8",
         "--unroll-length", "8", "--num-minibatches", "2", "--num-updates-per-batch", "1",
         "--total-env-steps", "192", "--episode-length-s", "1", "--no-plot", "--no-progress",
         "--env.sim.backend", "mujoco", "--runs-dir", str(runs), "--run-name", name,
         "--workers", "2"],
        capture_output=True, text=True, timeout=900,
        env={**os.environ, "JAX_PLATFORMS": "cpu", ALLOCATOR_ENV: allocator})


@pytest.mark.slow  # two runs of two processes compile the box task (~3-5 min on 2 cores)
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_two_workers_train_the_box_task_through_shared_memory(tmp_path) -> None:
    """3 iterations of 8 envs on 2 pinned processes: one run directory (process 0's), the
    trainer on the shared-memory exchange, nothing left in /dev/shm, and a second run of the
    same command on the C library's allocator (the first on mimalloc, where installed) equal
    bit for bit (a seed fixes a multi-process run too; the allocator no number)."""
    before = set(Path("/dev/shm").glob("parkour-*")) if Path("/dev/shm").is_dir() else set()
    outs = [_train(tmp_path, name, alloc) for name, alloc in (("a", "auto"), ("b", "system"))]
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
    configs = [json.loads((tmp_path / n / "config.json").read_text()) for n in ("a", "b")]
    assert len(configs[0]["devices"]) == 2
    want = "mimalloc" if mimalloc_library() is not None else "system"
    assert [c["allocator"] for c in configs] == [want, "system"]
    assert f"allocator {'mimalloc' if want == 'mimalloc' else 'the C library'}" in outs[0].stderr
    with np.load(tmp_path / "a" / "policy.npz") as a, np.load(tmp_path / "b" / "policy.npz") as b:
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    after = set(Path("/dev/shm").glob("parkour-*")) if Path("/dev/shm").is_dir() else set()
    assert after <= before
