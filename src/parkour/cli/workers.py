"""``parkour train --workers N``: one run on N local processes, each pinned to its share of the
cores this command may use (docs/distributed.md, "One host, one run on every core").

The command starts N copies of itself with ``--coordinator-address 127.0.0.1:PORT
--num-processes N --process-id i`` (a free port), so the run is the multi-process run of
docs/distributed.md: process 0 writes the run directory and shows the progress bar, every
process steps its share of the envs, and the trainer's reductions go through shared memory
(:mod:`parkour.common.shm`). Process 0's output is this command's; the others' ``error:``
lines are passed on. Ctrl-C / SIGTERM to this command reach every process once (they stop at
the same iteration boundary, after a checkpoint); if this command is killed, the processes get
SIGTERM from the kernel. The exit code is the first non-zero one of the processes, else 0.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Sequence
from typing import IO, Any

from parkour.common.cores import allowed_cores, core_sets

FLAG = "--workers"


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


def _pass_errors(stream: IO[str]) -> None:
    """Forward a non-main process's ``error:`` lines to this command's stderr."""
    for line in stream:
        if line.startswith("error:"):
            print(line, end="", file=sys.stderr, flush=True)


def run_workers(argv: Sequence[str], workers: int) -> int:
    """Run ``parkour train argv`` (without ``--workers``) as ``workers`` pinned processes."""
    shares = [list(c) for c in core_sets(workers, allowed_cores(), FLAG)]
    args = strip_flag(argv)
    address, cmds = peer_commands([sys.executable, "-m", "parkour.cli", "train", *args], workers)
    print(f"{workers} processes, cores {' | '.join(','.join(map(str, s)) for s in shares)}, "
          f"coordinator {address}", file=sys.stderr, flush=True)
    procs: list[subprocess.Popen[str]] = []
    threads = []
    for i, (cores, cmd) in enumerate(zip(shares, cmds, strict=True)):
        main = i == 0
        p = subprocess.Popen(cmd, preexec_fn=_child_setup(cores), start_new_session=True,
                             stdout=None if main else subprocess.DEVNULL,
                             stderr=None if main else subprocess.PIPE, text=True)
        procs.append(p)
        if not main and p.stderr is not None:
            t = threading.Thread(target=_pass_errors, args=(p.stderr,), daemon=True)
            t.start()
            threads.append(t)

    def forward(signum: int, _frame: Any) -> None:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signum)

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        codes = [p.wait() for p in procs]
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    for t in threads:
        t.join(timeout=5)
    return next((c for c in codes if c != 0), 0)
