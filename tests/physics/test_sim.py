"""Go2 model, PD law (eq. 1) and MJX physics with per-env boxes."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from parkour.physics.config import SimConfig, TerrainConfig
from parkour.physics.interface import PDParams
from parkour.physics.mjx import MjxSim
from parkour.physics.model import build_model
from parkour.physics.pd import pd_torque
from parkour.physics.terrain import ORIENT_LENGTH, ORIENT_WIDTH, box_geom_fields, make_box
from parkour.robot import go2


@pytest.fixture(scope="module")
def sim() -> MjxSim:
    return MjxSim(SimConfig(), TerrainConfig())


def test_model_mass_limits_and_ids(sim: MjxSim) -> None:
    m = sim.mj_model
    assert abs(m.body_mass.sum() - 15.2) / 15.2 < 0.01
    assert m.nq == 19 and m.nv == 18 and m.nu == 12
    # Actuator limits are the Go2 torque limits, in joint order.
    np.testing.assert_allclose(m.actuator_ctrlrange[:, 1], go2.TORQUE_LIMITS, rtol=1e-6)
    np.testing.assert_allclose(m.actuator_ctrlrange[[2, 5, 8, 11], 1], 45.43, rtol=1e-6)
    # Table V midpoints for the joint dynamics.
    np.testing.assert_allclose(m.dof_armature[6:], 0.01)
    np.testing.assert_allclose(m.dof_damping[6:], 0.05)
    np.testing.assert_allclose(m.dof_frictionloss[6:], 0.2)
    ids = sim.ids
    assert ids.qpos_joints == tuple(range(7, 19))
    np.testing.assert_allclose(ids.joint_range[1], [-1.5708, 3.4907], atol=1e-6)  # FL thigh
    np.testing.assert_allclose(ids.joint_range[7], [-0.5236, 4.5379], atol=1e-6)  # RL thigh
    np.testing.assert_allclose(m.geom_size[list(ids.foot_geoms), 0], 0.022)
    np.testing.assert_allclose(m.geom_size[ids.trunk_geom, :2], [0.075, 0.1])
    # Only robot-terrain pairs can collide: robot geoms contype 0, terrain conaffinity 0.
    robot = [ids.trunk_geom, ids.lidar_geom, *ids.foot_geoms]
    assert (m.geom_contype[robot] == 0).all() and (m.geom_conaffinity[robot] == 1).all()
    assert m.geom_contype[ids.floor_geom] == 1 and m.geom_contype[ids.box_geom] == 3
    # Leg capsules (default leg_collision='box'): conaffinity 2 meets the box (3) only.
    assert (m.geom_contype[list(ids.leg_geoms)] == 0).all()
    assert (m.geom_conaffinity[list(ids.leg_geoms)] == 2).all()
    # Frictionless (condim 1) and priority 1, so the leg's condim sets the contact's.
    assert (m.geom_condim[list(ids.leg_geoms)] == 1).all()
    assert (m.geom_priority[list(ids.leg_geoms)] == 1).all()
    # The lidar sphere sits at the L1 position (x 0.28945 m, z -0.046825 m in the base frame).
    np.testing.assert_allclose(m.geom_pos[ids.lidar_geom], [0.28945, 0, -0.046825], atol=1e-6)
    assert np.all(np.isin(robot, np.arange(m.ngeom)))


def test_pd_torque_matches_hand_computed() -> None:
    cfg = SimConfig()  # p 20, d 0.5, s 0.3
    q_nom = jnp.asarray(go2.Q_NOM)
    limit = jnp.asarray(go2.TORQUE_LIMITS)
    q = q_nom + 0.1
    qd = jnp.full(12, 2.0)
    a = jnp.zeros(12).at[0].set(1.0).at[1].set(-1.0).at[2].set(10.0)
    wide = jnp.tile(jnp.asarray([[-10.0, 10.0]]), (12, 1))  # no joint-range clamp
    tau = pd_torque(q, qd, a, PDParams.nominal(), cfg, q_nom, limit, wide)
    # joint 0: 20 * (0.3 * 1 - 0.1) - 0.5 * 2 = 3.0
    # joint 1: 20 * (-0.3 - 0.1) - 1 = -9.0
    # joint 2 (calf): 20 * (3.0 - 0.1) - 1 = 57 -> clipped at 45.43
    # others: 20 * (-0.1) - 1 = -3.0
    expected = np.full(12, -3.0)
    expected[:3] = [3.0, -9.0, 45.43]
    np.testing.assert_allclose(tau, expected, rtol=1e-5)
    # The joint ranges clamp the target: the calf's -1.5 + 0.3 * 10 = 1.5 becomes its upper
    # limit -0.83776, so 20 * (-0.83776 - (-1.4)) - 1 = 10.2448; the others are in range.
    jr = jnp.asarray(MjxSim(cfg, TerrainConfig()).ids.joint_range)
    tau = pd_torque(q, qd, a, PDParams.nominal(), cfg, q_nom, limit, jr)
    expected[2] = 10.2448
    np.testing.assert_allclose(tau, expected, rtol=1e-5)
    # Hip clipping at 23.7.
    big = pd_torque(q_nom - 5.0, jnp.zeros(12), jnp.zeros(12), PDParams.nominal(), cfg, q_nom,
                    limit, wide)
    np.testing.assert_allclose(big, go2.TORQUE_LIMITS, rtol=1e-6)
    # DR hooks on joint 0: strength 1.5, kp x 1.2, kd x 0.8, asymmetry 1.02, offset 0.02.
    pd = PDParams.nominal()
    pd = pd.replace(
        motor_strength=pd.motor_strength.at[0].set(1.5).at[1].set(0.5),
        kp_factor=pd.kp_factor.at[0].set(1.2),
        kd_factor=pd.kd_factor.at[0].set(0.8),
        asymmetry=pd.asymmetry.at[0].set(1.02).at[1].set(1.02),
        joint_offset=pd.joint_offset.at[0].set(0.02),
    )
    tau = pd_torque(q, qd, a, pd, cfg, q_nom, limit, wide)
    # joint 0: raw = 20*1.2*(0.3 + 0.02 - 0.1) - 0.5*0.8*2 = 5.28 - 0.8 = 4.48 (> 0: x 1.02)
    #          tau = 1.5 * 1.02 * 4.48 = 6.8544
    # joint 1: raw = -9.0 (< 0: x (2 - 1.02) = 0.98); tau = 0.5 * 0.98 * -9 = -4.41
    assert float(tau[0]) == pytest.approx(6.8544, rel=1e-5)
    assert float(tau[1]) == pytest.approx(-4.41, rel=1e-5)


def test_stand_and_per_env_boxes(sim: MjxSim) -> None:
    """Four envs in one batch: flat floor, and boxes of 0.05 / 0.25 / 0.45 m (the largest, at the
    compiled size) under the robot. 5 s of PD at q_nom: the robot stands on each at the same
    height above its support, with feet touching that env's own box."""
    m = sim.mj_model
    ids = sim.ids
    base = sim.default_params()
    heights = [0.05, 0.05, 0.25, 0.45]
    orient = [ORIENT_WIDTH, ORIENT_WIDTH, ORIENT_LENGTH, ORIENT_LENGTH]
    x0 = [-2.0, 0.0, 0.0, 0.0]  # env 0 stands on the floor, 2 m in front of its box

    def make(h, o, x):
        box = make_box(jnp.asarray(h), jnp.asarray(1.6), jnp.asarray(1.0), jnp.asarray(o))
        size, pos = box_geom_fields(box, base.geom_size, base.geom_pos, ids.box_geom)
        p = base.replace(geom_size=size, geom_pos=pos)
        support = jnp.where(x < -1.0, 0.0, h)
        qpos = jnp.asarray(m.qpos0).at[0].set(x).at[2].set(support + 0.3).at[7:].set(sim.q_nom)
        return p, qpos, support

    params, qpos, support = jax.vmap(make)(
        jnp.asarray(heights), jnp.asarray(orient), jnp.asarray(x0)
    )

    def run(p, q0):
        d = sim.init_data(p, q0, jnp.zeros(m.nv))

        def body(d, _):
            d, _, _ = sim.step(p, d, jnp.zeros(12), PDParams.nominal())
            return d, d.qpos[2]

        d, z = jax.lax.scan(body, d, None, length=250)  # 250 x 0.02 s = 5 s
        box_touch = jnp.any((d._impl.contact.geom2 == ids.box_geom)
                            & (d._impl.contact.dist < 1e-3)) | jnp.any(
            (d._impl.contact.geom1 == ids.box_geom) & (d._impl.contact.dist < 1e-3))
        return z, d.qpos, box_touch

    z, qend, box_touch = jax.jit(jax.vmap(run))(params, qpos)  # z [4, 250]
    z = np.asarray(z)
    assert np.isfinite(z).all() and np.isfinite(np.asarray(qend)).all()
    rel = z - np.asarray(support)[:, None]  # trunk height above each env's support
    assert (rel[:, 25:] > 0.24).all() and (rel[:, 25:] < 0.32).all(), rel[:, ::25]
    # Same stance on every support: heights above it agree to 1 cm at the end.
    assert np.ptp(rel[:, -1]) < 0.01, rel[:, -1]
    # Envs on boxes rest on their own (different) box tops; the floor env does not touch its box.
    np.testing.assert_array_equal(np.asarray(box_touch), [False, True, True, True])
    assert z[3, -1] - z[1, -1] == pytest.approx(0.40, abs=0.01)
    # It really stood: the trunk settles ~5 cm back while the knees sag, then stays.
    assert np.abs(np.asarray(qend)[:, 0] - np.asarray(x0)).max() < 0.08


def test_config_errors() -> None:
    with pytest.raises(ValueError, match="integer multiple"):
        SimConfig(ctrl_dt=0.02, sim_dt=0.003)
    with pytest.raises(ValueError, match="backend"):
        SimConfig(backend="cuda")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="terrain"):
        SimConfig(terrain="mesh")  # type: ignore[arg-type]


def test_mujoco_c_agrees_on_standing_height(sim: MjxSim) -> None:
    """Plain MuJoCo (C) on the same compiled model settles at the MJX height band too."""
    m = sim.mj_model
    d = mujoco.MjData(m)
    d.qpos[0], d.qpos[2] = -2.0, 0.3
    d.qpos[7:] = go2.Q_NOM
    cfg = SimConfig()
    for _ in range(250 * cfg.n_substeps):
        tau = pd_torque(
            jnp.asarray(d.qpos[7:]), jnp.asarray(d.qvel[6:]), jnp.zeros(12), PDParams.nominal(),
            cfg, jnp.asarray(go2.Q_NOM), jnp.asarray(go2.TORQUE_LIMITS), sim.joint_range,
        )
        d.ctrl[:] = np.asarray(tau)
        mujoco.mj_step(m, d)
    assert 0.24 < d.qpos[2] < 0.32


def _pair(d: mujoco.MjData, a: int, b: int) -> list[int]:
    """Indices of the contacts between geoms a and b (either order)."""
    return [i for i in range(d.ncon)
            if {int(d.contact.geom1[i]), int(d.contact.geom2[i])} == {a, b}]


def _capsule_ends(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> np.ndarray:
    """The two segment ends [2, 3] (world) of capsule g, from its geom frame."""
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    return np.stack([d.geom_xpos[g] + s * m.geom_size[g, 1] * axis for s in (1.0, -1.0)])


def _shin_before_box(mode: str) -> tuple[mujoco.MjModel, mujoco.MjData, go2.Go2Ids, int]:
    """The robot at q_nom, trunk at 0.40 m (feet ~0.13 m above the floor), with a box face
    (1 m deep, 2 m wide, 0.45 m tall) 5 mm in front of the FL shin's front end. Returns the
    model, the forwarded data, the ids and the FL shin geom."""
    m = build_model(SimConfig(leg_collision=mode), TerrainConfig())
    ids = go2.lookup_ids(m)
    shin, box = ids.leg_geoms[1], ids.box_geom  # FL shin
    d = mujoco.MjData(m)
    d.qpos[:3] = [0.0, 0.0, 0.40]
    d.qpos[7:] = go2.Q_NOM
    mujoco.mj_forward(m, d)
    face = _capsule_ends(m, d, shin)[:, 0].max() + 0.005
    m.geom_size[box] = [0.5, 1.0, 0.225]
    m.geom_pos[box] = [face + 0.5, 0.0, 0.225]
    m.geom_rbound[box] = float(np.linalg.norm(m.geom_size[box]))
    mujoco.mj_forward(m, d)
    return m, d, ids, shin


@pytest.mark.parametrize("mode", ["off", "box", "all"])
def test_leg_capsules_touch_box_and_floor_by_mode(mode: str) -> None:
    """A shin 5 mm short of the box face (r 15 mm) penetrates 10 mm; the floor only in 'all'."""
    m, d, ids, shin = _shin_before_box(mode)
    box, floor = ids.box_geom, ids.floor_geom
    r = m.geom_size[shin, 0]
    assert r == pytest.approx(0.015)
    hits = _pair(d, shin, box)
    if mode == "off":
        assert hits == []
    else:
        # dist = -(tip_x + r - face) = -(0.015 - 0.005) = -0.010 m
        assert min(d.contact.dist[hits]) == pytest.approx(-0.010, abs=5e-4)
        assert set(d.contact.dim[hits]) == {1}  # frictionless: one constraint row per contact
    # Lower the robot until the shins reach 3 cm into the floor (box moved out of the way).
    low_end = _capsule_ends(m, d, shin)[:, 2].min()
    m.geom_pos[box] = [5.0, 0.0, 0.225]
    d.qpos[2] -= (low_end - r) + 0.03
    mujoco.mj_forward(m, d)
    assert _capsule_ends(m, d, shin)[:, 2].min() < r  # the capsule surface is below the floor
    assert bool(_pair(d, shin, floor)) == (mode == "all")


def test_mjx_leg_capsule_contact_agrees_with_c() -> None:
    """MJX (jax impl) reports the same shin-box penetration as MuJoCo C."""
    from mujoco import mjx

    m, d, ids, shin = _shin_before_box("box")
    box = ids.box_geom
    c_dist = min(d.contact.dist[_pair(d, shin, box)])
    mx = mjx.put_model(m)
    dx = jax.jit(lambda dx: mjx.forward(mx, dx))(mjx.put_data(m, d))
    con = dx._impl.contact
    g1, g2, dist = (np.asarray(x) for x in (con.geom1, con.geom2, con.dist))
    pair = ((g1 == shin) & (g2 == box)) | ((g1 == box) & (g2 == shin))
    assert pair.any()
    assert float(dist[pair].min()) == pytest.approx(c_dist, abs=5e-4)


@pytest.mark.parametrize("condim", [3, 4, 6])
def test_foot_condim_sets_the_foot_contacts(condim: int) -> None:
    """Standing at q_nom on the floor, every foot-floor contact has the configured dimension."""
    m = build_model(SimConfig(foot_condim=condim), TerrainConfig())
    ids = go2.lookup_ids(m)
    d = mujoco.MjData(m)
    d.qpos[:3] = [-2.0, 0.0, 0.27]
    d.qpos[7:] = go2.Q_NOM
    mujoco.mj_forward(m, d)
    for foot in ids.foot_geoms:
        dims = set(d.contact.dim[_pair(d, foot, ids.floor_geom)])
        assert dims == {condim}, (foot, dims)
    with pytest.raises(ValueError, match="foot_condim"):
        SimConfig(foot_condim=5)  # type: ignore[arg-type]


def _front_foot_reach(m: mujoco.MjModel, bound_rad: float, n: int = 25) -> tuple[float, np.ndarray]:
    """Highest rise (m) of the front-left foot above its q_nom stance, ahead of that stance,
    over a grid of FL joint targets within q_nom +- bound_rad clamped into the joint ranges
    (trunk level at its standing pose), and the targets [3] that reach it."""
    ids = go2.lookup_ids(m)
    d = mujoco.MjData(m)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "FL_foot")

    def foot(q3: np.ndarray) -> np.ndarray:
        d.qpos[:] = m.qpos0
        d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
        d.qpos[7:] = go2.Q_NOM
        d.qpos[7:10] = q3
        mujoco.mj_kinematics(m, d)
        return d.site_xpos[site].copy()

    stance = foot(go2.Q_NOM[:3])
    lo = np.maximum(go2.Q_NOM[:3] - bound_rad, ids.joint_range[:3, 0])
    hi = np.minimum(go2.Q_NOM[:3] + bound_rad, ids.joint_range[:3, 1])
    grid = np.stack(np.meshgrid(*[np.linspace(a, b, n) for a, b in zip(lo, hi, strict=True)],
                                indexing="ij"), -1).reshape(-1, 3)
    best, best_q = -1.0, go2.Q_NOM[:3]
    for q in grid:
        p = foot(q)
        if p[0] >= stance[0] and p[2] - stance[2] > best:
            best, best_q = float(p[2] - stance[2]), q
    return best, best_q


def test_the_action_bound_decides_which_boxes_a_front_foot_reaches() -> None:
    """Joint targets within q_nom +- s c (eq. 1, clamped into the joint ranges): the default
    bound c = 1 (+- 0.3 rad) cannot lift a front foot over a 0.15 m box edge (the climbing
    goal); the ``climb`` preset's c (+- 1.2 rad) reaches 0.40 m with the trunk level. The PD
    law of eq. 1 (p 20, d 0.5, torque limits), trunk held, really puts the foot there."""
    from parkour.training.config import preset

    m = build_model(SimConfig(), TerrainConfig())
    s = SimConfig().action_scale
    low, _ = _front_foot_reach(m, s * preset("cpu").ppo.network.action_bound)
    high, q_best = _front_foot_reach(m, s * preset("climb").ppo.network.action_bound)
    assert 0.06 < low < 0.15, low
    assert high > 0.40, high
    # Physics: hold the trunk level (0.3 m above its standing pose, so the swing clears the
    # floor), drive the leg with eq. 1 to q_best; the rise is measured from the q_nom stance.
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[2] += 0.3
    d.qpos[7:] = go2.Q_NOM
    mujoco.mj_forward(m, d)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "FL_foot")
    stance_z = d.site_xpos[site, 2]
    target = go2.Q_NOM.copy()
    target[:3] = q_best
    root = d.qpos[:7].copy()
    for _ in range(400):  # 2 s at 5 ms
        tau = np.clip(20.0 * (target - d.qpos[7:]) - 0.5 * d.qvel[6:], -go2.TORQUE_LIMITS,
                      go2.TORQUE_LIMITS)
        d.qfrc_applied[6:] = tau
        mujoco.mj_step(m, d)
        d.qpos[:7], d.qvel[:6] = root, 0.0
    mujoco.mj_forward(m, d)
    assert d.site_xpos[site, 2] - stance_z > 0.38
