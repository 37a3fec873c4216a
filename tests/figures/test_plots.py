"""Training-curve plots: the metrics reader (torn last line, bad lines), the trailing mean,
and the multi-run comparison through the CLI."""

import json

import numpy as np
import pytest

from parkour import cli
from parkour.common.runs import RunFileError
from parkour.figures.curves import plot_compare, read_metrics, smooth


def _run(path, returns, torn=False):
    path.mkdir(parents=True)
    lines = [json.dumps({"iteration": i + 1, "env_steps": 100 * (i + 1),
                         "train/episode_return": r, "losses/approx_kl": 0.01})
             for i, r in enumerate(returns)]
    text = "\n".join(lines) + "\n" + ('{"iteration": 9, "env_st' if torn else "")
    (path / "metrics.jsonl").write_text(text)
    return path


def test_trailing_mean_by_hand() -> None:
    np.testing.assert_allclose(smooth([1, 2, 3, 4, 5], 2), [1, 1.5, 2.5, 3.5, 4.5])
    np.testing.assert_allclose(smooth([2, 4, 9], 10), [2, 3, 5])
    np.testing.assert_allclose(smooth([7.0], 1), [7.0])


def test_reader_skips_a_torn_last_line_and_names_a_bad_one(tmp_path) -> None:
    run = _run(tmp_path / "a", [1.0, 2.0], torn=True)
    assert [r["iteration"] for r in read_metrics(run)] == [1, 2]
    bad = tmp_path / "b"
    bad.mkdir()
    (bad / "metrics.jsonl").write_text('{"env_steps": 1}\n[1, 2]\n{"env_steps": 3}\n')
    with pytest.raises(RunFileError, match="metrics.jsonl: line 2 is not a metrics row"):
        read_metrics(bad)


def test_compare_plot_of_two_runs(tmp_path, capsys) -> None:
    a = _run(tmp_path / "a", [0.0, 1.0, 2.0])
    b = _run(tmp_path / "b", [3.0, 2.0, 1.0])
    out = plot_compare([a, b], tmp_path / "cmp.png", window=2)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the CLI: several runs need --out; nothing is written into the runs then
    assert cli.main(["plot", str(a), str(b)]) == 2
    assert "needs --out" in capsys.readouterr().err
    assert cli.main(["plot", str(a), str(b), "--out", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").is_file() and sorted(p.name for p in a.iterdir()) == [
        "metrics.jsonl"]


def test_max_env_steps_keeps_the_common_budget(tmp_path, capsys) -> None:
    from parkour.figures.curves import upto

    rows = [{"env_steps": 100}, {"env_steps": 200}, {"env_steps": 300}]
    assert upto(rows, 200) == rows[:2] and upto(rows, None) == rows and upto(rows, 99) == []
    a = _run(tmp_path / "a", [0.0, 1.0, 2.0])  # rows at 100, 200, 300 env steps
    out = tmp_path / "b.png"
    assert cli.main(["plot", "--beta", str(a), "--out", str(out), "--max-env-steps", "200"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert cli.main(["plot", str(a), str(a), "--out", str(out), "--max-env-steps", "0"]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "error: --max-env-steps must be >= 1, got 0")


def test_rates_per_finished_episode_by_hand() -> None:
    from parkour.figures.curves import beta_histogram_over_time, rate_per_episode

    rows = [
        {"env_steps": 10, "episode/success_count": 1.0, "episode/done_count": 4.0},
        {"env_steps": 20, "episode/success_count": 0.0, "episode/done_count": 0.0},
        {"env_steps": 30, "episode/success_count": 3.0, "episode/done_count": 4.0},
        {"env_steps": 40},  # a row without the columns is skipped
    ]
    x, y = rate_per_episode(rows, "episode/success_count", window=2)
    # windows: [1/4], [1+0 / 4+0], [0+3 / 0+4]
    np.testing.assert_allclose(x, [10, 20, 30])
    np.testing.assert_allclose(y, [0.25, 0.25, 0.75])
    x, y = rate_per_episode(rows[1:2], "episode/success_count", window=1)
    assert np.isnan(y[0])  # no finished episode: no rate
    hist_rows = [{"env_steps": 5, "curriculum/beta_hist/0": 0.75, "curriculum/beta_hist/1": 0.25},
                 {"env_steps": 9, "curriculum/beta_hist/0": 0.5, "curriculum/beta_hist/1": 0.5}]
    x, h = beta_histogram_over_time(hist_rows)
    np.testing.assert_allclose(x, [5, 9])
    np.testing.assert_allclose(h, [[0.75, 0.5], [0.25, 0.5]])
