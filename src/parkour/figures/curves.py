"""Plots of runs: training curves from ``metrics.jsonl`` (one run, or several overlaid)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from parkour.common.runs import CURVES_FILE, read_metrics  # noqa: E402
from parkour.common.stats import rate_per_episode, smooth  # noqa: E402

COMPARE_CURVES: tuple[tuple[str, str], ...] = (
    ("train/episode_return", "episode return"),
    ("train/episode_length", "episode length (steps)"),
    ("curriculum/beta_mean", "mean beta over the envs"),
    ("episode/success", "successes per env-step"),
    ("losses/approx_kl", "approx KL of the update"),
    ("reward/tracking", "tracking reward per step"),
)


def upto(rows: Sequence[dict], max_env_steps: int | None) -> list[dict]:
    """The rows at ``env_steps <= max_env_steps`` (all of them for None): runs of different
    lengths compared over their common budget."""
    return [r for r in rows if max_env_steps is None or r.get("env_steps", 0) <= max_env_steps]


def plot_compare(
    run_dirs: Sequence[str | Path], out: str | Path, window: int = 20,
    curves: Sequence[tuple[str, str]] = COMPARE_CURVES, max_env_steps: int | None = None,
) -> Path:
    """Several runs overlaid, curve by curve, against env steps (trailing mean over
    ``window`` iterations; rows up to ``max_env_steps``); returns the PNG path."""
    runs = [(Path(r).name, upto(read_metrics(r), max_env_steps)) for r in run_dirs]
    ncol = 3
    nrow = -(-len(curves) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 3.6 * nrow), constrained_layout=True)
    for ax, (key, label) in zip(np.ravel(axes), curves, strict=False):
        for name, rows in runs:
            _line(ax, rows, key, name, window)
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


def plot_beta_study(run_dirs: Sequence[str | Path], out: str | Path,
                    max_env_steps: int | None = None) -> Path:
    """Mean and max curriculum beta of several runs against env steps and against wall-clock
    hours (``time_s``: training time since the run's start, resumes included), so levers that
    trade speed for sample efficiency compare on both axes (rows up to ``max_env_steps``);
    returns the PNG path."""
    runs = [(Path(r).name, upto(read_metrics(r), max_env_steps)) for r in run_dirs]
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5), constrained_layout=True)
    for row, (key, what) in enumerate((("curriculum/beta_mean", "mean beta"),
                                       ("curriculum/beta_max", "max beta"))):
        for col, (xkey, xlabel, scale) in enumerate((("env_steps", "env steps", 1.0),
                                                     ("time_s", "wall-clock hours", 3600.0))):
            ax = axes[row, col]
            for name, rows in runs:
                _line(ax, rows, key, name, x_key=xkey, x_scale=scale)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(what)
            ax.grid(alpha=0.3)
    if axes[0, 0].get_legend_handles_labels()[0]:  # no line when no run logged beta yet
        axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"curriculum beta of {len(runs)} runs (0.02 + 0.43 beta m boxes)")
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def beta_histogram_over_time(rows: Sequence[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(env steps [T], share of envs per beta bin [B, T]) from ``curriculum/beta_hist/<k>``."""
    bins = sorted(int(k.rsplit("/", 1)[1]) for k in (rows[-1] if rows else {})
                  if k.startswith("curriculum/beta_hist/"))
    rows = [r for r in rows if all(f"curriculum/beta_hist/{k}" in r for k in bins)]
    if not bins or not rows:
        return np.zeros(0), np.zeros((0, 0))
    x = np.asarray([r["env_steps"] for r in rows], np.float64)
    h = np.asarray([[r[f"curriculum/beta_hist/{k}"] for r in rows] for k in bins], np.float64)
    return x, h


def _line(ax: plt.Axes, rows: Sequence[dict], key: str, label: str, window: int = 1,
          x_key: str = "env_steps", x_scale: float = 1.0) -> bool:
    """Plot ``key`` of the rows that log it against ``x_key / x_scale`` (trailing mean over
    ``window`` rows); False when no row logs it."""
    pts = [(r[x_key] / x_scale, r[key]) for r in rows
           if r.get(key) is not None and r.get(x_key) is not None]
    if not pts:
        return False
    x, y = zip(*pts, strict=True)
    ax.plot(x, smooth(y, window), lw=1.4, label=label)
    return True


def plot_curves(run_dir: str | Path, out: str | Path | None = None, window: int = 20) -> Path:
    """The main training curves against env steps; returns the PNG path. Panels: episode
    return, tracking reward per step, mean / max beta, success and fall rate per finished
    episode (trailing ``window`` iterations), promotions / demotions per gated episode, and
    the histogram of beta over the envs over time."""
    rows = read_metrics(run_dir)
    out = Path(out) if out is not None else Path(run_dir) / CURVES_FILE
    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5), constrained_layout=True)
    (a_ret, a_trk, a_beta), (a_rate, a_cur, a_hist) = axes
    panels: list[tuple[plt.Axes, str, bool]] = []
    panels.append((a_ret, "episode return", _line(a_ret, rows, "train/episode_return", "")))
    panels.append((a_trk, "tracking reward per step",
                   _line(a_trk, rows, "reward/tracking", "")))
    ok = _line(a_beta, rows, "curriculum/beta_mean", "mean")
    ok |= _line(a_beta, rows, "curriculum/beta_max", "max")
    panels.append((a_beta, "curriculum beta over the envs", ok))
    ok = False
    for ev, label in (("episode/success_count", "success"), ("episode/fall_count", "fall"),
                      ("episode/touched_count", "trunk touched box")):
        x, y = rate_per_episode(rows, ev, window)
        if x.size:
            a_rate.plot(x, y, lw=1.4, label=label)
            ok = True
    panels.append((a_rate, f"per finished episode ({window}-iteration window)", ok))
    ok = False
    for ev, label in (("curriculum/promoted_count", "promoted"),
                      ("curriculum/demoted_count", "demoted")):
        x, y = rate_per_episode(rows, ev, window, per="curriculum/gated_count")
        if x.size:
            a_cur.plot(x, y, lw=1.4, label=label)
            ok = True
    panels.append((a_cur, "per gated episode (eq. 4 / 5)", ok))
    x, h = beta_histogram_over_time(rows)
    if x.size:
        nb = h.shape[0]
        lo, hi = float(x[0]), float(x[-1])
        if hi <= lo:  # one logged row: a column of unit width instead of a singular axis
            lo, hi = lo - 0.5, hi + 0.5
        a_hist.imshow(h, aspect="auto", origin="lower", cmap="viridis", vmin=0.0, vmax=1.0,
                      extent=(lo, hi, 0.0, 1.0), interpolation="nearest")
        a_hist.set_ylabel(f"beta ({nb} bins)")
    panels.append((a_hist, "share of envs per beta bin", bool(x.size)))
    for ax, title, drawn in panels:
        if not drawn:
            ax.text(0.5, 0.5, "not logged", ha="center", transform=ax.transAxes)
        elif any(ax.get_legend_handles_labels()[1]):
            ax.legend(fontsize=8)
        ax.set_xlabel("env steps")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    fig.suptitle(f"training curves: {Path(run_dir).name}")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
