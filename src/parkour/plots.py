"""Plots of a run: training curves from ``metrics.jsonl``."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

CURVES: tuple[tuple[str, str], ...] = (
    ("train/episode_return", "episode return"),
    ("reward/tracking", "tracking reward per step"),
    ("curriculum/beta", "mean curriculum beta"),
    ("episode/success", "successes per env-step"),
)


def read_metrics(run_dir: str | Path) -> list[dict]:
    """The rows of ``metrics.jsonl``; a missing file is a FileNotFoundError naming the run."""
    path = Path(run_dir) / "metrics.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: is {run_dir} a training run directory?")
    rows = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as err:
                raise ValueError(f"{path}:{i} is not valid JSON: {err}") from err
    return rows


def plot_curves(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Plot the main training curves against env steps; returns the PNG path."""
    rows = read_metrics(run_dir)
    out = Path(out) if out is not None else Path(run_dir) / "curves.png"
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
