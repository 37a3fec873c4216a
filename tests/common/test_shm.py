"""The shared-memory exchange of one host's processes (parkour.common.shm), with real
processes: every process gets every row, rows by rank, call after call; a peer that made
another call or exited is one error; the files are gone once all have attached."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from pathlib import Path

import numpy as np
import pytest

from parkour.common.shm import Exchange, ExchangeError


def _member(directory: str, rank: int, size: int, calls: int, sizes: list[int],
            ready: mp.Barrier, out: mp.Queue, die_after: int | None = None) -> None:
    ex = Exchange("t", rank, size, capacity=8, timeout_s=30, directory=Path(directory))
    ex.create()
    ready.wait()
    ex.attach()
    ready.wait()
    ex.unlink()
    got = []
    try:
        for k in range(calls):
            if die_after is not None and k == die_after:
                os._exit(0)
            n = sizes[k % len(sizes)]
            x = np.arange(n, dtype=np.float32) + 1000.0 * rank + k  # [n]
            got.append(ex.all_gather(x))
        out.put((rank, "ok", [g.tolist() for g in got]))
    except ExchangeError as err:
        out.put((rank, "error", str(err)))


def _run(tmp_path: Path, size: int, calls: int, sizes: list[list[int]],
         die: dict[int, int] | None = None) -> dict[int, tuple]:
    ctx = mp.get_context("spawn")
    ready, out = ctx.Barrier(size), ctx.Queue()
    procs = [ctx.Process(target=_member, args=(str(tmp_path), r, size, calls, sizes[r], ready,
                                               out, (die or {}).get(r)))
             for r in range(size)]
    for p in procs:
        p.start()
    alive = size - len(die or {})
    results = {}
    for _ in range(alive):
        rank, status, payload = out.get(timeout=60)
        results[rank] = (status, payload)
    for p in procs:
        p.join(timeout=30)
    return results


def test_every_process_gets_every_row_in_rank_order(tmp_path) -> None:
    """3 processes x 5 calls of alternating sizes (the two slots reused): row r of call k is
    process r's x = arange(n) + 1000 r + k, in every process; no file is left."""
    res = _run(tmp_path, 3, 5, [[4, 7]] * 3)
    for rank in range(3):
        status, got = res[rank]
        assert status == "ok"
        for k, rows in enumerate(got):
            n = [4, 7][k % 2]
            want = [[float(i + 1000 * r + k) for i in range(n)] for r in range(3)]
            assert rows == want, (rank, k)
    assert list(tmp_path.iterdir()) == []


def test_a_peer_out_of_step_is_one_error(tmp_path) -> None:
    """Process 1 sends 5 floats where process 0 sends 4: both stop with the mismatch named."""
    res = _run(tmp_path, 2, 1, [[4], [5]])
    assert all(status == "error" for status, _ in res.values())
    assert "out of step in exchange 0" in res[0][1] and "5 floats against 4" in res[0][1]


def test_a_peer_that_exited_ends_the_wait_within_seconds(tmp_path) -> None:
    """Process 1 exits before its third call: process 0's wait ends after ~1 s (the pid
    check), long before the 30 s timeout, naming the peer."""
    t0 = time.monotonic()
    res = _run(tmp_path, 2, 4, [[3], [3]], die={1: 2})
    status, msg = res[0]
    assert status == "error" and msg.startswith("process 1 (pid ") and "exchange 2" in msg
    assert time.monotonic() - t0 < 25


def test_capacity_and_rank_are_checked(tmp_path) -> None:
    with pytest.raises(ValueError, match="rank 2 is not in 0..1"):
        Exchange("t", 2, 2, 4, directory=tmp_path)
    ex = Exchange("t", 0, 1, 4, directory=tmp_path)
    ex.create()
    ex.attach()
    ex.unlink()
    np.testing.assert_array_equal(ex.all_gather(np.ones(4, np.float32)), np.ones((1, 4)))
    with pytest.raises(ValueError, match="5 floats exceeds the capacity 4"):
        ex.all_gather(np.ones(5, np.float32))
    ex.close()


def _timed_member(directory: str, rank: int, size: int, sleep_s: float, calls: int,
                  ready: mp.Barrier, out: mp.Queue) -> None:
    ex = Exchange("w", rank, size, capacity=4, timeout_s=30, directory=Path(directory))
    ex.create()
    ready.wait()
    ex.attach()
    ready.wait()
    ex.unlink()
    for _ in range(calls):
        time.sleep(sleep_s)  # this process's "work" before each exchange
        ex.all_gather(np.ones(2, np.float32))
    ready.wait()  # both done: every running total is final
    out.put((rank, ex.waited_s().tolist()))
    ex.close()


def test_waited_counts_the_time_a_process_waits_for_its_peer(tmp_path) -> None:
    """Process 1 works 0.2 s before each of 3 calls, process 0 0.0 s: process 0 waits ~0.6 s
    in all (3 x 0.2), process 1 almost nothing, and both read the same two totals."""
    ctx = mp.get_context("spawn")
    ready, out = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_timed_member, args=(str(tmp_path), r, 2, 0.2 * r, 3, ready,
                                                     out)) for r in range(2)]
    for p in procs:
        p.start()
    got = dict(out.get(timeout=60) for _ in range(2))
    for p in procs:
        p.join(timeout=30)
    for rank in (0, 1):
        w0, w1 = got[rank]
        assert 0.5 < w0 < 1.5, got  # 3 waits of ~0.2 s
        assert w1 < 0.1, got
    assert got[0] == got[1]
