"""Evaluation protocol: Wilson intervals, first-episode bookkeeping, trial grids, aggregation,
and the sweeps of the zero / random policies on real MJX physics (one compiled program)."""

import csv
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from parkour.cli.eval import eval_main
from parkour.common.runs import config_from_dict
from parkour.evaluation.policies import baseline_policy
from parkour.evaluation.protocol import eval_env_config, height_grid, height_trials, velocity_trials
from parkour.evaluation.tables import HEIGHT_COLUMNS, VELOCITY_COLUMNS, sweep_rows, wilson_interval
from parkour.evaluation.trials import empty_record, make_rollout, record_first, run_trials
from parkour.task.config import EnvConfig
from parkour.task.env import BoxClimbEnv
from parkour.training.config import to_dict

# --- statistics ------------------------------------------------------------------------------


def test_height_grid_and_trial_grids() -> None:
    assert height_grid(10) == pytest.approx(
        [0.02 + i * 0.43 / 9 for i in range(10)], abs=1e-6)
    assert height_grid(1, 0.3, 0.3) == [0.3]
    with pytest.raises(ValueError):
        height_grid(0)
    g = height_trials([0.1, 0.2], 3, None, (0.4, 1.0), seed=0)
    np.testing.assert_array_equal(g.group, [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(g.orientation, [0, 1, 0, 0, 1, 0])
    np.testing.assert_allclose(g.height_m, [0.1, 0.1, 0.1, 0.2, 0.2, 0.2])
    assert ((g.v_target >= 0.4) & (g.v_target <= 1.0)).all()  # never the v_t = 0 stand
    again = height_trials([0.1, 0.2], 3, None, (0.4, 1.0), seed=0)
    np.testing.assert_array_equal(g.v_target, again.v_target)  # seeded
    fixed = height_trials([0.1], 2, 0.6, (0.4, 1.0), seed=0)
    np.testing.assert_allclose(fixed.v_target, [0.6, 0.6])
    v = velocity_trials([0.4, 0.8], 2, 0.275)
    np.testing.assert_allclose(v.v_target, [0.4, 0.4, 0.8, 0.8])
    np.testing.assert_allclose(v.height_m, 0.275)
    np.testing.assert_array_equal(v.orientation, [0, 1, 0, 1])


# --- first-episode bookkeeping -----------------------------------------------------------------


def _step(rec, t, done, success, waypoints):
    z = jnp.zeros(3)
    return record_first(rec, jnp.asarray(done, jnp.float32), jnp.asarray(success, jnp.float32),
                        jnp.asarray(waypoints), z, z, z, jnp.asarray(t), jnp.full(3, 0.2),
                        jnp.zeros(3, jnp.int32))


def test_only_the_first_finished_episode_counts() -> None:
    rec = empty_record(3)
    rec = _step(rec, 1, [0, 1, 0], [0, 1, 0], [0, 3, 0])  # env 1 succeeds at t = 1
    rec = _step(rec, 2, [1, 1, 0], [0, 0, 0], [1, 0, 0])  # env 0 fails; env 1's 2nd: ignored
    rec = _step(rec, 3, [0, 0, 1], [0, 0, 1], [0, 0, 3])  # env 2 succeeds
    rec = _step(rec, 4, [1, 1, 1], [1, 1, 0], [3, 3, 0])  # later episodes: all ignored
    np.testing.assert_array_equal(np.asarray(rec.finished), [True, True, True])
    np.testing.assert_array_equal(np.asarray(rec.success), [0, 1, 1])
    np.testing.assert_array_equal(np.asarray(rec.waypoints), [1, 3, 3])
    np.testing.assert_array_equal(np.asarray(rec.steps), [2, 1, 3])


def test_sweep_rows_hand_computed() -> None:
    grid = height_trials([0.3], 4, 0.5, (0.4, 1.0), seed=0)  # orientations 0 1 0 1
    rec = {
        "finished": np.array([1, 1, 1, 0], bool),  # trial 3 never finished: a failure
        "success": np.array([1.0, 0.0, 1.0, 1.0]),
        "waypoints": np.array([3, 1, 3, 2]),
        "fell": np.array([0.0, 1.0, 0.0, 0.0]),
        "box_contact": np.zeros(4), "timeout": np.array([0.0, 0.0, 0.0, 1.0]),
        "steps": np.array([500, 100, 600, 700]),
    }
    rows = sweep_rows(rec, grid, [0.3], "height_m", 0.02, {"v_target": 0.5})
    by = {r["orientation"]: r for r in rows}
    assert [r["orientation"] for r in rows] == ["width", "length", "all"]
    assert (by["width"]["trials"], by["width"]["successes"]) == (2, 2)
    assert (by["length"]["trials"], by["length"]["successes"]) == (2, 0)
    a = by["all"]
    assert (a["trials"], a["successes"], a["success_rate"]) == (4, 2, 0.5)
    assert (a["ci_low"], a["ci_high"]) == pytest.approx(wilson_interval(2, 4))
    assert a["mean_waypoints"] == pytest.approx(9 / 4)
    assert a["fall_rate"] == 0.25 and a["timeout_rate"] == 0.25
    assert a["mean_duration_s"] == pytest.approx(1900 / 4 * 0.02)
    assert set(HEIGHT_COLUMNS) <= set(a)


def test_a_run_config_with_the_retired_curriculum_fields_reads_back() -> None:
    """Runs written before the box bounds and the waypoint count left CurriculumConfig (their
    config.json holds num_waypoints 3, min_height 0.02, max_height_range 0.43) read as before;
    another value of a retired field is refused, naming it."""
    old = to_dict(EnvConfig())
    old["curriculum"] |= {"num_waypoints": 3, "min_height": 0.02, "max_height_range": 0.43}
    assert config_from_dict(EnvConfig(), json.loads(json.dumps(old))) == EnvConfig()
    old["curriculum"]["num_waypoints"] = 4
    with pytest.raises(ValueError, match=r"CurriculumConfig.num_waypoints = 4 .* retired"):
        config_from_dict(EnvConfig(), old)


def test_env_config_round_trip_and_eval_config() -> None:
    cfg = EnvConfig(episode_length_s=3.0)
    cfg = dataclasses.replace(
        cfg, terrain=dataclasses.replace(cfg.terrain, long_side=(1.3, 1.5)),
        curriculum=dataclasses.replace(cfg.curriculum, variant="dr"),
    )
    back = config_from_dict(EnvConfig(), json.loads(json.dumps(to_dict(cfg))))
    assert back == cfg and isinstance(back.terrain.long_side, tuple)
    with pytest.raises(ValueError, match="unknown"):
        config_from_dict(EnvConfig(), {"not_a_field": 1})
    ev = eval_env_config(cfg, episode_length_s=1.0)
    assert ev.curriculum.variant == "none" and ev.fixed_level == ev.curriculum.top_level
    assert ev.episode_length_s == 1.0 and ev.terrain == cfg.terrain


def test_bad_input_returns_2(tmp_path, capsys) -> None:
    assert eval_main(["--policy", "trained"]) == 2
    assert "error:" in capsys.readouterr().err
    assert eval_main([str(tmp_path / "missing")]) == 2
    assert "error:" in capsys.readouterr().err
    for flag in ("--trials", "--heights"):  # EvalConfig.__post_init__, in tyro's parse: one line
        with pytest.raises(SystemExit) as exit_info:
            eval_main(["--policy", "zero", flag, "0"])
        assert exit_info.value.code == 2
        assert f"error: {flag} must be >= 1, got 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:  # tyro rejects the choice in one line
        eval_main(["--policy", "zero", "--backend", "physx"])
    assert exit_info.value.code == 2
    assert "backend" in capsys.readouterr().err


# --- MJX: zero / random policy (one compiled program: 8 envs, 1 s time-out) ----------------------

EVAL_ARGS = ["--trials", "4", "--heights", "2", "--velocities", "0.4", "0.8",
             "--episode-length-s", "1.0", "--batch-size", "8"]


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    out = {}
    for pol in ("zero", "random"):
        d = tmp_path_factory.mktemp(pol)
        assert eval_main(["--policy", pol, *EVAL_ARGS, "--out", str(d)]) == 0
        out[pol] = d
    return out


def test_eval_files_have_the_documented_columns(sweeps) -> None:
    for d in sweeps.values():
        for stem, cols, n_values in (("height_sweep", HEIGHT_COLUMNS, 2),
                                     ("velocity_sweep", VELOCITY_COLUMNS, 2)):
            doc = json.loads((d / f"{stem}.json").read_text())
            assert list(doc["columns"]) == list(cols)
            assert doc["protocol"]["max_steps"] == 50 and doc["protocol"]["trials"] == 4
            assert doc["protocol"]["physics"] == "mujoco"  # 'auto' on a CPU-only JAX
            with open(d / f"{stem}.csv") as f:
                rows = list(csv.DictReader(f))
            assert list(rows[0]) == list(cols)
            assert len(rows) == len(doc["rows"]) == 3 * n_values
            for r in doc["rows"]:
                assert r["trials"] == (4 if r["orientation"] == "all" else 2)
                assert 0 <= r["successes"] <= r["trials"]
                assert r["ci_low"] <= r["success_rate"] <= r["ci_high"]
        heights = [r["height_m"] for r in json.loads((d / "height_sweep.json").read_text())["rows"]]
        assert heights == [0.02] * 3 + [0.45] * 3


def test_zero_and_random_policies_never_succeed(sweeps) -> None:
    # 1 s is too short to reach even waypoint 1 (>= 1.5 m away) holding q_nom or flailing.
    for pol, d in sweeps.items():
        for stem in ("height_sweep", "velocity_sweep"):
            for r in json.loads((d / f"{stem}.json").read_text())["rows"]:
                assert r["successes"] == 0 and r["mean_waypoints"] == 0.0, (pol, r)
                assert r["mean_duration_s"] <= 1.0 + 1e-9


def test_forced_values_recorded_and_every_trial_ends(sweeps) -> None:
    # Same env config, policy family and batch shape as the sweeps: reuses their program.
    env = BoxClimbEnv(eval_env_config(EnvConfig(), episode_length_s=1.0))
    grid = height_trials([0.1, 0.4], 4, 0.5, (0.4, 1.0), seed=0)
    rec = run_trials(env, baseline_policy("zero"), grid, jax.random.PRNGKey(3), 8)
    assert rec["finished"].all() and (rec["steps"] <= 50).all()
    np.testing.assert_allclose(rec["height"], grid.height_m, atol=1e-6)
    np.testing.assert_array_equal(rec["orientation"], grid.orientation)
    ended = (rec["fell"] + rec["box_contact"] + rec["timeout"] + rec["success"]) > 0
    assert ended.all()
    # a timed-out first episode lasts exactly the 50-step horizon
    assert (rec["steps"][rec["timeout"] > 0] == 50).all()


def test_policy_program_key_covers_network_and_std_eps() -> None:
    from parkour.evaluation.policies import policy_program_key

    spec = {"network": {"hidden": [64, 64]}, "normalizer_std_eps": 1e-8,
            "obs_layout": {"actor": [0, 45]}, "action_size": 12}
    base = policy_program_key(spec)
    assert base == policy_program_key(json.loads(json.dumps(spec)))
    assert base != policy_program_key({**spec, "normalizer_std_eps": 1e-5})
    assert base != policy_program_key({**spec, "obs_clip": 5.0})
    assert base != policy_program_key({**spec, "network": {"hidden": [64, 64], "act": "elu"}})


# --- the protocol end to end: a trial that succeeds, and the ways one fails ------------------
class _Teleport:
    """The evaluation env with the trunk placed, before every physics step, at the current
    waypoint: upright 0.30 m above the terrain there (``mode='walk'``), 0.05 m inside the box
    top (``'box'``: trunk-box contact) or lying on its side (``'fall'``), at rest; ``'stay'``
    holds it upright at its start (no progress: a time-out). The real
    env steps the real MuJoCo physics from there; only the robot's locomotion is scripted."""

    def __init__(self, env: BoxClimbEnv, mode: str):
        self.env, self.cfg, self.mode = env, env.cfg, mode

    def reset_with(self, *args):
        return self.env.reset_with(*args)

    def step(self, s, action):
        from parkour.physics.terrain import height_at

        w = (s.commands.start if self.mode == "stay"
             else s.commands.waypoints[jnp.minimum(s.commands.index, 2)])  # [2]
        ground = height_at(w[None], s.box)[0]
        z = {"walk": ground + 0.30, "stay": ground + 0.30, "box": s.box.height - 0.05,
             "fall": ground + 0.10}[self.mode]
        quat = jnp.asarray([0.7071068, 0.7071068, 0.0, 0.0] if self.mode == "fall"
                           else [1.0, 0.0, 0.0, 0.0])  # 90 deg roll / upright
        q = s.data.qpos.at[0:2].set(w).at[2].set(z).at[3:7].set(quat)
        data = s.data.replace(qpos=q, qvel=jnp.zeros_like(s.data.qvel))
        return self.env.step(s.replace(data=data), action)


def test_protocol_end_to_end_success_box_contact_and_fall() -> None:
    """Through the evaluation's own rollout, recorder and table (real env, real physics): a
    robot at each waypoint in turn succeeds in 3 steps with 3 waypoints, in both orientations;
    the same trial with the trunk in the box is a box-contact failure at step 1; lying on its
    side, a fall at step 1. The protocol's time-out is 14 s = 700 steps."""
    cfg = eval_env_config(EnvConfig(), dr_scale=0.0)
    assert cfg.episode_length_s == 14.0 and cfg.episode_steps == 700
    assert cfg.terminate_on_box_contact
    env = BoxClimbEnv(cfg)
    zero = baseline_policy("zero", env.action_size)
    heights, grid = [0.10, 0.30], height_trials([0.10, 0.30], 2, 0.6, (0.4, 1.0), seed=0)
    n = len(grid)  # 4: each height in both orientations
    keys = jax.random.split(jax.random.PRNGKey(0), 2 * n)
    args = (jnp.asarray(grid.height_m), jnp.asarray(grid.orientation),
            jnp.asarray(grid.v_target))
    out = {}
    for mode in ("walk", "box", "fall"):
        roll = make_rollout(_Teleport(env, mode), zero.act)
        out[mode] = {k: np.asarray(v) for k, v in
                     dataclasses.asdict(jax.device_get(roll(zero.params, keys[:n], keys[n:],
                                                            *args))).items()}
    walk, box, fall = out["walk"], out["box"], out["fall"]
    np.testing.assert_array_equal(walk["success"], 1)
    np.testing.assert_array_equal(walk["waypoints"], 3)
    np.testing.assert_array_equal(walk["steps"], 3)
    np.testing.assert_array_equal(walk["fell"] + walk["box_contact"] + walk["timeout"], 0)
    np.testing.assert_array_equal(box["success"], 0)
    np.testing.assert_array_equal(box["box_contact"], 1)
    np.testing.assert_array_equal(box["steps"], 1)
    np.testing.assert_array_equal(fall["success"], 0)
    np.testing.assert_array_equal(fall["fell"], 1)
    rows = sweep_rows(walk, grid, heights, "height_m", env.dt, {"v_target": 0.6})
    by = {(r["height_m"], r["orientation"]): r for r in rows}
    for h in heights:
        assert by[(h, "all")]["success_rate"] == 1.0 and by[(h, "all")]["trials"] == 2
        assert by[(h, "width")]["trials"] == 1 and by[(h, "length")]["trials"] == 1
    rows = sweep_rows(box, grid, heights, "height_m", env.dt, {"v_target": 0.6})
    assert all(r["success_rate"] == 0.0 for r in rows)
