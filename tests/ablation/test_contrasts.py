"""Effect sizes over seeds and the section V verdicts, against hand-computed values."""

import math

import pytest

from parkour.ablation.contrasts import conclusions, ratio_bootstrap, verdict, welch


def test_welch_interval_hand_computed() -> None:
    # a = [0, 1, 2], b = [2, 3, 4]: d = 2, s^2 / n = 1/3 each, se = sqrt(2/3),
    # nu = (2/3)^2 / (2 (1/3)^2 / 2) = 4, t_{4, 0.975} = 2.776445 (table)
    w = welch([0, 1, 2], [2, 3, 4])
    half = 2.776445 * math.sqrt(2 / 3)
    assert w["diff"] == pytest.approx(2.0) and w["dof"] == pytest.approx(4.0)
    assert (w["low"], w["high"]) == pytest.approx((2 - half, 2 + half), abs=1e-5)
    # unequal variances: a = [1, 2, 3], b = [4, 6, 8]: nu = (5/3)^2 / ((1/9 + 16/9) / 2) = 50/17
    assert welch([1, 2, 3], [4, 6, 8])["dof"] == pytest.approx(50 / 17)
    assert welch([1.0], [2.0, 3.0]) is None
    assert welch([1, 1], [2, 2]) == {"diff": 1.0, "low": 1.0, "high": 1.0, "dof": math.inf}


def test_ratio_bootstrap_hand_computed() -> None:
    # better = [1, 2], base = [1]: resampled means 1, 1.5, 2 (p 1/4, 1/2, 1/4), r = 0, 0.5, 1
    r = ratio_bootstrap([1.0, 2.0], [1.0], n_boot=4000)
    assert r["ratio"] == pytest.approx(0.5)
    assert (r["low"], r["high"]) == (0.0, 1.0)
    assert ratio_bootstrap([0.93] * 3, [0.71] * 3)["low"] == pytest.approx(0.93 / 0.71 - 1)
    assert ratio_bootstrap([0.5], [0.0]) is None and ratio_bootstrap([], [0.5]) is None


def test_verdicts() -> None:
    up, down, wide = ({"low": lo, "high": hi} for lo, hi in ((0.1, 0.3), (-0.3, -0.1), (-1, 1)))
    assert verdict([up, up]) == "supported"
    assert verdict([up, down]) == "not supported"
    assert verdict([up, wide]) == "undecided" and verdict([up, None]) == "undecided"


def _variant(finals, earlies, reach):
    return {"seeds": {str(i): {"final_beta": f, "early_beta": e, "reach_steps": {"0.5": r}}
                      for i, (f, e, r) in enumerate(zip(finals, earlies, reach, strict=True))}}


def test_section_v_conclusions() -> None:
    """dr_rp clearly above dr, which is clearly above none and rp; rp no earlier than none."""
    variants = {
        "none": _variant([0.10, 0.12, 0.11], [0.05, 0.06, 0.04], [None] * 3),
        "rp": _variant([0.11, 0.10, 0.12], [0.05, 0.04, 0.06], [None] * 3),
        "dr": _variant([0.40, 0.42, 0.41], [0.20, 0.22, 0.21], [9e6, 1.0e7, 1.1e7]),
        "dr_rp": _variant([0.60, 0.61, 0.62], [0.30, 0.31, 0.32], [5e6, 6e6, 7e6]),
    }
    c = conclusions(variants)
    assert c["dr_largest_gain"]["verdict"] == "supported"
    assert c["dr_largest_gain"]["differences"]["dr - none"]["diff"] == pytest.approx(0.30)
    assert c["dr_rp_highest_fastest"]["verdict"] == "supported"
    steps = c["dr_rp_highest_fastest"]["differences"]["dr - dr_rp steps to beta 0.5"]
    assert steps["diff"] == pytest.approx(4e6)  # dr 10M vs dr_rp 6M on average
    # rp - none early: 0 with a wide interval; dr_rp - dr early: +0.10 -> undecided overall
    early = c["rp_helps_early"]["differences"]
    assert early["rp - none"]["diff"] == pytest.approx(0.0, abs=1e-12)
    assert early["dr_rp - dr"]["diff"] == pytest.approx(0.10)
    assert c["rp_helps_early"]["verdict"] == "undecided"
    # one seed per variant: nothing can be told apart
    single = {v: {"seeds": {"0": s["seeds"]["0"]}} for v, s in variants.items()}
    assert {x["verdict"] for x in conclusions(single).values()} == {"undecided"}
