"""``parkour train --resume`` continues a run under the config it saved (no flag to repeat),
and a flag that would change the run's task or math is one error line naming the field (real
config files of the climb preset, the real CLI; nothing trains)."""

import dataclasses
import json
from pathlib import Path

import pytest

from parkour import cli
from parkour.common import runs
from parkour.training.config import preset, to_dict
from parkour.training.resume import env_changes, saved_config


def _changed_climb():
    """The climb preset with non-default values on both halves (env and PPO), its physics
    backend resolved as the trainer records it."""
    cfg = preset("climb")
    env = dataclasses.replace(cfg.env, dr_scale=0.4, curriculum=dataclasses.replace(
        cfg.env.curriculum, num_levels=50), sim=dataclasses.replace(cfg.env.sim,
                                                                    backend="mujoco"))
    ppo = dataclasses.replace(cfg.ppo, lr_schedule="adaptive_kl", learning_rate=1e-5,
                              entropy_cost=5e-3, seed=3)
    return dataclasses.replace(cfg, env=env, ppo=ppo, run_name="r", plot=False)


@pytest.fixture
def saved_run(tmp_path) -> Path:
    """A run dir holding the config.json the trainer writes (ppo + extra.train), no checkpoint."""
    cfg = _changed_climb()
    run = tmp_path / "r"
    run.mkdir()
    doc = {"ppo": cfg.ppo.to_dict(), "extra": {"train": to_dict(dataclasses.replace(cfg,
                                                                                    ppo=None))}}
    (run / "config.json").write_text(json.dumps(doc))
    (run / runs.RUN_MARKER).write_text("")
    return run


def _cli(argv, capsys):
    try:
        code = cli.main(argv)
    except SystemExit as stop:
        code = stop.code
    return code, [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def test_the_saved_config_is_rebuilt_exactly(saved_run) -> None:
    cfg = _changed_climb()
    got = saved_config(saved_run)
    assert got is not None and to_dict(got) == to_dict(cfg)
    assert got.ppo == cfg.ppo and got.env == cfg.env
    assert saved_config(saved_run.parent / "missing") is None


def test_env_changes_name_each_field_but_the_pool_size() -> None:
    cfg = _changed_climb().env
    threads = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, threads=cfg.sim.threads
                                                               + 1))
    assert env_changes(cfg, threads) == []
    other = dataclasses.replace(cfg, dr_scale=1.0, curriculum=dataclasses.replace(
        cfg.curriculum, num_levels=200))
    assert env_changes(cfg, other) == ["curriculum.num_levels: 50 -> 200", "dr_scale: 0.4 -> 1.0"]


def test_resume_without_flags_takes_the_run_s_config(saved_run, capsys) -> None:
    """No flag but the run's place: the checks pass (the run's own config) and the trainer gets
    as far as the missing checkpoint; with the preset's defaults instead, the PPO check would
    name lr_schedule, learning_rate, entropy_cost and seed."""
    code, err = _cli(["train", "--resume", "--runs-dir", str(saved_run.parent), "--run-name",
                      "r", "--no-progress"], capsys)
    assert code == 2 and len(err) == 1 and "holds no complete checkpoint" in err[0], err


@pytest.mark.parametrize(("flags", "names"), [
    (["--env.dr-scale", "1"], "env.dr_scale: 0.4 -> 1.0"),
    (["--env.curriculum.num-levels", "200"], "env.curriculum.num_levels: 50 -> 200"),
    (["--ppo.entropy-cost", "0.01"], "entropy_cost: 0.005 -> 0.01"),
    (["--preset", "cpu"], "trained with --preset climb, not cpu"),
    (["--semantics", "paper"], "trained with --semantics project, not paper"),
])
def test_a_flag_that_changes_the_run_is_one_line(flags, names, saved_run, capsys) -> None:
    before = (saved_run / "config.json").read_text()
    code, err = _cli(["train", "--resume", "--runs-dir", str(saved_run.parent), "--run-name",
                      "r", "--no-progress", *flags], capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("error: cannot resume"), err
    assert names in err[0], err
    assert (saved_run / "config.json").read_text() == before  # the run is untouched
    assert {p.name for p in saved_run.iterdir()} <= {runs.RUN_MARKER, runs.LOCK_FILE,
                                                     "config.json"}
