"""Plots of runs: training curves from ``metrics.jsonl`` (one run, or several overlaid)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from parkour.runs import CURVES_FILE, read_metrics  # noqa: E402

CURVES: tuple[tuple[str, str], ...] = (
    ("train/episode_return", "episode return"),
    ("reward/tracking", "tracking reward per step"),
    ("curriculum/beta", "mean curriculum beta"),
    ("episode/success", "successes per env-step"),
)


COMPARE_CURVES: tuple[tuple[str, str], ...] = (
    ("train/episode_return", "episode return"),
    ("train/episode_length", "episode length (steps)"),
    ("curriculum/beta_mean", "mean beta over the envs"),
    ("episode/success", "successes per env-step"),
    ("losses/approx_kl", "approx KL of the update"),
    ("reward/tracking", "tracking reward per step"),
)


def smooth(y: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean: out[i] = mean(y[max(0, i - window + 1) .. i])."""
    v = np.asarray(y, np.float64)
    c = np.concatenate([[0.0], np.cumsum(v)])  # c[j] = sum(v[:j])
    i = np.arange(1, len(v) + 1)
    k = np.minimum(i, window)
    return (c[i] - c[i - k]) / k


def plot_compare(
    run_dirs: Sequence[str | Path], out: str | Path, window: int = 20,
    curves: Sequence[tuple[str, str]] = COMPARE_CURVES,
) -> Path:
    """Several runs overlaid, curve by curve, against env steps (trailing mean over
    ``window`` iterations); returns the PNG path."""
    runs = [(Path(r).name, read_metrics(r)) for r in run_dirs]
    ncol = 3
    nrow = -(-len(curves) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 3.6 * nrow), constrained_layout=True)
    for ax, (key, label) in zip(np.ravel(axes), curves, strict=False):
        for name, rows in runs:
            pts = [(r["env_steps"], r[key]) for r in rows if r.get(key) is not None]
            if pts:
                x, y = zip(*pts, strict=True)
                ax.plot(x, smooth(y, window), lw=1.4, label=name)
        ax.set_xlabel("env steps")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    np.ravel(axes)[0].legend(fontsize=8)
    for ax in np.ravel(axes)[len(curves):]:
        ax.axis("off")
    fig.suptitle(f"{len(runs)} runs, trailing mean over {window} iterations")
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_curves(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Plot the main training curves against env steps; returns the PNG path."""
    rows = read_metrics(run_dir)
    out = Path(out) if out is not None else Path(run_dir) / CURVES_FILE
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), constrained_layout=True)
    for ax, (key, label) in zip(axes.ravel(), CURVES, strict=True):
        pts = [(r["env_steps"], r[key]) for r in rows if key in r and r[key] is not None]
        if pts:
            x, y = zip(*pts, strict=True)
            ax.plot(x, y, lw=1.5)
        else:
            ax.text(0.5, 0.5, f"no '{key}' logged", ha="center", transform=ax.transAxes)
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.set_title(key)
        ax.grid(alpha=0.3)
    fig.suptitle(f"training curves: {Path(run_dir).name}")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
