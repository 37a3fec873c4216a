"""The cores this process may use, and their split between processes (``parkour ablate --jobs
N``, ``parkour train --workers N``)."""

from __future__ import annotations

import os
from collections.abc import Sequence


def allowed_cores() -> list[int]:
    """The cores this process may run on (all of ``os.cpu_count()`` off Linux)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return list(range(os.cpu_count() or 1))


def core_sets(jobs: int, cores: Sequence[int], flag: str = "--jobs") -> list[tuple[int, ...]]:
    """``cores`` split into ``jobs`` disjoint contiguous sets, sizes differing by at most one
    (5 cores, 2 jobs: (0, 1, 2), (3, 4)); fewer than one, or more jobs than cores, is a
    ValueError naming ``flag``."""
    if jobs < 1:
        raise ValueError(f"{flag} must be >= 1, got {jobs}")
    if jobs > len(cores):
        raise ValueError(f"{flag} {jobs} exceeds the {len(cores)} cores this process may use "
                         f"({list(cores)}): each process needs a core of its own")
    base, extra = divmod(len(cores), jobs)
    out, start = [], 0
    for j in range(jobs):
        n = base + (1 if j < extra else 0)
        out.append(tuple(cores[start:start + n]))
        start += n
    return out
