"""Success statistics and sweep tables shared by ``parkour eval`` and ``parkour sim2sim``: the
Wilson interval, one row of statistics from plain numpy arrays, the column definitions, the
per-(value, orientation) rows, the CSV / JSON writers and reader, and the text table. numpy
only (no JAX), so either side can import it."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from parkour.evaluation.protocol import TrialGrid

Z95 = 1.959963984540054
"""Two-sided 95 % standard-normal quantile."""
CSV_FLOAT_FORMAT = ".6g"
"""How floats are written to the sweep CSV files (the JSON files keep full precision)."""

COMMON_COLUMNS: dict[str, str] = {
    "orientation": "box orientation: width (long side across the path), length (along), all",
    "trials": "number of trials (first episodes)",
    "successes": "trials that reached all 3 waypoints without fall / box contact",
    "success_rate": "successes / trials",
    "ci_low": "Wilson 95 % interval, lower bound of the success rate",
    "ci_high": "Wilson 95 % interval, upper bound of the success rate",
    "mean_waypoints": "mean number of waypoints reached (0-3)",
    "fall_rate": "fraction of trials ended by a fall (tilt, low trunk, trunk/lidar on the floor)",
    "box_contact_rate": "fraction of trials ended by trunk/lidar contact with the box",
    "timeout_rate": "fraction of trials that timed out (14 s) before the last waypoint",
    "mean_duration_s": "mean length of the first episode (s)",
}
HEIGHT_COLUMNS: dict[str, str] = {
    "height_m": "box height (m)",
    "v_target": "target speed v_t: 'U(lo,hi)' sampled per trial, or the fixed value (m/s)",
    **COMMON_COLUMNS,
}
VELOCITY_COLUMNS: dict[str, str] = {
    "v_target_mps": "target speed v_t (m/s)",
    "height_m": "box height (m)",
    **COMMON_COLUMNS,
}


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    With p = k / n::

        centre = (p + z^2 / (2n)) / (1 + z^2 / n)
        half   = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / (4 n^2))

    returns ``(centre - half, centre + half)`` clipped to [0, 1]; ``(0, 1)`` for n = 0 (no data:
    every rate is possible).
    """
    if trials < 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials, got {successes} / {trials}")
    if trials == 0:
        return 0.0, 1.0
    n, p, z2 = float(trials), successes / trials, z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == trials else min(1.0, centre + half)
    return lo, hi


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if x.size else float("nan")


def summarize_arrays(
    success: np.ndarray, waypoints: np.ndarray, fell: np.ndarray, box_contact: np.ndarray,
    timeout: np.ndarray, steps: np.ndarray, dt: float,
) -> dict[str, Any]:
    """The statistics columns (``COMMON_COLUMNS`` less orientation) of one group of trials.

    Every argument is a [n] array over the trials (success etc. as 0/1 or bool, ``steps`` the
    control steps of each episode, ``dt`` the control period); rates and means are NaN for
    n = 0, the interval then (0, 1)."""
    arrs = [np.asarray(a, np.float64).reshape(-1)
            for a in (success, waypoints, fell, box_contact, timeout, steps)]
    ok, wp, fall, box, tout, st = arrs
    n = int(ok.size)
    if any(a.size != n for a in arrs):
        raise ValueError(f"all arrays need the same length, got {[a.size for a in arrs]}")
    k = int(round(float(ok.sum())))
    lo, hi = wilson_interval(k, n)
    return {
        "trials": n, "successes": k, "success_rate": k / n if n else float("nan"),
        "ci_low": lo, "ci_high": hi, "mean_waypoints": _mean(wp),
        "fall_rate": _mean(fall), "box_contact_rate": _mean(box),
        "timeout_rate": _mean(tout), "mean_duration_s": _mean(st) * dt,
    }


def format_cell(value: Any) -> Any:
    """A CSV cell: floats as ``CSV_FLOAT_FORMAT`` (0.1 -> '0.1', 1.0 -> '1'), rest unchanged."""
    if isinstance(value, float | np.floating):
        return format(float(value), CSV_FLOAT_FORMAT)
    return value


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> None:
    """The rows' ``columns`` (in that order) as CSV; a missing column is an error."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(columns))
        w.writeheader()
        for r in rows:
            w.writerow({c: format_cell(r[c]) for c in columns})


def write_sweep(out_dir: Path, stem: str, rows: list[dict], columns: Mapping[str, str],
                protocol: Mapping[str, Any]) -> tuple[Path, Path]:
    """``stem.json`` (protocol, column docs, rows) and ``stem.csv`` (the rows)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    doc = {"protocol": dict(protocol), "columns": dict(columns), "rows": rows}
    jpath, cpath = out_dir / f"{stem}.json", out_dir / f"{stem}.csv"
    jpath.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    write_csv(cpath, rows, list(columns))
    return jpath, cpath


def summarize(rec: dict[str, np.ndarray], mask: np.ndarray, dt: float) -> dict[str, Any]:
    """Success statistics over the trials in ``mask``; an unfinished trial counts as failure."""
    ok = rec["success"][mask] * rec["finished"][mask]
    return summarize_arrays(ok, rec["waypoints"][mask], rec["fell"][mask],
                            rec["box_contact"][mask], rec["timeout"][mask], rec["steps"][mask], dt)


def sweep_rows(
    rec: dict[str, np.ndarray], grid: TrialGrid, values: Sequence[float], value_column: str,
    dt: float, extra: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """One row per (grid value, orientation in width / length / all)."""
    rows = []
    for g, value in enumerate(values):
        in_g = grid.group == g
        for name, sel in (("width", grid.orientation == 0), ("length", grid.orientation == 1),
                          ("all", np.ones_like(in_g))):
            row = {value_column: round(float(value), 6), **(extra or {}), "orientation": name}
            row.update(summarize(rec, in_g & sel, dt))
            rows.append(row)
    return rows


def read_sweep(path: str | Path) -> dict[str, Any]:
    """A ``*_sweep.json`` written by :func:`write_sweep` (keys protocol, columns, rows)."""
    return json.loads(Path(path).read_text())


def format_table(rows: list[dict], value_column: str, title: str) -> str:
    """A plain-text table of the 'all' rows plus the per-orientation success rates."""
    by_value: dict[float, dict[str, dict]] = {}
    for r in rows:
        by_value.setdefault(r[value_column], {})[r["orientation"]] = r
    lines = [title, f"{value_column:>12s} {'trials':>6s} {'success':>8s} {'95% CI':>15s} "
             f"{'width':>6s} {'length':>6s} {'waypts':>6s}"]
    for v, d in by_value.items():
        a = d["all"]
        lines.append(
            f"{v:12.3f} {a['trials']:6d} {a['success_rate']:8.2f} "
            f"[{a['ci_low']:.2f}, {a['ci_high']:.2f}]".ljust(44)
            + f" {d['width']['success_rate']:6.2f} {d['length']['success_rate']:6.2f} "
            f"{a['mean_waypoints']:6.2f}"
        )
    return "\n".join(lines)
