"""Data-parallel training on 2 (forced host) devices, in a subprocess because XLA_FLAGS must be
set before jax is imported."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import json, os, sys, tempfile
    import jax
    cache = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if cache:
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    import numpy as np
    from parkour.ppo import load_policy, make_trainer, train
    from parkour.task.toy import PointMassEnv, toy_ppo_config

    devices = jax.devices()
    env = PointMassEnv()
    cfg = toy_ppo_config(total_env_steps=40_960, checkpoint_every=20)
    one = make_trainer(env, cfg, devices[:1])
    s1 = one.init_state()
    shapes_1 = [list(x.shape) for x in jax.tree.leaves(s1)]
    s1, m1 = one.make_train_step()(s1)

    two = make_trainer(env, cfg)
    s2 = two.init_state()
    shapes_2 = [list(x.shape) for x in jax.tree.leaves(s2)]
    pos = s2.env_state.pos
    shard_shapes = sorted(list(s.data.shape) for s in pos.addressable_shards)
    replicated = [list(s.data.shape) for s in s2.params["actor"]["head"]["kernel"]
                  .addressable_shards]
    run = os.path.join(tempfile.mkdtemp(), "run")
    result = train(env, cfg, run, progress=False)
    f, p, n = load_policy(run)
    act = np.asarray(f(p, n, np.zeros((3, 13), np.float32)))
    print(json.dumps({
        "num_devices": len(devices),
        "trainer_devices": two.num_devices,
        "shapes_1": shapes_1,
        "shapes_2": shapes_2,
        "final_shapes": [list(x.shape) for x in jax.tree.leaves(result.state)],
        "shard_shapes": shard_shapes,
        "replicated": replicated,
        "reward_1dev": float(m1["train/reward"]),
        "reward_2dev": result.history[0]["train/reward"],
        "count_1dev": float(s1.normalizer["actor"].count),
        "mean_1dev": np.asarray(s1.normalizer["actor"].mean).tolist(),
        "returns": [r["train/episode_return"] for r in result.history],
        "finite": bool(np.all(np.isfinite(act))),
        "checkpoints": sorted(os.listdir(os.path.join(run, "checkpoints"))),
    }))
    """
)


@pytest.mark.slow  # a subprocess that trains 40 iterations: ~80 s on 2 cores
def test_two_devices_train_and_learn():
    env = dict(os.environ)
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["num_devices"] == 2 and out["trainer_devices"] == 2
    # same global shapes as on one device; env axis split 32 + 32, params replicated
    assert out["shapes_1"] == out["shapes_2"] == out["final_shapes"]
    assert out["shard_shapes"] == [[32, 2], [32, 2]]
    assert out["replicated"] == [[64, 4], [64, 4]]
    # the rollout does not depend on the device count (noise keyed by global env index)
    assert abs(out["reward_1dev"] - out["reward_2dev"]) < 1e-5 * max(1.0, abs(out["reward_1dev"]))
    assert out["count_1dev"] == 1024.0
    # it learns (same threshold as the 1-device learning test)
    assert sum(out["returns"][-5:]) / 5 >= 28.0, out["returns"]
    assert out["finite"] and out["checkpoints"] == ["step_000000020", "step_000000040"]
