"""Figures 4, 5, 6 from synthetic run directories: one line per variant, labelled axes with
units, plotted values equal to the hand-computed means, PNGs written."""

import json

import matplotlib.pyplot as plt
import numpy as np
import pytest

from parkour.cli.figures import plot_figures_main
from parkour.evaluation.protocol import height_trials, velocity_trials
from parkour.evaluation.tables import HEIGHT_COLUMNS, VELOCITY_COLUMNS, sweep_rows, write_sweep
from parkour.figures.ablation import (
    FILES,
    discover_runs,
    fig4_terrain,
    fig5_curriculum,
    fig5_success,
    fig6_velocity,
    mean_band,
    plot_figures,
    scene,
)


def _rec(success):
    ok = np.asarray(success, float)
    n = len(ok)
    return {"finished": np.ones(n, bool), "success": ok, "waypoints": 3 * ok, "fell": 1 - ok,
            "box_contact": np.zeros(n), "timeout": np.zeros(n), "steps": np.full(n, 100)}


def make_run(root, name, betas, h_success, v_success):
    """metrics.jsonl (env steps 100, 200, ...) + height sweep (heights 0.1, 0.4; 2 trials each)
    + velocity sweep (0.4, 0.8 m/s; 2 trials each) with the given per-trial successes."""
    d = root / name
    d.mkdir(parents=True)
    rows = [{"iteration": i + 1, "env_steps": 100 * (i + 1), "time_s": 30.0 * (i + 1),
             "curriculum/beta": b} for i, b in enumerate(betas)]
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    g = height_trials([0.1, 0.4], 2, 0.5, (0.4, 1.0), 0)
    write_sweep(d / "eval", "height_sweep",
                sweep_rows(_rec(h_success), g, [0.1, 0.4], "height_m", 0.02, {"v_target": 0.5}),
                HEIGHT_COLUMNS, {})
    g = velocity_trials([0.4, 0.8], 2, 0.275)
    write_sweep(d / "eval", "velocity_sweep",
                sweep_rows(_rec(v_success), g, [0.4, 0.8], "v_target_mps", 0.02,
                           {"height_m": 0.275}), VELOCITY_COLUMNS, {})
    return d


@pytest.fixture()
def ablation(tmp_path):
    make_run(tmp_path, "none-s0", [0.0, 0.2, 0.4], [1, 1, 0, 0], [1, 0, 0, 0])
    make_run(tmp_path, "none-s1", [0.0, 0.4, 0.6], [1, 0, 0, 0], [1, 1, 0, 0])
    make_run(tmp_path, "dr_rp-s0", [0.1, 0.5, 0.9], [1, 1, 1, 1], [1, 1, 1, 0])
    return tmp_path


def test_discover_runs_groups_by_variant(ablation) -> None:
    runs = discover_runs(ablation)
    assert list(runs) == ["none", "dr_rp"]  # paper order
    assert [p.name for p in runs["none"]] == ["none-s0", "none-s1"]
    only = discover_runs(ablation, {"dr_rp-s0", "none-s1", "dr-s0"})  # one ablate call's runs
    assert {k: [p.name for p in v] for k, v in only.items()} == {"none": ["none-s1"],
                                                                 "dr_rp": ["dr_rp-s0"]}
    assert list(discover_runs(ablation / "dr_rp-s0")) == ["dr_rp-s0"]  # no config: dir name


def test_single_run_label_from_its_config(ablation) -> None:
    """A run's config.json names its variant (strict loader: unknown fields are an error)."""
    run = ablation / "none-s0"
    env = {"curriculum": {"variant": "rp"}}
    (run / "config.json").write_text(json.dumps({"extra": {"train": {"env": env}}}))
    assert discover_runs(run) == {"rp": [run]}
    env["curriculum"]["varient"] = "dr"
    (run / "config.json").write_text(json.dumps({"extra": {"train": {"env": env}}}))
    with pytest.raises(ValueError, match="unknown CurriculumConfig fields.*varient"):
        discover_runs(run)
    assert plot_figures_main([str(run), "--out", str(ablation / "figs")]) == 2


def test_mean_band_hand_computed() -> None:
    x, m, lo, hi = mean_band([(np.array([0.0, 1, 2]), np.array([0.0, 1, 2])),
                              (np.array([0.0, 2]), np.array([2.0, 4]))])
    np.testing.assert_allclose(x, [0, 1, 2])
    np.testing.assert_allclose(m, [1, 2, 3])  # second curve at x = 1 interpolates to 3
    np.testing.assert_allclose(lo, [0, 1, 2])
    np.testing.assert_allclose(hi, [2, 3, 4])


def test_fig5_curriculum_one_line_per_variant(ablation) -> None:
    fig = fig5_curriculum(discover_runs(ablation))
    ax = fig.axes[0]
    lines = ax.get_lines()
    assert len(lines) == 2
    assert "env steps" in ax.get_xlabel() and "β" in ax.get_ylabel()
    np.testing.assert_allclose(lines[0].get_xdata(), [100, 200, 300])
    np.testing.assert_allclose(lines[0].get_ydata(), [0.0, 0.3, 0.5])  # mean of 2 seeds
    np.testing.assert_allclose(lines[1].get_ydata(), [0.1, 0.5, 0.9])
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["None (n=2)", "DR+RP (n=1)"]
    assert len(ax.collections) == 1  # min-max band only where there are 2 seeds
    plt.close(fig)
    # against training minutes: rows 30 s apart
    fig = fig5_curriculum(discover_runs(ablation), "time_s")
    ax = fig.axes[0]
    assert "min" in ax.get_xlabel()
    np.testing.assert_allclose(ax.get_lines()[0].get_xdata(), [0.5, 1.0, 1.5])
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), [0.0, 0.3, 0.5])
    plt.close(fig)


def test_fig5_success_and_fig6_values(ablation) -> None:
    runs = discover_runs(ablation)
    fig = fig5_success(runs)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "box height (m)" and ax.get_ylabel() == "success rate (%)"
    none, dr_rp = ax.get_lines()
    np.testing.assert_allclose(none.get_xdata(), [0.1, 0.4])
    # none: seed 0 = (100 %, 0 %), seed 1 = (50 %, 0 %) -> mean (75, 0)
    np.testing.assert_allclose(none.get_ydata(), [75, 0])
    np.testing.assert_allclose(dr_rp.get_ydata(), [100, 100])
    plt.close(fig)
    fig = fig6_velocity(runs)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "target velocity v_t (m/s)" and "(%)" in ax.get_ylabel()
    none, dr_rp = ax.get_lines()
    np.testing.assert_allclose(none.get_ydata(), [75, 0])
    np.testing.assert_allclose(dr_rp.get_ydata(), [100, 50])
    plt.close(fig)
    # per-orientation view: trials alternate width / length -> none seed 0 width = trial 0 only
    fig = fig5_success(runs, orientation="width")
    np.testing.assert_allclose(fig.axes[0].get_lines()[0].get_ydata(), [100, 0])
    plt.close(fig)


def test_pooled_rates_pool_trials_with_a_wilson_band() -> None:
    """Seed 0 2/2, seed 1 1/4 -> 3 / 6 = 0.5 (the mean of the rates
    would be 0.625); Wilson 95 % of 3 / 6 by hand: centre (0.5 + z^2 / 12) / (1 + z^2 / 6) =
    0.5, half-width z sqrt(0.25 / 6 + z^2 / 144) / (1 + z^2 / 6) = 0.3124."""
    from parkour.figures.ablation import pooled_rates

    a = [{"successes": 2, "trials": 2}, {"successes": 0, "trials": 2}]
    b = [{"successes": 1, "trials": 4}, {"successes": 0, "trials": 4}]
    rate, lo, hi, n = pooled_rates([a, b])
    np.testing.assert_allclose(rate, [0.5, 0.0])
    np.testing.assert_array_equal(n, [6, 6])
    np.testing.assert_allclose([lo[0], hi[0]], [0.5 - 0.31237, 0.5 + 0.31237], atol=2e-5)
    assert lo[1] == 0.0 and 0.35 < hi[1] < 0.42  # 0 / 6: [0, z^2 / (n + z^2)] = [0, 0.390]


def test_fig5_success_at_the_reached_dr_scale(ablation) -> None:
    """dr_rp's line comes from eval/dr-reached/; none (full DR by its variant) falls back to
    its protocol file; a dr_rp run without the reached file draws nothing."""
    g = height_trials([0.1, 0.4], 2, 0.5, (0.4, 1.0), 0)
    write_sweep(ablation / "dr_rp-s0" / "eval" / "dr-reached", "height_sweep",
                sweep_rows(_rec([1, 0, 0, 0]), g, [0.1, 0.4], "height_m", 0.02,
                           {"v_target": 0.5}), HEIGHT_COLUMNS, {})
    fig = fig5_success(discover_runs(ablation), reached=True)
    none, dr_rp = fig.axes[0].get_lines()
    np.testing.assert_allclose(none.get_ydata(), [75, 0])  # as at full DR
    np.testing.assert_allclose(dr_rp.get_ydata(), [50, 0])
    assert "DR scale reached" in fig.axes[0].get_title()
    plt.close(fig)
    (ablation / "dr_rp-s0" / "eval" / "dr-reached" / "height_sweep.json").unlink()
    fig = fig5_success(discover_runs(ablation), reached=True)
    assert len(fig.axes[0].get_lines()) == 1
    plt.close(fig)


def test_fig4_terrain_geometry_and_labels() -> None:
    s = scene(0.5)
    assert s.height == pytest.approx(0.235)  # 0.02 + 0.5 * 0.43
    assert s.waypoints[0] == pytest.approx((0.0, 0.0))  # w1 on the box top centre
    assert s.start[0] == pytest.approx(-s.half[0] - 1.2)  # start_gap before the near face
    assert s.waypoints[1][0] == pytest.approx(s.half[0] + 0.6)
    assert s.waypoints[2][0] == pytest.approx(s.half[0] + 1.6)
    fig = fig4_terrain()
    assert len(fig.axes) == 6
    # side view path: start on the floor, w1 on the box top (0.235 m at beta 0.5), w2 / w3 on
    # the floor behind the box
    (path,) = [ln for ln in fig.axes[1].get_lines() if ln.get_linestyle() == ":"]
    np.testing.assert_allclose(path.get_ydata(), [0.0, 0.235, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(path.get_xdata()[2:], [s.half[0] + 0.6, s.half[0] + 1.6],
                               atol=1e-6)
    assert all("(m" in ax.get_xlabel() and "(m" in ax.get_ylabel() for ax in fig.axes)
    titles = [ax.get_title() for ax in fig.axes[:3]]
    assert "0.020 m" in titles[0] and "0.235 m" in titles[1] and "0.450 m" in titles[2]
    plt.close(fig)


def test_plot_figures_writes_pngs_and_cli(ablation, tmp_path_factory, capsys) -> None:
    paths = plot_figures(ablation)  # no eval/dr-reached/ files: no reached-DR figure
    assert sorted(p.name for p in paths) == sorted(set(FILES.values())
                                                    - {FILES["fig5_success_reached"]})
    assert all(p.stat().st_size > 10_000 for p in paths)
    out = tmp_path_factory.mktemp("figs")
    assert plot_figures_main([str(ablation / "none-s0"), "--out", str(out)]) == 0
    assert (out / FILES["fig5_success"]).is_file()
    assert plot_figures_main([str(ablation / "missing")]) == 2
    assert "error:" in capsys.readouterr().err
    empty = tmp_path_factory.mktemp("empty")
    assert plot_figures_main([str(empty)]) == 2
    assert "no training runs" in capsys.readouterr().err
