"""``parkour compare``: groups of runs ("arms": a lever and its baseline, or the outlook's level
counts) side by side at an equal env-step budget, with intervals over seeds (pure but for
reading the runs' files).

Each arm is a label and its run directories (one per seed). Every run's rows are cut at the
common budget B (default: the smallest last ``env_steps`` of all runs, so no arm is read
further than another), and per arm, over its seeds:

* final beta: the mean of ``curriculum/beta`` over the last ``last_rows`` rows up to B;
* env steps to each beta threshold (first row at or above it, up to B);
* beta at wall-clock marks (``time_s``, linear between rows; none when a run stopped earlier);
* mean success over the full-DR height sweep (``eval/height_sweep.json``, when it exists and
  its policy was trained to the budget: :data:`BUDGET_SLACK`).

Every arm after the first is set against the first (the reference): the difference of mean
final beta, b - a, with Welch's 95 % interval over seeds
(:func:`parkour.ablation.contrasts.welch`), its relative change b / a - 1, and the same for
the mean success; "better" / "worse" when the interval excludes 0, "undecided" otherwise.
"""

from __future__ import annotations

import glob
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from parkour.ablation.contrasts import welch
from parkour.ablation.results import (
    beta_series,
    final_beta,
    first_reach,
    fmt_steps,
    mean_success,
    spread,
)
from parkour.common import runs as run_files

Arms = dict[str, list[Path]]


def parse_arm(spec: str) -> tuple[str, list[Path]]:
    """``LABEL=PATH[,PATH...]`` (each PATH a run directory or a glob of them, sorted) ->
    (label, run dirs); a ValueError naming what is wrong."""
    label, sep, paths = spec.partition("=")
    label = label.strip()
    if not sep or not label or not paths.strip():
        raise ValueError(f"arm {spec!r}: write LABEL=RUN_DIR[,RUN_DIR...] (globs allowed)")
    dirs: list[Path] = []
    for part in (p.strip() for p in paths.split(",") if p.strip()):
        hits = sorted(glob.glob(part)) if glob.has_magic(part) else [part]
        if not hits:
            raise ValueError(f"arm {label!r}: {part!r} matches no directory")
        for h in hits:
            if not run_files.has_metrics(Path(h)):
                raise ValueError(f"arm {label!r}: {h} is not a run directory (no "
                                 f"{run_files.METRICS_FILE})")
            dirs.append(Path(h))
    if len(set(dirs)) != len(dirs):
        raise ValueError(f"arm {label!r} names a run twice")
    return label, dirs


def parse_arms(specs: Sequence[str]) -> Arms:
    """Every ``LABEL=PATHS`` spec (:func:`parse_arm`), in order; labels unique."""
    arms: Arms = {}
    for spec in specs:
        label, dirs = parse_arm(spec)
        if label in arms:
            raise ValueError(f"arm {label!r} is given twice")
        arms[label] = dirs
    if not arms:
        raise ValueError("give at least one arm: LABEL=RUN_DIR[,RUN_DIR...]")
    return arms


def last_env_steps(rows: Sequence[dict[str, Any]]) -> int:
    """The largest ``env_steps`` of a run's beta rows (0 without any)."""
    steps, _ = beta_series(rows)
    return int(steps[-1]) if steps.size else 0


def beta_at_minute(rows: Sequence[dict[str, Any]], minute: float) -> float | None:
    """Mean beta at ``minute`` minutes of training time (``time_s``), linear between rows;
    None when the run's rows end before it."""
    t, beta = beta_series(rows, "time_s")
    if t.size == 0 or t[-1] < 60.0 * minute:
        return None
    return float(np.interp(60.0 * minute, t, beta))


def run_summary(rows: Sequence[dict[str, Any]], budget: int, thresholds: Sequence[float],
                minutes: Sequence[float], last_rows: int) -> dict[str, Any]:
    """One run's numbers over its rows at ``env_steps <= budget`` (module docstring)."""
    cut = [r for r in rows if r.get("env_steps", 0) <= budget]
    steps, beta = beta_series(cut)
    t, _ = beta_series(cut, "time_s")
    return {"env_steps": int(steps[-1]) if steps.size else 0,
            "minutes": float(t[-1] / 60.0) if t.size else None,
            "final_beta": final_beta(cut, last_rows),
            "reach_steps": {f"{x:g}": first_reach(steps, beta, x) for x in thresholds},
            "beta_at_minutes": {f"{m:g}": beta_at_minute(cut, m) for m in minutes}}


BUDGET_SLACK = 0.01
"""A run's full-DR sweep counts when its policy was trained to at most (1 + this) x the
budget (runs of different batch sizes end a part of an iteration apart)."""


def _success(run: Path, budget: int) -> float | None:
    """The mean full-DR success of the run's height sweep; None without one, or when its
    policy was trained further than the budget (a later policy than the rows read)."""
    path = run_files.sweep_file(run, run_files.HEIGHT_SWEEP)
    if not path.is_file():
        return None
    sweep = json.loads(path.read_text())
    trained = sweep.get("protocol", {}).get("env_steps_trained")
    if trained is None or trained > (1.0 + BUDGET_SLACK) * budget:
        return None
    return mean_success(sweep)


def contrast(ref: Sequence[float], arm: Sequence[float]) -> dict[str, Any] | None:
    """mean(arm) - mean(ref) with Welch's interval, the relative change mean(arm) / mean(ref)
    - 1 (None when mean(ref) is 0) and the verdict; None without two values on each side."""
    w = welch(ref, arm)
    if w is None:
        return None
    base = float(np.mean(ref))
    verdict = "better" if w["low"] > 0 else "worse" if w["high"] < 0 else "undecided"
    return {**w, "relative": float(np.mean(arm)) / base - 1.0 if base else None,
            "verdict": verdict}


def compare_arms(arms: Arms, thresholds: Sequence[float] = (0.25, 0.5),
                 minutes: Sequence[float] = (), last_rows: int = 10,
                 max_env_steps: int | None = None) -> dict[str, Any]:
    """The comparison of :func:`parse_arms`'s arms (module docstring)."""
    rows = {run: run_files.read_metrics_or_empty(run) for dirs in arms.values() for run in dirs}
    common = min(last_env_steps(r) for r in rows.values())
    budget = common if max_env_steps is None else min(common, max_env_steps)
    out: dict[str, Any] = {"budget_env_steps": budget, "thresholds": list(thresholds),
                           "minutes": list(minutes), "last_rows": last_rows, "arms": {}}
    for label, dirs in arms.items():
        runs = {str(d): {**run_summary(rows[d], budget, thresholds, minutes, last_rows),
                         "mean_success": _success(d, budget)} for d in dirs}
        finals = [s["final_beta"] for s in runs.values() if s["final_beta"] is not None]
        succ = [s["mean_success"] for s in runs.values() if s["mean_success"] is not None]
        out["arms"][label] = {"runs": runs, "final_beta": spread(finals),
                              "mean_success": spread(succ)}
    ref_label = next(iter(arms))
    ref = out["arms"][ref_label]
    for label, arm in out["arms"].items():
        if label != ref_label:
            arm["vs_reference"] = {key: contrast(_values(ref, key), _values(arm, key))
                                   for key in ("final_beta", "mean_success")}
    out["reference"] = ref_label
    return out


def _values(arm: dict[str, Any], key: str) -> list[float]:
    return [float(s[key]) for s in arm["runs"].values() if s[key] is not None]


def _mean(arm: dict[str, Any], group: str, key: str) -> str:
    """The mean over an arm's runs of ``runs[*][group][key]`` (n/a when a run lacks it)."""
    vals = [s[group][key] for s in arm["runs"].values()]
    if any(v is None for v in vals):
        got = sum(v is not None for v in vals)
        return f"n/a ({got}/{len(vals)})" if got else "n/a"
    mean = float(np.mean(vals))
    return fmt_steps(mean) if group == "reach_steps" else f"{mean:.3f}"


def _fmt(s: dict[str, Any] | None, digits: int = 3) -> str:
    if s is None:
        return "n/a"
    if s["n"] == 1:
        return f"{s['mean']:.{digits}f}"
    return f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f}"


def _fmt_contrast(c: dict[str, Any] | None) -> str:
    if c is None:
        return "n/a (needs 2 runs each)"
    rel = "" if c["relative"] is None else f" ({100 * c['relative']:+.0f} %)"
    return f"{c['diff']:+.3f} [{c['low']:+.3f}, {c['high']:+.3f}]{rel}, {c['verdict']}"


def compare_markdown(res: dict[str, Any]) -> str:
    """The comparison table (markdown) of :func:`compare_arms`."""
    th, mins = res["thresholds"], res["minutes"]
    head = (["arm", "runs", "final mean β", "mean success (full DR)"]
            + [f"steps to β ≥ {t:g}" for t in th] + [f"β at {m:g} min" for m in mins]
            + [f"final β vs {res['reference']} [Welch 95 %]",
               f"success vs {res['reference']}"])
    lines = ["# Comparison", "",
             f"Every run read up to {fmt_steps(res['budget_env_steps'])} env steps (the common "
             f"budget); final mean β = mean of `curriculum/beta` over the last "
             f"{res['last_rows']} rows there; mean ± std over runs. Steps and minutes: the "
             "mean over runs (n/a (k/n): only k runs got there). Success: the mean over the "
             "box-height grid at full DR (`eval/height_sweep.json`), of the policies "
             "trained to that budget.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, arm in res["arms"].items():
        vs = arm.get("vs_reference")
        row = [label, str(len(arm["runs"])), _fmt(arm["final_beta"]),
               _fmt(arm["mean_success"], 2)]
        row += [_mean(arm, "reach_steps", f"{t:g}") for t in th]
        row += [_mean(arm, "beta_at_minutes", f"{m:g}") for m in mins]
        row += (["reference", "reference"] if vs is None else
                [_fmt_contrast(vs["final_beta"]), _fmt_contrast(vs["mean_success"])])
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"
