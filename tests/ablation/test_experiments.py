"""Ablation: results table on synthetic runs (hand-computed numbers), run status / resume
decisions, argv handling; the full ``parkour ablate`` on a tiny budget is a slow test."""

import json
import math
import os
import shutil
import time

import numpy as np
import pytest

from parkour.ablation.experiments import run_status
from parkour.ablation.results import (
    beta_series,
    collect_results,
    final_beta,
    first_reach,
    parse_run_name,
    relative_improvement,
    results_markdown,
    write_results,
)
from parkour.cli.ablate import ablate_main
from parkour.evaluation.protocol import height_trials
from parkour.evaluation.tables import sweep_rows, write_sweep
from parkour.training.config import expand_shorthands, split_preset


def write_run(root, name, betas, step=100, success=None):
    """A run dir with metrics rows (env_steps = step, 2 step, ...) and optionally an eval file
    whose height-sweep success rates are ``success`` (4 trials per height)."""
    d = root / name
    d.mkdir(parents=True)
    rows = [{"iteration": i + 1, "env_steps": (i + 1) * step, "curriculum/beta": b}
            for i, b in enumerate(betas)]
    (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if success is not None:
        heights = [0.1, 0.4][: len(success)]
        grid = height_trials(heights, 4, 0.5, (0.4, 1.0), seed=0)
        ok = np.concatenate([np.arange(4) < round(4 * s) for s in success]).astype(float)
        n = len(ok)
        rec = {"finished": np.ones(n, bool), "success": ok, "waypoints": 3 * ok,
               "fell": 1 - ok, "box_contact": np.zeros(n), "timeout": np.zeros(n),
               "steps": np.full(n, 100)}
        from parkour.evaluation.tables import HEIGHT_COLUMNS

        write_sweep(d / "eval", "height_sweep", sweep_rows(rec, grid, heights, "height_m", 0.02,
                                                           {"v_target": 0.5}),
                    HEIGHT_COLUMNS, {"trials": 4})
    return d


@pytest.fixture()
def synthetic(tmp_path):
    write_run(tmp_path, "none-s0", [0.0, 0.05, 0.2, 0.4, 0.6], success=[0.5, 0.0])
    write_run(tmp_path, "none-s1", [0.0, 0.1, 0.3, 0.5, 0.8], success=[1.0, 0.5])
    write_run(tmp_path, "dr_rp-s0", [0.1, 0.3, 0.6, 0.9, 0.9])
    write_run(tmp_path, "dr_rp-s1", [0.2, 0.4, 0.7, 0.9, 1.0])
    write_run(tmp_path, "rp-s0", [0.0, 0.0, 0.01, 0.02, 0.03])
    (tmp_path / "notes").mkdir()  # ignored: not a run
    return tmp_path


def test_metric_helpers_hand_computed() -> None:
    rows = [{"env_steps": 10, "curriculum/beta": 0.0}, {"env_steps": 20},
            {"env_steps": 30, "curriculum/beta": 0.3}, {"env_steps": 40, "curriculum/beta": 0.5}]
    steps, beta = beta_series(rows)
    np.testing.assert_array_equal(steps, [10, 30, 40])
    assert final_beta(rows, 2) == pytest.approx(0.4)
    assert final_beta(rows, 100) == pytest.approx(0.8 / 3)
    assert final_beta([], 2) is None
    assert first_reach(steps, beta, 0.25) == 30 and first_reach(steps, beta, 0.6) is None
    assert parse_run_name("dr_rp-s12") == ("dr_rp", 12)
    assert parse_run_name("cpu-none-s0") is None and parse_run_name("foo-s1") is None


def test_results_table_from_synthetic_runs(synthetic) -> None:
    res = collect_results(synthetic, ["none", "dr", "rp", "dr_rp"], [0.1, 0.5, 0.95], 2)
    assert list(res["variants"]) == ["none", "rp", "dr_rp"]  # dr has no runs
    none, dr_rp = res["variants"]["none"], res["variants"]["dr_rp"]
    # final beta = mean of the last 2 rows: none 0.5 and 0.65, dr_rp 0.9 and 0.95
    assert none["final_beta"]["mean"] == pytest.approx(0.575)
    assert none["final_beta"]["std"] == pytest.approx(0.075)
    assert (none["final_beta"]["min"], none["final_beta"]["max"]) == pytest.approx((0.5, 0.65))
    assert dr_rp["final_beta"]["mean"] == pytest.approx(0.925)
    # first row with beta >= 0.1: none 300 and 200 steps; dr_rp 100 and 100
    assert none["reach"]["0.1"]["steps"]["mean"] == pytest.approx(250)
    assert dr_rp["reach"]["0.1"]["steps"]["mean"] == pytest.approx(100)
    assert none["reach"]["0.5"] == {"reached": 2, "of": 2, "steps": pytest.approx(
        {"mean": 450.0, "std": 50.0, "min": 400.0, "max": 500.0, "n": 2})}
    assert dr_rp["reach"]["0.95"]["reached"] == 1
    assert res["variants"]["rp"]["reach"]["0.1"]["reached"] == 0
    # one ablate call's runs only (another process may train seed 1 in the same root)
    first = collect_results(synthetic, ["none", "dr_rp"], [0.1], 2,
                            only={"none-s0", "dr_rp-s0"})
    assert {v: r["final_beta"]["n"] for v, r in first["variants"].items()} == {"none": 1,
                                                                              "dr_rp": 1}
    assert first["variants"]["none"]["final_beta"]["mean"] == pytest.approx(0.5)  # seed 0's
    # success: mean over heights per seed (0.25, 0.75), then over seeds
    assert none["mean_success"]["mean"] == pytest.approx(0.5)
    assert dr_rp["mean_success"] is None
    assert res["improvement_dr_rp_over_none"] == pytest.approx(0.925 / 0.575 - 1)
    # bootstrap over seeds: each extreme resample (both seeds the same) has mass 1/16 > 2.5 %
    ci = res["improvement_interval"]
    assert (ci["low"], ci["high"]) == pytest.approx((0.9 / 0.65 - 1, 0.95 / 0.5 - 1))
    md = results_markdown(res)
    assert "| none | 2 |" in md and "not reached" in md and "(1/2 seeds)" in md
    assert f"{100 * (0.925 / 0.575 - 1):+.1f} %" in md and "+31 %" in md
    assert "0.575 ± 0.075 [0.500, 0.650]" in md
    mdp, jsp = write_results(synthetic, res)
    assert mdp.read_text() == md
    assert json.loads(jsp.read_text())["variants"]["none"]["final_beta"]["n"] == 2


def test_relative_improvement_missing_or_zero() -> None:
    assert relative_improvement({"variants": {}}) is None
    zero = {"variants": {"none": {"final_beta": {"mean": 0.0}},
                         "dr_rp": {"final_beta": {"mean": 0.5}}}}
    assert relative_improvement(zero) is None
    paper = {"variants": {"none": {"final_beta": {"mean": 0.71}},
                          "dr_rp": {"final_beta": {"mean": 0.93}}}}
    assert relative_improvement(paper) == pytest.approx(0.31, abs=0.005)


def test_run_status(tmp_path) -> None:
    d = tmp_path / "none-s0"
    assert run_status(d, 3) == "new"
    write_run(tmp_path, "none-s0", [0.0, 0.1])  # 2 iterations, no checkpoint, no policy
    assert run_status(d, 3) == "restart"
    ck = d / "checkpoints" / "step_000000002"
    (ck / "state").mkdir(parents=True)
    (ck / "meta.json").write_text(json.dumps({"iteration": 2}))
    (ck / "state" / "_CHECKPOINT_METADATA").write_text("{}")
    assert run_status(d, 3) == "resume"
    (d / "policy.npz").write_bytes(b"")
    assert run_status(d, 3) == "resume"  # budget of 3 iterations not reached
    assert run_status(d, 2) == "done"
    shutil.rmtree(ck.parent)  # finished for 2 iterations, no checkpoint: never restarted
    assert run_status(d, 3) == "finished" and run_status(d, 2) == "done"
    (d / "policy.npz").unlink()  # partial: no policy, no checkpoint
    assert run_status(d, 3) == "restart" and run_status(d, 2) == "restart"


def test_finished_run_for_a_smaller_budget_is_never_deleted(tmp_path, capsys) -> None:
    """policy.npz + 0 of 1 budgeted iterations, no checkpoint: ablate refuses, files kept."""
    root = tmp_path / "ablate"
    d = write_run(root, "none-s0", [])
    (d / "policy.npz").write_bytes(b"trained")
    before = sorted(p.name for p in d.iterdir())
    assert ablate_main(["--runs-dir", str(root), *TINY, "--no-eval", "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert "refusing to delete" in err and "policy.npz, 0 iterations" in err
    assert "than 1 iterations" in err
    assert sorted(p.name for p in d.iterdir()) == before
    assert (d / "policy.npz").read_bytes() == b"trained"


def test_table_only_tabulates_the_trained_runs_and_names_the_rest(tmp_path, capsys) -> None:
    """--table-only: the runs trained to the budget (policy.npz + 1 of 1 iterations) are in the
    table with their hand-set final beta; a run without a policy and a missing one are named
    and left out; nothing is trained, evaluated or deleted."""
    root = tmp_path / "ablate"
    for name, beta in (("none-s0", 0.2), ("none-s1", 0.4), ("dr_rp-s0", 0.6)):
        write_run(root, name, [beta], step=64)
        (root / name / "policy.npz").write_bytes(b"trained")
    partial = write_run(root, "dr_rp-s1", [0.9], step=64)  # no policy.npz: still training
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    argv = ["--runs-dir", str(root), *TINY, "--seeds", "2", "--table-only", "--no-figures"]
    assert ablate_main(argv) == 0
    out = capsys.readouterr().out
    assert "training " not in out and "evaluating " not in out
    assert f"left out {partial}: not trained to the budget (restart)" in out
    res = json.loads((root / "results.json").read_text())
    assert res["variants"]["none"]["final_beta"]["mean"] == pytest.approx(0.3)
    assert list(res["variants"]["dr_rp"]["seeds"]) == ["0"]
    assert res["variants"]["dr_rp"]["final_beta"]["mean"] == pytest.approx(0.6)
    assert res["left_out"] == ["dr_rp-s1"]
    md = (root / "results.md").read_text()
    assert "| none | 2 |" in md and "| dr_rp | 1 |" in md
    assert "not trained to the budget yet): dr_rp-s1." in md
    assert all(p.read_bytes() == b for p, b in before.items())
    assert {p.name for p in root.iterdir()} == {"none-s0", "none-s1", "dr_rp-s0", "dr_rp-s1",
                                                "results.md", "results.json"}


def _strict_loads(text: str):
    def reject(name: str):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=reject)


def test_results_json_is_strict_json(tmp_path) -> None:
    """NaN / inf anywhere in the results become null (json never calls default for floats)."""
    write_run(tmp_path, "none-s0", [0.2, float("nan")])  # metrics.jsonl may hold NaN
    write_run(tmp_path, "dr_rp-s0", [0.4, 0.6])
    res = collect_results(tmp_path, ["none", "dr_rp"], [0.5], 1)
    assert math.isnan(res["variants"]["none"]["final_beta"]["mean"])
    res["extra"] = {"inf": float("inf"), "np": np.float32("-inf"), "arr": np.array([1.5, np.nan]),
                    "tuple": (1, np.int64(2)), "ok": np.float64(0.25)}
    _, js = write_results(tmp_path, res)
    doc = _strict_loads(js.read_text())
    none = doc["variants"]["none"]
    assert none["final_beta"] == {"mean": None, "std": None, "min": None, "max": None, "n": 1}
    assert none["seeds"]["0"]["final_beta"] is None
    assert doc["variants"]["dr_rp"]["final_beta"]["mean"] == pytest.approx(0.6)
    assert doc["improvement_dr_rp_over_none"] is None
    assert doc["extra"] == {"inf": None, "np": None, "arr": [1.5, None], "tuple": [1, 2],
                            "ok": 0.25}
    assert doc["thresholds"] == [0.5]


def test_argv_handling(capsys) -> None:
    assert expand_shorthands(["--num-envs", "8", "--total_env_steps=64", "--episode-length-s",
                              "1", "--runs-dir", "x"]) == [
        "--ppo.num-envs", "8", "--ppo.total-env-steps=64", "--env.episode-length-s", "1",
        "--runs-dir", "x"]
    assert split_preset(["--preset", "paper", "--seeds", "2"]) == ("paper", ["--seeds", "2"])
    assert split_preset(["--preset=cpu"]) == ("cpu", [])
    assert ablate_main(["--preset", "gpu"]) == 2
    assert "error: unknown preset" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:  # AblateArgs.__post_init__, in tyro's parse
        ablate_main(["--variants", "none", "bogus", "--no-eval"])
    assert stop.value.code == 2
    assert "unknown curriculum variant" in capsys.readouterr().err
    assert ablate_main(["--ppo.max-minutes", "30", "--runs-dir", "/nonexistent/x"]) == 2
    assert capsys.readouterr().err == ("error: --ppo.max-minutes is not an ablate option (the "
                                       "variants are compared at one env-step budget: use "
                                       "--total-env-steps)\n")


TINY = ["--variants", "none", "dr_rp", "--num-envs", "8", "--unroll-length", "8",
        "--num-minibatches", "2", "--num-updates-per-batch", "1", "--total-env-steps", "64",
        "--episode-length-s", "1.0", "--eval-trials", "2", "--eval-heights", "2",
        "--eval-batch-size", "8", "--no-progress", "--last-rows", "1"]


@pytest.mark.slow
def test_ablate_tiny_budget_then_skip(tmp_path, capsys) -> None:
    root = tmp_path / "ablate"
    assert ablate_main(["--runs-dir", str(root), *TINY]) == 0
    out = capsys.readouterr().out
    assert out.count("training ") == 2 and out.count("evaluating ") == 2
    for name in ("none-s0", "dr_rp-s0"):
        assert (root / name / "policy.npz").is_file()
        assert (root / name / "eval" / "height_sweep.json").is_file()
        assert (root / name / "eval" / "velocity_sweep.json").is_file()
    md = (root / "results.md").read_text()
    assert "| none | 1 |" in md and "| dr_rp | 1 |" in md
    for png in ("fig4_terrain", "fig5_curriculum", "fig5_success_vs_height",
                "fig6_success_vs_velocity"):
        assert (root / "figures" / f"{png}.png").is_file()
    t0 = time.perf_counter()
    assert ablate_main(["--runs-dir", str(root), *TINY]) == 0
    again = time.perf_counter() - t0
    out = capsys.readouterr().out
    assert out.count("skipped ") == 4 and "training " not in out and "evaluating " not in out
    assert again < 60


def test_core_sets_split_the_allowed_cores() -> None:
    from parkour.ablation.parallel import core_sets

    assert core_sets(2, [0, 1]) == [(0,), (1,)]
    assert core_sets(2, [0, 1, 2, 3, 4]) == [(0, 1, 2), (3, 4)]
    assert core_sets(3, [4, 5, 6, 7]) == [(4, 5), (6,), (7,)]
    assert core_sets(1, [2, 3]) == [(2, 3)]
    with pytest.raises(ValueError, match="--jobs 3 exceeds the 2 cores"):
        core_sets(3, [0, 1])
    with pytest.raises(ValueError, match="--jobs must be >= 1"):
        core_sets(0, [0, 1])


def test_last_iteration_reads_the_tail_and_skips_a_torn_line(tmp_path) -> None:
    from parkour.ablation.parallel import last_iteration

    assert last_iteration(tmp_path / "missing") == 0
    rows = "".join(json.dumps({"iteration": i, "pad": "x" * 500}) + "\n" for i in range(1, 400))
    (tmp_path / "metrics.jsonl").write_text(rows + '{"iteration": 400, "pa')
    assert last_iteration(tmp_path) == 399


def test_ablate_refuses_more_jobs_than_cores_before_any_work(tmp_path, capsys) -> None:
    import os

    n = len(os.sched_getaffinity(0))
    root = tmp_path / "ablate"
    assert ablate_main(["--runs-dir", str(root), "--jobs", str(n + 1), *TINY]) == 2
    assert f"--jobs {n + 1} exceeds" in capsys.readouterr().err
    assert not root.exists()


@pytest.mark.slow
def test_ablate_two_jobs_pinned_then_skip_and_resume(tmp_path, capfd) -> None:
    """Two runs at once (one core each on a 2-core machine), then a second call retrains
    nothing; a third with a larger budget resumes both from their checkpoints."""
    root = tmp_path / "ablate"
    args = ["--runs-dir", str(root), "--jobs", "2", "--no-eval", "--no-figures", *TINY]
    assert ablate_main(args) == 0
    out = capfd.readouterr().out
    assert out.count("started ") == 2 and out.count("finished ") == 2
    assert "cores [0]" in out and "cores [1]" in out
    for name in ("none-s0", "dr_rp-s0"):
        assert (root / name / "policy.npz").is_file()
    assert ablate_main(args) == 0
    out = capfd.readouterr().out
    assert out.count("skipped ") == 2 and "started " not in out
    more = [a if a != "64" else "128" for a in args]  # --total-env-steps: one more iteration
    assert ablate_main(more) == 0
    out = capfd.readouterr().out
    assert out.count("resuming ") == 2


def test_ablate_writes_only_under_its_runs_dir(tmp_path, monkeypatch, capsys) -> None:
    """--runs-dir is the ablation's root: the runs, results.md / .json land there and the
    working directory stays empty (the old --root flag is gone: one flag, one meaning)."""
    cwd, root = tmp_path / "cwd", tmp_path / "mine"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    tiny = [a for a in TINY if a != "dr_rp"]  # --variants none
    assert ablate_main(["--runs-dir", str(root), *tiny, "--no-eval", "--no-figures"]) == 0
    assert f"ablate: wrote {root}/results.md" in capsys.readouterr().out
    assert list(cwd.iterdir()) == []
    assert (root / "none-s0" / "policy.npz").is_file()
    assert (root / "results.md").is_file() and (root / "results.json").is_file()
    with pytest.raises(SystemExit) as stop:
        ablate_main(["--root", str(root), *tiny])
    assert stop.value.code == 2 and "--root" in capsys.readouterr().err


def test_waypoint_reach_uses_waypoints_per_finished_episode() -> None:
    """Rows log per-step means (waypoints x done, done): per episode = their window sums'
    ratio. Window 2: (0 + 1) / (1 + 1) = 0.5, (1 + 3) / (1 + 2) = 1.33 at 300 -> 300."""
    from parkour.ablation.results import waypoint_reach

    rows = [{"env_steps": 100 * (i + 1), "episode/waypoints": w, "episode/done": d}
            for i, (w, d) in enumerate([(0.0, 1.0), (1.0, 1.0), (3.0, 2.0), (0.0, 0.0)])]
    assert waypoint_reach(rows, goal=1.0, window=2) == 300
    assert waypoint_reach(rows, goal=1.0, window=1) == 200  # 1 / 1 at the second row
    assert waypoint_reach(rows, goal=2.0, window=1) is None  # 3 / 2 = 1.5 at best
    assert waypoint_reach(rows[3:], goal=1.0, window=1) is None  # no episode ended: NaN


def test_reached_dr_scale_is_the_mean_of_the_last_rows(tmp_path) -> None:
    from parkour.ablation.experiments import reached_dr_scale

    rows = [{"iteration": i, "env_steps": i, "env/dr_scale": v}
            for i, v in enumerate([0.1, 0.2, 0.3, 0.5], 1)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert reached_dr_scale(tmp_path, 2) == 0.4
    assert reached_dr_scale(tmp_path, 10) == 0.275
    assert reached_dr_scale(tmp_path / "none", 2) is None


@pytest.mark.slow
def test_killed_two_job_ablation_resumes_with_the_same_command(tmp_path) -> None:
    """``parkour ablate --jobs 2`` (a real process) gets SIGTERM once both runs have a
    checkpoint: it exits 130 (interrupted) with both checkpoints saved and no policy.npz
    missing its run; the same command then resumes both runs (not restarts) to the budget."""
    import os
    import signal
    import subprocess
    import sys

    root = tmp_path / "ablate"
    steps = [a if a != "64" else "12800" for a in TINY]  # 200 iterations of 64 env steps
    cmd = [sys.executable, "-m", "parkour.cli", "ablate", "--runs-dir", str(root), "--jobs",
           "2", "--no-eval", "--no-figures", "--checkpoint-every", "5", *steps]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ckpts = [root / n / "checkpoints" for n in ("none-s0", "dr_rp-s0")]
    deadline = time.monotonic() + 600
    while not all(c.is_dir() and any(c.glob("step_*")) for c in ckpts):
        assert p.poll() is None, p.communicate()[0][-3000:]
        assert time.monotonic() < deadline, "no checkpoints after 600 s"
        time.sleep(0.5)
    os.kill(p.pid, signal.SIGTERM)
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 130, out[-3000:]
    assert out.count("interrupted: checkpoint saved") == 2, out[-3000:]
    partial = [sum(1 for _ in open(root / n / "metrics.jsonl")) for n in ("none-s0", "dr_rp-s0")]
    assert all(0 < k < 200 for k in partial), partial
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert again.stdout.count("resuming ") == 2 and "restarting" not in again.stdout
    for n in ("none-s0", "dr_rp-s0"):
        rows = [json.loads(line) for line in open(root / n / "metrics.jsonl")]
        assert [r["iteration"] for r in rows] == list(range(1, 201))
        assert (root / n / "policy.npz").is_file()


def _fake_job(cfg, progress, log) -> str:
    """A job's body for the train_parallel test: by run name, done (0), stopped by a signal of
    its own (KeyboardInterrupt: what a SIGTERM to a training becomes, exit code 130) or failed
    (a RuntimeError: exit code 1)."""
    name = cfg.resolved_run_name()
    if name.startswith("stopped"):
        raise KeyboardInterrupt
    if name.startswith("broken"):
        raise RuntimeError("boom")
    return "trained"


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="two jobs need two cores")
def test_a_job_stopped_from_outside_is_interrupted_and_a_failure_is_one_line(
        tmp_path, capsys) -> None:
    """Real job processes: a job interrupted by a signal sent to it (not to the parent) is
    'interrupted', the others still run, and the parent ends with KeyboardInterrupt; a job
    that fails makes `JobsFailedError` name it (the CLI's one line, exit code 1)."""
    from parkour.ablation.parallel import JobsFailedError, train_parallel
    from parkour.training.config import TrainConfig

    cfg = lambda name: TrainConfig(run_name=name, runs_dir=str(tmp_path))  # noqa: E731
    lines: list[str] = []
    with pytest.raises(KeyboardInterrupt):
        train_parallel([cfg("stopped-a"), cfg("fine-b"), cfg("fine-c")], 2, _fake_job,
                       lambda c: False, lines.append, interval=1e9)
    assert any(ln.startswith("interrupted stopped-a") for ln in lines), lines
    assert "finished fine-b" in lines and "finished fine-c" in lines, lines
    lines.clear()
    with pytest.raises(JobsFailedError, match=r"^1 run\(s\) failed: broken-a \(their output"):
        train_parallel([cfg("broken-a"), cfg("stopped-b")], 2, _fake_job, lambda c: False,
                       lines.append, interval=1e9)
    assert any(ln.startswith("failed broken-a (exit code 1)") for ln in lines), lines


@pytest.mark.slow
def test_an_archived_ablation_continues_elsewhere_with_nothing_to_do(tmp_path, capsys) -> None:
    """tools/archive_ablation.py: the archive (thinned rows + the tail, policy, evals) copied
    into a new root is 'done' for the same command, which trains and evaluates nothing, and
    its results table gives the full root's final beta (the tail keeps the last rows)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "archive_ablation", Path(__file__).parents[2] / "tools" / "archive_ablation.py")
    archive = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(archive)
    root, dest, again = tmp_path / "root", tmp_path / "archive", tmp_path / "again"
    tiny = [a if a != "64" else "192" for a in TINY]  # 3 iterations: a thinned middle
    assert ablate_main(["--runs-dir", str(root), *tiny]) == 0
    assert archive.main([str(root), str(dest), "--command", "parkour ablate ...", "--every", "2",
                         "--head", "0", "--tail", "1"]) == 0
    rows = [json.loads(x) for x in (dest / "none-s0" / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 3] and "by_height/10-15cm/done" not in rows[0]
    shutil.copytree(dest, again)
    capsys.readouterr()
    assert ablate_main(["--runs-dir", str(again), *tiny]) == 0
    out = capsys.readouterr().out
    assert out.count("skipped ") >= 4 and "training " not in out and "evaluating " not in out
    full, copied = (json.loads((d / "results.json").read_text()) for d in (root, again))
    for v in ("none", "dr_rp"):
        assert copied["variants"][v]["final_beta"] == full["variants"][v]["final_beta"]
