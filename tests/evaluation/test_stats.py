"""Shared sweep statistics: Wilson interval by hand, the summary row, the CSV / JSON writers."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from parkour.evaluation import tables as stats


def test_wilson_interval_by_hand() -> None:
    z2 = 1.959963984540054 ** 2  # 3.841459
    assert stats.wilson_interval(0, 0) == (0.0, 1.0)  # no data: anything is possible
    # 0/4: centre = half = (z^2 / 8) / (1 + z^2 / 4) -> upper = (z^2 / 4) / (1 + z^2 / 4)
    lo, hi = stats.wilson_interval(0, 4)
    assert lo == 0.0 and hi == pytest.approx((z2 / 4) / (1 + z2 / 4), abs=1e-12)
    assert hi == pytest.approx(0.489891, abs=1e-6)
    # 5/10: centre 0.5, half = z sqrt(0.025 + z^2 / 400) / (1 + z^2 / 10)
    half = math.sqrt(z2) * math.sqrt(0.025 + z2 / 400) / (1 + z2 / 10)
    assert stats.wilson_interval(5, 10) == pytest.approx((0.5 - half, 0.5 + half), abs=1e-12)
    assert half == pytest.approx(0.263407, abs=1e-6)
    # 100/100: lower = 1 / (1 + z^2 / 100), upper exactly 1
    lo, hi = stats.wilson_interval(100, 100)
    assert lo == pytest.approx(1 / (1 + z2 / 100), abs=1e-12) and hi == 1.0
    assert lo == pytest.approx(0.963006, abs=1e-6)
    for bad in ((5, 4), (-1, 3), (0, -1)):
        with pytest.raises(ValueError):
            stats.wilson_interval(*bad)


def test_summarize_by_hand() -> None:
    row = stats.summarize_arrays(success=[1, 0, 1, 0], waypoints=[3, 1, 3, 2], fell=[0, 1, 0, 0],
                          box_contact=[0, 0, 0, 0], timeout=[0, 0, 0, 1],
                          steps=[500, 100, 600, 700], dt=0.02)
    assert (row["trials"], row["successes"], row["success_rate"]) == (4, 2, 0.5)
    assert (row["ci_low"], row["ci_high"]) == stats.wilson_interval(2, 4)
    assert row["mean_waypoints"] == 2.25 and row["fall_rate"] == 0.25
    assert row["box_contact_rate"] == 0.0 and row["timeout_rate"] == 0.25
    assert row["mean_duration_s"] == pytest.approx(1900 / 4 * 0.02)
    assert set(row) | {"orientation"} == set(stats.COMMON_COLUMNS)
    empty = stats.summarize_arrays([], [], [], [], [], [], 0.02)
    assert empty["trials"] == 0 and (empty["ci_low"], empty["ci_high"]) == (0.0, 1.0)
    assert math.isnan(empty["success_rate"]) and math.isnan(empty["mean_duration_s"])
    with pytest.raises(ValueError, match="same length"):
        stats.summarize_arrays([1], [1, 2], [0], [0], [0], [1], 0.02)


def test_write_sweep_columns_and_float_format(tmp_path) -> None:
    row = {"height_m": 0.1, "v_target": "U(0.4,1.0)", "orientation": "all",
           **stats.summarize_arrays([1, 0, 0], [3, 0, 1], [0, 1, 0], [0, 0, 0], [0, 0, 1],
                             [50, 50, 50], 0.02), "extra": 7}
    jpath, cpath = stats.write_sweep(tmp_path / "o", "height_sweep", [row],
                                     stats.HEIGHT_COLUMNS, {"sweep": "box height"})
    with open(cpath) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(stats.HEIGHT_COLUMNS)  # exact columns, extras dropped
    r = rows[0]
    assert (r["height_m"], r["trials"], r["mean_duration_s"]) == ("0.1", "3", "1")
    assert r["success_rate"] == "0.333333" and r["mean_waypoints"] == "1.33333"
    doc = json.loads(jpath.read_text())
    assert list(doc["columns"]) == list(stats.HEIGHT_COLUMNS)
    assert doc["rows"][0]["success_rate"] == pytest.approx(1 / 3, abs=1e-15)  # full precision
    assert stats.format_cell(np.float32(0.5)) == "0.5" and stats.format_cell(3) == 3


def test_stats_does_not_import_jax() -> None:
    code = ("import sys, parkour.common.stats, parkour.evaluation.tables, "
            "parkour.evaluation.protocol; print('jax' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"
