"""The numbers of the evaluation protocol (docs/evaluation.md "Protocol") at their boundaries,
through the evaluation env (``eval_env_config``: terminate_on_box_contact forced on; the
nominal robot, dr_scale 0, so nothing random moves the placed robot) with real MuJoCo physics
and contacts, and through the evaluation's own first-episode recorder. One compiled program:
the vmapped ``env.step`` over 8 envs. The robot is placed (teleported, at rest) before a step;
the physics, the contacts and every rule after it are the env's.

The documented values are written here as literals (14 s, 1 rad, trunk / lidar vs foot);
nothing reads them from the config to compute an expectation."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from parkour.common import spec
from parkour.evaluation.protocol import eval_env_config
from parkour.evaluation.trials import empty_record, record_from_state
from parkour.physics.terrain import ORIENT_LENGTH, ORIENT_WIDTH, height_at
from parkour.robot import go2
from parkour.task import observations as ob
from parkour.task.config import EnvConfig
from parkour.task.env import BoxClimbEnv

N = 8


@pytest.fixture(scope="module")
def protocol() -> tuple[BoxClimbEnv, Any, Any]:
    """(env, reset(keys, heights, orientations), step): the protocol's env at the top level."""
    env = BoxClimbEnv(eval_env_config(EnvConfig(), dr_scale=0.0))
    top = env.cfg.curriculum.top_level
    reset = jax.jit(jax.vmap(lambda k, h, o: env.reset_with(k, top, h, o, 0.6)))
    return env, reset, jax.jit(jax.vmap(env.step))


def _quat(roll: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    return np.asarray(ob.euler_to_quat(roll, pitch, 0.0), np.float32)


def _placed(s: Any, qpos: np.ndarray) -> Any:
    """``s`` with the robots at ``qpos`` [N, 19], at rest."""
    return s.replace(data=s.data.replace(qpos=jnp.asarray(qpos, jnp.float32),
                                         qvel=jnp.zeros_like(s.data.qvel)))


# --- the 14 s time-out, through the first-episode recorder ------------------------------------


def test_a_trial_reaching_waypoint_3_at_13_98_s_succeeds_at_14_02_s_not(protocol) -> None:
    """Each trial is held upright at its start, then put on waypoint 1, 2 and 3 on three
    consecutive steps, so that it reaches waypoint 3 at the time in ``arrive_s``; after its
    first episode it walks the next episode's waypoints the same way (a success 3 steps into
    it). ``record_from_state`` (the recorder of ``parkour eval``) fed every real env step keeps
    the first episode: reached by 14.00 s a success; at 14.02 s or later the time-out came
    first, at 14 s, with 2, 1 or 0 waypoints; the later successes are ignored."""
    env, reset, step = protocol
    dt = env.dt
    arrive_s = np.array([13.94, 13.96, 13.98, 14.00, 14.02, 14.04, 14.06, 30.0])
    arrive = np.round(arrive_s / dt).astype(np.int32)  # the step that reaches waypoint 3
    keys = jax.random.split(jax.random.PRNGKey(1), N)
    orient = jnp.asarray(np.arange(N) % 2, jnp.int32)
    s = reset(keys, jnp.full(N, 0.2), orient)
    z_up = jnp.array([1.0, 0.0, 0.0, 0.0])

    def script(s: Any, t: jax.Array) -> Any:
        """Before step t: on the current waypoint once the trial's time has come (or in any
        later episode), else on the start; 0.30 m over the terrain there, at rest."""
        walk = (t >= jnp.asarray(arrive) - 2) | (s.carry.episodes > 0)
        goal = s.commands.waypoints[jnp.arange(N), jnp.minimum(s.commands.index, 2)]
        xy = jnp.where(walk[:, None], goal, s.commands.start)
        z = jax.vmap(lambda p, b: height_at(p[None], b)[0])(xy, s.box) + 0.30
        q = s.data.qpos.at[:, :2].set(xy).at[:, 2].set(z).at[:, 3:7].set(z_up)
        return s.replace(data=s.data.replace(qpos=q, qvel=jnp.zeros_like(s.data.qvel)))

    def body(t: jax.Array, carry: tuple[Any, Any]) -> tuple[Any, Any]:
        s, rec = carry
        s = jax.vmap(env.step)(script(s, t), jnp.zeros((N, 12)))
        return s, record_from_state(rec, s, t)

    # 14 s + 3 steps: the trials that succeeded by 14.00 s start and finish another episode
    run = jax.jit(lambda s: jax.lax.fori_loop(1, 704, body, (s, empty_record(N))))
    s, rec = run(s)
    got = {k: np.asarray(v) for k, v in dataclasses.asdict(jax.device_get(rec)).items()}
    np.testing.assert_array_equal(got["success"], [1, 1, 1, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(got["timeout"], [0, 0, 0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(got["waypoints"], [3, 3, 3, 3, 2, 1, 0, 0])
    np.testing.assert_allclose(got["steps"] * dt, [13.94, 13.96, 13.98, 14.0, 14.0, 14.0,
                                                    14.0, 14.0], atol=1e-9)
    np.testing.assert_array_equal(got["fell"] + got["box_contact"], 0)
    np.testing.assert_array_equal(got["finished"], True)
    # every trial's later episodes: successes by step 703 (the env's last record), ignored
    np.testing.assert_array_equal(np.asarray(s.carry.episodes), [3, 2, 2, 2, 2, 2, 2, 2])
    np.testing.assert_array_equal(np.asarray(s.carry.last_success), 1)


# --- which contacts end a trial; what is a fall ------------------------------------------------

# Env i of the batch: box height (m), orientation and what the robot does. One foot or trunk
# part 4-10 mm into a box face or top, everything else clear (poses checked with MuJoCo).
CASES = (
    (0.45, ORIENT_WIDTH, "lidar 10 mm into the box's near face, upright over the floor"),
    (0.30, ORIENT_WIDTH, "trunk's belly on the box's near edge, front legs raised, no fall"),
    (0.10, ORIENT_WIDTH, "both front feet 10 mm into the box's near face, rear feet in the air"),
    (0.20, ORIENT_LENGTH, "standing on the box top"),
    (0.10, ORIENT_WIDTH, "in the air, rolled 0.97 rad"),
    (0.10, ORIENT_WIDTH, "in the air, rolled 1.03 rad"),
    (0.10, ORIENT_WIDTH, "nose down 0.85 rad, front legs raised, lidar 3 mm into the floor"),
    (0.10, ORIENT_WIDTH, "the same 15 mm higher: the lidar clear of the floor"),
)


def _front_foot_ahead(env: BoxClimbEnv) -> float:
    """How far (m) the front of a front foot lies ahead of the trunk centre at q_nom."""
    m, foot = env.sim.mj_model, env.ids.foot_geoms[0]
    d = mujoco.MjData(m)
    d.qpos[3], d.qpos[7:] = 1.0, go2.Q_NOM
    mujoco.mj_kinematics(m, d)
    return float(d.geom_xpos[foot, 0] + m.geom_size[foot, 0])


def contact_poses(env: BoxClimbEnv, s: Any) -> tuple[np.ndarray, np.ndarray]:
    """(qpos [N, 19], actions [N, 12] that hold the joints there) of :data:`CASES` for the
    reset batch ``s`` (box at the origin, its near face at x = -half_x)."""
    m, ids = env.sim.mj_model, env.ids
    hx, start = np.asarray(s.box.half[:, 0]), np.asarray(s.commands.start)
    lidar_front = float(m.geom_pos[ids.lidar_geom, 0] + m.geom_size[ids.lidar_geom, 0])
    foot_front = _front_foot_ahead(env)
    raised = go2.Q_NOM.copy()
    raised[[1, 4]] = 2.4  # front thighs swung up (the rear legs at q_nom)
    sx, sy = start[:, 0], start[:, 1]
    rows = [  # x, y, z, quat, joints
        (-hx[0] + 0.01 - lidar_front, 0.0, 0.30, _quat(), go2.Q_NOM),
        (-hx[1] + 0.10, 0.0, 0.30 + 0.075, _quat(pitch=-0.1), raised),
        (-hx[2] - foot_front + 0.01, 0.0, 0.34, _quat(), go2.Q_NOM),
        (0.0, 0.0, 0.20 + 0.32, _quat(), go2.Q_NOM),
        (sx[4], sy[4], 0.8, _quat(roll=0.97), go2.Q_NOM),
        (sx[5], sy[5], 0.8, _quat(roll=1.03), go2.Q_NOM),
        (sx[6], sy[6], 0.275, _quat(pitch=0.85), raised),
        (sx[7], sy[7], 0.29, _quat(pitch=0.85), raised),
    ]
    q = np.array(s.data.qpos)
    for i, (x, y, z, quat, joints) in enumerate(rows):
        q[i, :3], q[i, 3:7], q[i, 7:] = (x, y, z), quat, joints
    act = np.stack([(r[4] - go2.Q_NOM) / env.cfg.sim.action_scale for r in rows])
    return q, act.astype(np.float32)


def test_trunk_or_lidar_on_the_box_fails_a_trial_a_foot_does_not(protocol) -> None:
    """One step of the evaluation env from the :data:`CASES` poses: the lidar or the trunk
    touching the box ends the trial as a box contact (not a fall); front feet pushed into the
    box face or all feet standing on its top (the critic's contact flags: those feet touch,
    and nothing but the box is within reach of them) end nothing. Falls: rolled 1.03 rad (in
    the air: no contact changes the tilt) is one, 0.97 rad is not; the lidar on the floor is
    one at a tilt (0.85 rad) and a height that are no fall by themselves, 15 mm higher not."""
    env, reset, step = protocol
    keys = jax.random.split(jax.random.PRNGKey(2), N)
    s = reset(keys, jnp.asarray([c[0] for c in CASES]), jnp.asarray([c[1] for c in CASES]))
    q, act = contact_poses(env, s)
    out = step(_placed(s, q), jnp.asarray(act))
    m = jax.device_get(out.metrics)
    np.testing.assert_array_equal(m["env/nan_resets"], 0)
    np.testing.assert_array_equal(m["env/box_contact"], [1, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(m["episode/box_contact"], [1, 1, 0, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(m["episode/fall"], [0, 0, 0, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(np.asarray(out.done), [1, 1, 0, 0, 0, 1, 1, 0])
    np.testing.assert_array_equal(np.asarray(out.carry.last_success), 0)
    contacts = np.asarray(out.obs["critic"][:, spec.CRITIC_PROPRIO - 4:spec.CRITIC_PROPRIO])
    np.testing.assert_array_equal(contacts[2], [1, 1, 0, 0])  # the front feet on the face
    np.testing.assert_array_equal(contacts[3], [1, 1, 1, 1])  # all four on the top
