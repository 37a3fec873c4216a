"""The processes of one host exchange arrays through shared memory (docs/distributed.md, "One
host").

Between processes on one machine, gloo's collectives over TCP cost ~2 ms each (9 ms for 0.4 MB,
measured on the 2-core CI machine), and a PPO iteration makes tens of them: two one-core
processes trained at 0.30x of one (docs/results.md). Here every process owns one file in
``/dev/shm`` (the system's temp dir where there is none), mapped by all of them:

    file of process p:    [ pid: int64 | waited: int64 | pad to 64 bytes | slot 0 | slot 1 ]
    slot s:               [ seq: int64 | bytes: int64 | data: float32 x capacity ]
    (call k uses slot k mod 2)

Exchange number k (every process makes the same calls in the same order):
    1. write the data into slot k mod 2 of its own file, then its seq = k;
    2. wait until every peer's seq of that slot is k (bounded by ``timeout_s``);
    3. read every peer's data: the result [P, n], rows by process index.
Two slots suffice: a peer can only write slot k mod 2 again at call k + 2, after it saw this
process's call k + 1, which this process makes after reading call k.

The files are removed as soon as every process has mapped them (between two barriers), so a
run that dies leaves nothing behind. Waiting spins (each process usually owns a core) and then
sleeps 50 us between looks; a peer whose process has exited (its pid, checked every second)
ends the wait at once. The data are float32; the caller flattens and bit-casts.

``waited`` is the nanoseconds process p has spent waiting for its peers in all its calls so far
(written by p alone, read by any: :meth:`Exchange.waited_s`), the load imbalance a run on
several processes pays: with equal halves it stays near 0, and a process that waits w seconds
an iteration of t did t - w of work.
"""

from __future__ import annotations

import mmap
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

_FILE_HEADER = 64  # int64 pid, int64 waited (ns), padding
_HEADER = 16  # a slot's int64 seq, int64 length (bytes)
_SPIN = 2000  # looks before the first sleep
_SLEEP_S = 5e-5


class ExchangeError(RuntimeError):
    """A peer did not take part in an exchange within the timeout (one line)."""


def shm_dir() -> Path:
    """Where the exchange files live: ``/dev/shm`` (memory) when it exists, else the temp dir."""
    shm = Path("/dev/shm")
    return shm if shm.is_dir() and os.access(shm, os.W_OK) else Path(tempfile.gettempdir())


def file_name(tag: str, rank: int) -> str:
    return f"parkour-{tag}-{rank}.shm"


class Exchange:
    """All-gather of a float32 vector between the ``size`` processes of one host.

    ``create`` makes this process's file, ``attach`` maps every peer's (after all have been
    created), ``unlink`` removes this process's name (after all have attached)."""

    def __init__(self, tag: str, rank: int, size: int, capacity: int,
                 timeout_s: float = 120.0, directory: Path | None = None) -> None:
        if not 0 <= rank < size:
            raise ValueError(f"rank {rank} is not in 0..{size - 1}")
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1 float, got {capacity}")
        self.tag, self.rank, self.size, self.capacity = tag, rank, size, capacity
        self.timeout_s = timeout_s
        self.directory = shm_dir() if directory is None else directory
        self.slot_bytes = _HEADER + 4 * capacity
        self.file_bytes = _FILE_HEADER + 2 * self.slot_bytes
        self._pids: list[int] = []
        self._waited: list[np.ndarray] = []  # [process] -> [1] int64, nanoseconds waited
        self.calls = 0
        self._maps: list[mmap.mmap] = []
        self._heads: list[list[np.ndarray]] = []  # [process][slot] -> [2] int64 (seq, bytes)
        self._data: list[list[np.ndarray]] = []  # [process][slot] -> [capacity] float32
        self._fence = threading.Lock()

    def path(self, rank: int) -> Path:
        return self.directory / file_name(self.tag, rank)

    def create(self) -> None:
        """Make this process's file: both slots at seq -1 (no call yet)."""
        with open(self.path(self.rank), "xb") as f:
            f.truncate(self.file_bytes)
            f.write(np.asarray([os.getpid(), 0], np.int64).tobytes())
            for s in (0, 1):
                f.seek(self._slot(s))
                f.write(np.full(2, -1, np.int64).tobytes())

    def _slot(self, s: int) -> int:
        """The byte offset of slot ``s`` in a file."""
        return _FILE_HEADER + s * self.slot_bytes

    def attach(self) -> None:
        """Map every process's file (after every process's :meth:`create`)."""
        for r in range(self.size):
            with open(self.path(r), "r+b") as f:
                m = mmap.mmap(f.fileno(), self.file_bytes)
            self._maps.append(m)
            self._pids.append(int(np.ndarray((1,), np.int64, m)[0]))
            self._waited.append(np.ndarray((1,), np.int64, m, offset=8))
            self._heads.append([np.ndarray((2,), np.int64, m, offset=self._slot(s))
                                for s in (0, 1)])
            self._data.append([np.ndarray((self.capacity,), np.float32, m,
                                          offset=self._slot(s) + _HEADER)
                               for s in (0, 1)])

    def unlink(self) -> None:
        """Remove this process's file name (the mappings stay valid)."""
        self.path(self.rank).unlink(missing_ok=True)

    def close(self) -> None:
        self._heads, self._data, self._waited = [], [], []
        for m in self._maps:
            m.close()
        self._maps = []

    def waited_s(self) -> np.ndarray:
        """[P] float64: the seconds each process has waited for its peers in all its calls so
        far (each process's own running total, read from its file)."""
        return np.asarray([int(w[0]) for w in self._waited], np.float64) * 1e-9

    def _barrier(self) -> None:
        """A full memory barrier (a lock round trip) between the data and the seq."""
        with self._fence:
            pass

    def all_gather(self, x: np.ndarray) -> np.ndarray:
        """Every process's ``x`` [n] float32 (the same n everywhere): [P, n], rows by rank."""
        x = np.ascontiguousarray(x, np.float32).reshape(-1)
        n = x.shape[0]
        if n > self.capacity:
            raise ValueError(f"an exchange of {n} floats exceeds the capacity {self.capacity}")
        k, s = self.calls, self.calls % 2
        own_head, own_data = self._heads[self.rank][s], self._data[self.rank][s]
        own_data[:n] = x
        own_head[1] = 4 * n
        self._barrier()
        own_head[0] = k
        out = np.empty((self.size, n), np.float32)
        t0 = time.perf_counter_ns()
        for r in range(self.size):
            head = self._heads[r][s]
            if r != self.rank:
                self._wait(head, k, r)
                self._barrier()
                if int(head[0]) != k or int(head[1]) != 4 * n:
                    raise ExchangeError(
                        f"process {r} is out of step in exchange {k} (seq {int(head[0])}, "
                        f"{int(head[1]) // 4} floats against {n}): the processes made different "
                        "calls")
            out[r] = self._data[r][s][:n]
        self._waited[self.rank][0] += time.perf_counter_ns() - t0
        self.calls = k + 1
        return out

    def _wait(self, head: np.ndarray, k: int, peer: int) -> None:
        """Until ``head``'s seq (a peer's slot) reaches ``k``, or ``timeout_s`` passes."""
        for _ in range(_SPIN):
            if int(head[0]) >= k:
                return
        start = time.monotonic()
        look = start
        while int(head[0]) < k:
            now = time.monotonic()
            if now - look > 1.0:
                look = now
                if not _alive(self._pids[peer]):
                    raise ExchangeError(f"process {peer} (pid {self._pids[peer]}) exited before "
                                        f"exchange {k}")
                if now - start > self.timeout_s:
                    raise ExchangeError(f"process {peer} did not reach exchange {k} within "
                                        f"{self.timeout_s:g} s (it hangs)")
            time.sleep(_SLEEP_S)


def _alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (and is not a zombie) on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1][:1] != "Z"
    except OSError:
        return True
