"""Hand the C heap's free pages back every few seconds (glibc ``malloc_trim(0)``): an opt-in
experiment, off by default.

Why it exists (docs/results.md, "The slower half"): in a ``--workers 2`` run process 1 spent
12-16 % of its time in glibc's ``_int_malloc`` (XLA's CPU worker threads allocate and free tens
of thousands of blocks a second) and process 0 under 1 %, and process 0, which alone writes
TensorBoard events, called ``malloc_trim(0)`` ~7 times a minute (protobuf's upb arena trims
when an event is freed), process 1 never. Whether the trims are the cause is not shown: one
trim by hand in process 1 left its share unchanged, and in 100-iteration runs
(``benchmarks/whole_machine.py --cases workers workers_trimmed``) trimming every 10 s was no
faster (within this VM's round-to-round spread). So the period defaults to 0 (never);
``PARKOUR_HEAP_TRIM_S=10`` (:data:`TRIM_ENV`) makes every training process trim at most once
every 10 s, from the host loop between dispatches. A trim changes no number a run computes.
Off glibc (macOS, musl) there is nothing to call and nothing happens.
"""

from __future__ import annotations

import ctypes
import os
import sys
import time
from collections.abc import Callable

TRIM_EVERY_S = 0.0
"""Default seconds between two trims of one process: 0, never (an experiment; see above)."""
TRIM_ENV = "PARKOUR_HEAP_TRIM_S"


def glibc_malloc_trim() -> Callable[[], int] | None:
    """``malloc_trim(0)`` of this process's C library (returns 1 if memory was released), or
    None where the library has none (not Linux, or not glibc)."""
    if not sys.platform.startswith("linux"):
        return None
    fn = getattr(ctypes.CDLL(None), "malloc_trim", None)
    if fn is None:
        return None
    fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return lambda: int(fn(0))


def trim_period_s(environ: dict[str, str] | os._Environ[str] = os.environ) -> float:
    """The trim period: ``PARKOUR_HEAP_TRIM_S`` if set (seconds >= 0; 0 = never), else
    :data:`TRIM_EVERY_S` (0). A value that is not a number >= 0 is a ValueError naming it."""
    raw = environ.get(TRIM_ENV)
    if raw is None or raw.strip() == "":
        return TRIM_EVERY_S
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not value >= 0.0:  # also NaN
        raise ValueError(f"{TRIM_ENV}={raw!r}: expected seconds >= 0 between heap trims "
                         "(0 turns them off)")
    return value


class HeapTrimmer:
    """``trimmer()`` trims the heap when ``every_s`` seconds have passed since the last trim
    (the first call only starts the clock) and says whether it did; never when ``every_s`` is
    0 or there is no ``malloc_trim``."""

    def __init__(self, every_s: float | None = None,
                 trim: Callable[[], int] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.every_s = trim_period_s() if every_s is None else every_s
        self._trim = glibc_malloc_trim() if trim is None else trim
        self._clock = clock
        self._last: float | None = None
        self.count = 0  # trims made

    def __call__(self) -> bool:
        if self.every_s <= 0 or self._trim is None:
            return False
        now = self._clock()
        if self._last is None:
            self._last = now
            return False
        if now - self._last < self.every_s:
            return False
        self._trim()
        self._last, self.count = now, self.count + 1
        return True
