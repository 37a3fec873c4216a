"""parkour.common.heap: the trim period (default, environment, bad values), the trimmer's
clock, and glibc's real ``malloc_trim`` handing freed pages back (resident memory read from
/proc/self/statm)."""

import os
import subprocess
import sys

import pytest

from parkour.common import heap


def test_period_default_environment_and_bad_values() -> None:
    assert heap.trim_period_s({}) == heap.TRIM_EVERY_S == 0.0  # off unless asked for
    assert heap.trim_period_s({heap.TRIM_ENV: "2.5"}) == 2.5
    assert heap.trim_period_s({heap.TRIM_ENV: "0"}) == 0.0
    assert heap.trim_period_s({heap.TRIM_ENV: " "}) == heap.TRIM_EVERY_S
    for bad in ("-1", "nan", "ten"):
        with pytest.raises(ValueError, match=f"PARKOUR_HEAP_TRIM_S={bad!r}"):
            heap.trim_period_s({heap.TRIM_ENV: bad})


def test_trims_once_per_period_on_its_clock() -> None:
    """Period 10 s, calls at t = 0 (starts the clock), 4, 9.9, 10 (trim), 15, 21 (trim), 30:
    two trims; period 0 never trims."""
    now = [0.0]
    calls = []
    trimmer = heap.HeapTrimmer(10.0, trim=lambda: calls.append(now[0]) or 1,
                               clock=lambda: now[0])
    did = []
    for t in (0.0, 4.0, 9.9, 10.0, 15.0, 21.0, 30.0):
        now[0] = t
        did.append(trimmer())
    assert did == [False, False, False, True, False, True, False]
    assert calls == [10.0, 21.0] and trimmer.count == 2
    off = heap.HeapTrimmer(0.0, trim=lambda: calls.append(-1.0) or 1, clock=lambda: now[0])
    assert not any(off() for _ in range(3)) and calls == [10.0, 21.0]


RELEASE = """
import ctypes, os, sys
sys.path.insert(0, {src!r})
from parkour.common.heap import glibc_malloc_trim
libc = ctypes.CDLL(None)
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
libc.mallopt(-1, 1 << 30)  # M_TRIM_THRESHOLD: free() itself never shrinks the heap
page = os.sysconf("SC_PAGE_SIZE")
rss = lambda: int(open("/proc/self/statm").read().split()[1]) * page
blocks = [libc.malloc(4096) for _ in range(50_000)]  # ~200 MB below the mmap threshold
for b in blocks:
    ctypes.memset(b, 1, 4096)
keep = libc.malloc(4096)  # the heap's top stays in use: only a trim returns the pages below
before = rss()
for b in blocks:
    libc.free(b)
freed = rss()
released = glibc_malloc_trim()()
print(before, freed, rss(), released)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux") or heap.glibc_malloc_trim() is None,
                    reason="glibc's malloc_trim")
def test_glibc_trim_hands_freed_pages_back() -> None:
    """~200 MB in 4 KB blocks, freed with the heap's top still in use: resident memory stays
    (free does not trim), and malloc_trim(0) returns >= 150 MB and says it released memory."""
    src = os.path.join(os.path.dirname(heap.__file__), "..", "..")
    out = subprocess.run([sys.executable, "-c", RELEASE.format(src=os.path.abspath(src))],
                         capture_output=True, text=True, check=True, timeout=60).stdout
    before, freed, after, released = (int(v) for v in out.split())
    assert freed > before - 20e6  # freeing alone kept the pages
    assert freed - after >= 150e6 and released == 1
