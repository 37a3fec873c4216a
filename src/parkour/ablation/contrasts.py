"""Effect sizes of the ablation with intervals over seeds, and the paper's three conclusions of
section V judged by them (pure; numpy + scipy's t quantile).

* A difference of two variants' per-seed values (final beta, beta early in training): the
  difference of means d = mean(b) - mean(a) with Welch's t interval,

      se = sqrt(s_a^2 / n_a + s_b^2 / n_b),  nu = se^4 / sum_i (s_i^2 / n_i)^2 / (n_i - 1),
      d +- t_{nu, 0.975} se

  (s_i: the sample std, ddof 1). It needs two seeds of each; the seeds "tell the two apart"
  when the interval excludes 0.
* The relative improvement of dr_rp over none, r = mean(dr_rp) / mean(none) - 1 (the paper's
  +31 %), with a percentile bootstrap over seeds: each variant's seeds resampled with
  replacement, ``n_boot`` times, r of each resample (a resample with mean(none) = 0 has no r and
  is left out), the 2.5 / 97.5 % quantiles.

Conclusions (section V): "RP helps early exploration" (rp - none and dr_rp - dr, mean beta at
:data:`EARLY` of the budget); "DR scaling gives the largest gain" (dr - none against rp - none,
final beta); "dr_rp is highest and fastest" (dr_rp - dr final beta, and the env steps to the
highest threshold every dr_rp seed reached). Each is "supported" when every difference it names
is positive with an interval above 0, "not supported" when one is negative with an interval
below 0, and "undecided" otherwise (or with fewer than two seeds).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

EARLY = 0.25
"""Fraction of a run's env steps at which 'early' beta is read (RP's claim)."""
LEVEL = 0.95
"""Confidence level of every interval."""


def welch(a: Sequence[float], b: Sequence[float], level: float = LEVEL) -> dict[str, Any] | None:
    """mean(b) - mean(a) with Welch's t interval (module docstring); None with fewer than two
    values on a side. Zero variance on both sides gives the interval [d, d]."""
    if len(a) < 2 or len(b) < 2:
        return None
    from scipy.stats import t as student_t

    xa, xb = np.asarray(a, float), np.asarray(b, float)
    d = float(xb.mean() - xa.mean())
    va, vb = xa.var(ddof=1) / xa.size, xb.var(ddof=1) / xb.size  # s_i^2 / n_i
    se = math.sqrt(va + vb)
    if se == 0.0:
        return {"diff": d, "low": d, "high": d, "dof": math.inf}
    dof = se**4 / (va**2 / (xa.size - 1) + vb**2 / (xb.size - 1))
    half = float(student_t.ppf(0.5 + level / 2, dof)) * se
    return {"diff": d, "low": d - half, "high": d + half, "dof": float(dof)}


def ratio_bootstrap(better: Sequence[float], base: Sequence[float], n_boot: int = 10_000,
                    seed: int = 0, level: float = LEVEL) -> dict[str, Any] | None:
    """mean(better) / mean(base) - 1 and its percentile-bootstrap interval over seeds (module
    docstring); None without values or with mean(base) = 0."""
    b, a = np.asarray(better, float), np.asarray(base, float)
    if b.size == 0 or a.size == 0 or a.mean() == 0:
        return None
    rng = np.random.default_rng(seed)
    mb = b[rng.integers(0, b.size, (n_boot, b.size))].mean(1)  # [n_boot]
    ma = a[rng.integers(0, a.size, (n_boot, a.size))].mean(1)  # [n_boot]
    ok = ma > 0
    if not ok.any():
        return None
    r = mb[ok] / ma[ok] - 1.0
    q = (1 - level) / 2
    return {"ratio": float(b.mean() / a.mean() - 1.0), "low": float(np.quantile(r, q)),
            "high": float(np.quantile(r, 1 - q)), "n_boot": int(ok.sum())}


def verdict(diffs: Sequence[dict[str, Any] | None]) -> str:
    """'supported' / 'not supported' / 'undecided' of differences that should all be > 0."""
    known = [d for d in diffs if d is not None]
    if not diffs or len(known) < len(diffs):
        return "undecided"
    if any(d["high"] < 0 for d in known):
        return "not supported"
    if all(d["low"] > 0 for d in known):
        return "supported"
    return "undecided"


def _values(per_seed: dict[str, dict[str, Any]], key: str) -> list[float]:
    return [float(s[key]) for s in per_seed.values() if s.get(key) is not None]


def _per(variants: dict[str, dict[str, Any]], v: str, key: str) -> list[float]:
    """The per-seed ``key`` of variant ``v`` (none of a missing variant)."""
    return _values(variants[v]["seeds"], key) if v in variants else []


def improvement(variants: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """dr_rp's relative improvement over none in final beta with its bootstrap interval
    (:func:`ratio_bootstrap`), from :func:`parkour.ablation.results.collect_results`'s
    per-variant summaries."""
    return ratio_bootstrap(_per(variants, "dr_rp", "final_beta"),
                           _per(variants, "none", "final_beta"))


def conclusions(variants: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The three conclusions of section V from :func:`parkour.ablation.results.collect_results`'s
    per-variant summaries (``variants[v]["seeds"][seed]`` with ``final_beta``, ``early_beta``
    and ``reach_steps``)."""
    def diff(a: str, b: str, key: str) -> dict[str, Any] | None:  # mean(b) - mean(a)
        return welch(_per(variants, a, key), _per(variants, b, key))

    rp_early = [diff("none", "rp", "early_beta"), diff("dr", "dr_rp", "early_beta")]
    dr_gain, rp_gain = diff("none", "dr", "final_beta"), diff("none", "rp", "final_beta")
    dr_over_rp = diff("rp", "dr", "final_beta")  # dr - rp: the gap between the two gains
    top = diff("dr", "dr_rp", "final_beta")
    faster = _faster(variants)
    return {
        "rp_helps_early": {"differences": {"rp - none": rp_early[0],
                                           "dr_rp - dr": rp_early[1]},
                           "metric": f"mean beta at {EARLY:g} of the budget",
                           "verdict": verdict(rp_early)},
        "dr_largest_gain": {"differences": {"dr - none": dr_gain, "rp - none": rp_gain,
                                            "dr - rp": dr_over_rp},
                            "metric": "final mean beta",
                            "verdict": verdict([dr_gain, dr_over_rp])},
        "dr_rp_highest_fastest": {"differences": {"dr_rp - dr": top, **faster},
                                  "metric": "final mean beta; env steps to the threshold "
                                            "(dr - dr_rp: > 0 when dr_rp is faster)",
                                  "verdict": verdict([top, *faster.values()])},
    }


def _faster(variants: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any] | None]:
    """dr - dr_rp env steps to the highest threshold all dr_rp and dr seeds reached (> 0: dr_rp
    is faster); {} when there is none."""
    if "dr_rp" not in variants or "dr" not in variants:
        return {}
    seeds = [*variants["dr_rp"]["seeds"].values(), *variants["dr"]["seeds"].values()]
    common = [t for t in seeds[0]["reach_steps"]
              if all(s["reach_steps"].get(t) is not None for s in seeds)]
    if not common:
        return {}
    t = max(common, key=float)
    steps = {v: [float(s["reach_steps"][t]) for s in variants[v]["seeds"].values()]
             for v in ("dr", "dr_rp")}
    return {f"dr - dr_rp steps to beta {t}": welch(steps["dr_rp"], steps["dr"])}
