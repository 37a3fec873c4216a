"""``parkour train --workers N``: one run on N local processes, each pinned to its share of the
cores this command may use (docs/distributed.md, "One host, one run on every core").

The command starts N copies of itself with ``--coordinator-address 127.0.0.1:PORT
--num-processes N --process-id i`` (a free port), so the run is the multi-process run of
docs/distributed.md: process 0 writes the run directory and shows the progress bar, every
process steps its share of the envs, and the trainer's reductions go through shared memory
(:mod:`parkour.common.shm`). Process 0's output is this command's; the others' ``error:``
lines are passed on when that process failed first (a peer's errors after the first failure
follow from it: one cause, one line). Ctrl-C / SIGTERM to this command reach every process
once (they stop at the same iteration boundary, after a checkpoint); if this command is
killed, the processes get SIGTERM from the kernel. The exit code is that of the process that
failed first, else 0.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from typing import IO, Any

from parkour.common.allocator import child_environment, preload
from parkour.common.cores import allowed_cores, core_sets

FLAG = "--workers"
AUTO_PRESETS = ("climb",)
"""Presets that train on one process per core by default (at most :data:`AUTO_MAX`): the
CPU preset whose runs are long. ``cpu`` (the README's 2-minute job) and ``paper`` (a GPU) keep
one process."""
AUTO_MAX = 2
"""The most processes the default starts: the count measured (docs/results.md, "The default:
one process per core": 1.59x one core's env-steps/s on 2 cores in 100-iteration rounds,
1.40x in ~6-minute runs on mimalloc)."""
ACCELERATOR_PLUGINS = ("jax-cuda", "jax_cuda", "jax-rocm", "jax_rocm", "libtpu")
"""Distribution-name prefixes of JAX's GPU / TPU plugins: with one installed (and
``JAX_PLATFORMS`` not ``cpu``) the default stays one process, which owns the accelerator."""


def accelerator_installed() -> bool:
    """Whether JAX may find a GPU / TPU here (a plugin installed, ``JAX_PLATFORMS`` not
    ``cpu``); read without starting JAX, which would take the accelerator's memory."""
    if os.environ.get("JAX_PLATFORMS", "").strip().lower() == "cpu":
        return False
    from importlib.metadata import distributions

    names = (str(d.metadata["Name"] or "").lower() for d in distributions())
    return any(n.startswith(ACCELERATOR_PLUGINS) for n in names)


def auto_workers(preset: str, backend: str, num_envs: int, overlap: bool, cores: int,
                 accelerator: bool, recorded: int | None = None) -> int:
    """The process count of ``--workers 0``: a resumed run's own (``recorded``, from its
    config.json); else :data:`AUTO_MAX` (or the cores, if fewer) for a preset of
    :data:`AUTO_PRESETS` whose physics is MuJoCo C on a CPU-only JAX, its envs splitting
    evenly and the loop synchronous (the overlapped loop reduces through JAX's collectives,
    0.30x over two processes); 1 otherwise."""
    if recorded is not None:
        return max(1, recorded)
    n = min(AUTO_MAX, cores)
    if (preset not in AUTO_PRESETS or backend not in ("auto", "mujoco") or accelerator
            or overlap or n < 2 or num_envs % n):
        return 1
    return n


def strip_flag(argv: Sequence[str], flag: str = FLAG) -> list[str]:
    """``argv`` without ``flag VALUE`` / ``flag=VALUE``."""
    out, skip = [], False
    for i, a in enumerate(argv):
        if skip:
            skip = False
            continue
        if a == flag:
            skip = i + 1 < len(argv)
            continue
        if a.startswith(flag + "="):
            continue
        out.append(a)
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def peer_commands(cmd: Sequence[str], n: int) -> tuple[str, list[list[str]]]:
    """``cmd`` (a ``parkour train`` command line) as the ``n`` processes of one run on this
    host: (the coordinator address on a free local port, the n command lines, process i's
    with ``--coordinator-address ADDRESS --num-processes n --process-id i``)."""
    address = f"127.0.0.1:{_free_port()}"
    return address, [[*cmd, "--coordinator-address", address, "--num-processes", str(n),
                      "--process-id", str(i)] for i in range(n)]


def _child_setup(cores: list[int]) -> Any:
    """What a child runs before exec: its cores, and SIGTERM when this command dies."""

    def setup() -> None:
        os.sched_setaffinity(0, cores)
        if sys.platform.startswith("linux"):
            import ctypes

            pr_set_pdeathsig = 1
            ctypes.CDLL(None).prctl(pr_set_pdeathsig, signal.SIGTERM)

    return setup


def _keep_errors(stream: IO[str], into: list[str]) -> None:
    """Collect a non-main process's ``error:`` lines."""
    for line in stream:
        if line.startswith("error:"):
            into.append(line)


def first_failure(order: Sequence[int], codes: Sequence[int]) -> int | None:
    """The process that failed first: the first of ``order`` (process indices in the order
    they exited) whose exit code in ``codes`` is not 0; None when none failed. Its peers'
    errors follow from it (they lost a peer), so only its own lines are the cause."""
    return next((i for i in order if codes[i] != 0), None)


def _wait_in_order(procs: Sequence[subprocess.Popen[str]]) -> list[int]:
    """Wait for every process; their indices in the order they exited."""
    order: list[int] = []
    while len(order) < len(procs):
        for i, p in enumerate(procs):
            if i not in order and p.poll() is not None:
                order.append(i)
        time.sleep(0.02)
    return order


def run_workers(argv: Sequence[str], workers: int) -> int:
    """Run ``parkour train argv`` (without ``--workers``) as ``workers`` pinned processes,
    with the C allocator of :mod:`parkour.common.allocator` preloaded."""
    shares = [list(c) for c in core_sets(workers, allowed_cores(), FLAG)]
    args = strip_flag(argv)
    address, cmds = peer_commands([sys.executable, "-m", "parkour.cli", "train", *args], workers)
    lib = preload()
    env = child_environment(lib)
    allocator = "mimalloc" if lib else "the C library's"
    print(f"{workers} processes, cores {' | '.join(','.join(map(str, s)) for s in shares)}, "
          f"coordinator {address}, allocator {allocator}", file=sys.stderr, flush=True)
    procs: list[subprocess.Popen[str]] = []
    threads = []
    errors: list[list[str]] = [[] for _ in cmds]  # [process] -> its error lines (not 0's)
    for i, (cores, cmd) in enumerate(zip(shares, cmds, strict=True)):
        main = i == 0
        p = subprocess.Popen(cmd, preexec_fn=_child_setup(cores), start_new_session=True, env=env,
                             stdout=None if main else subprocess.DEVNULL,
                             stderr=None if main else subprocess.PIPE, text=True)
        procs.append(p)
        if not main and p.stderr is not None:
            t = threading.Thread(target=_keep_errors, args=(p.stderr, errors[i]), daemon=True)
            t.start()
            threads.append(t)

    def forward(signum: int, _frame: Any) -> None:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signum)

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        order = _wait_in_order(procs)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    for t in threads:
        t.join(timeout=5)
    codes = [int(p.returncode) for p in procs]
    first = first_failure(order, codes)
    if first is not None and first != 0:  # a non-main process failed first: its own lines
        print("".join(errors[first]), end="", file=sys.stderr, flush=True)
    return 0 if first is None else codes[first]
