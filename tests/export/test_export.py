"""ONNX export: parity with JAX, the sidecar round trip, and clear errors on bad files."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from parkour.cli.export import export_main
from parkour.export import (
    ExportError,
    export_policy,
    load_onnx_policy,
    sidecar_path,
)
from parkour.ppo import checkpoint as ckpt
from parkour.ppo import load_policy
from parkour.ppo.config import NetworkConfig
from parkour.ppo.networks import make_networks
from parkour.ppo.normalizer import RunningStats
from parkour.robot import go2

GO2_LAYOUT = {"actor": (45, 784), "critic": (53, 784)}
TOL = 1e-5  # max |onnxruntime - JAX| on float32 actions in [-1, 1]


def make_go2_run(run_dir: Path, seed: int = 0, head_gain: float = 60.0,
                 action_bound: float = 1.0, obs_clip: float | None = 100.0) -> Path:
    """A Go2-shaped (45 + 784 -> 12) Table I policy without training, written like train.py.

    The actor head kernel is multiplied by ``head_gain`` so the actions spread over (-c, c)
    (the fresh head is initialized at 0.01 scale), and the normalizer gets random statistics.
    """
    net_cfg = NetworkConfig(action_bound=action_bound)
    net = make_networks(GO2_LAYOUT, 12, net_cfg)
    params = jax.device_get(net.init(jax.random.PRNGKey(seed)))
    params["actor"]["head"]["kernel"] = params["actor"]["head"]["kernel"] * head_gain
    rng = np.random.default_rng(seed)

    def stats(n: int) -> RunningStats:
        return RunningStats(
            mean=rng.normal(0, 0.5, n).astype(np.float32),
            var=rng.uniform(0.05, 2.0, n).astype(np.float32),
            count=np.float32(1e4),
        )

    spec = {
        "network": dataclasses.asdict(net_cfg),
        "obs_layout": {k: list(v) for k, v in GO2_LAYOUT.items()},
        "action_size": 12,
        "normalizer_std_eps": 1e-2,
        "obs_clip": obs_clip,
    }
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt.save_policy(run_dir, params, {"actor": stats(45), "critic": stats(53)}, spec)
    return run_dir


@pytest.fixture(scope="module")
def go2_export(tmp_path_factory):
    run = make_go2_run(tmp_path_factory.mktemp("go2") / "run")
    t0 = time.perf_counter()
    res = export_policy(run)
    print(f"\nonnx export (onnx.helper builder): {time.perf_counter() - t0:.2f} s, "
          f"self-check max diff {res.max_abs_diff:.3g}")
    return run, res


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    from parkour.ppo import train
    from parkour.task.toy import PointMassEnv, toy_ppo_config

    run = tmp_path_factory.mktemp("toy") / "run"
    train(PointMassEnv(), toy_ppo_config(total_env_steps=3 * 1024), run, progress=False)
    return run


@pytest.fixture(scope="module")
def toy_run_no_map(tmp_path_factory):
    """A trained toy run without a height map (height_grid = 0: no encoder params at all)."""
    from parkour.ppo import train
    from parkour.task.toy import PointMassEnv, toy_ppo_config

    run = tmp_path_factory.mktemp("toy_no_map") / "run"
    train(PointMassEnv(height_grid=0), toy_ppo_config(total_env_steps=2 * 1024), run,
          progress=False)
    return run


def _obs_batch(n: int, seed: int) -> np.ndarray:
    """Go2-like raw observations: proprio at unit scale, a height map in [-0.6, 0.2] m."""
    rng = np.random.default_rng(seed)
    return np.concatenate(
        [rng.normal(0, 1.0, (n, 45)), rng.uniform(-0.6, 0.2, (n, 784))], axis=1
    ).astype(np.float32)


def test_onnx_matches_jax_go2(go2_export):
    run, res = go2_export
    policy = load_onnx_policy(res.onnx_path)
    apply_fn, params, norm = load_policy(run, deterministic=True)
    obs = _obs_batch(128, seed=1)
    got = policy(obs)
    ref = np.asarray(apply_fn(params, norm, obs))
    diff = float(np.max(np.abs(got - ref)))
    print(f"\nGo2 actor: max |onnx - jax| = {diff:.3g} over 128 x 12 actions")
    assert got.shape == (128, 12) and got.dtype == np.float32
    assert diff <= TOL
    assert np.max(np.abs(ref)) > 0.5  # the actions are not all ~0 (the check has teeth)
    # single observation -> [12]; the batch dimension is dynamic
    np.testing.assert_allclose(policy(obs[3]), ref[3], atol=TOL)
    assert policy(obs[:1]).shape == (1, 12)


def test_onnx_of_a_bounded_policy_matches_jax_and_sets_the_deploy_clip(tmp_path):
    """A policy with action bound c = 4: the graph computes c tanh(mean / c) (actions beyond
    +-1, within +-4, equal to JAX's), and the sidecar's robot.action_bound is the deploy
    controller's clip."""
    from parkour.deploy.controller import ControlParams

    run = make_go2_run(tmp_path / "run", seed=3, head_gain=200.0, action_bound=4.0)
    res = export_policy(run)
    policy = load_onnx_policy(res.onnx_path)
    apply_fn, params, norm = load_policy(run, deterministic=True)
    obs = _obs_batch(128, seed=2)
    got, ref = policy(obs), np.asarray(apply_fn(params, norm, obs))
    assert float(np.max(np.abs(got - ref))) <= 4 * TOL
    assert 1.5 < float(np.max(np.abs(ref))) < 4.0  # past the old +-1, inside the bound
    meta = json.loads(sidecar_path(res.onnx_path).read_text())
    assert meta["robot"]["action_bound"] == 4.0
    assert ControlParams.from_sidecar(meta).action_bound == 4.0


def test_a_blown_up_observation_acts_as_one_at_the_bound(toy_run, tmp_path):
    """The trained policy (JAX and ONNX) sees a 1e7 proprio entry as the entry at mean + 100
    (std + eps), the bound of PPOConfig.obs_clip; a policy without the key runs unbounded."""
    apply_fn, params, norm = load_policy(toy_run, deterministic=True)
    std = np.sqrt(np.asarray(norm.var)) + 1e-2
    x = np.random.default_rng(5).normal(0, 1, (4, 13)).astype(np.float32)
    at_bound, blown = x.copy(), x.copy()
    at_bound[:, 1] = norm.mean[1] + 100.0 * std[1]
    blown[:, 1] = 1e7
    ref = np.asarray(apply_fn(params, norm, at_bound))
    np.testing.assert_allclose(np.asarray(apply_fn(params, norm, blown)), ref, atol=1e-6)
    res = export_policy(toy_run, tmp_path / "x")
    np.testing.assert_allclose(load_onnx_policy(res.onnx_path)(blown), ref, atol=TOL)
    assert json.loads(sidecar_path(res.onnx_path).read_text())["observation"]["obs_clip"] == 100
    old = tmp_path / "old"  # a policy trained before the bound: no obs_clip key
    shutil.copytree(toy_run, old, ignore=shutil.ignore_patterns("checkpoints", "export", "x"))
    spec_file = old / ckpt.POLICY_SPEC_FILE
    spec = json.loads(spec_file.read_text())
    spec.pop("obs_clip")
    spec_file.write_text(json.dumps(spec))
    f_old, p_old, n_old = load_policy(old, deterministic=True)
    assert np.max(np.abs(np.asarray(f_old(p_old, n_old, blown)) - ref)) > 1e-3


def test_onnx_matches_independent_numpy_forward(toy_run):
    """The trained toy actor against the Table I formula written out in numpy from policy.npz."""
    res = export_policy(toy_run, toy_run / "export")
    policy = load_onnx_policy(toy_run / "export")
    params, norm, spec = ckpt.read_policy_file(toy_run)
    a, st = params["actor"], norm["actor"]
    p = len(st["mean"])
    assert p == 4 and float(st["count"]) > 0  # trained: the normalizer moved off (0, 1)
    rng = np.random.default_rng(3)
    x = rng.normal(0, 1, (64, 13)).astype(np.float32)
    elu = lambda v: np.where(v > 0, v, np.expm1(np.minimum(v, 0)))
    dense = lambda v, layer: v @ layer["kernel"] + layer["bias"]
    x[:8, 0] = 1e7 * np.sign(x[:8, 0])  # a finite blow-up: clipped to +-100 after normalizing
    assert spec["obs_clip"] == 100.0  # the trainer's bound (PPOConfig.obs_clip), in policy.json
    prop = np.clip((x[:, :p] - st["mean"]) / (np.sqrt(st["var"]) + 1e-2), -100.0, 100.0)
    z = elu(dense(x[:, p:], a["encoder"]["Dense_0"]))
    z = dense(z, a["encoder"]["Dense_1"])
    h = dense(np.concatenate([prop, z], 1), a["dense_0"])
    mu, var = h.mean(-1, keepdims=True), h.var(-1, keepdims=True)
    h = elu((h - mu) / np.sqrt(var + 1e-6) * a["layernorm"]["scale"] + a["layernorm"]["bias"])
    h = elu(dense(h, a["dense_1"]))
    want = np.tanh(dense(h, a["head"])[:, :2])
    np.testing.assert_allclose(policy(x), want, atol=2e-5)
    assert res.max_abs_diff <= TOL
    meta = json.loads(sidecar_path(res.onnx_path).read_text())
    assert meta["robot"] is None and meta["input"]["shape"] == ["batch", 13]
    assert [b["name"] for b in meta["observation"]["blocks"]] == ["proprio", "height_map"]


def test_export_without_height_map(toy_run_no_map):
    """No height map: no encoder branch; ONNX equals the formula in numpy and JAX."""
    res = export_policy(toy_run_no_map, toy_run_no_map / "export")
    policy = load_onnx_policy(toy_run_no_map / "export")
    params, norm, spec = ckpt.read_policy_file(toy_run_no_map)
    a, st = params["actor"], norm["actor"]
    assert "encoder" not in a and spec["obs_layout"]["actor"] == [6, 0]
    assert float(st["count"]) > 0
    rng = np.random.default_rng(4)
    x = rng.normal(0, 1, (64, 6)).astype(np.float32)
    elu = lambda v: np.where(v > 0, v, np.expm1(np.minimum(v, 0)))
    dense = lambda v, layer: v @ layer["kernel"] + layer["bias"]
    h = dense((x - st["mean"]) / (np.sqrt(st["var"]) + 1e-2), a["dense_0"])
    mu, var = h.mean(-1, keepdims=True), h.var(-1, keepdims=True)
    h = elu((h - mu) / np.sqrt(var + 1e-6) * a["layernorm"]["scale"] + a["layernorm"]["bias"])
    h = elu(dense(h, a["dense_1"]))
    want = np.tanh(dense(h, a["head"])[:, :2])
    got = policy(x)
    np.testing.assert_allclose(got, want, atol=2e-5)
    apply_fn, jparams, jnorm = load_policy(toy_run_no_map, deterministic=True)
    np.testing.assert_allclose(got, np.asarray(apply_fn(jparams, jnorm, x)), atol=TOL)
    assert got.shape == (64, 2) and res.max_abs_diff <= TOL
    meta = json.loads(res.sidecar_path.read_text())
    assert meta["input"]["shape"] == ["batch", 6] and meta["output"]["shape"] == ["batch", 2]
    assert meta["height_map"] is None and meta["robot"] is None
    assert [(b["name"], b["start"], b["stop"]) for b in meta["observation"]["blocks"]] == [
        ("proprio", 0, 6)]


def _env_config_doc(**env) -> str:
    return json.dumps({"ppo": {}, "extra": {"train": {"env": env}}})


def test_sidecar_reads_the_run_config(go2_export, tmp_path):
    """config.json beside policy.npz (and beside a checkpoint's run) sets the robot section."""
    run, _ = go2_export
    r = tmp_path / "run"
    shutil.copytree(run, r, ignore=shutil.ignore_patterns("policy.onnx*"))
    (r / "config.json").write_text(_env_config_doc(sim={"kp": 25.0, "kd": 0.7},
                                                   terrain={"map_spacing": 0.05}))
    meta = json.loads(export_policy(r, check_batch=8).sidecar_path.read_text())
    assert (meta["robot"]["kp"], meta["robot"]["kd"]) == (25.0, 0.7)
    assert meta["height_map"]["spacing"] == 0.05 and meta["height_map"]["size"] == 28
    # a config.json in a folder above an unconfigured run is not the run's: defaults apply
    inner = tmp_path / "outer" / "run"
    shutil.copytree(run, inner, ignore=shutil.ignore_patterns("policy.onnx*"))
    (tmp_path / "outer" / "config.json").write_text("{not json")
    meta = json.loads(export_policy(inner, check_batch=8).sidecar_path.read_text())
    assert (meta["robot"]["kp"], meta["robot"]["kd"]) == (20.0, 0.5)


@pytest.mark.parametrize(
    "config, message",
    [
        ("{not json", "cannot read the env config"),
        (_env_config_doc(sim={"kp": 20.0, "kq": 1.0}), "unknown SimConfig fields.*kq"),
        (json.dumps({"ppo": {}, "extra": None}), "no extra.train.env"),
        (_env_config_doc(terrain={"map_spacing": 0.0}), "map_spacing > 0"),
    ],
)
def test_bad_run_config_fails_cleanly_and_keeps_the_old_pair(go2_export, tmp_path, config,
                                                            message):
    """A config the sidecar cannot be built from is an ExportError, and nothing is replaced:
    the previous policy.onnx + sidecar stay byte for byte (no new ONNX beside an old sidecar)."""
    run, res = go2_export
    r = tmp_path / "run"
    shutil.copytree(run, r)  # holds the fixture's export pair
    before = {f: (r / f).read_bytes() for f in ("policy.onnx", "policy.onnx.json")}
    (r / "config.json").write_text(config)
    with pytest.raises(ExportError, match=message):
        export_policy(r, check_batch=8)
    assert {f: (r / f).read_bytes() for f in before} == before
    assert sorted(p.name for p in r.iterdir() if p.name.startswith(".")) == []  # no temp files
    load_onnx_policy(r)  # the old pair is still consistent
    assert export_main([str(r), "--check-batch", "8"]) == 2  # the CLI: a message, no traceback


def test_sidecar_round_trip(go2_export):
    from parkour.deploy import ControlParams

    _, res = go2_export
    meta = json.loads(res.sidecar_path.read_text())
    assert meta["sha256"] == hashlib.sha256(res.onnx_path.read_bytes()).hexdigest()
    assert meta["input"] == {"name": "obs", "shape": ["batch", 829], "dtype": "float32"}
    assert meta["output"]["name"] == "actions" and meta["output"]["shape"] == ["batch", 12]
    r = meta["robot"]
    assert r["joint_names"][:3] == ["FL_hip_joint", "FL_thigh_joint", "FL_calf_joint"]
    assert r["joint_names"][9] == "RR_hip_joint"
    np.testing.assert_array_equal(r["q_nom"], np.float32([0, .8, -1.5] * 2 + [0, 1, -1.5] * 2))
    assert (r["kp"], r["kd"], r["action_scale"]) == (20.0, 0.5, pytest.approx(0.3))
    np.testing.assert_allclose(r["torque_limits"], [23.7, 23.7, 45.43] * 4, rtol=1e-6)
    assert (r["control_dt"], r["physics_dt"]) == (0.02, 0.005)
    assert r["joint_range"][2] == pytest.approx([-2.7227, -0.83776])
    blocks = {b["name"]: (b["start"], b["stop"]) for b in meta["observation"]["blocks"]}
    assert blocks == {
        "joint_pos": (0, 12), "joint_vel": (12, 24), "last_action": (24, 36),
        "ang_vel": (36, 39), "projected_gravity": (39, 42), "heading": (42, 44),
        "v_target": (44, 45), "height_map": (45, 829),
    }
    np.testing.assert_allclose(meta["observation"]["qd_max"], [30.1, 30.1, 15.7] * 4, rtol=1e-6)
    hm = meta["height_map"]
    assert (hm["size"], hm["spacing"], hm["relative_to_trunk"]) == (28, 0.06, True)
    assert hm["lidar_offset"] == pytest.approx([0.28945, 0.0, -0.046825])
    assert meta["parity"]["max_abs_diff"] <= TOL
    # the deployment side reads back exactly what was written
    cp = ControlParams.from_sidecar(load_onnx_policy(res.onnx_path).meta)
    np.testing.assert_array_equal(cp.q_nom, go2.Q_NOM)
    np.testing.assert_array_equal(cp.torque_limits, go2.TORQUE_LIMITS)
    np.testing.assert_array_equal(cp.qd_max, go2.VELOCITY_LIMITS)
    assert (cp.kp, cp.kd, cp.map_size) == (20.0, 0.5, 28)


@pytest.fixture
def copy_export(go2_export, tmp_path):
    _, res = go2_export
    d = tmp_path / "copy"
    d.mkdir()
    shutil.copy(res.onnx_path, d / "policy.onnx")
    shutil.copy(res.sidecar_path, d / "policy.onnx.json")
    return d / "policy.onnx", d / "policy.onnx.json"


def test_corrupted_onnx_is_rejected(copy_export):
    onnx_file, _ = copy_export
    data = bytearray(onnx_file.read_bytes())
    data[len(data) // 2] ^= 0xFF
    onnx_file.write_bytes(bytes(data))
    with pytest.raises(ExportError, match="sha256.*corrupted"):
        load_onnx_policy(onnx_file)


def test_truncated_onnx_with_matching_hash_is_rejected(copy_export):
    onnx_file, side = copy_export
    onnx_file.write_bytes(onnx_file.read_bytes()[:1000])
    meta = json.loads(side.read_text())
    meta["sha256"] = hashlib.sha256(onnx_file.read_bytes()).hexdigest()
    side.write_text(json.dumps(meta))
    with pytest.raises(ExportError, match="not a valid ONNX model"):
        load_onnx_policy(onnx_file)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda m: m["input"].update(shape=["batch", 830]), "input shape"),
        (lambda m: m["output"].update(shape=["batch", 8]), "output shape"),
        (lambda m: m["input"].update(name="x"), "input is 'obs'"),
        (lambda m: m.update(format_version=99), "format_version 99"),
        (lambda m: m.pop("sha256"), "lacks 'sha256'"),
    ],
)
def test_mismatched_sidecar_is_rejected(copy_export, edit, message):
    onnx_file, side = copy_export
    meta = json.loads(side.read_text())
    edit(meta)
    side.write_text(json.dumps(meta))
    with pytest.raises(ExportError, match=message):
        load_onnx_policy(onnx_file)


def test_missing_or_broken_sidecar(copy_export):
    onnx_file, side = copy_export
    side.write_text("{not json")
    with pytest.raises(ExportError, match="not valid JSON"):
        load_onnx_policy(onnx_file)
    side.unlink()
    with pytest.raises(ExportError, match="no sidecar"):
        load_onnx_policy(onnx_file)


def test_export_main(go2_export, tmp_path, capsys):
    run, _ = go2_export
    out = tmp_path / "out"
    assert export_main([str(run), "--out", str(out), "--check-batch", "8"]) == 0
    assert (out / "policy.onnx").is_file() and (out / "policy.onnx.json").is_file()
    assert "max |onnx - jax|" in capsys.readouterr().out
    assert export_main([str(tmp_path / "missing")]) == 2
    assert "error:" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert export_main([str(empty)]) == 2
    assert "neither policy.npz nor a complete checkpoint" in capsys.readouterr().err
    assert export_main([str(run), "--out", str(out), "--builder", "tf"]) == 2
    assert "builder" in capsys.readouterr().err


@pytest.mark.slow
def test_jax2onnx_builder_matches(go2_export, tmp_path):
    """The jax2onnx-traced graph gives the same actions (slow: ~20-30 s of tracing here)."""
    run, res = go2_export
    t0 = time.perf_counter()
    res2 = export_policy(run, tmp_path, builder="jax2onnx")
    print(f"\njax2onnx export {time.perf_counter() - t0:.1f} s, diff {res2.max_abs_diff:.3g}")
    obs = _obs_batch(64, seed=5)
    a1 = load_onnx_policy(res.onnx_path)(obs)
    a2 = load_onnx_policy(res2.onnx_path)(obs)
    np.testing.assert_allclose(a1, a2, atol=TOL)
