"""Success statistics and sweep tables shared by ``parkour eval`` (MJX) and ``parkour sim2sim``
(plain MuJoCo): the Wilson interval, one row of statistics from plain numpy arrays, the column
definitions and the CSV / JSON writers; the trailing means of training metrics (per episode)
that the plots and the ablation table share. numpy only (no JAX), so either side can import it.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

# The paper's evaluation protocol (section IV-A, Fig. 5 right / Fig. 6): one owner for both
# ``parkour eval`` and ``parkour sim2sim``.
HEIGHT_RANGE_M = (0.02, 0.45)
"""Box heights of the height sweep (m): the curriculum's range."""
VELOCITIES_MPS = (0.4, 0.5, 0.6, 0.7, 0.8)
"""Target speeds of the velocity sweep (m/s), the lab experiment's (Fig. 6)."""
VELOCITY_SWEEP_HEIGHT_M = 0.275
"""Box height of the velocity sweep (m): the lab box of Fig. 1 / Fig. 6."""
ORIENTATIONS = ("width", "length")
"""Box orientations: long side across the path (a hurdle) or along it (balance on top)."""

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


def summarize(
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


# ------------------------------------------------------------------------------------------------
# Training metrics over a trailing window
# ------------------------------------------------------------------------------------------------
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
