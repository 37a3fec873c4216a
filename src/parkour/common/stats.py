"""Trailing means of training metrics (per iteration and per episode), which the training
curves and the ablation table share. numpy only."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def smooth(y: Sequence[float] | np.ndarray, window: int) -> np.ndarray:
    """Trailing mean: out[i] = mean(y[max(0, i - window + 1) .. i])."""
    v = np.asarray(y, np.float64)
    c = np.concatenate([[0.0], np.cumsum(v)])  # c[j] = sum(v[:j])
    i = np.arange(1, len(v) + 1)
    k = np.minimum(i, window)
    return (c[i] - c[i - k]) / k


def rate_per_episode(rows: Sequence[dict], event: str, window: int,
                     per: str = "episode/done_count") -> tuple[np.ndarray, np.ndarray]:
    """(env steps, events per finished episode) over a trailing window of ``window``
    iterations: sum(event counts) / sum(episode counts) (the ``<name>_count`` columns the
    trainer logs); rows without both columns are skipped, windows without an episode are NaN."""
    pts = [(r["env_steps"], r[event], r[per]) for r in rows
           if r.get(event) is not None and r.get(per) is not None]
    if not pts:
        return np.zeros(0), np.zeros(0)
    x, ev, n = (np.asarray(v, np.float64) for v in zip(*pts, strict=True))
    ev_s, n_s = smooth(ev, window), smooth(n, window)  # same divisor: their ratio is the rate
    with np.errstate(invalid="ignore", divide="ignore"):
        return x, np.where(n_s > 0, ev_s / n_s, np.nan)
