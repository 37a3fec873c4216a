"""Run directory handling: files written, bitwise resume, checkpoint atomicity and errors."""

import json
import os
import shutil
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from parkour.ppo import CheckpointError, latest_checkpoint, list_checkpoints, load_policy, train
from parkour.ppo.checkpoint import restore_checkpoint, save_checkpoint
from parkour.task.toy import PointMassEnv, toy_ppo_config

ITER = 1024  # env steps per iteration of the toy config


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("perf/sps", "time_s")} for r in rows]


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """4 iterations in one go, checkpoints every 2."""
    run = tmp_path_factory.mktemp("straight") / "run"
    cfg = toy_ppo_config(total_env_steps=4 * ITER, checkpoint_every=2, keep_checkpoints=0)
    return train(PointMassEnv(), cfg, run, progress=False, extra_config={"note": "hello"})


def test_run_dir_contents(straight):
    run = straight.run_dir
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["ppo"]["num_envs"] == 64 and cfg["ppo"]["derived"]["batch_size"] == ITER
    assert cfg["extra"] == {"note": "hello"} and cfg["processes"] == 1
    assert cfg["env"]["obs_layout"] == {"actor": [4, 9], "critic": [6, 9]}
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [1024, 2048, 3072, 4096]
    assert list((run / "tb").glob("events.out.tfevents.*"))
    assert [i for i, _ in list_checkpoints(run / "checkpoints")] == [2, 4]
    # the final policy is plain arrays (no pickle) and matches the trained params
    with np.load(run / "policy.npz", allow_pickle=False) as data:
        kernel = data["params/actor/head/kernel"]
        mean = data["normalizer/actor/mean"]
    np.testing.assert_array_equal(
        kernel, np.asarray(straight.state.params["actor"]["head"]["kernel"])
    )
    np.testing.assert_array_equal(mean, np.asarray(straight.state.normalizer["actor"].mean))


def test_load_policy_from_run_dir_and_checkpoint(straight):
    obs = jax.random.normal(jax.random.PRNGKey(0), (5, 13))
    f1, p1, n1 = load_policy(straight.run_dir)
    f2, p2, n2 = load_policy(straight.run_dir / "checkpoints" / "step_000000004")
    a1, a2 = np.asarray(f1(p1, n1, obs)), np.asarray(f2(p2, n2, obs))
    np.testing.assert_array_equal(a1, a2)
    # independent: tanh(mu) from the raw head with the normalization written out
    p = straight.state.params["actor"]
    st = straight.state.normalizer["actor"]
    x = jnp.concatenate([(obs[:, :4] - st.mean) / (jnp.sqrt(st.var) + 1e-2), obs[:, 4:]], -1)
    from parkour.ppo.trainer import make_trainer

    nets = make_trainer(PointMassEnv(), toy_ppo_config()).networks
    mu = nets.actor.apply({"params": p}, x)[:, :2]
    np.testing.assert_allclose(a1, np.tanh(np.asarray(mu)), rtol=1e-5, atol=1e-6)
    assert np.all(np.abs(a1) < 1.0)
    f_s, _, _ = load_policy(straight.run_dir, deterministic=False)
    sample = f_s(p1, n1, obs, jax.random.PRNGKey(1))
    assert sample.shape == (5, 2) and not np.allclose(np.asarray(sample), a1)


def test_resume_is_bitwise_identical(straight, tmp_path):
    run = tmp_path / "run"
    half = toy_ppo_config(total_env_steps=2 * ITER, checkpoint_every=2, keep_checkpoints=0)
    first = train(PointMassEnv(), half, run, progress=False, extra_config={"note": "hello"})
    assert first.iterations == 2
    full = toy_ppo_config(total_env_steps=4 * ITER, checkpoint_every=2, keep_checkpoints=0)
    second = train(PointMassEnv(), full, run, resume=True, progress=False)
    assert second.iterations == 4
    assert _strip(first.history + second.history) == _strip(straight.history)
    leaves_a = jax.tree.leaves(straight.state)
    leaves_b = jax.tree.leaves(second.state)
    assert len(leaves_a) == len(leaves_b)
    for a, b in zip(leaves_a, leaves_b, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert json.loads((run / "config.json").read_text())["extra"] == {"note": "hello"}


def test_resumed_clock_continues_from_the_last_row(tmp_path):
    """time_s is the run's whole training time: the first row after a resume is later than
    the last row before it (a clock that restarts at 0 on resume fails this)."""
    run = tmp_path / "run"
    half = toy_ppo_config(total_env_steps=2 * ITER, checkpoint_every=2)
    first = train(PointMassEnv(), half, run, progress=False)
    full = toy_ppo_config(total_env_steps=4 * ITER, checkpoint_every=2)
    train(PointMassEnv(), full, run, resume=True, progress=False)
    times = [json.loads(x)["time_s"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert times[:2] == [r["time_s"] for r in first.history]
    assert times == sorted(times) and times[2] > times[1] > 0


def test_a_time_budget_stops_with_a_checkpoint_and_resumes_bitwise(straight, tmp_path):
    """``max_minutes``: a budget of 600 us, which one toy iteration overruns, stops the run after
    iteration 1 with its checkpoint and policy; --resume under the same budget trains nothing;
    without a budget it goes on to 4 iterations, bit for bit the straight run."""
    run = tmp_path / "run"
    kw = dict(total_env_steps=4 * ITER, checkpoint_every=2, keep_checkpoints=0)
    tight = toy_ppo_config(max_minutes=1e-5, **kw)
    first = train(PointMassEnv(), tight, run, progress=False, extra_config={"note": "hello"})
    assert first.iterations == 1 and len(first.history) == 1
    assert [i for i, _ in list_checkpoints(run / "checkpoints")] == [1]
    _, params, _ = load_policy(run)
    _assert_tree_equal(params, first.state.params["actor"])  # the policy of iteration 1
    again = train(PointMassEnv(), tight, run, resume=True, progress=False)
    assert again.iterations == 1 and again.history == []
    second = train(PointMassEnv(), toy_ppo_config(**kw), run, resume=True, progress=False)
    assert second.iterations == 4
    assert _strip(first.history + second.history) == _strip(straight.history)
    _assert_tree_equal(second.state, straight.state)


def _assert_tree_equal(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_fork_with_the_same_config_continues_the_parent_bitwise(straight, tmp_path):
    """--init-from a 2-iteration run under the same config gives the 4-iteration run's rows
    and state bit for bit (all of the state comes from the parent); the fork's config.json
    names its parent, its metrics start with the parent's rows and its clock continues."""
    parent = tmp_path / "parent"
    half = toy_ppo_config(total_env_steps=2 * ITER, checkpoint_every=2, keep_checkpoints=0)
    first = train(PointMassEnv(), half, parent, progress=False)
    full = toy_ppo_config(total_env_steps=4 * ITER, checkpoint_every=2, keep_checkpoints=0)
    child = train(PointMassEnv(), full, tmp_path / "child", progress=False, init_from=parent)
    assert [r["iteration"] for r in child.history] == [3, 4]
    for a, b in zip(jax.tree.leaves(straight.state), jax.tree.leaves(child.state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rows = [json.loads(x) for x in (child.run_dir / "metrics.jsonl").read_text().splitlines()]
    assert _strip(rows) == _strip(straight.history)
    assert rows[2]["time_s"] > rows[1]["time_s"] == first.history[-1]["time_s"]
    origin = json.loads((child.run_dir / "config.json").read_text())["init_from"]
    assert origin == {"run": str(parent.resolve()), "checkpoint": "step_000000002",
                      "iteration": 2, "env_steps": 2 * ITER}
    assert len((parent / "metrics.jsonl").read_text().splitlines()) == 2  # parent untouched
    # a resumed fork keeps the record of its parent
    more = toy_ppo_config(total_env_steps=5 * ITER, checkpoint_every=2, keep_checkpoints=0)
    train(PointMassEnv(), more, child.run_dir, resume=True, progress=False)
    assert json.loads((child.run_dir / "config.json").read_text())["init_from"] == origin


def test_a_fork_with_a_longer_unroll_counts_env_steps_on_from_the_parent(straight, tmp_path):
    """A fork that doubles the unroll (2 * ITER env steps an iteration) continues the parent's
    env-step count: after the parent's 4 iterations (4 * ITER) a budget of 8 * ITER is 2 more
    iterations, rows 5 and 6 at 6 and 8 * ITER; checkpoint meta, the result, and a resume to
    12 * ITER count the same way."""
    def cfg(total: int):
        return toy_ppo_config(total_env_steps=total * ITER, unroll_length=32, checkpoint_every=1,
                              keep_checkpoints=0)

    child = train(PointMassEnv(), cfg(8), tmp_path / "long", progress=False,
                  init_from=straight.run_dir)
    assert [(r["iteration"], r["env_steps"]) for r in child.history] == [(5, 6 * ITER),
                                                                         (6, 8 * ITER)]
    assert child.env_steps == 8 * ITER and child.iterations == 6
    meta = json.loads((child.run_dir / "checkpoints" / "step_000000006" / "meta.json").read_text())
    assert meta["env_steps"] == 8 * ITER
    more = train(PointMassEnv(), cfg(12), child.run_dir, resume=True, progress=False)
    assert [r["env_steps"] for r in more.history] == [10 * ITER, 12 * ITER]
    rows = [json.loads(x) for x in (child.run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [ITER, 2 * ITER, 3 * ITER, 4 * ITER, 6 * ITER,
                                              8 * ITER, 10 * ITER, 12 * ITER]


def test_fork_takes_the_new_learning_rate_and_refuses_bad_parents(straight, tmp_path, capsys):
    """The fork starts at its own config's learning rate (the rest is the parent's), and says
    so in one line naming the parent's rate; another env count, a missing parent and the run
    itself are one clear error each."""
    lr = 1e-4
    cfg = toy_ppo_config(total_env_steps=5 * ITER, learning_rate=lr)
    capsys.readouterr()
    child = train(PointMassEnv(), cfg, tmp_path / "lr", progress=False,
                  init_from=straight.run_dir)
    had = float(straight.state.learning_rate)
    notes = [ln for ln in capsys.readouterr().err.splitlines() if "--init-from" in ln]
    assert notes == [f"--init-from: the learning rate starts at 0.0001 (this config's), not at "
                     f"the parent's {had:.3g}; pass --ppo.learning-rate {had:.3g} to continue it"]
    assert [r["iteration"] for r in child.history] == [5]
    assert child.history[0]["train/learning_rate"] == pytest.approx(lr)
    assert straight.history[-1]["train/learning_rate"] != pytest.approx(lr)
    with pytest.raises(CheckpointError):
        train(PointMassEnv(), toy_ppo_config(total_env_steps=6 * ITER, num_envs=32),
              tmp_path / "envs", progress=False, init_from=straight.run_dir)
    with pytest.raises(FileNotFoundError, match="init-from"):
        train(PointMassEnv(), cfg, tmp_path / "none", progress=False,
              init_from=tmp_path / "missing")
    with pytest.raises(ValueError, match="--resume"):
        train(PointMassEnv(), cfg, tmp_path / "lr", progress=False, overwrite=True,
              init_from=tmp_path / "lr")


def test_resume_drops_metrics_after_the_checkpoint_and_skips_partial(straight, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(straight.run_dir, run)
    # pretend the run crashed while writing checkpoint 4: make step 4 incomplete
    (run / "checkpoints" / "step_000000004" / "meta.json").unlink()
    assert latest_checkpoint(run / "checkpoints").name == "step_000000002"
    resumed = train(
        PointMassEnv(),
        toy_ppo_config(total_env_steps=4 * ITER, checkpoint_every=2, keep_checkpoints=0),
        run,
        resume=True,
        progress=False,
    )
    assert [r["iteration"] for r in resumed.history] == [3, 4]
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert _strip(rows) == _strip(straight.history)


def test_existing_run_dir_needs_resume_or_overwrite(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "something.txt").write_text("x")
    cfg = toy_ppo_config(total_env_steps=ITER, eval_every=1)
    with pytest.raises(FileExistsError, match="resume=True .* overwrite=True"):
        train(PointMassEnv(), cfg, run, progress=False)
    # --overwrite deletes only a run dir of this tool: a folder of other files stays as it is
    with pytest.raises(ValueError, match="not a parkour run directory"):
        train(PointMassEnv(), cfg, run, overwrite=True, progress=False)
    assert sorted(p.name for p in run.iterdir()) == ["something.txt"]  # not even a lock file
    assert (run / "something.txt").read_text() == "x"
    (run / ".parkour-run").write_text("")  # now it is one (as every run the trainer writes)
    calls = []

    def eval_fn(state, iteration):
        calls.append(iteration)
        return {"eval/iteration_x2": 2.0 * int(state.iteration)}

    result = train(PointMassEnv(), cfg, run, overwrite=True, progress=True, eval_fn=eval_fn)
    assert not (run / "something.txt").exists() and result.iterations == 1
    assert calls == [1] and result.history[0]["eval/iteration_x2"] == 2.0
    with pytest.raises(FileNotFoundError, match="missing or empty"):
        train(PointMassEnv(), cfg, tmp_path / "nothing", resume=True, progress=False)


def test_resume_errors(straight, tmp_path):
    # config changed in a field that alters the math
    run = tmp_path / "changed"
    shutil.copytree(straight.run_dir, run)
    bad = toy_ppo_config(total_env_steps=8 * ITER, checkpoint_every=2, learning_rate=5e-4)
    with pytest.raises(ValueError, match="learning_rate"):
        train(PointMassEnv(), bad, run, resume=True, progress=False)
    # a run from before a field existed: its default resumes, another value is refused
    run = tmp_path / "older"
    shutil.copytree(straight.run_dir, run)
    doc = json.loads((run / "config.json").read_text())
    del doc["ppo"]["overlap_clip"], doc["ppo"]["overlap_weight_max"]
    (run / "config.json").write_text(json.dumps(doc))
    newer = toy_ppo_config(total_env_steps=6 * ITER, checkpoint_every=2, keep_checkpoints=0,
                           overlap_weight_max=3.0)
    with pytest.raises(ValueError, match=r"overlap_weight_max: 2\.0 -> 3\.0"):
        train(PointMassEnv(), newer, run, resume=True, progress=False)
    same = toy_ppo_config(total_env_steps=6 * ITER, checkpoint_every=2, keep_checkpoints=0)
    assert train(PointMassEnv(), same, run, resume=True, progress=False).iterations == 6
    # no checkpoint at all
    run = tmp_path / "nockpt"
    shutil.copytree(straight.run_dir, run)
    shutil.rmtree(run / "checkpoints")
    cfg = toy_ppo_config(total_env_steps=8 * ITER, checkpoint_every=2, keep_checkpoints=0)
    with pytest.raises(CheckpointError, match="no complete checkpoint"):
        train(PointMassEnv(), cfg, run, resume=True, progress=False)
    # every checkpoint corrupt (array data gone): the newest one's reason
    run = tmp_path / "corrupt"
    shutil.copytree(straight.run_dir, run)
    for step in ("step_000000002", "step_000000004"):
        state_dir = run / "checkpoints" / step / "state"
        for p in state_dir.iterdir():
            if p.name not in ("_CHECKPOINT_METADATA",):
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    with pytest.raises(CheckpointError, match="(?s)step_000000004.*corrupt"):
        train(PointMassEnv(), cfg, run, resume=True, progress=False)


def test_checkpoint_atomicity_unit(tmp_path):
    root = tmp_path / "ckpts"
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "k": jax.random.PRNGKey(3), "n": jnp.int32(7)}
    save_checkpoint(root, 1, tree, {"a": 1})
    save_checkpoint(root, 2, jax.tree.map(lambda x: x + 1, tree), {"a": 2})
    # a crash mid-write leaves a temp dir, or (non-atomic fs) a step dir without meta.json
    (root / ".tmp-step_000000003-123-abcd" / "state").mkdir(parents=True)
    (root / "step_000000004").mkdir()
    (root / "step_000000004" / "state").mkdir()
    (root / "step_000000005").mkdir()
    (root / "step_000000005" / "meta.json").write_text("{}")  # meta but no arrays
    assert latest_checkpoint(root).name == "step_000000002"
    assert [i for i, _ in list_checkpoints(root)] == [1, 2]
    restored = restore_checkpoint(latest_checkpoint(root), tree)
    np.testing.assert_array_equal(np.asarray(restored["w"]), np.arange(6.0).reshape(2, 3) + 1)
    assert int(restored["n"]) == 8
    with pytest.raises(CheckpointError, match="incomplete"):
        restore_checkpoint(root / "step_000000004", tree)
    # a later save of the same iteration replaces the stale directory
    save_checkpoint(root, 4, tree, {"a": 4}, keep=2)
    assert [i for i, _ in list_checkpoints(root)] == [2, 4]
    # typed PRNG keys survive a round trip
    typed = {"key": jax.random.key(5)}
    save_checkpoint(root, 6, typed, {})
    back = restore_checkpoint(root / "step_000000006", typed)
    np.testing.assert_array_equal(
        np.asarray(jax.random.key_data(back["key"])), np.asarray(jax.random.key_data(typed["key"]))
    )


def test_relative_run_dir_checkpoints_and_resumes(tmp_path, monkeypatch):
    """A run directory given as a relative path (as the CLI's runs/<name>) checkpoints and
    resumes: orbax needs absolute paths, so the checkpoint code resolves them."""
    monkeypatch.chdir(tmp_path)
    cfg = toy_ppo_config(total_env_steps=2 * ITER, checkpoint_every=1, keep_checkpoints=0)
    res = train(PointMassEnv(), cfg, "runs/rel", progress=False)
    assert res.iterations == 2
    assert [i for i, _ in list_checkpoints(tmp_path / "runs/rel/checkpoints")] == [1, 2]
    more = toy_ppo_config(total_env_steps=3 * ITER, checkpoint_every=1, keep_checkpoints=0)
    res = train(PointMassEnv(), more, "runs/rel", resume=True, progress=False)
    assert res.iterations == 3


def test_zero_size_arrays_round_trip(tmp_path):
    """MJX data carries zero-size arrays (e.g. ``act`` for a model without activations), which
    orbax cannot write: they are stored as placeholders and rebuilt from the template."""
    tree = {"act": jnp.zeros((0,), jnp.float32), "q": jnp.arange(3.0), "e": jnp.zeros((4, 0))}
    save_checkpoint(tmp_path, 1, tree, {})
    back = restore_checkpoint(tmp_path / "step_000000001", tree)
    assert back["act"].shape == (0,) and back["e"].shape == (4, 0)
    assert back["act"].dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(back["q"]), [0.0, 1.0, 2.0])


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_keeps_the_newest_state_and_resumes_bitwise(straight, tmp_path, sig):
    """SIGTERM (or Ctrl-C) during iteration 3 (checkpoints every 2): the iteration finishes,
    then checkpoint 3 and policy.npz are saved; --resume then ends at the same state as the
    uninterrupted run."""
    run = tmp_path / "run"
    cfg = toy_ppo_config(
        total_env_steps=4 * ITER, checkpoint_every=2, keep_checkpoints=0, eval_every=1
    )

    def stop_at_3(state, it):
        if it == 3:  # as a scheduler preempting the job would
            os.kill(os.getpid(), sig)
        return {}

    with pytest.raises(KeyboardInterrupt):
        train(PointMassEnv(), cfg, run, progress=False, eval_fn=stop_at_3,
              extra_config={"note": "hello"})
    assert [i for i, _ in list_checkpoints(run / "checkpoints")] == [2, 3]
    f, p, n = load_policy(run)  # policy.npz of iteration 3, usable at once
    assert f(p, n, jnp.zeros((1, 13))).shape == (1, 2)
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]  # iteration 3 finished and kept
    resumed = train(PointMassEnv(), cfg, run, resume=True, progress=False)
    assert resumed.iterations == 4
    for a, b in zip(jax.tree.leaves(straight.state), jax.tree.leaves(resumed.state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_interrupt_before_the_first_iteration_saves_nothing(tmp_path, monkeypatch):
    """Ctrl-C while the train step compiles (no iteration ran): no iteration-0 checkpoint and no
    untrained policy.npz are written."""
    from parkour.ppo.trainer import Trainer

    def interrupted(self, iterations=1):
        raise KeyboardInterrupt  # the user's Ctrl-C arriving during compilation

    monkeypatch.setattr(Trainer, "make_train_step", interrupted)
    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(PointMassEnv(), toy_ppo_config(total_env_steps=2 * ITER), run, progress=False)
    assert list_checkpoints(run / "checkpoints") == []
    assert not (run / "policy.npz").exists()


def test_a_checkpoint_of_another_tree_is_one_clear_line(tmp_path):
    """Restoring into a state of a different structure (another trainer version or config):
    one line naming the checkpoint, the cause and what to do (the CLI prints only line 1)."""
    saved = {"a": jnp.zeros(3), "b": jnp.ones(2)}
    path = save_checkpoint(tmp_path / "ckpts", 7, saved, {"iteration": 7})
    with pytest.raises(CheckpointError) as info:
        restore_checkpoint(path, {"a": jnp.zeros(3), "c": {"d": jnp.ones(2)}})
    msg = str(info.value)
    assert "\n" not in msg and not msg.rstrip().endswith(":")
    assert f"could not restore checkpoint {path}" in msg
    assert "another version of parkour" in msg and "start a new run" in msg


def test_an_earlier_env_state_layout_is_migrated_on_restore(tmp_path):
    """A checkpoint of the env state as earlier versions wrote it (one ``info`` record holding
    the carry and episode fields) restores through the env's ``migrate_state`` hook to exactly
    the saved arrays; without the hook, or when an array's shape differs, it is refused with
    the one-line 'another tree' error."""
    from flax import serialization

    from parkour.task.env import BoxClimbEnv
    from parkour.training.config import preset

    env = BoxClimbEnv(preset("cpu").env)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), 2))
    like = {"env_state": state, "iteration": jnp.int32(3)}
    saved = serialization.to_state_dict(state)
    old = {k: v for k, v in saved.items() if k not in ("carry", "episode")}
    old["info"] = {**saved["carry"], **saved["episode"]}
    save_checkpoint(tmp_path, 1, {"env_state": old, "iteration": jnp.int32(3)}, {})
    path = tmp_path / "step_000000001"
    migrate = lambda s: {**s, "env_state": env.migrate_state(s["env_state"])}

    back = restore_checkpoint(path, like, migrate)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(like), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert env.migrate_state(saved) is saved  # the current layout passes through
    with pytest.raises(CheckpointError, match="could not restore checkpoint"):
        restore_checkpoint(path, like)
    wider = {**like, "env_state": state.replace(reward=jnp.zeros(3))}  # [3] where [2] was saved
    with pytest.raises(CheckpointError, match="could not restore checkpoint"):
        restore_checkpoint(path, wider, migrate)
