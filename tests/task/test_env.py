"""BoxClimbEnv: commands, rewards, noise, terminations, auto-reset (real MJX physics)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from parkour.physics import terrain as tr
from parkour.physics.terrain import ORIENT_WIDTH, make_box
from parkour.task import commands as cmd
from parkour.task import config as tc
from parkour.task import observations as ob
from parkour.task import rewards as rw
from parkour.task.config import EnvConfig
from parkour.task.env import BoxClimbEnv

# --- pure pieces ----------------------------------------------------------------------------


def _inputs(**kw) -> rw.RewardInputs:
    z3, z12, z4 = jnp.zeros(3), jnp.zeros(12), jnp.zeros(4)
    base = dict(
        lin_vel_world=z3, ang_vel_body=z3, gravity_body=jnp.array([0.0, 0.0, -1.0]),
        forward_xy=jnp.array([1.0, 0.0]), heading_target=jnp.array([1.0, 0.0]),
        v_target=jnp.asarray(0.6), q=z12, qd=z12, qd_prev=z12,
        joint_range=jnp.tile(jnp.array([[-1.0, 1.0]]), (12, 1)), vel_limit=jnp.full(12, 30.0),
        torque=z12, action=z12, last_action=z12, air_time=z4, contacts=jnp.ones(4),
        foot_clearance=z4, foot_speed_xy=z4, base_height=jnp.asarray(0.27),
        penetration=jnp.zeros(6), body_box_contact=jnp.asarray(0.0),
        goal_reached=jnp.asarray(0.0),
    )
    base.update(kw)
    return rw.RewardInputs(**base)


def test_tracking_reward_eq3_below_and_above_target() -> None:
    c = tc.RewardConfig()
    # v = (0.3, 0.4) m/s, h_t = (0.6, 0.8): <v, h> = 0.18 + 0.32 = 0.5 < v_t = 0.6 -> 0.5.
    x = _inputs(lin_vel_world=jnp.array([0.3, 0.4, 0.0]), heading_target=jnp.array([0.6, 0.8]))
    assert float(rw.tracking(x, c)) == pytest.approx(0.5)
    # v = (1.0, 0, 0), h = (1, 0): <v, h> = 1.0 > v_t = 0.6 -> 0.6.
    x = _inputs(lin_vel_world=jnp.array([1.0, 0.0, 0.0]))
    assert float(rw.tracking(x, c)) == pytest.approx(0.6)
    total, terms = rw.compute_rewards(x, c, jnp.asarray(0.0))
    assert float(terms["tracking"]) == pytest.approx(0.6)  # per step (not x dt) by default


def test_penalties_hand_computed_and_scaled() -> None:
    c = tc.RewardConfig()
    x = _inputs(
        lin_vel_world=jnp.array([0.0, 0.0, 0.5]),  # v_z^2 = 0.25
        ang_vel_body=jnp.array([0.1, 0.2, 0.3]),  # xy: 0.05, yaw: 0.09
        q=jnp.zeros(12).at[0].set(0.97),  # soft limit 0.95 -> 0.02 over
        action=jnp.ones(12) * 0.5, last_action=jnp.zeros(12),  # 12 * 0.25 = 3
        torque=jnp.full(12, 10.0),  # 1200
        air_time=jnp.array([0.7, 0.0, 0.2, 0.5]),  # 0.2 over t_max 0.5
        base_height=jnp.asarray(0.17),  # (0.17 - 0.27)^2 = 0.01
        contacts=jnp.array([1.0, 0.0, 1.0, 1.0]),  # |FL-RR| + |FR-RL| = 0 + 1
        forward_xy=jnp.array([0.0, 1.0]),  # heading 1 - 0 = 1
        body_box_contact=jnp.asarray(1.0),
        goal_reached=jnp.asarray(1.0),
    )
    expect = {
        "vertical_velocity": 0.25, "ang_vel_xy": 0.05, "yaw_rate": 0.09, "joint_limits": 0.02,
        "action_rate": 3.0, "torque": 1200.0, "air_time": 0.2, "base_height": 0.01,
        "symmetry_air": 1.0, "heading": 1.0, "lidar_contact": 1.0,
    }
    for name, raw in expect.items():
        assert float(getattr(rw, name)(x, c)) == pytest.approx(raw, rel=1e-4, abs=1e-7), name
    _, terms = rw.compute_rewards(x, c, jnp.asarray(0.5))
    # weighted = -coef * dt * penalty_scale * raw
    assert float(terms["torque"]) == pytest.approx(-2e-4 * 0.02 * 0.5 * 1200.0, rel=1e-5)
    assert float(terms["base_height"]) == pytest.approx(-30 * 0.02 * 0.5 * 0.01, rel=1e-4)
    # The reached-goal reward is never scaled by the penalty scale: 60 * dt.
    assert float(terms["goal_reached"]) == pytest.approx(60 * 0.02)
    _, zero_scale = rw.compute_rewards(x, c, jnp.asarray(0.0))
    assert all(float(zero_scale[n]) == 0.0 for n in tc.term_names("penalty"))
    names = tc.term_names()
    assert set(terms) == set(names) and len(names) == 18  # eq. 3 + 17 Table III rows


def test_a_term_without_its_function_or_a_function_without_its_term_is_one_error() -> None:
    """The import-time checks of the reward table: each names the offending term."""
    fns = dict(rw.FUNCTIONS)
    del fns["heading"]
    with pytest.raises(ValueError, match="term 'heading' has no function"):
        rw.bind_functions(tc.REWARD_TERMS, fns)
    with pytest.raises(ValueError, match="function 'stride' is no term of the table"):
        rw.bind_functions(tc.REWARD_TERMS, {**rw.FUNCTIONS, "stride": rw.heading})
    with pytest.raises(ValueError, match="reward term 'torque' is declared 2 times"):
        tc.check_reward_table((*tc.REWARD_TERMS, tc.RewardTerm("torque", "torque", "penalty", "")))
    with pytest.raises(ValueError, match="'stride' names coefficient 'stride', which is no"):
        tc.check_reward_table((tc.RewardTerm("stride", "stride", "penalty", ""),))
    with pytest.raises(ValueError, match="reward term 'stride' has kind 'bonus'"):
        tc.check_reward_table((tc.RewardTerm("stride", "torque", "bonus", ""),))  # type: ignore


def test_the_remaining_raw_terms_by_hand() -> None:
    """Orientation, joint velocity, joint acceleration, feet clearance, below ground and the
    goal indicator on hand-built states (the other eleven are in the test above)."""
    c = tc.RewardConfig()
    lim = jnp.tile(jnp.array([30.1, 30.1, 15.7]), 4)
    # tilt: g_body = (0.3, -0.4, -0.866): g_x^2 + g_y^2 = 0.09 + 0.16 = 0.25 (sin^2 30 deg)
    x = _inputs(gravity_body=jnp.array([0.3, -0.4, -0.8660254]))
    assert float(rw.orientation(x, c)) == pytest.approx(0.25, rel=1e-6)
    # qd / qd_max: -15.05 / 30.1 = -0.5 -> 0.25, 15.7 / 15.7 = 1 -> 1; sum 1.25
    x = _inputs(qd=jnp.zeros(12).at[0].set(-15.05).at[2].set(15.7), vel_limit=lim)
    assert float(rw.joint_velocity(x, c)) == pytest.approx(1.25, rel=1e-6)
    # ((qd - qd_prev) / dt)^2 at dt 0.04: (0.2 / 0.04)^2 + (-0.4 / 0.04)^2 = 25 + 100
    x = _inputs(qd=jnp.zeros(12).at[0].set(0.2).at[5].set(-0.1),
                qd_prev=jnp.zeros(12).at[5].set(0.3), dt=0.04)
    assert float(rw.joint_acceleration(x, c)) == pytest.approx(125.0, rel=1e-5)
    # swing feet only: FL stands (0 whatever its speed); FR (0.08 - 0.02)^2 * 1.0 = 0.0036;
    # RL at 0.2 m is above the 0.08 target: 0; RR 0.08^2 * 0.5 = 0.0032
    x = _inputs(contacts=jnp.array([1.0, 0.0, 0.0, 0.0]),
                foot_clearance=jnp.array([0.0, 0.02, 0.2, 0.0]),
                foot_speed_xy=jnp.array([5.0, 1.0, 2.0, 0.5]))
    assert float(rw.feet_clearance(x, c)) == pytest.approx(0.0068, rel=1e-5)
    # depths beyond the 5 mm margin: 0.015 -> 0.01, 0.105 -> 0.1; 4 mm is inside it
    x = _inputs(penetration=jnp.array([0.0, 0.004, 0.015, 0.105, 0.0, 0.0]))
    assert float(rw.below_ground(x, c)) == pytest.approx(0.11, rel=1e-5)
    assert float(rw.goal_reached(_inputs(goal_reached=jnp.asarray(1.0)), c)) == 1.0


def test_every_table_iii_row_is_its_coefficient_times_dt() -> None:
    """weighted_k = -c_k * dt * s * raw_k for all 16 penalties and +c_goal * dt * raw for the goal,
    at a dt other than the default (0.04) and s = 0.3, on a state where every raw term is > 0."""
    x = _inputs(
        lin_vel_world=jnp.array([0.2, 0.1, 0.5]), ang_vel_body=jnp.array([0.1, 0.2, 0.3]),
        gravity_body=jnp.array([0.3, -0.4, -0.8660254]), forward_xy=jnp.array([0.6, 0.8]),
        q=jnp.zeros(12).at[0].set(0.97), qd=jnp.full(12, 3.0), qd_prev=jnp.full(12, 2.0),
        torque=jnp.full(12, 5.0), action=jnp.full(12, 0.5), air_time=jnp.full(4, 0.7),
        contacts=jnp.array([1.0, 0.0, 0.0, 0.0]), foot_clearance=jnp.full(4, 0.03),
        foot_speed_xy=jnp.full(4, 1.0), base_height=jnp.asarray(0.2),
        penetration=jnp.full(6, 0.01), body_box_contact=jnp.asarray(1.0),
        goal_reached=jnp.asarray(1.0), dt=0.04,
    )
    c = tc.RewardConfig()
    _, terms = rw.compute_rewards(x, c, jnp.asarray(0.3))
    for name in tc.term_names():
        raw = float(getattr(rw, name)(x, c))
        assert raw > 0, name
        if name in tc.term_names("penalty"):
            want = -getattr(c, name) * 0.04 * 0.3 * raw
        else:  # tracking (per step, not x dt) and the goal (x dt): never x the penalty scale
            want = getattr(c, name) * (0.04 if name == "goal_reached" else 1.0) * raw
        assert float(terms[name]) == pytest.approx(want, rel=1e-5), name
    assert len(tc.term_names("penalty")) == 16


def test_waypoints_advance_and_progress() -> None:
    box = make_box(jnp.asarray(0.2), jnp.asarray(1.4), jnp.asarray(0.8), jnp.asarray(ORIENT_WIDTH))
    cfg = tc.CommandConfig(start_lateral=0.0, waypoint_lateral=0.0)
    c = cmd.sample_commands(jax.random.PRNGKey(0), box, cfg)
    # start (-0.4 - 1.2, 0) = (-1.6, 0); w1 (0, 0); w2 (1.0, 0); w3 (2.0, 0): D = 3.6.
    np.testing.assert_allclose(c.start, [-1.6, 0.0], atol=1e-6)
    np.testing.assert_allclose(c.waypoints, [[0, 0], [1.0, 0], [2.0, 0]], atol=1e-6)
    assert float(c.path_length) == pytest.approx(3.6)
    c1, reached = cmd.advance(c, jnp.array([-0.5, 0.0]), cfg)
    assert not bool(reached) and int(c1.index) == 0
    assert float(c1.progress) == pytest.approx(1.1)
    c2, reached = cmd.advance(c1, jnp.array([-0.2, 0.1]), cfg)  # 0.22 m from w1: reached
    assert bool(reached) and int(c2.index) == 1
    assert float(c2.progress) == pytest.approx(1.6)  # finished segment, projection clipped at 0
    h = cmd.target_heading(c2, jnp.array([0.0, 1.0]))  # toward w2 = (1, 0): (1, -1)/sqrt 2
    np.testing.assert_allclose(h, [2**-0.5, -(2**-0.5)], atol=1e-6)


# The reach rule's documented radius (docs/evaluation.md "Protocol", docs/paper_map.md): a
# waypoint counts within 0.25 m. The boundary tests below write 0.24 / 0.26 m as literals.
INSIDE_M, OUTSIDE_M = 0.24, 0.26
_ANGLES = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
DIRECTIONS = np.stack([np.cos(_ANGLES), np.sin(_ANGLES)], -1)
"""8 unit vectors [8, 2]: the rule is a radius, so every approach direction is checked."""


def _commands(waypoints, index: int = 0) -> cmd.Commands:
    wp = jnp.asarray(waypoints, jnp.float32)
    c = cmd.Commands(start=jnp.array([-1.0, 0.0]), waypoints=wp,
                     index=jnp.asarray(index, jnp.int32), v_target=jnp.asarray(0.6),
                     path_length=jnp.zeros(()), progress=jnp.zeros(()))
    return c.replace(path_length=cmd.segment_lengths(c).sum())


def test_a_waypoint_counts_at_0_24_m_not_at_0_26_m_one_per_step() -> None:
    """``commands.advance`` with the env's ``CommandConfig()`` (the function and config
    ``BoxClimbEnv`` steps with): the trunk 0.24 m from the current waypoint in any of 8
    directions reaches it, 0.26 m does not. Three waypoints all within 0.24 m of the trunk
    take three steps, one per step, and nothing moves past the last."""
    cfg = EnvConfig().commands
    w = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    for u in DIRECTIONS:
        for r, want in ((INSIDE_M, 1), (OUTSIDE_M, 0)):
            c, reached = cmd.advance(_commands(w, 1), jnp.asarray(w[1] + r * u), cfg)
            assert (bool(reached), int(c.index)) == (bool(want), 1 + want), (r, u)
    # w1, w2, w3 at (0, 0), (0.1, 0), (0.2, 0); the trunk at (0.1, 0.2): 0.224 m from w1 and w3
    c, at = _commands([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]), jnp.array([0.1, 0.2])
    for want in ((1, True), (2, True), (3, True), (3, False)):
        c, reached = cmd.advance(c, at, cfg)
        assert (int(c.index), bool(reached)) == want


def test_proprio_noise_magnitudes_match_table_iv() -> None:
    zero = ob.Proprio(
        joint_pos=jnp.zeros(12), joint_vel=jnp.zeros(12), last_action=jnp.zeros(12),
        ang_vel=jnp.zeros(3), gravity=jnp.zeros(3), heading=jnp.zeros(2), v_target=jnp.zeros(()),
        lin_vel=jnp.zeros(3), height=jnp.zeros(()), contacts=jnp.zeros(4),
    )
    keys = jax.random.split(jax.random.PRNGKey(3), 20000)
    n = jax.vmap(lambda k: ob.noisy_proprio(k, zero, tc.NoiseConfig()))(keys)
    for field, half in (("joint_pos", 0.01), ("joint_vel", 0.5), ("ang_vel", 0.2),
                        ("gravity", 0.05)):
        x = np.asarray(getattr(n, field))
        assert np.abs(x).max() <= half + 1e-7
        assert x.std() == pytest.approx(half / np.sqrt(3), rel=0.02), field  # U(-a, a) std
    off = jnp.zeros((784, 2))
    m = jax.vmap(lambda k: ob.noisy_height_map(
        k, jnp.zeros(784), off, ob.EpisodeNoise(jnp.zeros(2), jnp.zeros(())),
        tc.NoiseConfig(outlier_prob=0.0)))(keys[:500])
    assert np.asarray(m).std() == pytest.approx(0.005, rel=0.02)  # Gaussian z std


# --- the env with MJX physics (one compiled program: vmapped step over 4 envs) ------------


@pytest.fixture(scope="module")
def env() -> BoxClimbEnv:
    return BoxClimbEnv(EnvConfig())


@pytest.fixture(scope="module")
def step4(env):
    return jax.jit(jax.vmap(env.step))


def _batch(env, n=4, seed=0):
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), n))


@pytest.fixture(scope="module")
def env_terminal() -> BoxClimbEnv:
    """The env with trunk / lidar contact with the box ending the episode (as evaluation)."""
    return BoxClimbEnv(EnvConfig(terminate_on_box_contact=True))


def test_box_contact_is_a_penalty_by_default(env, step4) -> None:
    """Env 2 stands upright 0.3 m high with its lidar sphere 10 mm into the near face of a
    0.45 m box (trunk and footprint over the floor: no fall): a box contact that the episode
    survives by default, logged in env/box_contact."""
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    reset = jax.jit(jax.vmap(lambda k: env.reset_with(k, 0, 0.45, tr.ORIENT_WIDTH)))
    s = reset(keys)
    hx = float(s.box.half[2, 0])
    lidar_x = float(env.sim.mj_model.geom_pos[env.ids.lidar_geom, 0])
    r = float(env.sim.mj_model.geom_size[env.ids.lidar_geom, 0])
    x = -hx + 0.01 - r - lidar_x  # lidar front 10 mm inside the face at x = -hx
    q = s.data.qpos.at[2, :7].set(jnp.array([x, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]))
    out = step4(s.replace(data=s.data.replace(qpos=q, qvel=jnp.zeros_like(s.data.qvel))),
                jnp.zeros((4, 12)))
    m = jax.device_get(out.metrics)
    assert m["env/box_contact"][2] == 1.0
    assert float(out.done[2]) == 0.0 and m["episode/box_contact"][2] == 0.0
    assert m["episode/fall"][2] == 0.0
    # the episode remembers the touch (diagnostics: promotions of touched episodes)
    np.testing.assert_array_equal(np.asarray(out.episode.box_touched), [False, False, True, False])


def _terminal_batch(env):
    """Four reset envs; env 1 upside down (quat (0, 1, 0, 0)), env 2 with its trunk 2 cm inside
    the box top, env 3 with a non-finite velocity; env 0 stays as reset."""
    s = _batch(env)
    q = s.data.qpos
    q = q.at[1, 3:7].set(jnp.array([0.0, 1.0, 0.0, 0.0]))
    q = q.at[2, 0:3].set(jnp.array([0.0, 0.0, 0.0])).at[2, 2].set(s.box.half[2, 2] * 2 - 0.02)
    v = s.data.qvel.at[3, 0].set(jnp.nan)
    return s.replace(data=s.data.replace(qpos=q, qvel=v))


def test_terminations_fall_nan_and_auto_reset(env, step4) -> None:
    from parkour.task import metrics as mt

    s = _terminal_batch(env)
    out = step4(s, jnp.zeros((4, 12)))
    m = jax.device_get(out.metrics)
    np.testing.assert_array_equal(np.asarray(out.done), [0, 1, 1, 1])
    # env 2: the trunk 2 cm below the box top under its whole footprint is a fall; its box
    # contact is logged but is not the reason the episode ended (a penalty by default)
    assert m["episode/fall"][1] == 1.0 and m["episode/fall"][2] == 1.0
    assert m["env/box_contact"][2] == 1.0 and m["episode/box_contact"][2] == 0.0
    assert m["env/nan_resets"][3] == 1.0 and m["env/nan_resets"][:3].sum() == 0
    assert np.asarray(out.truncation).sum() == 0
    # Diagnostics of the ended episodes: env 2 touched the box (and fell), all in the
    # 2-5 cm bin (level 0: 0.02 m boxes); env 0 runs on.
    np.testing.assert_array_equal(m["episode/touched"], [0, 0, 1, 0])
    np.testing.assert_array_equal(m["by_height/2-5cm/done"], [0, 1, 1, 1])
    np.testing.assert_array_equal(m["by_height/2-5cm/fall"], [0, 1, 1, 0])
    assert sum(m[f"by_height/{b}/done"].sum() for b in mt.HEIGHT_BIN_NAMES) == 3
    # Done envs were reset: upright again, at their start, every number finite, step counter 0.
    assert np.isfinite(np.asarray(out.data.qpos)).all()
    assert np.isfinite(np.asarray(out.data.qvel)).all()
    np.testing.assert_array_equal(np.asarray(out.episode.step), [1, 0, 0, 0])
    np.testing.assert_allclose(
        np.asarray(out.data.qpos)[1:, :2], np.asarray(out.commands.start)[1:], atol=1e-6
    )
    # Fresh episodes got fresh terrain / commands (not a cached first state).
    assert not np.allclose(np.asarray(out.box.half)[1:], np.asarray(s.box.half)[1:])
    # Reward and observations of the NaN step are finite.
    assert np.isfinite(np.asarray(out.reward)).all()
    assert np.isfinite(np.asarray(out.obs["actor"])).all()


def test_non_physical_finite_state_is_reset_like_nan(env, step4) -> None:
    """A state that MuJoCo steps on finite but that no Go2 reaches (env 0: trunk at 60 m/s, as
    an extreme push leaves it; env 1: a hip at 1,000 rad/s) is handled as non-finite physics:
    the episode ends, the env is reset and counted in env/nan_resets, and no observation
    carries the blow-up to the running normalizer. Env 2 and 3 step on normally. (Far larger
    speeds, 1e6 m/s, make MuJoCo itself report an instability, the NaN path.)"""
    s = _batch(env)
    v = s.data.qvel.at[0, 0].set(60.0).at[1, 6].set(1000.0)
    out = step4(s.replace(data=s.data.replace(qvel=v)), jnp.zeros((4, 12)))
    m = jax.device_get(out.metrics)
    np.testing.assert_array_equal(m["env/nan_resets"], [1, 1, 0, 0])
    np.testing.assert_array_equal(np.asarray(out.done), [1, 1, 0, 0])
    np.testing.assert_array_equal(np.asarray(out.episode.step), [0, 0, 1, 1])
    assert np.abs(np.asarray(out.obs["actor"])).max() < 1e3
    assert np.abs(np.asarray(out.obs["critic"])).max() < 1e3
    assert np.abs(np.asarray(out.data.qvel)).max() < env.cfg.max_joint_speed
    assert np.isfinite(np.asarray(out.reward)).all()


@pytest.mark.slow  # a second compiled env step (~2 min on 2 cores)
def test_box_contact_ends_the_episode_when_asked(env_terminal) -> None:
    """As in evaluation: the same batch with contact termination on counts env 2 as a box
    contact, the others as before."""
    out = jax.jit(jax.vmap(env_terminal.step))(_terminal_batch(env_terminal), jnp.zeros((4, 12)))
    m = jax.device_get(out.metrics)
    np.testing.assert_array_equal(np.asarray(out.done), [0, 1, 1, 1])
    assert m["episode/box_contact"][2] == 1.0 and m["episode/fall"][1] == 1.0
    assert m["env/nan_resets"][3] == 1.0


def test_random_actions_no_nan_and_shapes(env, step4) -> None:
    s = _batch(env, seed=1)
    assert s.obs["actor"].shape == (4, 45 + 784) and s.obs["critic"].shape == (4, 53 + 784)
    assert env.obs_layout == {"actor": (45, 784), "critic": (53, 784)}
    key = jax.random.PRNGKey(2)
    nan_resets = 0.0
    for _ in range(150):
        key, k = jax.random.split(key)
        s = step4(s, jax.random.uniform(k, (4, 12), minval=-1, maxval=1))
        nan_resets += float(s.metrics["env/nan_resets"].sum())
        assert np.isfinite(np.asarray(s.obs["actor"])).all()
        assert np.isfinite(np.asarray(s.reward)).all()
    assert np.isfinite(np.asarray(s.data.qpos)).all()
    assert s.obs["actor"].shape == (4, 829)
    assert nan_resets == 0.0


def test_metric_names_are_declared_once(env, step4) -> None:
    """A reset env and a stepped env carry exactly the metrics of ``task.metrics`` (the step
    builds them in its order, checked while tracing); the event flags the trainer counts are
    among them and are 0 / 1."""
    from parkour.ppo.protocol import CountMetricsEnv
    from parkour.task import metrics as mt

    s = _batch(env, seed=3)
    assert sorted(s.metrics) == sorted(mt.ALL_METRICS)
    s = step4(s, jnp.zeros((4, 12)))
    assert sorted(s.metrics) == sorted(mt.ALL_METRICS)
    assert isinstance(env, CountMetricsEnv)  # the trainer finds the event flags
    assert set(mt.EVENT_METRICS) <= set(mt.ALL_METRICS)
    for name in mt.EVENT_METRICS:
        assert set(np.unique(np.asarray(s.metrics[name]))) <= {0.0, 1.0}, name


def test_waypoint_reached_in_sim_gives_goal_reward_once(env, step4) -> None:
    s = _batch(env, seed=4)
    # Put env 0's robot on waypoint 1 (on the box top): the next step reaches it.
    w1 = s.commands.waypoints[0, 0]
    q = s.data.qpos.at[0, :2].set(w1).at[0, 2].set(s.box.half[0, 2] * 2 + 0.32)
    s = s.replace(data=s.data.replace(qpos=q))
    out = step4(s, jnp.zeros((4, 12)))
    assert int(out.commands.index[0]) == 1
    assert float(out.metrics["reward/goal_reached"][0]) == pytest.approx(60 * 0.02)
    out2 = step4(out, jnp.zeros((4, 12)))
    assert float(out2.metrics["reward/goal_reached"][0]) == 0.0  # once per reach


def test_reach_radius_in_the_running_env(env, step4) -> None:
    """The reach rule through ``BoxClimbEnv.step`` (real physics, the trunk read after it):
    each env heads for waypoint 2 (index 1, on the floor past the box) with waypoint 3 moved
    onto it. Placed upright at rest 0.24 m from it (envs 0, 2; along +x and diagonally) the
    trunk reaches waypoint 2 only, though waypoint 3 lies as close (one per step), and the next
    step waypoint 3: success. At 0.26 m (envs 1, 3) neither step reaches anything."""
    s = _batch(env, seed=11)
    w2 = np.asarray(s.commands.waypoints[:, 1])
    r = np.array([INSIDE_M, OUTSIDE_M, INSIDE_M, OUTSIDE_M])
    u = DIRECTIONS[[0, 0, 1, 1]]  # +x, +x, 45 degrees, 45 degrees
    xy = w2 + r[:, None] * u
    wp = s.commands.waypoints.at[:, 2].set(s.commands.waypoints[:, 1])
    s = s.replace(commands=s.commands.replace(index=jnp.ones(4, jnp.int32), waypoints=wp))

    def place(s):  # upright, at rest, 0.30 m over the floor at xy
        q = s.data.qpos.at[:, :2].set(xy).at[:, 2].set(0.30).at[:, 3:7].set(
            jnp.array([1.0, 0.0, 0.0, 0.0]))
        return s.replace(data=s.data.replace(qpos=q, qvel=jnp.zeros_like(s.data.qvel)))

    out = step4(place(s), jnp.zeros((4, 12)))
    np.testing.assert_array_equal(np.asarray(out.commands.index), [2, 1, 2, 1])
    np.testing.assert_allclose(np.asarray(out.metrics["reward/goal_reached"]),
                               [60 * 0.02, 0, 60 * 0.02, 0], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out.done), 0)
    moved = np.linalg.norm(np.asarray(out.data.qpos[:, :2]) - xy, axis=-1)
    assert moved.max() < 2e-3  # the physics left the trunk where it was put
    out = step4(place(out), jnp.zeros((4, 12)))
    np.testing.assert_array_equal(np.asarray(out.metrics["episode/success"]), [1, 0, 1, 0])
    np.testing.assert_array_equal(np.asarray(out.carry.last_waypoints), [3, 0, 3, 0])
    np.testing.assert_array_equal(np.asarray(out.commands.index)[[1, 3]], [1, 1])


@pytest.mark.slow
def test_2000_random_steps_256_envs_no_nan(env) -> None:
    s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 256))

    def body(c, k):
        c = jax.vmap(env.step)(c, jax.random.uniform(k, (256, 12), minval=-1, maxval=1))
        return c, c.metrics["env/nan_resets"].sum()

    s, nans = jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, 2000)))(
        s, jax.random.PRNGKey(1))
    assert np.isfinite(np.asarray(s.obs["actor"])).all()
    assert s.obs["actor"].shape == (256, 829) and s.obs["critic"].shape == (256, 837)
    print("nan resets over 2000 x 256 steps:", float(nans.sum()))


def test_scripted_success_climbs_levels_and_failure_falls(env, step4) -> None:
    """Envs 0, 1 are teleported onto their current waypoint every step (3-step successes);
    envs 2, 3 start at level 10 and are flipped over every step (falls): the first climb,
    the second drop to 0 (eq. 4 / 5 through the env's auto-reset)."""
    keys = jax.random.split(jax.random.PRNGKey(7), 4)
    levels = jnp.array([0, 0, 10, 10])
    s = jax.jit(jax.vmap(env.reset))(keys, levels)
    promoted = 0.0
    for _ in range(90):
        goal = jax.vmap(cmd.current_goal)(s.commands)  # [4, 2]
        ground = s.box.half[:, 2] * 2 * (jnp.arange(4) >= 0)  # any goal is on/after the box
        q = s.data.qpos
        z = jnp.where(jnp.abs(goal[:, 0]) <= s.box.half[:, 0], ground, 0.0) + 0.3
        q = q.at[:2, :2].set(goal[:2]).at[:2, 2].set(z[:2])
        q = q.at[:2, 3:7].set(jnp.array([1.0, 0.0, 0.0, 0.0]))
        q = q.at[2:, 3:7].set(jnp.array([0.0, 1.0, 0.0, 0.0]))  # upside down
        s = s.replace(data=s.data.replace(qpos=q, qvel=jnp.zeros_like(s.data.qvel)))
        s = step4(s, jnp.zeros((4, 12)))
        promoted += float(s.metrics["curriculum/promoted"][:2].sum())
    lv = np.asarray(s.carry.level)
    assert lv[0] >= 8 and lv[1] >= 8, lv  # ~30 successes, ~66 % of them count (max height, v_t)
    assert promoted >= 16
    np.testing.assert_array_equal(lv[2:], [0, 0])


def test_summary_metrics_over_the_batch(env) -> None:
    out = env.summarize({"level": jnp.array([0, 20, 100, 200])})
    assert float(out["curriculum/beta_mean"]) == pytest.approx((0 + 0.1 + 0.5 + 1.0) / 4)
    assert float(out["curriculum/beta_min"]) == 0.0 and float(out["curriculum/beta_max"]) == 1.0
    hist = [float(out[f"curriculum/beta_hist/{k}"]) for k in range(10)]
    # bins [0, 0.1), [0.1, 0.2), ..., beta = 1 in the last bin
    assert hist == pytest.approx([0.25, 0.25, 0, 0, 0, 0.25, 0, 0, 0, 0.25])


# none / dr_rp here (the study's two); dr and rp (one more compiled reset each) under -m slow
@pytest.mark.parametrize("variant", ["none", pytest.param("dr", marks=pytest.mark.slow),
                                     pytest.param("rp", marks=pytest.mark.slow), "dr_rp"])
def test_variant_scales_and_dr_spread_follow_beta(variant) -> None:
    """Resets at levels 0 / 100 / 200 (beta 0, 0.5, 1): the env's DR and penalty scales follow
    the variant, and the sampled motor strength (Table V range 0.5-1.5) and trunk mass delta
    (-2..2 kg) spread over mid +- s * half-width."""
    e = BoxClimbEnv(EnvConfig(curriculum=EnvConfig().curriculum.__class__(variant=variant)))
    n = 600
    reset = jax.jit(jax.vmap(e.reset))
    for level, beta in ((0, 0.0), (100, 0.5), (200, 1.0)):
        s = reset(jax.random.split(jax.random.PRNGKey(level), n), jnp.full(n, level))
        s_dr = beta if variant in ("dr", "dr_rp") else 1.0
        s_rp = beta if variant in ("rp", "dr_rp") else 1.0
        np.testing.assert_allclose(np.asarray(s.episode.dr_scale), s_dr)
        np.testing.assert_allclose(np.asarray(s.episode.penalty_scale), s_rp)
        ms = np.asarray(s.pd.motor_strength)
        assert ms.min() >= 1 - 0.5 * s_dr - 1e-6 and ms.max() <= 1 + 0.5 * s_dr + 1e-6
        if s_dr > 0:  # 7,200 draws: the extremes come within 2 % of the bounds
            assert ms.max() > 1 + 0.48 * s_dr and ms.min() < 1 - 0.48 * s_dr
        dm = np.asarray(s.params.body_mass[:, e.ids.base_body]) - 6.921
        assert np.abs(dm).max() <= 2.0 * s_dr + 1e-4
        assert np.asarray(s.box.height).max() == pytest.approx(0.02 + 0.43 * beta, abs=1e-6)


def test_below_ground_depth_counts_leg_capsule_ends(env) -> None:
    """Depth of every penalized geom, checked against MuJoCo C's geom frames by hand."""
    import mujoco
    from mujoco import mjx

    from parkour.physics.mjx import mjx_readout
    from parkour.physics.model import build_model

    m = build_model(env.cfg.sim, env.cfg.terrain)  # the MJX model (the env may run on C)
    ids = env.ids
    d = mujoco.MjData(m)
    d.qpos[:3] = [-2.0, 0.0, 0.16]  # 0.11 m lower than the stance: knees and shins in the floor
    d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    d.qpos[7:] = np.asarray(env._q_nom)
    mujoco.mj_forward(m, d)
    geoms = [*ids.foot_geoms, ids.trunk_geom, ids.lidar_geom, *ids.leg_geoms]
    box = make_box(jnp.asarray(0.3), jnp.asarray(1.4), jnp.asarray(0.8), jnp.asarray(ORIENT_WIDTH))
    mx = mjx.put_model(m)

    @jax.jit  # one compiled program for the three poses (MJX run eagerly takes minutes)
    def probe(dx):  # -> (depth [14], leg-box contact)
        dx = mjx.forward(mx, dx)
        r = mjx_readout(dx, ids)
        depth = env._geom_depth(r, jnp.asarray(m.geom_size), box)
        return depth, env._contacts(r, dx.qpos, box)[3]

    depth, _ = (np.asarray(x) for x in probe(mjx.put_data(m, d)))
    # Robot 2 m from the box centre: flat floor, depth = max(r - z_low, 0), z_low the lower end.
    for k, g in enumerate(geoms):
        half = m.geom_size[g, 1] if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0
        z_low = d.geom_xpos[g, 2] - half * abs(d.geom_xmat[g, 8])
        assert depth[k] == pytest.approx(max(m.geom_size[g, 0] - z_low, 0.0), abs=1e-5)
    shins = depth[-8:][1::2]
    assert (shins > 0.01).all()  # the shins reach into the floor
    # The same pose with the robot over the 0.3 m box top: every depth grows by 0.3 m where > 0.
    d.qpos[0] = 0.0
    mujoco.mj_forward(m, d)
    over, leg_box = (np.asarray(x) for x in probe(mjx.put_data(m, d)))
    np.testing.assert_allclose(over[depth > 0], depth[depth > 0] + 0.3, atol=1e-5)
    # env/leg_contact: the shins deep in the compiled box (0.8 m half sides at the origin) touch
    # it; 2 m away, with shins in the floor, nothing touches (legs meet the box only).
    assert bool(leg_box)
    d.qpos[0] = -2.0
    mujoco.mj_forward(m, d)
    assert not bool(probe(mjx.put_data(m, d))[1])


def test_step_batch_equals_vmapped_step_on_both_branches(env, step4) -> None:
    """4 envs -> 1 reset slot: one done env takes the gather / scatter branch, three the
    all-envs branch, none the gather branch with padding only; each equals vmap(step)."""
    assert int(np.ceil(env.cfg.reset_fraction * 4)) == 1
    batch = jax.jit(env.step_batch)
    s0 = _batch(env, seed=7)
    flipped = jnp.array([0.0, 1.0, 0.0, 0.0])
    for down in ([], [2], [0, 1, 3]):
        q = s0.data.qpos
        for i in down:
            q = q.at[i, 3:7].set(flipped)
        s = s0.replace(data=s0.data.replace(qpos=q))
        a = jax.random.uniform(jax.random.PRNGKey(len(down)), (4, 12), minval=-1, maxval=1)
        want, got = step4(s, a), batch(s, a)
        np.testing.assert_array_equal(np.flatnonzero(np.asarray(got.done)), down)
        for (path, x), y in zip(
            jax.tree_util.tree_leaves_with_path(want), jax.tree.leaves(got), strict=True
        ):
            x, y = np.asarray(x), np.asarray(y)
            if x.dtype.kind == "f":
                np.testing.assert_allclose(y, x, rtol=1e-6, atol=1e-6,
                                           err_msg=jax.tree_util.keystr(path))
            else:
                np.testing.assert_array_equal(y, x, err_msg=jax.tree_util.keystr(path))
        # The done envs started new episodes: step counter 0, upright.
        assert (np.asarray(got.episode.step)[down] == 0).all()
        quat = np.asarray(got.data.qpos)[down, 3:7]
        up_z = 1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2)  # body z . world z
        assert (up_z > 0.9).all()


def test_reset_fraction_is_checked() -> None:
    with pytest.raises(ValueError, match="reset_fraction"):
        EnvConfig(reset_fraction=0.0)


def test_standing_still_at_full_penalty_never_gets_a_negative_reward(env, step4) -> None:
    """Level 200 (beta 1): penalty scale 1 under dr_rp. Holding q_nom (a = 0) earns almost no
    tracking reward and pays torque / heading / base-height penalties, so the raw step total is
    mostly negative; with the clip (the default) every step reward the env returns is >= 0."""
    assert env.cfg.rewards.clip_negative
    keys = jax.random.split(jax.random.PRNGKey(11), 4)
    s = jax.jit(jax.vmap(env.reset))(keys, jnp.full(4, 200))
    np.testing.assert_array_equal(np.asarray(s.episode.penalty_scale), 1.0)
    raws, rewards = [], []
    for _ in range(40):
        s = step4(s, jnp.zeros((4, 12)))
        raws.append(sum(np.asarray(s.metrics[f"reward/{k}"]) for k in tc.term_names()))
        rewards.append(np.asarray(s.reward))
    raw, reward = np.stack(raws), np.stack(rewards)
    assert (reward >= 0.0).all()
    # the clip is what keeps most of them at 0 (the settling trunk's small velocity toward the
    # waypoint earns some tracking reward per step: 61 % of these raw totals are negative)
    assert (raw < 0.0).mean() > 0.5  # (the clip's arithmetic: test_reward_semantics.py)


def test_curriculum_in_the_running_env() -> None:
    """Eq. 4 in the env itself (the robot scripted to each waypoint in turn, real physics):
    an episode at its level's maximum height with v_t > 0 that reaches all 3 waypoints
    promotes the env by one level; the same with v_t = 0, or on a random-height draw, leaves
    the level as it was. The episode after the auto-reset, where it draws the maximum height,
    has the box 0.02 + 0.43 beta of the new level."""
    from parkour.task.curriculum import beta_of
    from tests.evaluation.test_evaluate import _Teleport

    env = BoxClimbEnv(EnvConfig())
    cfg = env.cfg
    n, level = 8, 50
    h_max = 0.02 + 0.43 * level / 200
    # envs 0-3: forced max height, v_t 0.6; 4-5: max height, v_t = 0; 6-7: sampled episodes
    heights = jnp.asarray([h_max] * 6 + [-1.0] * 2)
    v_t = jnp.asarray([0.6] * 4 + [0.0] * 2 + [-1.0] * 2)
    keys = jax.random.split(jax.random.PRNGKey(3), n)
    s = jax.vmap(lambda k, h, v: env.reset_with(k, level, h, -1, v))(keys, heights, v_t)
    at_max = np.asarray(s.box.at_max_height)
    gated = np.asarray(s.commands.v_target) > 0
    step = jax.jit(jax.vmap(_Teleport(env, "walk").step))
    for _ in range(3):
        s = step(s, jnp.zeros((n, 12)))
    np.testing.assert_array_equal(np.asarray(s.done), 1)
    np.testing.assert_array_equal(np.asarray(s.carry.last_success), 1)
    expect = np.where(at_max & gated, level + 1, level)
    np.testing.assert_array_equal(np.asarray(s.carry.level), expect)
    assert list(expect[:6]) == [level + 1] * 4 + [level] * 2
    # the new episodes (auto-reset): at the max-height draw, 0.02 + 0.43 beta(new level)
    beta = np.asarray(beta_of(s.carry.level, cfg.curriculum))
    new_max = np.asarray(s.box.at_max_height)
    assert new_max.any()
    np.testing.assert_allclose(np.asarray(s.box.height)[new_max],
                               (0.02 + 0.43 * beta)[new_max], atol=1e-6)
    assert (np.asarray(s.box.height)[~new_max] <= (0.02 + 0.43 * beta)[~new_max] + 1e-6).all()


def test_touched_episode_keeps_its_level_when_promotion_is_gated() -> None:
    """``promote_touched=False`` in the env (scripted to each waypoint, real physics): of four
    gated episodes at their level's max height that reach all 3 waypoints, the two whose
    episode had touched the box keep their level, the two others are promoted."""
    from tests.evaluation.test_evaluate import _Teleport

    env = BoxClimbEnv(EnvConfig(curriculum=tc.CurriculumConfig(promote_touched=False)))
    n, level = 4, 50
    h_max = 0.02 + 0.43 * level / 200
    keys = jax.random.split(jax.random.PRNGKey(3), n)
    s = jax.vmap(lambda k: env.reset_with(k, level, h_max, -1, 0.6))(keys)
    s = s.replace(episode=s.episode.replace(box_touched=jnp.asarray([True, True, False, False])))
    step = jax.jit(jax.vmap(_Teleport(env, "walk").step))
    for _ in range(3):
        s = step(s, jnp.zeros((n, 12)))
    np.testing.assert_array_equal(np.asarray(s.done), 1)
    np.testing.assert_array_equal(np.asarray(s.carry.last_success), 1)
    np.testing.assert_array_equal(np.asarray(s.carry.level), [level, level, level + 1, level + 1])


@pytest.fixture(scope="module")
def short_stay():
    """5-step episodes with the robot held at its start (8 envs, one compiled step)."""
    from tests.evaluation.test_evaluate import _Teleport

    env = BoxClimbEnv(EnvConfig(episode_length_s=0.1))
    return env, jax.jit(jax.vmap(_Teleport(env, "stay").step))


def test_time_out_without_progress_demotes_in_the_running_env(short_stay) -> None:
    """Eq. 5 in the env: held at its start for a whole (shortened, 5-step) episode, the robot
    times out with w = 0 < 3 and d = 0 < 0.9 D: demoted by one level when the episode was
    gated (max height, v_t > 0), unchanged with v_t = 0."""
    env, step = short_stay
    n, level = 8, 50
    v_t = jnp.asarray([0.6] * 4 + [0.0] * 4)
    keys = jax.random.split(jax.random.PRNGKey(4), n)
    s = jax.vmap(lambda k, v: env.reset_with(k, level, 0.1, -1, v))(keys, v_t)
    for _ in range(env.cfg.episode_steps):
        s = step(s, jnp.zeros((n, 12)))
    np.testing.assert_array_equal(np.asarray(s.done), 1)
    np.testing.assert_array_equal(np.asarray(s.truncation), 1)  # a time-out, not a fall
    np.testing.assert_array_equal(np.asarray(s.carry.last_waypoints), 0)
    np.testing.assert_array_equal(np.asarray(s.carry.level), [level - 1] * 4 + [level] * 4)


def test_staggered_first_episodes_are_uniform_over_the_14_s_limit(env) -> None:
    """BoxClimbEnv.stagger draws the first episode's time-out from 1 .. 700 steps uniformly
    (70,000 draws on one reset state: both ends seen, P(an end missed) ~ e^-100; chi-square
    over 700 bins at p > 1e-4); everything else of the state is untouched."""
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    n, steps = 70_000, env.cfg.episode_steps
    assert steps == 700
    staggered = jax.jit(jax.vmap(env.stagger, (None, 0)))(s, jax.random.split(
        jax.random.PRNGKey(1), n))
    limits = np.asarray(staggered.episode.time_limit)
    assert limits.min() == 1 and limits.max() == steps
    counts = np.bincount(limits, minlength=steps + 1)[1:]
    from scipy import stats

    assert stats.chisquare(counts).pvalue > 1e-4
    one = jax.tree.map(lambda x: x[0], staggered)
    same = lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    jax.tree.map(same, one.replace(episode=one.episode.replace(time_limit=s.episode.time_limit)),
                 s)


def test_a_staggered_episode_times_out_at_its_own_limit_then_runs_full_length(short_stay) -> None:
    """In the running env (5-step episodes, the robot held at its start): each env's first
    episode ends as a time-out (truncation) exactly at its staggered limit; the episode after
    the auto-reset has the full limit again."""
    env, step = short_stay
    n = 8
    s = jax.vmap(lambda k: env.reset_with(k, 10, 0.1, -1, 0.6))(jax.random.split(
        jax.random.PRNGKey(6), n))
    s = jax.vmap(env.stagger)(s, jax.random.split(jax.random.PRNGKey(7), n))
    limits = np.asarray(s.episode.time_limit)
    assert len(set(limits.tolist())) >= 3 and limits.min() >= 1 and limits.max() <= 5
    first_done = np.zeros(n, int)
    for t in range(1, 6):
        s = step(s, jnp.zeros((n, 12)))
        done, trunc = np.asarray(s.done), np.asarray(s.truncation)
        np.testing.assert_array_equal(done, trunc)  # every end is a time-out
        first_done[(done > 0) & (first_done == 0)] = t
    np.testing.assert_array_equal(first_done, limits)
    np.testing.assert_array_equal(np.asarray(s.episode.time_limit), env.cfg.episode_steps)
