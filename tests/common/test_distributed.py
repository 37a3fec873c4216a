"""Training over JAX's distributed runtime (parkour.common.distributed), with real processes on
127.0.0.1 (the trainer's reductions through shared memory, parkour.common.shm; the rest over
JAX's CPU collectives, gloo): 2 processes x 1 device train the same numbers as 1 process x 2
devices; flags are checked before anything starts."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

WORKER = str(Path(__file__).with_name("dist_worker.py"))
TIMING_KEYS = ("time_s", "perf/")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env(devices: int) -> dict[str, str]:
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    flags = env.get("XLA_FLAGS", "")
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}".strip()
    return env


def _gloo() -> dict[str, str]:
    """One device per process, the trainer on JAX's collectives (not the shared memory)."""
    return {**_env(1), "PARKOUR_COLLECTIVES": "jax"}


def _rows(run: Path) -> list[dict]:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if not k.startswith(TIMING_KEYS)} for r in rows]


def _two_processes(run: Path, iterations: int, *extra: str,
                   timeout: float = 600) -> list[subprocess.CompletedProcess]:
    port = _free_port()
    procs = [subprocess.Popen([sys.executable, WORKER, str(run), str(iterations),
                               f"127.0.0.1:{port}", "2", str(i), *extra], env=_env(1),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    out = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=timeout)
        out.append(subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr))
    return out


def _close_rows(a: list[dict], b: list[dict]) -> None:
    assert [sorted(r) for r in a] == [sorted(r) for r in b]
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_allclose([ra[k] for k in sorted(ra)], [rb[k] for k in sorted(ra)],
                                   rtol=1e-5, atol=1e-7, err_msg=str(ra["iteration"]))


def test_two_processes_train_what_one_process_with_two_devices_trains(tmp_path) -> None:
    """2 iterations of the toy task: params, normalizer and metrics rows of 2 processes x 1
    CPU device (reducing through shared memory) equal those of 1 process x 2 devices (JAX's
    collectives) to float rounding: the same global mesh, the same sums of two values, but
    two programs that XLA fuses differently around a host exchange and a collective, so the
    last bits may part (measured: from the 3rd iteration on, 1e-7 relative). Process 0 alone
    wrote the run: one metrics row per iteration, one checkpoint per iteration."""
    single, multi = tmp_path / "single", tmp_path / "multi"
    ref = subprocess.run([sys.executable, WORKER, str(single), "2"], env=_env(2),
                         capture_output=True, text=True, timeout=600)
    assert ref.returncode == 0, ref.stderr[-3000:]
    procs = _two_processes(multi, 2)
    for p in procs:
        assert p.returncode == 0, p.stderr[-3000:]
    assert [p.stdout.strip().splitlines()[-1] for p in procs] == [
        "process 0 of 2: done", "process 1 of 2: done"]
    # one host: the trainer's reductions went through shared memory, not gloo
    assert "2 processes on this host: the trainer reduces through shared memory" in \
        procs[0].stderr
    _close_rows(_rows(multi), _rows(single))
    assert len(_rows(multi)) == 2
    with np.load(single / "policy.npz") as a, np.load(multi / "policy.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-5, atol=1e-7, err_msg=k)
    cfg = json.loads((multi / "config.json").read_text())
    assert len(cfg["devices"]) == 2 and cfg["processes"] == 2  # what --resume starts again
    assert sorted(p.name for p in (multi / "checkpoints").iterdir()) == [
        "step_000000001", "step_000000002"]


def test_processes_with_different_configs_stop_with_one_line_each(tmp_path) -> None:
    """Process 1 started with another learning rate: both stop before training, each with one
    error line naming the process whose config differs; nothing is trained or written."""
    port = _free_port()
    env = {**_env(1), "PARKOUR_DIST_MISMATCH": "1"}
    procs = [subprocess.Popen([sys.executable, WORKER, str(tmp_path / "run"), "2",
                               f"127.0.0.1:{port}", "2", str(i)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    for i, p in enumerate(procs):
        _, err = p.communicate(timeout=600)
        lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
        assert p.returncode == 2 and len(lines) == 1, err[-2000:]
        assert lines[0].startswith(f"error: process {i} of 2: the config of process(es) [1] "
                                   "differs from process 0's"), lines
    assert not (tmp_path / "run").exists()


@pytest.mark.slow  # ~2.5 min on 2 cores: five processes compile the toy step
def test_a_killed_peer_stops_the_other_and_the_run_resumes_bitwise(tmp_path) -> None:
    """Process 1 is killed (SIGKILL) once 3 checkpoints exist: process 0 exits with code 1 and
    one error line within seconds (its next collective fails; the runtime's heartbeat bounds it
    at --dist-timeout-s otherwise; in the shared-memory exchange the peer's pid, looked at
    every second); both started again with --resume finish the run, equal bit for bit to 2
    processes run straight."""
    import signal
    import time

    iterations = 120
    run, ref = tmp_path / "run", tmp_path / "ref"
    port = _free_port()
    env = {**_env(1), "PARKOUR_DIST_TIMEOUT_S": "20"}
    procs = [subprocess.Popen([sys.executable, WORKER, str(run), str(iterations),
                               f"127.0.0.1:{port}", "2", str(i)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    try:
        t0 = time.monotonic()
        while len(list((run / "checkpoints").glob("step_*"))) < 3:
            assert procs[0].poll() is None, procs[0].communicate()[1][-2000:]
            assert time.monotonic() - t0 < 400
            time.sleep(0.1)
        procs[1].send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        _, err = procs[0].communicate(timeout=60)
        waited = time.monotonic() - t_kill
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    print(f"\nsurvivor exited {procs[0].returncode} after {waited:.1f} s: {lines}")
    assert procs[0].returncode == 1 and waited < 20
    assert len(lines) == 1 and lines[0].startswith("error: process 0 of 2: ")
    assert "--resume" in lines[0]
    done = len(_rows(run))
    assert 3 <= done < iterations
    for p in _two_processes(run, iterations, "--resume"):
        assert p.returncode == 0, p.stderr[-3000:]
    for p in _two_processes(ref, iterations):
        assert p.returncode == 0, p.stderr[-3000:]
    assert _rows(run) == _rows(ref)
    with np.load(ref / "policy.npz") as a, np.load(run / "policy.npz") as b:
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


ONE_CORE = len(os.sched_getaffinity(0)) < 2
needs_two_cores = pytest.mark.skipif(ONE_CORE, reason=(
    "measured: with the whole test on one core, 1 process x 2 devices and 2 processes x 1 "
    "device train the box task to different last bits (both equal on 2 cores)"))


def _box_task_args(backend: str, runs: Path) -> list[str]:
    return [sys.executable, "-m", "parkour.cli", "train", "--preset", "cpu", "--num-envs", "8",
            "--unroll-length", "8", "--num-minibatches", "2", "--num-updates-per-batch", "1",
            "--total-env-steps", "128", "--episode-length-s", "1", "--no-plot", "--no-progress",
            "--env.sim.backend", backend, "--runs-dir", str(runs)]


@pytest.mark.slow  # ~2 min on 2 cores
def test_the_box_task_on_mjx_trains_on_two_devices(tmp_path) -> None:
    """1 process x 2 devices on MJX, 2 iterations: the second call of the train step takes the
    state the first returned (zero-size env-state leaves such as data.act [B, 0] used to come
    back replicated and be refused: 'compiled for input shardings that disagree')."""
    ref = subprocess.run(_box_task_args("jax", tmp_path) + ["--run-name", "one"], env=_env(2),
                         capture_output=True, text=True, timeout=900)
    assert ref.returncode == 0, ref.stderr[-3000:]
    assert len(_rows(tmp_path / "one")) == 2


@pytest.mark.slow  # three processes compile the box task's train step (4-8 min on 2 cores)
@needs_two_cores
@pytest.mark.parametrize("backend", ["mujoco", "jax"])
def test_the_box_task_on_two_processes_equals_two_devices(tmp_path, backend) -> None:
    """``parkour train`` itself on the box task, 2 iterations of 8 envs with a checkpoint each:
    2 processes x 1 device reducing over JAX's collectives (``PARKOUR_COLLECTIVES=jax``, gloo:
    the programs are then the same) equal 1 process x 2 devices bit for bit, on MuJoCo C (each
    process steps its own model pool) and on MJX (each process's model on its own device;
    MJX's default device, process 0's, failed the compile, and the zero-size ``data.act``'s
    checkpoint placeholder was refused as a process-local array)."""
    args = _box_task_args(backend, tmp_path) + ["--ppo.checkpoint-every", "1"]
    ref = subprocess.run(args + ["--run-name", "one"], env=_env(2), capture_output=True,
                         text=True, timeout=900)
    assert ref.returncode == 0, ref.stderr[-3000:]
    port = _free_port()
    procs = [subprocess.Popen(args + ["--run-name", "two", "--coordinator-address",
                                      f"127.0.0.1:{port}", "--num-processes", "2",
                                      "--process-id", str(i)], env=_gloo(),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=900)
        assert p.returncode == 0, err[-3000:]
    assert _rows(tmp_path / "two") == _rows(tmp_path / "one")
    with np.load(tmp_path / "one" / "policy.npz") as a, \
            np.load(tmp_path / "two" / "policy.npz") as b:
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _ablate_args(runs: Path) -> list[str]:
    return [sys.executable, "-m", "parkour.cli", "ablate", "--preset", "cpu", "--variants",
            "dr_rp", "--seeds", "1", "--num-envs", "8", "--unroll-length", "8",
            "--num-minibatches", "2", "--num-updates-per-batch", "1", "--total-env-steps",
            "128", "--episode-length-s", "1", "--eval-trials", "2", "--eval-heights", "2",
            "--no-eval-velocity", "--eval-batch-size", "4", "--no-figures", "--no-progress",
            "--env.sim.backend", "mujoco", "--runs-dir", str(runs)]


@pytest.mark.slow  # three processes compile the box task's train step and its evaluation
@needs_two_cores
def test_ablate_on_two_processes_equals_two_devices(tmp_path) -> None:
    """``parkour ablate`` with the launch flags (JAX's collectives, as in the test above): every
    run trains over both processes, both evaluate (process 0 writes), and the results equal a
    1 process x 2 devices ablation; a
    second call skips the finished work in both processes."""
    one, two = tmp_path / "one", tmp_path / "two"
    ref = subprocess.run(_ablate_args(one), env=_env(2), capture_output=True, text=True,
                         timeout=1500)
    assert ref.returncode == 0, ref.stderr[-3000:]
    for attempt in range(2):
        port = _free_port()
        procs = [subprocess.Popen(_ablate_args(two) + ["--coordinator-address",
                                                       f"127.0.0.1:{port}", "--num-processes",
                                                       "2", "--process-id", str(i)],
                                  env=_gloo(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True) for i in range(2)]
        outs = [p.communicate(timeout=1500) for p in procs]
        for p, (_out, err) in zip(procs, outs, strict=True):
            assert p.returncode == 0, err[-3000:]
        if attempt == 1:  # the second call found everything done
            assert "skipped" in outs[0][0] and "skipped eval" in outs[0][0], outs[0][0]
    run = "dr_rp-s0"
    assert _rows(two / run) == _rows(one / run)
    sweep = lambda root: json.loads((root / run / "eval" / "height_sweep.json").read_text())
    assert sweep(two)["rows"] == sweep(one)["rows"]
    def results(root: Path) -> dict:
        variants = json.loads((root / "results.json").read_text())["variants"]
        for seeds in (v["seeds"].values() for v in variants.values()):
            for seed in seeds:
                assert seed.pop("run_dir").startswith(str(root))  # differs by construction
        return variants

    assert results(two) == results(one)
    ours = [x for x in outs[1][0].splitlines() if not x.startswith("[Gloo]")]  # gloo's own
    assert ours == [], outs[1][0]  # process 1 reports nothing
