"""Several trainings at once (``parkour ablate --jobs N``): each run in its own process, pinned
to its own cores before JAX or MuJoCo start, so two jobs on two cores do not fight.

The process of a job sets its CPU affinity (``os.sched_setaffinity``) first; JAX's CPU thread
pools and the MuJoCo C backend's pool (``SimConfig.threads = 0``: the cores this process may
use) then size themselves from the affinity. A job trains through
:func:`parkour.ablation.experiments.train_run` (skip / resume / restart rules unchanged), so a
stopped
ablation continues where it was with the same command. The parent shows one progress line per
change and every ``interval`` s: runs done / running (with their progress) / left and an ETA.
Ctrl-C or SIGTERM to the parent is forwarded once to every job (each runs in its own process
group): each finishes its iteration and saves a checkpoint, the parent waits for them and stops
(a second signal stops the jobs at once, as ``parkour train``).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from parkour import cpu_dispatch_inline
from parkour.common import runs as run_files
from parkour.common.cores import allowed_cores, core_sets

INTERRUPTED = 130
"""Exit code of a job stopped by a signal (its checkpoint saved)."""


class JobsFailedError(RuntimeError):
    """Some jobs of :func:`train_parallel` ended with an error (their own output says which);
    the CLI prints this one line and exits with code 1."""


TrainOne = Callable[[Any, bool, Callable[[str], None]], str]
"""``train_one(cfg, progress, log)``: trains (resumes, skips) one run, as
:func:`parkour.ablation.experiments.train_run`; a module-level function (it is pickled by name
into the
job's process)."""


def _job(cfg: Any, cores: tuple[int, ...], train_one: TrainOne) -> None:
    """One job's process: its own process group (the terminal's Ctrl-C reaches the parent
    only, which forwards exactly one SIGTERM), pin, then train (JAX and MuJoCo are imported
    after the pinning)."""
    os.setpgrp()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, cores)
    cpu_dispatch_inline()
    name = cfg.resolved_run_name()
    say = lambda m: print(f"[{name}] {m}", flush=True)
    say(f"cores {list(cores)}")
    try:
        train_one(cfg, False, say)
    except KeyboardInterrupt:
        say("interrupted: checkpoint saved, the same command continues")
        sys.exit(INTERRUPTED)
    except (ValueError, FileNotFoundError, OSError) as err:
        say(f"error: {err}")
        sys.exit(2)


def last_iteration(run_dir: Path) -> int:
    """The ``iteration`` of the last complete line of ``run_dir/metrics.jsonl`` (0 without),
    read from the file's tail only."""
    path = run_dir / run_files.METRICS_FILE
    try:
        with path.open("rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 65536))
            lines = f.read().splitlines()
    except OSError:
        return 0
    for line in reversed(lines):
        try:
            return int(json.loads(line).get("iteration", 0))
        except (ValueError, AttributeError):
            continue
    return 0


@dataclass
class _Running:
    name: str
    process: Any  # multiprocessing.Process
    run_dir: Path
    budget: int
    start_iter: int
    started: float = field(default_factory=time.monotonic)


def _fmt_s(s: float) -> str:
    s = max(0, int(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def status_line(done: int, running: Sequence[_Running], left: int, left_iters: int) -> str:
    """``ablate: D done, R running (name p%, ...), L left; ETA ...`` (ETA from the running
    jobs' iterations per second since they started, over every iteration still to train)."""
    parts, rate = [], 0.0
    for r in running:
        it = last_iteration(r.run_dir)
        parts.append(f"{r.name} {100 * it / max(r.budget, 1):.0f}%")
        elapsed = time.monotonic() - r.started
        if it > r.start_iter and elapsed > 0:
            rate += (it - r.start_iter) / elapsed
        left_iters += max(r.budget - it, 0)
    eta = f"ETA {_fmt_s(left_iters / rate)}" if rate > 0 else "ETA -"
    return (f"ablate: {done} done, {len(running)} running ({', '.join(parts) or '-'}), "
            f"{left} left; {eta}")


def _outcome(r: _Running, stopping: bool, log: Callable[[str], None]) -> str:
    """'trained', 'interrupted' (exit code 130: its checkpoint saved, by the parent's stop or
    a signal sent to the job itself) or 'failed', logged."""
    code = r.process.exitcode
    if code == 0:
        log(f"finished {r.name}")
        return "trained"
    if code == INTERRUPTED:
        if not stopping:  # a signal sent to the job itself
            log(f"interrupted {r.name} (a signal to the job; its checkpoint is kept, the same "
                "command continues it)")
        return "interrupted"
    log(f"failed {r.name} (exit code {code}); see its output above")
    return "failed"


def train_parallel(cfgs: Sequence[Any], jobs: int, train_one: TrainOne,
                   is_trained: Callable[[Any], bool], log: Callable[[str], None] = print,
                   interval: float = 60.0) -> dict[str, str]:
    """Train every config of ``cfgs`` (TrainConfigs), ``jobs`` at a time, each job pinned to
    its own cores (:func:`core_sets`) and running ``train_one``; runs ``is_trained`` says are
    done are skipped here. Returns ``{run name: 'trained' | 'skipped' | 'interrupted'}``; a
    job that fails is reported and the others go on, then a :class:`JobsFailedError` names the
    failed runs; a signal (Ctrl-C, SIGTERM) stops every job at its next iteration boundary and
    raises KeyboardInterrupt once they have saved. A job stopped by a signal of its own (exit
    code 130, its checkpoint saved) is 'interrupted', not failed: the others go on, then
    KeyboardInterrupt (the same command continues it)."""
    from parkour.training.run import run_dir_for

    slots = core_sets(jobs, allowed_cores())
    free = list(range(jobs))
    todo, status = list(cfgs), {}
    running: dict[int, _Running] = {}
    ctx = mp.get_context("spawn")
    done = 0
    last_line = 0.0
    stopping = False

    def on_signal(signum: int, frame: Any) -> None:
        nonlocal stopping
        if not stopping:
            log("stopping: every job finishes its iteration and saves a checkpoint (a second "
                "signal stops them at once); the same command continues")
        stopping = True
        for r in running.values():  # the jobs run in their own process groups
            if r.process.is_alive() and r.process.pid is not None:
                os.kill(r.process.pid, signal.SIGTERM)

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while todo or running:
            while todo and free and not stopping:
                cfg = todo.pop(0)
                name, run_dir = cfg.resolved_run_name(), run_dir_for(cfg)
                if is_trained(cfg):
                    log(f"skipped {run_dir}: trained ({cfg.ppo.num_iterations} iterations)")
                    status[name], done = "skipped", done + 1
                    continue
                slot = free.pop(0)
                p = ctx.Process(target=_job, args=(cfg, slots[slot], train_one), name=name)
                p.start()
                running[slot] = _Running(name, p, run_dir, cfg.ppo.num_iterations,
                                         last_iteration(run_dir))
                log(f"started {name} on cores {list(slots[slot])} (pid {p.pid})")
                last_line = 0.0
            for slot, r in list(running.items()):
                if r.process.is_alive():
                    continue
                r.process.join()
                del running[slot]
                free.append(slot)
                done += 1
                status[r.name] = _outcome(r, stopping, log)
                last_line = 0.0
            if stopping and not running:
                break
            now = time.monotonic()
            if running and now - last_line >= interval:
                left_iters = sum(c.ppo.num_iterations for c in todo)
                log(status_line(done, list(running.values()), len(todo), left_iters))
                last_line = now
            time.sleep(0.5)
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    failed = [name for name, state in status.items() if state == "failed"]
    if failed:
        raise JobsFailedError(f"{len(failed)} run(s) failed: {', '.join(failed)} (their output "
                              "is above; the same command retries them)")
    if stopping or "interrupted" in status.values():
        raise KeyboardInterrupt
    return status
