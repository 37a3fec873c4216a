"""Results of the ablation (section V, Fig. 5 left), pure: the run naming ``<variant>-s<seed>``,
the curriculum series of a run's metrics, the per-variant summaries and the results table.
:mod:`parkour.ablation.experiments` (training and evaluating the runs) and
:mod:`parkour.figures.ablation`
(plotting them) both read runs through this module.

Results per variant (mean and spread over seeds):

* final mean beta: the mean of ``curriculum/beta`` (the per-step mean over all envs) over the
  last ``last_rows`` rows of ``metrics.jsonl`` (paper: none 0.71, dr 0.86, rp 0.69, dr_rp 0.93);
* env steps at which ``curriculum/beta`` first reaches each threshold ("not reached" otherwise);
* env steps at which the waypoints per finished episode (trailing mean over
  :data:`WAYPOINT_WINDOW` iterations) first reach :data:`WAYPOINT_GOAL`: when a variant walks;
* mean success rate over the height grid (both orientations);
* relative improvement of dr_rp over none: beta_dr_rp / beta_none - 1 (paper: +31 %).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from parkour.ablation.contrasts import EARLY, conclusions, improvement
from parkour.common import runs as run_files
from parkour.common.stats import rate_per_episode
from parkour.task.config import VARIANTS

PAPER_FINAL_BETA = {"none": 0.71, "dr": 0.86, "rp": 0.69, "dr_rp": 0.93}
"""Final mean curriculum coefficients of Fig. 5 left (section V)."""
BETA_KEY = "curriculum/beta"
WAYPOINT_GOAL = 1.0
"""Waypoints per finished episode that count as 'walks' in the table."""
WAYPOINT_WINDOW = 10
"""Iterations of the trailing window of the waypoints-per-episode series."""
RUN_RE = re.compile(r"^(?P<variant>[a-z_]+)-s(?P<seed>\d+)$")


def run_name(variant: str, seed: int) -> str:
    """Run directory name of one variant / seed: ``<variant>-s<seed>``."""
    return f"{variant}-s{seed}"


def parse_run_name(name: str) -> tuple[str, int] | None:
    """``dr_rp-s3`` -> ``("dr_rp", 3)``; None for other names."""
    m = RUN_RE.match(name)
    if m is None or m["variant"] not in VARIANTS:
        return None
    return m["variant"], int(m["seed"])


# ------------------------------------------------------------------------------------------------
# Metrics -> numbers (pure)
# ------------------------------------------------------------------------------------------------
def beta_series(rows: Sequence[dict[str, Any]],
                x: str = "env_steps") -> tuple[np.ndarray, np.ndarray]:
    """(env steps, mean beta) of the rows that logged ``curriculum/beta`` (``x='time_s'``:
    training seconds instead of env steps)."""
    pts = [(r[x], r[BETA_KEY]) for r in rows
           if r.get(BETA_KEY) is not None and r.get(x) is not None]
    if not pts:
        return np.zeros(0), np.zeros(0)
    steps, beta = zip(*pts, strict=True)
    return np.asarray(steps, float), np.asarray(beta, float)


def final_beta(rows: Sequence[dict[str, Any]], last_rows: int) -> float | None:
    """Mean beta over the last ``last_rows`` logged rows; None without any."""
    _, beta = beta_series(rows)
    if beta.size == 0:
        return None
    return float(np.mean(beta[-max(1, last_rows):]))


def beta_at(rows: Sequence[dict[str, Any]], fraction: float) -> float | None:
    """Mean beta at ``fraction`` of the run's last logged env steps, linearly interpolated
    between rows; None without any."""
    steps, beta = beta_series(rows)
    if beta.size == 0:
        return None
    return float(np.interp(fraction * steps[-1], steps, beta))


def first_reach(steps: np.ndarray, beta: np.ndarray, threshold: float) -> float | None:
    """Env steps of the first row with beta >= ``threshold``; None if never."""
    hit = np.nonzero(beta >= threshold)[0]
    return float(steps[hit[0]]) if hit.size else None


def waypoint_reach(rows: Sequence[dict[str, Any]], goal: float = WAYPOINT_GOAL,
                   window: int = WAYPOINT_WINDOW) -> float | None:
    """Env steps of the first row whose trailing waypoints per finished episode,
    sum(episode/waypoints) / sum(episode/done) over ``window`` rows, reach ``goal``."""
    steps, rate = rate_per_episode(rows, "episode/waypoints", window, per="episode/done")
    return first_reach(steps, np.nan_to_num(rate, nan=-1.0), goal)


def spread(values: Sequence[float]) -> dict[str, float | int] | None:
    """Mean, std (population, 0 for one value), min and max; None for no values."""
    if not values:
        return None
    v = np.asarray(values, float)
    return {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()),
            "max": float(v.max()), "n": int(v.size)}


def mean_success(sweep: dict[str, Any]) -> float | None:
    """Mean success rate over the heights (orientation 'all') of a height-sweep document."""
    rates = [r["success_rate"] for r in sweep.get("rows", []) if r["orientation"] == "all"]
    return float(np.mean(rates)) if rates else None


def reach_summary(hits: Sequence[float | None]) -> dict[str, Any]:
    """How many seeds reached a mark (``hits``: env steps, None if never) and the spread of
    their env steps."""
    got = [h for h in hits if h is not None]
    return {"reached": len(got), "of": len(hits), "steps": spread(got)}


def variant_summary(
    runs: dict[int, Path], thresholds: Sequence[float], last_rows: int
) -> dict[str, Any]:
    """Everything the table needs for one variant from its runs ``{seed: run_dir}``."""
    per_seed: dict[str, dict[str, Any]] = {}
    for seed, run in sorted(runs.items()):
        rows = run_files.read_metrics_or_empty(run)
        steps, beta = beta_series(rows)
        sweep_path = run_files.sweep_file(run, run_files.HEIGHT_SWEEP)
        sweep = json.loads(sweep_path.read_text()) if sweep_path.is_file() else {}
        per_seed[str(seed)] = {
            "run_dir": str(run),
            "env_steps": int(steps[-1]) if steps.size else 0,
            "final_beta": final_beta(rows, last_rows),
            "early_beta": beta_at(rows, EARLY),
            "reach_steps": {str(t): first_reach(steps, beta, t) for t in thresholds},
            "waypoint_steps": waypoint_reach(rows),
            "mean_success": mean_success(sweep) if sweep else None,
        }
    finals = [s["final_beta"] for s in per_seed.values() if s["final_beta"] is not None]
    reach = {str(t): reach_summary([s["reach_steps"][str(t)] for s in per_seed.values()])
             for t in thresholds}
    succ = [s["mean_success"] for s in per_seed.values() if s["mean_success"] is not None]
    return {"seeds": per_seed, "final_beta": spread(finals), "reach": reach,
            "walk": reach_summary([s["waypoint_steps"] for s in per_seed.values()]),
            "mean_success": spread(succ)}


def relative_improvement(results: dict[str, Any], better: str = "dr_rp",
                         base: str = "none") -> float | None:
    """mean final beta of ``better`` / that of ``base`` - 1; None if either is missing or 0."""
    try:
        b = results["variants"][better]["final_beta"]["mean"]
        a = results["variants"][base]["final_beta"]["mean"]
    except (KeyError, TypeError):
        return None
    return b / a - 1.0 if a > 0 else None


def collect_results(
    root: str | Path, variants: Sequence[str], thresholds: Sequence[float], last_rows: int,
    only: Collection[str] | None = None,
) -> dict[str, Any]:
    """Scan ``root/<variant>-s<seed>/`` and summarise every variant that has runs (with
    ``only``, the runs of those names: what one ``parkour ablate`` call covers, as its figures
    do, so a run another process is training in the same root stays out of its table)."""
    root = Path(root)
    found: dict[str, dict[int, Path]] = {}
    for d in sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []:
        parsed = parse_run_name(d.name)
        if (parsed and parsed[0] in variants and (only is None or d.name in only)
                and run_files.has_metrics(d)):
            found.setdefault(parsed[0], {})[parsed[1]] = d
    res: dict[str, Any] = {
        "root": str(root), "thresholds": list(thresholds), "last_rows": last_rows,
        "paper_final_beta": PAPER_FINAL_BETA,
        "variants": {v: variant_summary(found[v], thresholds, last_rows)
                     for v in variants if v in found},
    }
    res["improvement_dr_rp_over_none"] = relative_improvement(res)
    res["improvement_interval"] = improvement(res["variants"])
    res["conclusions"] = conclusions(res["variants"])
    return res


def fmt_steps(x: float) -> str:
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{unit}"
    return f"{x:.0f}"


def _fmt_spread(s: dict[str, Any] | None, digits: int = 3) -> str:
    if s is None:
        return "n/a"
    if s["n"] == 1:
        return f"{s['mean']:.{digits}f}"
    return (f"{s['mean']:.{digits}f} ± {s['std']:.{digits}f} "
            f"[{s['min']:.{digits}f}, {s['max']:.{digits}f}]")


def _fmt_reach(r: dict[str, Any]) -> str:
    if r["reached"] == 0:
        return "not reached"
    s = r["steps"]
    text = fmt_steps(s["mean"]) if s["n"] == 1 else (
        f"{fmt_steps(s['mean'])} [{fmt_steps(s['min'])}, {fmt_steps(s['max'])}]")
    return text if r["reached"] == r["of"] else f"{text} ({r['reached']}/{r['of']} seeds)"


def results_markdown(res: dict[str, Any]) -> str:
    """The results table (markdown) of :func:`collect_results`."""
    th = res["thresholds"]
    head = (["variant", "seeds", "env steps", "final mean β", "paper β"]
            + [f"steps to {WAYPOINT_GOAL:g} waypoint / episode"]
            + [f"steps to β ≥ {t:g}" for t in th] + ["mean success (height sweep)"])
    lines = ["# Curriculum ablation", "",
             f"Final mean β = mean of `{BETA_KEY}` over the last {res['last_rows']} logged "
             "iterations; mean ± std [min, max] over seeds. Steps: first iteration whose mean β "
             "reaches the threshold; waypoints per finished episode over a trailing "
             f"{WAYPOINT_WINDOW}-iteration window. Success: mean over the box-height grid, both "
             "orientations (see eval/height_sweep.json of each run).", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for v, s in res["variants"].items():
        steps = [x["env_steps"] for x in s["seeds"].values()]
        row = [v, str(len(s["seeds"])), fmt_steps(max(steps)) if steps else "0",
               _fmt_spread(s["final_beta"]), f"{PAPER_FINAL_BETA.get(v, float('nan')):.2f}"]
        row.append(_fmt_reach(s["walk"]))
        row += [_fmt_reach(s["reach"][str(t)]) for t in th]
        row.append(_fmt_spread(s["mean_success"], 2))
        lines.append("| " + " | ".join(row) + " |")
    imp = res.get("improvement_dr_rp_over_none")
    lines.append("")
    if imp is None:
        lines.append("Relative improvement of dr_rp over none: n/a (needs both variants with "
                     "final β > 0 for none).")
    else:
        b = res["variants"]["dr_rp"]["final_beta"]["mean"]
        a = res["variants"]["none"]["final_beta"]["mean"]
        ci = res.get("improvement_interval")
        band = "" if ci is None else (f", 95 % bootstrap interval over seeds "
                                      f"[{100 * ci['low']:+.0f}, {100 * ci['high']:+.0f}] %")
        lines.append(f"Relative improvement of dr_rp over none: {b:.3f} vs {a:.3f} = "
                     f"{100 * imp:+.1f} %{band} (paper: 0.93 vs 0.71 = +31 %).")
    lines += _conclusion_lines(res.get("conclusions", {}))
    if res.get("left_out"):
        lines += ["", "Not in this table (not trained to the budget yet): "
                  + ", ".join(res["left_out"]) + "."]
    return "\n".join(lines) + "\n"


CLAIMS = {"rp_helps_early": "RP helps early exploration",
          "dr_largest_gain": "DR scaling gives the largest gain",
          "dr_rp_highest_fastest": "dr_rp is highest and fastest"}
"""Section V's conclusions, as the table names them."""


def _fmt_diff(d: dict[str, Any] | None) -> str:
    if d is None:
        return "n/a (needs 2 seeds each)"
    big = max(abs(d["diff"]), abs(d["low"]), abs(d["high"])) >= 1000
    f = fmt_steps if big else (lambda x: f"{x:+.3f}")
    return f"{f(d['diff'])} [{f(d['low'])}, {f(d['high'])}]"


def _conclusion_lines(concl: dict[str, Any]) -> list[str]:
    """The conclusions table: each difference with its Welch 95 % interval over seeds."""
    if not concl:
        return []
    lines = ["", "| conclusion (section V) | metric | difference [Welch 95 % interval] | "
             "verdict |", "|---|---|---|---|"]
    for key, c in concl.items():
        diffs = "; ".join(f"{name}: {_fmt_diff(d)}" for name, d in c["differences"].items())
        lines.append(f"| {CLAIMS.get(key, key)} | {c['metric']} | {diffs or 'n/a'} | "
                     f"{c['verdict']} |")
    return lines


def write_results(root: str | Path, res: dict[str, Any]) -> tuple[Path, Path]:
    """``root/results.md`` and ``root/results.json``."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    md, js = root / "results.md", root / "results.json"
    md.write_text(results_markdown(res))
    js.write_text(json.dumps(json_safe(res), indent=1, allow_nan=False) + "\n")
    return md, js


def json_safe(x: Any) -> Any:
    """``x`` with NaN / inf (Python or numpy floats) replaced by None, numpy scalars / arrays
    as Python values, tuples as lists and other objects as ``str``: strict JSON."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, bool) or x is None or isinstance(x, (int, str)):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return str(x)
