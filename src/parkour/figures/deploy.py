"""``parkour plot`` of a ``parkour deploy`` log (:mod:`parkour.deploy.log`): joint tracking
(measured q and the target, 12 joints), the mocap pose age, the loop timing; the phases
shaded, the faults marked."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from parkour.common.runs import DEPLOY_PLOT  # noqa: E402
from parkour.deploy.log import DeployRecord, read_deploy_log  # noqa: E402
from parkour.robot import go2  # noqa: E402

PHASE_COLOURS = {"STAND_UP": "#dde8f5", "WAIT_START": "#eeeeee", "RUN": "#e3f3e0",
                 "HOLD": "#fff1c9", "LIE_DOWN": "#dde8f5", "DONE": "#f0e6f5",
                 "DAMP": "#f8d7d7"}


def is_deploy_log(path: str | Path) -> bool:
    """Whether ``path`` is a deploy log (a ``.jsonl`` file whose first line is its header)
    or a folder holding :data:`~parkour.common.runs.DEPLOY_LOG`."""
    from parkour.common.runs import DEPLOY_LOG
    from parkour.deploy.log import FORMAT

    p = Path(path)
    if p.is_dir():
        return (p / DEPLOY_LOG).is_file()
    if p.suffix != ".jsonl" or not p.is_file():
        return False
    with open(p) as f:
        first = f.readline()
    try:
        return bool(json.loads(first).get("format") == FORMAT)
    except (json.JSONDecodeError, AttributeError):
        return False


def _shade(ax: plt.Axes, rec: DeployRecord) -> None:
    t = rec.steps["t"]
    phases = rec.phases
    start = 0
    for i in range(1, len(phases) + 1):
        if i == len(phases) or phases[i] != phases[start]:
            end = t[i] if i < len(phases) else t[-1]
            ax.axvspan(t[start], end, color=PHASE_COLOURS.get(phases[start], "white"), lw=0)
            start = i
    for f in rec.faults:
        ax.axvline(f["t"], color="#c0392b", lw=0.8, ls="--")


def plot_deploy_log(path: str | Path, out: str | Path | None = None) -> Path:
    """The PNG (default: :data:`DEPLOY_PLOT` beside the log); returns its path."""
    rec = read_deploy_log(path)
    if not rec.phases:
        raise ValueError(f"{rec.path} holds no control steps")
    out = Path(out) if out is not None else rec.path.parent / DEPLOY_PLOT
    t, s = rec.steps["t"], rec.steps
    fig = plt.figure(figsize=(16, 12), constrained_layout=True)
    grid = fig.add_gridspec(5, 4)
    for j, name in enumerate(go2.JOINT_NAMES):
        ax = fig.add_subplot(grid[j % 3, j // 3])
        _shade(ax, rec)
        ax.plot(t, s["q"][:, j], lw=1.2, label="q")
        ax.plot(t, s["q_target"][:, j], lw=1.0, ls="--", label="target")
        ax.set_title(name.removesuffix("_joint"), fontsize=9)
        if j == 0:
            ax.legend(fontsize=8)
    ax_age = fig.add_subplot(grid[3, :])
    _shade(ax_age, rec)
    ax_age.plot(t, s["pose_age_ms"], lw=1.2, color="#8e44ad")
    ax_age.set_ylabel("mocap pose age (ms)")
    ax_t = fig.add_subplot(grid[4, :], sharex=ax_age)
    _shade(ax_t, rec)
    ax_t.plot(t, s["work_ms"], lw=1.0, color="#2c3e50", label="tick computation")
    dt_ms = 1e3 * float(rec.header.get("control_dt", 0.02))
    ax_t.axhline(dt_ms, color="#c0392b", lw=0.8, label=f"{dt_ms:g} ms period")
    late = np.nan_to_num(s["overrun"]) > 0
    ax_t.plot(t[late], s["work_ms"][late], "x", color="#c0392b", label="overrun")
    ax_t.set_ylabel("loop time (ms)")
    ax_t.set_xlabel("time (s)")
    ax_t.legend(fontsize=8, loc="upper right")
    summary = rec.summary or {}
    fig.suptitle(f"{rec.path.parent.name}: {summary.get('reason', 'no summary (cut off)')}, "
                 f"{summary.get('overruns', '?')} overruns; shading: phases "
                 "(green RUN, yellow HOLD, red DAMP); dashed red: faults")
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
