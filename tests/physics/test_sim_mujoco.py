"""The MuJoCo C backend (``SimConfig.backend='mujoco'``, parkour.physics.mujoco_c) against MJX, the
PD
law, its per-env models, determinism and non-finite handling."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from parkour.physics.backends import make_sim
from parkour.physics.config import SimConfig, TerrainConfig
from parkour.physics.interface import PDParams
from parkour.physics.mjx import MjxSim
from parkour.physics.model import build_spec
from parkour.physics.mujoco_c import MujocoSim
from parkour.physics.pd import pd_torque
from parkour.physics.terrain import ORIENT_WIDTH, box_geom_fields, make_box
from parkour.robot import go2
from parkour.task.config import EnvConfig, term_names
from parkour.task.env import BoxClimbEnv

C = SimConfig(backend="mujoco")


def _box_params(sim, height: float):
    """The default params with a 1.6 x 1.0 m box of this height centred at x = 0.8 (its near
    edge at x = 0.3)."""
    base = sim.default_params()
    box = make_box(jnp.asarray(height), jnp.asarray(1.6), jnp.asarray(1.0),
                   jnp.asarray(ORIENT_WIDTH))
    size, pos = box_geom_fields(box, base.geom_size, base.geom_pos, sim.ids.box_geom)
    return base.replace(geom_size=size, geom_pos=pos.at[sim.ids.box_geom, 0].set(0.8))


def _rollout(sim, params, qpos0, actions, qvel0=None):
    """Trunk xyz [T, 3], joint angles [T, 12], torques, readouts of each env under open-loop
    actions from (qpos0, qvel0) (qvel0 zero by default). Every caller passes the same shapes
    (3 envs, 50 steps), so the program compiles once per backend (the persistent cache)."""
    pd = PDParams.nominal()
    if qvel0 is None:
        qvel0 = jnp.zeros((qpos0.shape[0], sim.mj_model.nv))

    def one(p, q0, qd0, acts):
        d = sim.init_data(p, q0, qd0)

        def body(d, a):
            d, tau, r = sim.step(p, d, a, pd)
            return d, (d.qpos[:3], d.qpos[7:], tau, r.foot_terrain, r.geom_pos)

        return jax.lax.scan(body, d, acts)[1]

    return jax.jit(jax.vmap(one))(params, qpos0, qvel0, actions)


def test_trajectories_agree_with_mjx_on_flat_ground_and_a_box_edge() -> None:
    """Same initial states and open-loop actions (a 1.5 Hz joint sweep of amplitude 0.5), 1 s,
    a 0.1 m box with its near edge at x = 0.3: env 0 stands on flat ground 2.2 m before it, env 1
    drops from 0.45 m with its front feet over the box top (x 0.37), lands across the edge and
    rears up (front feet 0.4 m high at the end), env 2 drops with its front feet on the edge
    itself (x 0.29) and they slide off it to the floor. Same solver algorithm on both (Newton,
    2 iterations, pyramidal cone, the same warm start); MJX runs in float32 and its collision
    routines differ in detail, which shows where contacts come and go at the edge. Measured
    maxima over the second (trunk position / joint angles): flat 2.2e-5 m / 1.2e-4 rad, across
    the edge 3.4e-3 m / 0.060 rad, on the edge 5.8e-4 m / 0.019 rad; foot contact flags agree
    in 100 / 93 / 98.5 % of the steps."""
    mjx_sim, c_sim = MjxSim(), MujocoSim(C)
    t = jnp.arange(50) * 0.02
    phase = jnp.linspace(0.0, 2 * jnp.pi, 12, endpoint=False)
    acts = 0.5 * jnp.sin(2 * jnp.pi * 1.5 * t[:, None] + phase)  # [50, 12]
    actions = jnp.stack([acts] * 3)
    q0 = jnp.asarray(c_sim.mj_model.qpos0, jnp.float32).at[7:].set(go2.Q_NOM)
    qpos0 = jnp.stack([q0.at[0].set(-2.2).at[2].set(0.3), q0.at[0].set(0.2).at[2].set(0.45),
                       q0.at[0].set(0.12).at[2].set(0.45)])
    out = {}
    for name, sim in (("mjx", mjx_sim), ("c", c_sim)):
        params = jax.tree.map(lambda *x: jnp.stack(x), *[_box_params(sim, 0.1)] * 3)
        out[name] = [np.asarray(x) for x in _rollout(sim, params, qpos0, actions)]
    (xyz_m, q_m, tau_m, feet_m, g_m), (xyz_c, q_c, tau_c, feet_c, g_c) = out["mjx"], out["c"]
    trunk = np.abs(xyz_m - xyz_c).max(axis=(1, 2))  # [3]
    joints = np.abs(q_m - q_c).max(axis=(1, 2))
    print("trunk", trunk, "joints", joints, "tau", np.abs(tau_m - tau_c).max(axis=(1, 2)),
          "feet agree", (feet_m == feet_c).mean(axis=(1, 2)), "front feet z", g_c[:, -1, :2, 2],
          g_m[:, -1, :2, 2])
    assert (trunk < [2e-4, 0.02, 0.01]).all(), trunk
    assert (joints < [1e-3, 0.15, 0.1]).all(), joints
    assert ((feet_m == feet_c).mean(axis=(1, 2)) >= [1.0, 0.85, 0.9]).all()

def test_the_sampled_impratio_acts_on_both_backends() -> None:
    """Table V's improvement ratio changes a sliding contact on both backends alike: the Go2
    dropped from 0.3 m at 2 m/s onto flat ground (2.5 m before the box), PD holding q_nom, has
    slid 0.427 m after 0.6 s at impratio 1 and 0.401 m at 10 (the nominal; 0.403 m at 20, the
    top of Table V's range, where the effect has saturated). MJX follows MuJoCo C to 1e-6 m at
    impratio 1 and 1.2 mm at 10 / 20, a twentieth of the effect."""
    slid = {}
    for name, sim in (("c", MujocoSim(C)), ("mjx", MjxSim())):
        base = sim.default_params()
        params = jax.tree.map(lambda *x: jnp.stack(x), *[
            base.replace(impratio=jnp.float32(v)) for v in (1.0, 10.0, 20.0)])
        q0 = jnp.asarray(sim.mj_model.qpos0, jnp.float32).at[7:].set(go2.Q_NOM)
        q0 = q0.at[0].set(-2.5).at[2].set(0.3)
        qd0 = jnp.zeros(sim.mj_model.nv).at[0].set(2.0)
        xyz = _rollout(sim, params, jnp.stack([q0] * 3), jnp.zeros((3, 50, 12)),
                       jnp.stack([qd0] * 3))[0]
        slid[name] = np.asarray(xyz[:, 29, 0]) + 2.5  # [3] m along x after 0.6 s
    print("slid after 0.6 s (impratio 1, 10, 20):", slid)
    c, m = slid["c"], slid["mjx"]
    assert c[0] - c[1] > 0.015 and c[0] - c[2] > 0.015  # more impratio, less sliding
    assert m[0] - m[1] > 0.015 and m[0] - m[2] > 0.015
    assert np.abs(c - m).max() < 2e-3


def test_pd_actuators_equal_eq1_with_the_table_v_hooks() -> None:
    """One substep (ctrl_dt = sim_dt): the jointactuatorfrc sensor is the torque applied at the
    start of the substep, so it must equal pd_torque(q0, qd0, a) for any motor strength,
    asymmetry, gain factors and offset, clipping at the torque limits included."""
    cfg = dataclasses.replace(C, ctrl_dt=0.005)
    sim = MujocoSim(cfg)
    n = 16
    k = jax.random.split(jax.random.PRNGKey(3), 7)
    u = lambda key, lo, hi: jax.random.uniform(key, (n, 12), minval=lo, maxval=hi)
    pd = PDParams(motor_strength=u(k[0], 0.5, 1.5), kp_factor=u(k[1], 0.8, 1.2),
                  kd_factor=u(k[2], 0.8, 1.2), asymmetry=u(k[3], 0.8, 1.2),
                  joint_offset=u(k[4], -0.05, 0.05))
    action = u(k[5], -6.0, 6.0)  # up to 1.8 rad off target: many torques clip
    q0 = jnp.asarray(sim.mj_model.qpos0, jnp.float32).at[2].set(0.4).at[7:].set(go2.Q_NOM)
    qd0 = jnp.zeros((n, sim.mj_model.nv)).at[:, 6:].set(u(k[6], -5.0, 5.0))
    qpos0 = jnp.broadcast_to(q0, (n, q0.shape[0]))
    params = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *x.shape)), sim.default_params())
    step = jax.vmap(lambda p, q, qd, a, h: sim.step(p, sim.init_data(p, q, qd), a, h)[1])
    tau = np.asarray(jax.jit(step)(params, qpos0, qd0, action, pd))
    want = np.asarray(jax.vmap(lambda q, qd, a, h: pd_torque(
        q, qd, a, h, cfg, sim.q_nom, sim.torque_limit, sim.joint_range))(
            qpos0[:, 7:], qd0[:, 6:], action, pd))
    limit = np.broadcast_to(go2.TORQUE_LIMITS, want.shape)
    assert (np.abs(want) >= limit - 1e-6).mean() > 0.1  # the clip is exercised (16 %)
    np.testing.assert_allclose(tau, want, rtol=1e-5, atol=1e-4)


def test_geom_bounds_follow_the_written_sizes() -> None:
    """The rbound / aabb written per env equal what MuJoCo's compiler derives for the same sizes
    (box, foot sphere, trunk capsule, lidar sphere)."""
    from parkour.physics.mujoco_c import _geom_bounds

    spec = build_spec(C, TerrainConfig())
    spec.geom("box").size = [0.8, 0.5, 0.11]
    spec.geom("FL").size = [0.025, 0, 0]
    spec.geom("trunk").size = [0.08, 0.12, 0]
    spec.geom("lidar").size = [0.033, 0, 0]
    m = spec.compile()
    idx = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g)
                    for g in ("box", "FL", "trunk", "lidar")])
    rbound, half = _geom_bounds(m.geom_type[idx], m.geom_size[idx])
    np.testing.assert_allclose(rbound, m.geom_rbound[idx], rtol=1e-12)
    np.testing.assert_allclose(half, m.geom_aabb[idx, 3:], rtol=1e-12)
    np.testing.assert_array_equal(m.geom_aabb[idx, :3], 0.0)


@pytest.fixture(scope="module")
def c_env() -> BoxClimbEnv:
    return BoxClimbEnv(EnvConfig(sim=C, dr_scale=1.0))


def test_dr_parameters_are_read_back_from_each_envs_model(c_env: BoxClimbEnv) -> None:
    """Full Table V DR, 6 envs: every model field each env's MjModel holds after a step equals
    that env's sampled PhysicsParams, the PD gains equal the PD hooks' product, and the box's
    bounding data follows its size."""
    n = 6
    s = jax.jit(jax.vmap(c_env.reset))(jax.random.split(jax.random.PRNGKey(1), n))
    jax.block_until_ready(jax.jit(c_env.step_batch)(s, jnp.zeros((n, 12))))
    pool = c_env.sim._pools[n]
    p = jax.tree.map(np.asarray, s.params)
    pd = jax.tree.map(np.asarray, s.pd)
    cfg = c_env.cfg.sim
    box = c_env.ids.box_geom
    assert np.ptp(p.body_mass[:, c_env.ids.base_body]) > 0  # the envs differ
    for i, m in enumerate(pool.models):
        for name in ("geom_size", "geom_pos", "geom_friction", "geom_solref", "body_mass",
                     "body_ipos", "dof_damping", "dof_armature", "dof_frictionloss"):
            np.testing.assert_array_equal(getattr(m, name), getattr(p, name)[i].astype(np.float64))
        np.testing.assert_array_equal(m.opt.gravity, p.gravity[i].astype(np.float64))
        assert m.opt.impratio == np.float64(p.impratio[i])
        a = pd.asymmetry[i]
        gain = cfg.kp * pd.kp_factor[i] * pd.motor_strength[i]
        damp = cfg.kd * pd.kd_factor[i] * pd.motor_strength[i]
        np.testing.assert_allclose(m.actuator_gainprm[0::2, 0], gain * a, rtol=1e-6)
        np.testing.assert_allclose(m.actuator_gainprm[1::2, 0], gain * (2 - a), rtol=1e-6)
        np.testing.assert_allclose(m.actuator_biasprm[0::2, 1], -gain * a, rtol=1e-6)
        np.testing.assert_allclose(m.actuator_biasprm[1::2, 2], -damp * (2 - a), rtol=1e-6)
        np.testing.assert_allclose(m.geom_aabb[box, 3:], m.geom_size[box], rtol=1e-12)
        assert m.geom_rbound[box] == pytest.approx(np.linalg.norm(m.geom_size[box]))


def test_same_seed_is_bitwise_the_same_for_any_thread_count(c_env: BoxClimbEnv) -> None:
    """20 steps of 8 envs under random actions: threads 1 and 2 give bitwise the same states
    (each env's rollout only reads its own model, state and warm start)."""
    outs = []
    for threads in (1, 2):
        env = BoxClimbEnv(dataclasses.replace(
            c_env.cfg, sim=dataclasses.replace(c_env.cfg.sim, threads=threads)))
        s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(2), 8))

        def body(s, k, env=env):
            return env.step_batch(s, jax.random.uniform(k, (8, 12), minval=-1, maxval=1)), None

        keys = jax.random.split(jax.random.PRNGKey(4), 20)
        s = jax.jit(lambda s, keys=keys: jax.lax.scan(body, s, keys)[0])(s)
        outs.append(jax.tree.map(np.asarray, (s.data, s.obs, s.reward)))
    for a, b in zip(jax.tree.leaves(outs[0]), jax.tree.leaves(outs[1]), strict=True):
        np.testing.assert_array_equal(a, b)


def test_non_finite_physics_ends_the_episode_as_on_mjx(c_env: BoxClimbEnv, tmp_path,
                                                       monkeypatch, capsys) -> None:
    """A NaN joint velocity: MuJoCo resets that env's data; the backend reports NaN, the env
    keeps the state finite, ends and resets the episode and counts it in env/nan_resets.
    MuJoCo's warning writes no MUJOCO_LOG.TXT into the working directory and prints nothing."""
    monkeypatch.chdir(tmp_path)
    s = jax.jit(jax.vmap(c_env.reset))(jax.random.split(jax.random.PRNGKey(5), 3))
    s = s.replace(data=s.data.replace(qvel=s.data.qvel.at[1, 7].set(jnp.nan)))
    out = jax.jit(c_env.step_batch)(s, jnp.zeros((3, 12)))
    nan = np.asarray(out.metrics["env/nan_resets"])
    np.testing.assert_array_equal(nan, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(np.asarray(out.done), [0.0, 1.0, 0.0])
    assert np.isfinite(np.asarray(out.data.qpos)).all()
    assert np.isfinite(np.asarray(out.obs["actor"])).all()
    assert list(tmp_path.iterdir()) == []
    assert "unstable" not in capsys.readouterr().out


def test_config_errors() -> None:
    with pytest.raises(ValueError, match="terrain 'box' only"):
        SimConfig(backend="mujoco", terrain="hfield")
    with pytest.raises(ValueError, match="backend must be"):
        SimConfig(backend="physx")  # type: ignore[arg-type]
    assert isinstance(make_sim(C), MujocoSim)
    assert isinstance(make_sim(SimConfig(backend="jax")), MjxSim)
    # 'auto' on this CPU-only JAX: MuJoCo C for the box terrain, MJX for the heightfield.
    assert isinstance(make_sim(SimConfig()), MujocoSim)
    assert isinstance(make_sim(SimConfig(terrain="hfield")), MjxSim)
    with pytest.raises(ValueError, match="make_sim picks"):
        MjxSim(C)


def _first_episodes(env: BoxClimbEnv, policy: str, n: int = 256) -> dict[str, np.ndarray]:
    """Outcome of each env's first episode (fall, box contact, waypoints) under the zero
    policy (hold q_nom) or uniform random actions, every env run until its episode ends."""
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(11), n))
    zero = {k: jnp.zeros(n) for k in ("episode/fall", "episode/box_contact", "episode/waypoints")}

    def body(carry, k):
        s, seen, rec = carry
        a = (jax.random.uniform(k, (n, 12), minval=-1.0, maxval=1.0) if policy == "random"
             else jnp.zeros((n, 12)))
        s = env.step_batch(s, a)
        first = (s.done > 0) & ~seen
        rec = {name: jnp.where(first, s.metrics[name], v) for name, v in rec.items()}
        return (s, seen | first, rec), None

    steps = env.cfg.episode_steps
    run = jax.jit(lambda s: jax.lax.scan(body, (s, jnp.zeros(n, bool), zero),
                                         jax.random.split(jax.random.PRNGKey(12), steps))[0])
    _, seen, rec = run(s)
    assert bool(jnp.all(seen))
    return {k: np.asarray(v) for k, v in rec.items()}


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["zero", "random"])
def test_episode_statistics_agree_with_mjx(policy: str) -> None:
    """256 first episodes of at most 4 s at full Table V DR (level 0): the fall and box-contact
    fractions and the mean waypoint count of the two backends agree within 3 standard errors
    of their difference (the draws are the same, the trajectories diverge where contacts
    differ)."""
    cfg = EnvConfig(dr_scale=1.0, episode_length_s=4.0)
    out = {b: _first_episodes(BoxClimbEnv(dataclasses.replace(
        cfg, sim=dataclasses.replace(cfg.sim, backend=b))), policy) for b in ("jax", "mujoco")}
    for name in ("episode/fall", "episode/box_contact", "episode/waypoints"):
        a, b = out["jax"][name], out["mujoco"][name]
        se = np.sqrt((a.var() + b.var()) / a.size) + 1e-9
        print(policy, name, a.mean(), b.mean(), se)
        assert abs(a.mean() - b.mean()) <= 3 * se + 1e-6, (name, a.mean(), b.mean(), se)


@pytest.mark.slow
def test_training_resumes_bitwise_on_the_mujoco_backend(tmp_path) -> None:
    """4 PPO iterations of the box task in one go == 2, then a resume for 2 more: the model
    copies are a cache of the carried params, so a fresh process rebuilds the same models."""
    from parkour.ppo import ppo_cpu, train

    ppo = dataclasses.replace(ppo_cpu(), num_envs=8, unroll_length=4, num_minibatches=2,
                              num_updates_per_batch=1, checkpoint_every=2, keep_checkpoints=0)
    env = lambda: BoxClimbEnv(EnvConfig(sim=C))
    steps = 8 * 4
    full = dataclasses.replace(ppo, total_env_steps=4 * steps)
    straight = train(env(), full, tmp_path / "a", progress=False)
    first = train(env(), dataclasses.replace(ppo, total_env_steps=2 * steps), tmp_path / "b",
                  progress=False)
    second = train(env(), full, tmp_path / "b", resume=True, progress=False)
    assert first.iterations == 2 and second.iterations == 4
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("perf/sps", "time_s")}
                          for r in rows]
    assert strip(first.history + second.history) == strip(straight.history)
    for a, b in zip(jax.tree.leaves(straight.state), jax.tree.leaves(second.state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_mujoco_warnings_print_once_per_kind_and_are_restored(capsys) -> None:
    """Inside a step, an instability warning is silent (it comes back as NaN physics), any
    other kind prints one stderr line however often it repeats; the previous handler (none:
    MuJoCo's default) is back afterwards."""
    from parkour.physics.mujoco_c import _Warnings

    w = _Warnings()
    with w:
        w._handle("Nan, Inf or huge value in QACC at DOF 0. The simulation is unstable. Time = 1.")
        for t in (0.5, 0.7):
            w._handle(f"Pre-allocated constraint buffer is full. Time = {t}.")
    assert mujoco.get_mju_user_warning() is None
    err = capsys.readouterr().err.splitlines()
    assert err == ["MuJoCo warning: Pre-allocated constraint buffer is full. Time = 0.5."]


# ------------------------------------------------------------------------------------------------
# The callback-hang fix: JAX's CPU programs run inline once the MuJoCo C backend is imported
# ------------------------------------------------------------------------------------------------
_READY_SCRIPT = """
import sys
if sys.argv[1] == "parkour":
    import parkour.physics.mujoco_c  # noqa: F401
import jax, jax.numpy as jnp
f = jax.jit(lambda x: jax.lax.fori_loop(0, 30, lambda i, y: jnp.tanh(y @ y), x))
x = jnp.ones((600, 600)) * 1e-3
f(x).block_until_ready()
print(f(x).is_ready())
"""


@pytest.mark.parametrize("first_import,ready", [("parkour", "True"), ("plain", "False")])
def test_mujoco_backend_turns_cpu_async_dispatch_off(first_import, ready):
    """A ~50 ms program: with async dispatch (JAX's default, the 'plain' control) the call
    returns before its result is ready; after importing the MuJoCo C backend it returns
    finished (dispatch inline, parkour.cpu_dispatch_inline). The control shows the check can
    tell the two apart."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PARKOUR_CPU_ASYNC_DISPATCH"}
    out = subprocess.run([sys.executable, "-c", _READY_SCRIPT, first_import], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-1000:]
    assert out.stdout.strip().splitlines()[-1] == ready


def _env_episode(backend: str, n: int = 2, steps: int = 25) -> dict[str, np.ndarray]:
    """``n`` box-task envs reset with the same keys (level 100, a 0.1 m box, v_t 0.6) and
    stepped ``steps`` times with a 1.5 Hz joint sweep, in one compiled program."""
    env = BoxClimbEnv(EnvConfig(sim=SimConfig(backend=backend)))  # type: ignore[arg-type]
    t = jnp.arange(steps) * env.dt
    acts = 0.4 * jnp.sin(2 * jnp.pi * 1.5 * t[:, None] + jnp.linspace(0, 6.0, 12))  # [T, 12]

    def run(keys: jax.Array) -> tuple:
        s = jax.vmap(lambda k: env.reset_with(k, 100, 0.1, 0, 0.6))(keys)

        def body(s, a):
            s = jax.vmap(env.step)(s, jnp.broadcast_to(a, (n, 12)))
            raw = sum(s.metrics[f"reward/{k}"] for k in term_names())  # [n] before the clip
            return s, (s.data.qpos[:, :3], s.obs["actor"], raw, s.done)

        return jax.lax.scan(body, s, acts)[1]

    out = jax.jit(run)(jax.random.split(jax.random.PRNGKey(21), n))
    return dict(zip(("trunk", "obs", "reward", "done"), (np.asarray(x) for x in out),
                    strict=True))


def test_the_box_task_env_on_mjx_follows_mujoco_c() -> None:
    """The paper preset's GPU path in the default suite: BoxClimbEnv on MJX (``backend='jax'``)
    against the MuJoCo C backend from the same reset (same keys: the same DR draw, box and
    commands at level 100), 0.5 s of the same joint sweep. Measured maxima: trunk position
    ... m, actor observation ... (proprio) and ... m (height map), reward ...; no episode
    ends on either."""
    m, c = _env_episode("jax"), _env_episode("mujoco")
    trunk = np.abs(m["trunk"] - c["trunk"]).max()
    obs = np.abs(m["obs"] - c["obs"])  # [T, n, 45 + 784]
    reward = np.abs(m["reward"] - c["reward"]).max()
    print(f"\ntrunk {trunk:.2e} m, proprio {obs[..., :45].max():.2e}, map "
          f"{obs[..., 45:].max():.2e} m, reward {reward:.2e}")
    assert not m["done"].any() and not c["done"].any()
    assert trunk < 5e-3
    assert obs[..., :45].max() < 0.5 and obs[..., 45:].max() < 0.02
    assert reward < 0.05
