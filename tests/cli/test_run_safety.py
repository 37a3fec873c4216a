"""Users' files are safe: run names stay inside the runs dir, --overwrite clears only run dirs,
one process writes a run (real processes), crashes leave nothing that blocks a resume, a
corrupt newest checkpoint falls back to the previous one, and every bad value or run file is
one ``error:`` line with exit code 2 (real files, real configs, no traceback)."""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from parkour import cli
from parkour.common import runs
from parkour.ppo import checkpoint as ckpt
from parkour.ppo import list_checkpoints, train
from parkour.task.toy import PointMassEnv, toy_ppo_config
from tests.ppo.test_train import _NaNRewardEnv  # NaN rewards from the 20th episode step on

ITER = 1024  # env steps per iteration of the toy config


def _cli(argv, capsys):
    """``parkour ARGV`` in-process: (exit code, stderr lines)."""
    try:
        code = cli.main(argv)
    except SystemExit as stop:
        code = stop.code
    err = capsys.readouterr().err
    return code, [ln for ln in err.splitlines() if ln.strip()]


def _tree(path: Path) -> set[str]:
    return {str(p.relative_to(path)) for p in path.rglob("*")}


# --- run names and --overwrite ---------------------------------------------------------------


@pytest.mark.parametrize("name", ["..", ".", "../x", "a/b", "/abs", "", " ", "x\\y"])
@pytest.mark.parametrize("overwrite", [False, True])
def test_run_names_never_leave_the_runs_dir(name, overwrite, tmp_path, capsys,
                                            monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.txt").write_text("keep")
    (tmp_path / "runs" / "other").mkdir(parents=True)
    (tmp_path / "runs" / "other" / "config.json").write_text("{}")
    before = _tree(tmp_path)
    argv = ["train", "--run-name", name, "--runs-dir", "runs"] + (["--overwrite"] * overwrite)
    code, err = _cli(argv, capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("error: "), err
    assert _tree(tmp_path) == before  # nothing written, nothing deleted


def test_run_dir_must_resolve_inside_the_runs_dir(tmp_path) -> None:
    (tmp_path / "runs").mkdir()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "runs" / "link").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(ValueError, match="outside the runs dir"):
        runs.run_dir_in(tmp_path / "runs", "link")
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="not a directory"):
        runs.run_dir_in(tmp_path / "afile", "x")
    assert runs.run_dir_in(tmp_path / "runs", "ok") == tmp_path / "runs" / "ok"


def test_overwrite_clears_only_a_run_dir(tmp_path) -> None:
    cfg = toy_ppo_config(total_env_steps=ITER)
    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "a.jpg").write_bytes(b"x")
    with pytest.raises(ValueError, match="not a parkour run directory"):
        train(PointMassEnv(), cfg, folder, overwrite=True, progress=False)
    assert (folder / "a.jpg").read_bytes() == b"x"
    run = tmp_path / "run"
    train(PointMassEnv(), cfg, run, progress=False)
    assert (run / runs.RUN_MARKER).is_file()
    (run / "note.txt").write_text("old run")
    train(PointMassEnv(), cfg, run, overwrite=True, progress=False)
    assert not (run / "note.txt").exists() and (run / "policy.npz").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["photos", "run"]


# --- one writer per run (real processes) ----------------------------------------------------

TRAIN = [sys.executable, "-m", "parkour.cli", "train", "--preset", "cpu", "--no-progress",
         "--total-env-steps", "1536", "--run-name", "r"]


def _wait_for_lock_holder(lock: Path, pid: int, proc: subprocess.Popen, timeout=240.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if lock.is_file() and lock.read_text().split()[:1] == [str(pid)]:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    raise AssertionError(f"pid {pid} never took {lock}")


def test_two_trainers_never_write_one_run(tmp_path) -> None:
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    argv = TRAIN + ["--runs-dir", str(tmp_path)]
    lock = tmp_path / "r" / runs.LOCK_FILE
    first = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    try:
        _wait_for_lock_holder(lock, first.pid, first)
        t0 = time.monotonic()  # the holder has claimed the dir (marker and config written)
        while not (tmp_path / "r" / "config.json").is_file() and time.monotonic() - t0 < 120:
            time.sleep(0.2)
        for extra in ([], ["--overwrite"], ["--resume"]):
            second = subprocess.run(argv + extra, env=env, capture_output=True, text=True,
                                    timeout=240)
            lines = second.stderr.strip().splitlines()
            assert second.returncode == 2, second.stderr
            assert len(lines) == 1 and f"in use by another parkour process (pid {first.pid})" \
                in lines[0], (extra, second.stderr)
        assert first.poll() is None  # the first one still runs, untouched
        assert (tmp_path / "r" / runs.RUN_MARKER).is_file()
    finally:
        first.send_signal(signal.SIGKILL)  # kill -9: no cleanup runs
        first.wait()
    # the OS dropped the lock with the process: a new trainer takes the run at once
    third = subprocess.Popen(argv + ["--overwrite"], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_lock_holder(lock, third.pid, third)
    finally:
        third.send_signal(signal.SIGKILL)
        third.wait()


# --- checkpoints after crashes ---------------------------------------------------------------

_SAVER = """
import sys, jax.numpy as jnp
from parkour.ppo.checkpoint import save_checkpoint
state = {"w": jnp.ones((4_000_000,), jnp.float32)}
i = 1
while True:
    save_checkpoint(sys.argv[1], i, state, {}, keep=2)
    i += 1
"""


def test_kill_9_leftovers_are_cleaned_at_the_next_start(tmp_path) -> None:
    """A real kill -9 during checkpoint saves leaves a temporary / half-deleted folder; the
    next start of that run (a resume, under its lock) removes it and keeps the complete ones."""
    root = tmp_path / "checkpoints"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    leftovers: list[Path] = []
    for attempt in range(12):
        proc = subprocess.Popen([sys.executable, "-c", _SAVER, str(root)], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        t0 = time.monotonic()
        while not list_checkpoints(root) and time.monotonic() - t0 < 120:
            time.sleep(0.05)
        time.sleep(0.3 + 0.17 * attempt)  # somewhere inside a later save or rotation
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        leftovers = [p for p in root.iterdir() if p.name.startswith((".tmp-", ".del-"))]
        if leftovers:
            break
    assert leftovers, "no kill landed inside a save"
    complete = list_checkpoints(root)
    assert complete  # the complete ones are still listed, the leftovers ignored
    removed = ckpt.clean_leftovers(root)
    assert set(leftovers) <= set(removed)
    assert not [p for p in root.iterdir() if p.name.startswith((".tmp-", ".del-"))]
    assert list_checkpoints(root) == complete


def test_rotation_never_leaves_a_half_deleted_step(tmp_path) -> None:
    root = tmp_path / "c"
    tree = {"w": jnp.arange(3.0)}
    for i in range(1, 5):
        ckpt.save_checkpoint(root, i, tree, {}, keep=2)
    assert sorted(p.name for p in root.iterdir()) == ["step_000000003", "step_000000004"]
    # what an interrupted old-style deletion left: a step folder without its arrays
    broken = root / "step_000000002"
    (broken / "state").mkdir(parents=True)
    assert [i for i, _ in list_checkpoints(root)] == [3, 4]
    assert ckpt.clean_leftovers(root) == [broken] and not broken.exists()


def test_resume_falls_back_from_a_corrupt_newest_checkpoint(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    cfg = toy_ppo_config(total_env_steps=3 * ITER, checkpoint_every=1, keep_checkpoints=0)
    train(PointMassEnv(), cfg, run, progress=False)
    newest = run / "checkpoints" / "step_000000003" / "state"
    for p in newest.iterdir():  # the arrays of the newest checkpoint are gone
        if p.name != "_CHECKPOINT_METADATA":
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    more = dataclasses.replace(cfg, total_env_steps=4 * ITER)
    res = train(PointMassEnv(), more, run, resume=True, progress=False)
    err = capsys.readouterr().err
    assert "skipped checkpoint step_000000003" in err and "resuming from step_000000002" in err
    assert [r["iteration"] for r in res.history] == [3, 4]
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]


# --- non-finite numbers ----------------------------------------------------------------------


def test_non_finite_loss_keeps_the_last_good_state(tmp_path) -> None:
    run = tmp_path / "nan"
    cfg = toy_ppo_config(total_env_steps=4 * ITER)
    with pytest.raises(FloatingPointError) as err:
        train(_NaNRewardEnv(), cfg, run, progress=False)
    msg = str(err.value)
    assert "\n" not in msg and "at iteration 2" in msg and "losses/" in msg
    assert "iteration 1) is saved" in msg and "--resume" in msg
    assert [i for i, _ in list_checkpoints(run / "checkpoints")] == [1]
    # iteration 1 covers episode steps 1..16 (finite); iteration 2 reaches step 20 and is not
    # logged as if it were fine
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 1
    # the saved networks are finite and are the ones of iteration 1
    with np.load(run / "policy.npz") as data:
        assert all(np.isfinite(data[k]).all() for k in data.files)
    # (the wrapper has no stagger hook: compare with unstaggered runs of the plain toy env; the
    # wrapper's extra ops may fuse differently on another CPU, so equal means within 1e-6, while
    # one more PPO iteration moves the weights by far more than that)
    for n in (1, 2):
        plain = dataclasses.replace(cfg, total_env_steps=n * ITER, stagger_start=False)
        train(PointMassEnv(), plain, tmp_path / f"g{n}", progress=False)
    with (np.load(run / "policy.npz") as a, np.load(tmp_path / "g1" / "policy.npz") as b1,
          np.load(tmp_path / "g2" / "policy.npz") as b2):
        assert max(float(np.abs(a[k] - b1[k]).max()) for k in a.files) < 1e-6
        assert max(float(np.abs(a[k] - b2[k]).max()) for k in a.files) > 1e-4


# --- bad values and bad files: one line, exit code 2 -----------------------------------------

BAD_FLAGS = [
    ["--env.sim.sim-dt", "0"], ["--env.sim.ctrl-dt", "inf"], ["--env.sim.kp", "nan"],
    ["--ppo.num-envs", "99999999999999999999"], ["--ppo.learning-rate", "inf"],
    ["--ppo.vf-coef", "nan"], ["--ppo.entropy-cost", "nan"], ["--ppo.entropy-cost", "inf"],
    ["--ppo.max-grad-norm", "nan"], ["--ppo.normalizer-std-eps", "nan"], ["--ppo.adam-eps", "-1"],
    ["--env.terrain.height-range", "inf"], ["--env.episode-length-s", "nan"],
    ["--env.episode-length-s", "inf"], ["--ppo.unroll-length", "0"], ["--ppo.seed", "-1"],
    ["--env.rewards.torque", "-1"], ["--env.noise.outlier-prob", "2"],
    ["--env.dr-scale", "1.5"], ["--ppo.lr-schedule", "cosine"], ["--variant", "everything"],
    ["--env.fall-reference", "moon"], ["--ppo.obs-clip", "0"], ["--ppo.obs-clip", "nan"],
]


@pytest.mark.parametrize("flags", BAD_FLAGS, ids=lambda f: " ".join(f))
def test_bad_values_are_one_line(flags, tmp_path, capsys) -> None:
    code, err = _cli(["train", "--runs-dir", str(tmp_path), *flags], capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("error: "), err
    assert list(tmp_path.iterdir()) == []  # rejected before anything was written


def test_runs_dir_naming_a_file_is_one_line(tmp_path, capsys) -> None:
    (tmp_path / "f").write_text("")
    code, err = _cli(["train", "--runs-dir", str(tmp_path / "f")], capsys)
    assert code == 2 and err == [f"error: runs dir {tmp_path / 'f'} exists and is not a "
                                 "directory"]


@pytest.fixture(scope="module")
def box_run(tmp_path_factory) -> Path:
    """A real, untrained BoxClimbEnv run dir: the trainer's config.json of the cpu preset and
    a Table I policy written by ckpt.save_policy (no training needed for the readers)."""
    from parkour.ppo.trainer import make_trainer
    from parkour.task.env import BoxClimbEnv
    from parkour.training.config import preset, to_dict

    cfg = preset("cpu")
    trainer = make_trainer(BoxClimbEnv(cfg.env), dataclasses.replace(cfg.ppo, num_envs=2,
                                                                     num_minibatches=1))
    run = tmp_path_factory.mktemp("box") / "run"
    run.mkdir()
    params = trainer.networks.init(jax.random.PRNGKey(0))
    from parkour.ppo.normalizer import init_normalizer

    norm = init_normalizer(trainer.networks.obs_layout)
    spec = trainer.policy_spec()
    doc = {"ppo": cfg.ppo.to_dict(), "policy_spec": spec,
           "extra": {"train": to_dict(dataclasses.replace(cfg, ppo=None))}}
    (run / "config.json").write_text(json.dumps(doc))
    ckpt.save_policy(run, jax.device_get(params), jax.device_get(norm), spec)
    return run


def _truncate(run: Path) -> None:
    data = (run / "policy.npz").read_bytes()
    (run / "policy.npz").write_bytes(data[: len(data) // 2])


def _rewrite_npz(run: Path, edit) -> None:
    with np.load(run / "policy.npz") as d:
        arrays = {k: d[k] for k in d.files}
    edit(arrays)
    with open(run / "policy.npz", "wb") as f:
        np.savez(f, **arrays)


def _json(run: Path, name: str, edit) -> None:
    doc = json.loads((run / name).read_text())
    (run / name).write_text(json.dumps(edit(doc)))


CORRUPTIONS = {
    "truncated npz": (_truncate, "policy.npz"),
    "npz not a zip": (lambda r: (r / "policy.npz").write_bytes(b"hello"), "policy.npz"),
    "wrong shape": (lambda r: _rewrite_npz(r, lambda a: a.update(
        {"params/actor/head/kernel": np.zeros((3, 3), np.float32)})), "policy.npz"),
    "missing array": (lambda r: _rewrite_npz(r, lambda a: a.pop("normalizer/actor/mean")),
                      "policy.npz"),
    "non-finite array": (lambda r: _rewrite_npz(r, lambda a: a.update(
        {"normalizer/actor/var": np.full_like(a["normalizer/actor/var"], np.nan)})),
        "policy.npz"),
    "policy.json wrong type": (lambda r: _json(r, "policy.json", lambda d: {
        **d, "action_size": "twelve"}), "policy.json"),
    "policy.json a list": (lambda r: (r / "policy.json").write_text("[1, 2]"), "policy.json"),
    "policy.json missing key": (lambda r: _json(r, "policy.json", lambda d: {
        k: v for k, v in d.items() if k != "obs_layout"}), "policy.json"),
    "config.json a list": (lambda r: (r / "config.json").write_text("[]"), "config.json"),
    "config.json bad value": (lambda r: _json(r, "config.json", lambda d: {
        **d, "extra": {"train": {**d["extra"]["train"], "env": {
            **d["extra"]["train"]["env"], "episode_length_s": "long"}}}}), "config.json"),
}


@pytest.mark.parametrize("command", ["export", "eval", "rewards"])
@pytest.mark.parametrize("case", sorted(CORRUPTIONS))
def test_bad_run_files_are_one_line(command, case, box_run, tmp_path, capsys) -> None:
    corrupt, fname = CORRUPTIONS[case]
    run = tmp_path / "run"
    shutil.copytree(box_run, run)
    corrupt(run)
    argv = {"export": ["export", str(run), "--check-batch", "4"],
            "eval": ["eval", str(run), "--trials", "1", "--heights", "1", "--sweeps", "height"],
            "rewards": ["rewards", str(run), "--policies", "trained", "--envs", "1",
                        "--steps", "1"]}[command]
    code, err = _cli(argv, capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("error: "), err
    assert fname in err[0], err  # the line names the file
    assert not (run / "policy.onnx").exists()


def test_readers_accept_the_intact_run(box_run, tmp_path) -> None:
    """The fixture run itself loads (so the corruptions above are what fails)."""
    from parkour.ppo import load_policy
    from parkour.training.config import load_env_config

    apply_fn, params, norm = load_policy(box_run)
    obs = jnp.zeros((2, 45 + 784))
    assert np.asarray(apply_fn(params, norm, obs)).shape == (2, 12)
    assert load_env_config(box_run).episode_length_s == 14.0
    with zipfile.ZipFile(box_run / "policy.npz") as z:
        assert not [n for n in z.namelist() if n.endswith(".pkl")]
