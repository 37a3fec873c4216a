"""``parkour plot-figures``: the paper's figures from run / ablation directories.

* Fig. 4: the terrain at beta = 0, 0.5, 1 (box 0.02 / 0.235 / 0.45 m), side and top view, with
  the robot's start and the three waypoints (drawn from the env's own box and command code).
* Fig. 5 left: mean curriculum coefficient beta vs training env steps and vs training minutes
  (``time_s``), one line per variant (mean over seeds, band = min / max over seeds).
* Fig. 5 right: success rate vs box height per variant (``eval/height_sweep.json``: the
  trials of all seeds pooled, band = the Wilson 95 % interval of the pooled rate), and the same
  at the DR scale each run reached (``eval/dr-reached/``, ``parkour ablate``; the full-DR file
  for the variants at full DR).
* Fig. 6: success rate vs target speed per variant / run (``eval/velocity_sweep.json``).

Every ``fig*`` function returns a matplotlib ``Figure`` (one line per variant); ``plot_figures``
writes the PNGs.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from parkour.ablation.results import beta_series, parse_run_name  # noqa: E402
from parkour.common import runs as run_files  # noqa: E402
from parkour.common.runs import read_metrics  # noqa: E402
from parkour.task.config import VARIANTS, get_variant  # noqa: E402

LABELS = {"none": "None", "dr": "DR", "rp": "RP", "dr_rp": "DR+RP"}
COLORS = {"none": "tab:gray", "dr": "tab:blue", "rp": "tab:orange", "dr_rp": "tab:green"}
FILES = {
    "fig4": "fig4_terrain.png",
    "fig5_curriculum": "fig5_curriculum.png",
    "fig5_curriculum_time": "fig5_curriculum_vs_time.png",
    "fig5_success": "fig5_success_vs_height.png",
    "fig5_success_reached": "fig5_success_vs_height_dr_reached.png",
    "fig6_velocity": "fig6_success_vs_velocity.png",
}

Runs = dict[str, list[Path]]
SIDE_Z_SCALE = 2.5
"""Vertical exaggeration of Fig. 4's side views."""


def _label(name: str) -> str:
    return LABELS.get(name, name)


def _color(name: str, i: int) -> str:
    return COLORS.get(name, f"C{i % 10}")


# ------------------------------------------------------------------------------------------------
# Finding runs
# ------------------------------------------------------------------------------------------------
def _run_variant(run: Path) -> str:
    """The curriculum variant of a run's ``config.json``
    (``parkour.training.config.load_env_config``:
    an invalid config is a ValueError); the directory name when the run has no config.json."""
    from parkour.training.config import load_env_config

    if not run_files.has_config(run):
        return run.name
    return load_env_config(run).curriculum.variant


def discover_runs(path: str | Path, only: Collection[str] | None = None) -> Runs:
    """``{label: [run dirs]}``: one run dir (label = its variant), or an ablation root whose
    sub-folders ``<variant>-s<seed>`` are grouped by variant (other run folders by name);
    with ``only``, the root's runs of those names (what one ``parkour ablate`` call tabulates:
    another process's run in the same root stays out)."""
    path = Path(path)
    if run_files.has_metrics(path):
        return {_run_variant(path): [path]}
    runs: Runs = {}
    subdirs = sorted(p for p in path.iterdir() if p.is_dir()) if path.is_dir() else []
    for d in subdirs:
        if not run_files.has_metrics(d):
            continue
        parsed = parse_run_name(d.name)
        if only is None or d.name in only:
            runs.setdefault(parsed[0] if parsed else d.name, []).append(d)
    order = {v: i for i, v in enumerate(VARIANTS)}
    return dict(sorted(runs.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])))


def _sweep_rows(run: Path, stem: str, orientation: str, sub: str | None = None) -> list[dict]:
    """The sweep's rows of one orientation; with ``sub`` the file in ``RUN/eval/<sub>/``, or
    the protocol's file when the run's variant keeps the full DR range (the same condition)."""
    path = run_files.sweep_file(run, stem, sub)
    if sub is not None and not path.is_file():
        parsed = parse_run_name(run.name)
        variant = parsed[0] if parsed else _run_variant(run)
        if variant in VARIANTS and not get_variant(variant).scales_dr:
            path = run_files.sweep_file(run, stem)
    if not path.is_file():
        return []
    rows = json.loads(path.read_text())["rows"]
    return [r for r in rows if r["orientation"] == orientation]


# ------------------------------------------------------------------------------------------------
# Figure 5 left: curriculum
# ------------------------------------------------------------------------------------------------
def mean_band(series: Sequence[tuple[np.ndarray, np.ndarray]]
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, mean, min, max) of several (x, y) curves on the first curve's x, cut to the shortest
    one (the others linearly interpolated)."""
    x0 = series[0][0]
    end = min(float(x[-1]) for x, _ in series)
    x = x0[x0 <= end]
    ys = np.stack([np.interp(x, xs, y) for xs, y in series])
    return x, ys.mean(0), ys.min(0), ys.max(0)


def fig5_curriculum(runs: Runs, x_key: str = "env_steps") -> Figure:
    """Mean curriculum coefficient beta vs training env steps (``x_key='time_s'``: vs
    wall-clock minutes of training), one line per variant."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
    scale = 60.0 if x_key == "time_s" else 1.0
    for i, (name, dirs) in enumerate(runs.items()):
        series = [(s[0] / scale, s[1]) for s in (beta_series(read_metrics(d), x_key)
                                                 for d in dirs) if s[0].size]
        if not series:
            continue
        x, mean, lo, hi = mean_band(series)
        c = _color(name, i)
        ax.plot(x, mean, color=c, lw=1.8, label=f"{_label(name)} (n={len(series)})")
        if len(series) > 1:
            ax.fill_between(x, lo, hi, color=c, alpha=0.2, lw=0)
    ax.set_xlabel("training time (min)" if x_key == "time_s" else "training env steps")
    ax.set_ylabel("mean curriculum coefficient β (-)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("Curriculum progress (band: min-max over seeds)")
    ax.grid(alpha=0.3)
    if ax.get_lines():
        ax.legend(loc="lower right")
    return fig


# ------------------------------------------------------------------------------------------------
# Figure 5 right and Figure 6: success rates
# ------------------------------------------------------------------------------------------------
def pooled_rates(tables: Sequence[Sequence[dict]]) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray, np.ndarray]:
    """(rate, Wilson low, Wilson high, trials) per grid point of several runs' sweep rows on one
    grid, their trials pooled: k = sum_i k_i, n = sum_i n_i (the rows' ``successes`` and
    ``trials``; seeds as one population: the band is the trial noise, not the spread between
    seeds)."""
    from parkour.evaluation.tables import wilson_interval

    k = np.sum([[r["successes"] for r in t] for t in tables], axis=0)
    n = np.sum([[r["trials"] for r in t] for t in tables], axis=0)
    ci = np.asarray([wilson_interval(int(a), int(b)) for a, b in zip(k, n, strict=True)])
    return k / n, ci[:, 0], ci[:, 1], n


def _success_figure(runs: Runs, stem: str, x_col: str, xlabel: str, title: str,
                    orientation: str, sub: str | None = None) -> Figure:
    fig, ax = plt.subplots(figsize=(6.4, 4.2), constrained_layout=True)
    for i, (name, dirs) in enumerate(runs.items()):
        tables = [t for t in (_sweep_rows(d, stem, orientation, sub) for d in dirs) if t]
        if not tables:
            continue
        x = np.asarray([r[x_col] for r in tables[0]], float)
        tables = [t for t in tables if [r[x_col] for r in t] == list(x)]  # same grid only
        rate, lo, hi, n = pooled_rates(tables)
        c = _color(name, i)
        ax.plot(x, 100 * rate, "o-", color=c, lw=1.8, ms=4,
                label=f"{_label(name)} (n={len(tables)}, {int(n[0])} trials/pt)")
        ax.fill_between(x, 100 * lo, 100 * hi, color=c, alpha=0.15, lw=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-2, 102)
    band = "Wilson 95 % CI of the trials pooled over seeds"
    ax.set_title(f"{title} ({orientation} orientations)\nband: {band}", fontsize=10)
    ax.grid(alpha=0.3)
    if ax.get_lines():
        ax.legend(loc="upper right", fontsize=8)
    return fig


def fig5_success(runs: Runs, orientation: str = "all", reached: bool = False) -> Figure:
    """Success rate (%) vs box height (m), one line per variant (``eval/height_sweep.json``,
    full DR; ``reached``: at the DR scale each run reached, ``eval/dr-reached/``)."""
    sub = run_files.REACHED_DR_DIR if reached else None
    title = "Success vs box height, " + ("DR scale reached" if reached else "full DR")
    return _success_figure(runs, run_files.HEIGHT_SWEEP, "height_m", "box height (m)", title,
                           orientation, sub)


def fig6_velocity(runs: Runs, orientation: str = "all") -> Figure:
    """Success rate (%) vs target speed (m/s), one line per variant / run."""
    return _success_figure(runs, run_files.VELOCITY_SWEEP, "v_target_mps",
                           "target velocity v_t (m/s)",
                           "Success vs target velocity at a 0.275 m box", orientation)


# ------------------------------------------------------------------------------------------------
# Figure 4: terrain at three curriculum levels
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Scene:
    """One env's layout in metres: box centre / half sizes, start, waypoints."""

    beta: float
    height: float
    half: tuple[float, float]
    start: tuple[float, float]
    waypoints: tuple[tuple[float, float], ...]
    reach_radius: float
    start_height: float
    box: Any = dataclasses.field(repr=False, compare=False)
    """The ``parkour.physics.terrain.Box`` itself (heights come from ``terrain.height_at``)."""


def scene(beta: float, orientation: int = 0) -> Scene:
    """The layout at ``beta`` from the env's own code (``terrain.make_box`` at the mid-range
    sides, ``commands.sample_commands`` with the lateral jitter off)."""
    import jax
    import jax.numpy as jnp

    from parkour.physics import terrain as tr
    from parkour.task import commands as cmd
    from parkour.task.config import EnvConfig

    env = EnvConfig()
    t = env.terrain
    h = float(tr.max_box_height(jnp.asarray(beta), t))
    box = tr.make_box(jnp.asarray(h), jnp.asarray(float(np.mean(t.long_side))),
                      jnp.asarray(float(np.mean(t.short_side))), jnp.asarray(orientation))
    ccfg = dataclasses.replace(env.commands, start_lateral=0.0, waypoint_lateral=0.0)
    c = cmd.sample_commands(jax.random.PRNGKey(0), box, ccfg)
    half, start = np.asarray(box.half), np.asarray(c.start)
    return Scene(
        beta=float(beta), height=h, half=(float(half[0]), float(half[1])),
        start=(float(start[0]), float(start[1])),
        waypoints=tuple((float(w[0]), float(w[1])) for w in np.asarray(c.waypoints)),
        reach_radius=ccfg.reach_radius, start_height=env.start_height, box=box,
    )


def _terrain_z(s: Scene, xy: Sequence[tuple[float, float]]) -> np.ndarray:
    """Terrain height (m) at xy points [n, 2] (``parkour.physics.terrain.height_at``)."""
    import jax.numpy as jnp

    from parkour.physics.terrain import height_at

    return np.asarray(height_at(jnp.asarray(xy, jnp.float32), s.box), float)


def _draw_side(ax: Axes, s: Scene) -> None:
    hx = s.half[0]
    ax.axhline(0.0, color="k", lw=1)
    ax.add_patch(Rectangle((-hx, 0.0), 2 * hx, s.height, color="0.6", ec="k"))
    # robot: trunk (0.38 m x 0.1 m) at the start height, legs to the floor
    x0, z0 = s.start[0], s.start_height
    ax.add_patch(Rectangle((x0 - 0.19, z0 - 0.05), 0.38, 0.1, color="tab:red", alpha=0.8))
    for dx in (-0.17, 0.17):
        ax.plot([x0 + dx, x0 + dx], [0.0, z0 - 0.05], color="tab:red", lw=2)
    wz = _terrain_z(s, s.waypoints)
    pts = [(s.start[0], 0.0)] + [(w[0], float(z)) for w, z in zip(s.waypoints, wz, strict=True)]
    ax.plot(*zip(*pts, strict=True), "k:", lw=1)
    for k, (x, z) in enumerate(pts[1:], 1):
        ax.plot(x, z + 0.02, "b*", ms=11)
        ax.annotate(f"w{k}", (x, z + 0.02), textcoords="offset points", xytext=(4, 6))
    ax.set_xlim(-2.3, 2.5)
    ax.set_ylim(-0.05, 0.75)
    ax.set_aspect(SIDE_Z_SCALE)
    ax.set_xlabel("x (m)")
    ax.set_ylabel(f"z (m, drawn {SIDE_Z_SCALE:g}x)")


def _draw_top(ax: Axes, s: Scene) -> None:
    hx, hy = s.half
    ax.add_patch(Rectangle((-3.0, -3.0), 6.0, 6.0, fill=False, ec="k", lw=1))
    ax.add_patch(Rectangle((-hx, -hy), 2 * hx, 2 * hy, color="0.6", ec="k"))
    ax.add_patch(Rectangle((s.start[0] - 0.19, s.start[1] - 0.1), 0.38, 0.2, color="tab:red",
                           alpha=0.8))
    pts = [s.start, *s.waypoints]
    ax.plot(*zip(*pts, strict=True), "k:", lw=1)
    for k, w in enumerate(s.waypoints, 1):
        ax.add_patch(Circle(w, s.reach_radius, fill=False, ec="b", ls="--"))
        ax.plot(*w, "b*", ms=11)
        ax.annotate(f"w{k}", w, textcoords="offset points", xytext=(4, 6))
    ax.set_xlim(-3.1, 3.1)
    ax.set_ylim(-3.1, 3.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def fig4_terrain(betas: Sequence[float] = (0.0, 0.5, 1.0), orientation: int = 0) -> Figure:
    """Side (x-z) and top (x-y) views of the arena at each beta: box, robot start (red),
    waypoints w1-w3 (blue stars, dashed: reach radius)."""
    fig, axes = plt.subplots(2, len(betas), figsize=(4.6 * len(betas), 7.0),
                             constrained_layout=True, squeeze=False,
                             gridspec_kw={"height_ratios": [1.0, 1.3]})
    for j, b in enumerate(betas):
        s = scene(b, orientation)
        _draw_side(axes[0, j], s)
        _draw_top(axes[1, j], s)
        axes[0, j].set_title(f"β = {b:.1f}: box height {s.height:.3f} m (side view)")
        axes[1, j].set_title("top view (6 m x 6 m arena)")
    name = "width (hurdle)" if orientation == 0 else "length"
    fig.suptitle(f"Training terrain at curriculum coefficients β, {name} orientation")
    return fig


# ------------------------------------------------------------------------------------------------
# Writing
# ------------------------------------------------------------------------------------------------
def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _has(runs: Runs, stem: str, sub: str | None = None) -> bool:
    return any(run_files.sweep_file(d, stem, sub).is_file() for ds in runs.values() for d in ds)


def plot_arms(arms: Runs, out: str | Path, files: dict[str, str]) -> list[Path]:
    """``parkour compare``'s figures of arms ``{label: [run dirs]}``: beta vs env steps and vs
    training minutes (``files['env_steps']``, ``files['time_s']``) and, when any run has one,
    success vs box height at full DR (``files['height']``) in ``out``; returns the paths."""
    out = Path(out)
    written = [_save(fig5_curriculum(arms, x), out / files[x]) for x in ("env_steps", "time_s")]
    if _has(arms, run_files.HEIGHT_SWEEP):
        written.append(_save(fig5_success(arms), out / files["height"]))
    return written


def plot_figures(path: str | Path | None, out: str | Path | None = None,
                 only: Collection[str] | None = None) -> list[Path]:
    """Write Fig. 4 and, for the runs under ``path`` (named in ``only``, default all), every
    figure that has data; returns the PNG paths. ``out`` defaults to ``path/figures``
    (``figures`` without a path)."""
    out = Path(out) if out is not None else (Path(path) / "figures" if path else Path("figures"))
    written = [_save(fig4_terrain(), out / FILES["fig4"])]
    if path is None:
        return written
    runs = discover_runs(path, only)
    if not runs:
        raise FileNotFoundError(f"no training runs (metrics.jsonl) in or under {path}")
    written.append(_save(fig5_curriculum(runs), out / FILES["fig5_curriculum"]))
    written.append(_save(fig5_curriculum(runs, "time_s"), out / FILES["fig5_curriculum_time"]))
    if _has(runs, run_files.HEIGHT_SWEEP):
        written.append(_save(fig5_success(runs), out / FILES["fig5_success"]))
    if _has(runs, run_files.HEIGHT_SWEEP, run_files.REACHED_DR_DIR):
        written.append(_save(fig5_success(runs, reached=True),
                             out / FILES["fig5_success_reached"]))
    if _has(runs, run_files.VELOCITY_SWEEP):
        written.append(_save(fig6_velocity(runs), out / FILES["fig6_velocity"]))
    return written
