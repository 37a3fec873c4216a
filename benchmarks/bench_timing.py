"""Timing helper shared by the benchmark scripts (imported from their own folder)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import jax


def time_calls(compiled: Callable, carry: Any, repeats: int) -> tuple[Any, list[float]]:
    """One warm-up call, then ``repeats`` timed calls of ``carry = compiled(carry)``.

    Returns the last carry and the wall times (s), each measured to ``block_until_ready``.
    """
    carry = jax.block_until_ready(compiled(carry))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        carry = jax.block_until_ready(compiled(carry))
        times.append(time.perf_counter() - t0)
    return carry, times
