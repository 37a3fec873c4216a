"""Deployment: mocap height map = simulator map, the observation = the env's, the loop in plain
MuJoCo (50 Hz latency, q_nom hold, resized box collides), the Go2 DDS robot against a fake
transport (motor order, torque-limited targets, tilt stop, dry run), pose sources, sim2sim."""

from __future__ import annotations

import csv
import dataclasses
import json
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from parkour.cli.sim2sim import sim2sim_main
from parkour.deploy import (
    BoxPose,
    Controller,
    ControllerConfig,
    ControlParams,
    MocapHeightMap,
    Pose,
    PushPoseSource,
    RecordedPoseSource,
    WaypointCommander,
    load_poses,
    mocap_height_map,
)
from parkour.deploy.dds import (
    SDK_INDEX,
    Go2DdsRobot,
    Go2LowCmd,
    Go2LowState,
    from_sdk_order,
    to_sdk_order,
)
from parkour.deploy.geometry import go2_lidar_offset
from parkour.deploy.safety import DAMPING_KD
from parkour.export import export_policy, load_onnx_policy
from parkour.physics import config as pc
from parkour.physics import terrain as tr
from parkour.robot import go2
from parkour.sim2sim.robot import MujocoRobot, SimPoseSource
from parkour.task import commands as cmd
from parkour.task import config as tc
from parkour.task import observations as ob
from tests.export.test_export import make_go2_run

WAYPOINTS = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], np.float32)
ZERO_POLICY = lambda obs: np.zeros(12, np.float32)


@pytest.fixture(scope="module")
def params() -> ControlParams:
    return ControlParams.default()


@pytest.fixture(scope="module")
def onnx_policy(tmp_path_factory):
    run = make_go2_run(tmp_path_factory.mktemp("deploy") / "run", head_gain=1.0)
    export_policy(run, check_batch=8)
    return load_onnx_policy(run)


def _random_quat(rng, max_tilt=0.3):
    roll, pitch = rng.uniform(-max_tilt, max_tilt, 2)
    yaw = rng.uniform(-np.pi, np.pi)
    return np.asarray(ob.euler_to_quat(roll, pitch, yaw), np.float32)


# ------------------------------------------------------------------------------------------------
# Height map and observation
# ------------------------------------------------------------------------------------------------
def test_mocap_map_equals_simulator_map():
    """Several robot poses around / on boxes of both orientations: bit-for-bit equal maps."""
    rng = np.random.default_rng(0)
    cfg = pc.TerrainConfig()
    site = jnp.asarray(go2_lidar_offset(), jnp.float32)
    n_box_points = 0
    for k in range(12):
        height = np.float32(rng.uniform(0.05, 0.45))
        long, short = np.float32(rng.uniform(1.2, 1.6)), np.float32(rng.uniform(0.6, 1.0))
        box = tr.make_box(jnp.float32(height), jnp.float32(long), jnp.float32(short),
                          jnp.int32(k % 2))
        half = np.asarray(box.half)
        pos = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.0, 1.0),
                        rng.uniform(0.2, 0.7)], np.float32)
        quat = _random_quat(rng)
        # the simulator: BoxClimbEnv._observe's clean map
        lidar = jnp.asarray(pos) + ob.quat_to_mat(jnp.asarray(quat)) @ site
        sim = np.asarray(tr.height_map(box, lidar[:2], ob.yaw_of(jnp.asarray(quat)),
                                       jnp.float32(pos[2]), cfg))
        mine = mocap_height_map(Pose(pos, quat), BoxPose((0.0, 0.0), tuple(2 * half)))
        assert mine.dtype == np.float32 and mine.shape == (784,)
        np.testing.assert_array_equal(mine, sim)
        n_box_points += int(np.sum(mine > -pos[2] + 1e-6))
    assert n_box_points > 500  # the poses see the box, not only the floor


def test_mocap_map_rotated_box_is_rotation_invariant():
    """Rotating the box and the robot together about the box centre leaves the map unchanged
    (up to grid points within float rounding of an edge)."""
    rng = np.random.default_rng(1)
    size = (0.8, 1.4, 0.3)
    for _ in range(5):
        pos = np.array([rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), 0.3], np.float32)
        yaw_r, phi = rng.uniform(-np.pi, np.pi, 2)
        c = np.array([0.4, -0.2], np.float32)
        ref = mocap_height_map(Pose(pos, np.asarray(ob.euler_to_quat(0, 0, yaw_r))),
                               BoxPose(tuple(c), size))
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        p2 = np.concatenate([c + rot @ (pos[:2] - c), pos[2:]]).astype(np.float32)
        q2 = np.asarray(ob.euler_to_quat(0, 0, yaw_r + phi))
        got = mocap_height_map(Pose(p2, q2), BoxPose(tuple(c), size, yaw=float(phi)))
        assert np.mean(got != ref) < 0.01
        assert np.any(ref > -0.29) or np.all(ref == -0.3)


def test_observation_matches_env(params):
    """The deployment observation equals BoxClimbEnv._observe (noise off) for the same state."""
    from parkour.task.config import EnvConfig
    from parkour.task.env import BoxClimbEnv

    env = BoxClimbEnv(EnvConfig(noise=tc.NoiseConfig(enabled=False)))
    rng = np.random.default_rng(2)
    box = tr.make_box(jnp.float32(0.25), jnp.float32(1.4), jnp.float32(0.8), jnp.int32(0))
    wps = np.array([[0.0, 0.05], [1.0, -0.03], [2.0, 0.02]], np.float32)
    commands = cmd.Commands(
        start=jnp.asarray([-1.6, 0.0]), waypoints=jnp.asarray(wps), index=jnp.int32(1),
        v_target=jnp.float32(0.7), path_length=jnp.float32(4.0), progress=jnp.float32(0.0),
    )
    last = rng.uniform(-1, 1, 12).astype(np.float32)
    info = types.SimpleNamespace(
        last_action=jnp.asarray(last),
        episode_noise=ob.EpisodeNoise(map_xy_offset=jnp.zeros(2), map_z_offset=jnp.zeros(())),
    )
    pos = np.array([-0.9, 0.1, 0.29], np.float32)
    quat = _random_quat(rng, 0.2)
    q = (go2.Q_NOM + rng.uniform(-0.2, 0.2, 12)).astype(np.float32)
    qvel = rng.normal(0, 1, 18).astype(np.float32)
    qpos = np.concatenate([pos, quat, q]).astype(np.float32)
    key = jax.random.PRNGKey(0)
    want = np.asarray(env._observe(key, jnp.asarray(qpos), jnp.asarray(qvel), box, commands,
                                   info, jnp.zeros(4))["actor"])

    class State:  # a fixed robot and pose source
        def read_state(self):
            from parkour.deploy import RobotState

            return RobotState(q=q, qd=qvel[6:], gyro=qvel[3:6], quat=quat)

        def read_pose(self):
            return Pose(pos, quat)

    commander = WaypointCommander(wps, 0.7, index=1)
    hmap = MocapHeightMap(BoxPose((0.0, 0.0), (0.8, 1.4, 0.25)))
    ctl = Controller(ZERO_POLICY, State(), State(), hmap, commander, params,
                     ControllerConfig(dry_run=True))
    ctl.last_action = last
    got = ctl.step().obs
    assert got.shape == (829,)
    np.testing.assert_allclose(got[:45], want[:45], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(got[45:], want[45:])


def test_waypoint_commander():
    c = WaypointCommander(WAYPOINTS, 0.5)
    assert not c.advance([-1.0, 0.0]) and c.index == 0
    np.testing.assert_allclose(c.heading_world(np.array([-1.0, 0.0])), [1.0, 0.0])
    assert c.advance([0.2, 0.1]) and c.index == 1  # |(0.2, 0.1)| = 0.22 < 0.25
    assert not c.advance([0.2, 0.1])  # one waypoint per tick; the next one is 0.8 m away
    h = c.heading_yaw(Pose(np.array([0.2, 0.1, 0.3]), np.asarray(ob.euler_to_quat(0, 0,
                                                                                    np.pi / 2))))
    d = np.array([0.8, -0.1]) / np.hypot(0.8, 0.1)  # world heading, seen from yaw 90 deg
    np.testing.assert_allclose(h, [d[1], -d[0]], atol=1e-6)


def test_waypoint_commander_counts_at_0_24_m_not_at_0_26_m_one_per_tick():
    """The robot side of the reach rule (documented radius 0.25 m), with the commander's
    default radius (the task's ``CommandConfig``, the env's one owner): 0.24 m from the current
    waypoint in any of 8 directions reaches it, 0.26 m does not; three waypoints all within
    0.24 m of the trunk take three ticks, one each, and the commander then stays done."""
    for a in np.linspace(0.0, 2 * np.pi, 8, endpoint=False):
        u = np.array([np.cos(a), np.sin(a)])
        for r, want in ((0.24, True), (0.26, False)):
            c = WaypointCommander(WAYPOINTS, 0.5, index=1)
            assert c.advance(WAYPOINTS[1] + r * u) is want and c.index == 1 + want, (r, a)
    # w1, w2, w3 at (0, 0), (0.1, 0), (0.2, 0); the trunk at (0.1, 0.2): 0.224 m from w1 and w3
    c = WaypointCommander(np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]), 0.5)
    got = [(c.advance(np.array([0.1, 0.2])), c.index) for _ in range(4)]
    assert got == [(True, 1), (True, 2), (True, 3), (False, 3)] and c.done


@pytest.mark.parametrize("r, reached", [(0.24, 1), (0.26, 0)])
def test_sim2sim_reaches_a_waypoint_at_0_24_m_not_at_0_26_m(params, r, reached):
    """``parkour sim2sim``'s episode (``start_episode`` with its default radius, one
    ``control_step``: the controller, 20 ms of MuJoCo, the waypoint check on the trunk's new
    position): the robot standing 0.24 m before waypoint 1 on the box top reaches it, at
    0.26 m it does not; standing still, it neither falls nor touches the box."""
    from parkour.sim2sim.sweep import control_step, episode_setup, start_episode

    setup = episode_setup(np.random.default_rng(0), 0.2, "length", 0.5)
    robot = MujocoRobot(setup.box)
    ctl = start_episode(ZERO_POLICY, params, robot, setup)
    xy = setup.waypoints[0] - (r, 0.0)
    robot.reset((float(xy[0]), float(xy[1])), 0.0, z=0.2 + 0.33)
    _, fell, box_hit = control_step(ctl, robot, 1)
    moved = np.linalg.norm(robot.data.qpos[:2] - xy)
    assert moved < 2e-3 and not fell and not box_hit
    assert ctl.commander.index == reached


def test_sim2sim_falls_at_the_documented_tilt_and_height():
    """sim2sim's fall test with its defaults (the env's ``EnvConfig`` values): rolled 0.98 rad
    in the air no fall, 1.02 rad a fall; upright over the floor, the trunk 0.121 m high no
    fall, 0.119 m a fall (the rule is kinematic: the pose is not stepped)."""
    from parkour.sim2sim.sweep import failure_events

    robot = MujocoRobot(BoxPose((0.0, 0.0), (0.8, 1.4, 0.3)))

    def fell(z: float, roll: float = 0.0) -> bool:
        robot.reset((-2.0, 0.0), 0.0, z=z)
        robot.data.qpos[3:7] = ob.euler_to_quat(roll, 0.0, 0.0)
        mujoco.mj_forward(robot.model, robot.data)
        return failure_events(robot)[0]

    assert (fell(0.8, 0.98), fell(0.8, 1.02)) == (False, True)
    assert (fell(0.121), fell(0.119)) == (False, True)


# ------------------------------------------------------------------------------------------------
# Plain MuJoCo loop
# ------------------------------------------------------------------------------------------------
def _controller(policy, robot, box, params, **cfg):
    return Controller(policy, robot, SimPoseSource(robot), MocapHeightMap(box),
                      WaypointCommander(WAYPOINTS, 0.6), params, ControllerConfig(**cfg))


def test_qnom_hold_stays_up(params):
    box = BoxPose((0.0, 0.0), (0.8, 1.4, 0.2))
    robot = MujocoRobot(box)
    robot.reset((-1.6, 0.0), 0.0)
    ctl = _controller(ZERO_POLICY, robot, box, params)
    heights = []
    for _ in range(150):  # 3 s
        rec = ctl.step()
        robot.step_time(0.02)
        heights.append(float(robot.data.qpos[2]))
    assert not rec.stopped and rec.sent and ctl.sent_commands == 150
    settled = np.asarray(heights[25:])  # after 0.5 s
    print(f"\nq_nom hold: trunk z in [{settled.min():.3f}, {settled.max():.3f}] m")
    assert 0.22 < settled.min() and settled.max() < 0.32
    np.testing.assert_allclose(rec.command.q_target, go2.Q_NOM)
    assert robot.body_contacts() == (False, False)


def test_onnx_loop_sends_a_bounded_command_every_step(onnx_policy, params):
    """Observation + ONNX inference + 4 physics substeps per control step, 110 steps: every
    step sends one finite command inside the joint ranges, never stops, and records its own
    latency (the wall-clock figure is printed, not asserted: it depends on the machine's load;
    the 50 Hz budget is measured on the robot's computer, not in the suite)."""
    box = BoxPose((0.0, 0.0), (0.8, 1.4, 0.2))
    robot = MujocoRobot(box)
    robot.reset((-1.6, 0.0), 0.0)
    cp = ControlParams.from_sidecar(onnx_policy.meta)
    ctl = _controller(onnx_policy, robot, box, cp)
    lat, targets = [], []
    for _ in range(110):
        rec = ctl.step()
        robot.step_time(0.02)
        assert rec.sent and not rec.stopped
        lat.append(rec.latency_s)
        targets.append(np.asarray(rec.command.q_target))
    assert ctl.sent_commands == 110
    q = np.stack(targets)  # [110, 12]
    assert np.isfinite(q).all()
    lo, hi = cp.joint_range[:, 0], cp.joint_range[:, 1]
    assert (q >= lo - 1e-6).all() and (q <= hi + 1e-6).all()
    assert np.ptp(q, axis=0).max() > 1e-3  # the policy acts: targets change over time
    assert all(x > 0 for x in lat)
    print(f"\ncontroller latency (obs + onnx) mean {1e3 * np.mean(lat):.2f} ms")


def test_sim2sim_fall_rule_equals_the_env_fall_rule():
    """sim2sim's fall test (plain MuJoCo, numpy) against the env's rule
    (``parkour.task.terminations``: tilt > fall_tilt, trunk z - footprint reference <
    fall_height, trunk / lidar on the floor) over trunk poses around the box edges, tilted and
    low; both outcomes occur and the two agree on every pose."""
    from parkour.sim2sim.sweep import failure_events
    from parkour.task import terminations as te

    cfg = tc.EnvConfig()
    pose = BoxPose((0.0, 0.0), (0.8, 1.4, 0.3))
    box = tr.Box(center=jnp.zeros(2), half=jnp.array([0.4, 0.7, 0.15]),
                 orientation=jnp.asarray(0), at_max_height=jnp.asarray(True))
    robot = MujocoRobot(pose)
    g = robot.ids.trunk_geom
    r, half_len = robot.model.geom_size[g, 0], robot.model.geom_size[g, 1]
    rng = np.random.default_rng(0)
    outcomes = []
    for _ in range(120):
        xy = (rng.uniform(-0.9, 0.9), rng.uniform(-1.0, 1.0))
        top = 0.3 if abs(xy[0]) <= 0.4 and abs(xy[1]) <= 0.7 else 0.0
        robot.reset(xy, 0.0, z=top + rng.uniform(0.05, 0.45))
        robot.data.qpos[3:7] = _random_quat(rng, max_tilt=1.4)
        mujoco.mj_forward(robot.model, robot.data)
        fell, _ = failure_events(robot, cfg.fall_tilt, cfg.fall_height)
        _, floor_hit = robot.body_contacts()
        heading = robot.data.xmat[robot.ids.base_body].reshape(3, 3)[:2, 0]
        ref = te.fall_reference(jnp.asarray(robot.data.qpos[:2], jnp.float32),
                                jnp.asarray(heading, jnp.float32), r, half_len, box, "footprint")
        ends = te.episode_ends(
            jnp.asarray(robot.read_state().gravity), jnp.asarray(robot.data.qpos[2]), ref,
            jnp.asarray(floor_hit), jnp.asarray(False), jnp.asarray(True), jnp.asarray(False),
            jnp.asarray(1), jnp.asarray(500), cfg)
        assert fell == bool(ends.fell), (xy, robot.data.qpos[:7])
        outcomes.append(fell)
    assert 10 < sum(outcomes) < len(outcomes) - 10, sum(outcomes)


def test_resized_box_collides(params):
    """Standing on a resized box: the trunk stays 0.22-0.32 m above the box top, so the C
    broadphase sees the new size (geom_rbound / geom_aabb updated)."""
    box = BoxPose((0.3, -0.2), (1.0, 0.9, 0.35), yaw=0.4)
    robot = MujocoRobot(box)
    robot.reset((0.3, -0.2), 0.2, z=0.35 + 0.32)
    ctl = _controller(ZERO_POLICY, robot, box, params)
    for _ in range(75):
        ctl.step()
        robot.step_time(0.02)
    above = robot.height_above_terrain()
    assert 0.22 < above < 0.32, above
    g = robot.ids.box_geom
    assert robot.model.geom_rbound[g] == pytest.approx(np.linalg.norm([0.5, 0.45, 0.175]))


def test_dry_run_sends_nothing_in_mujoco(params):
    box = BoxPose((0.0, 0.0), (0.8, 1.4, 0.2))
    robot = MujocoRobot(box)
    robot.reset((-1.6, 0.0), 0.0)
    ctl = _controller(ZERO_POLICY, robot, box, params, dry_run=True)
    rec = ctl.step()
    assert robot.command is None and not rec.sent and ctl.sent_commands == 0
    np.testing.assert_allclose(rec.command.q_target, go2.Q_NOM)


# ------------------------------------------------------------------------------------------------
# Go2 over DDS (fake transport)
# ------------------------------------------------------------------------------------------------
SDK_NAMES = [f"{leg}_{j}_joint" for leg in ("FR", "FL", "RR", "RL")
             for j in ("hip", "thigh", "calf")]


class FakeTransport:
    """Returns scripted low states (SDK order) in turn, each with the next ms tick (as a live
    ``rt/lowstate`` stream), and records every command. From read ``stale_from`` on it keeps
    returning the last message it returned (a dead stream), like ``UnitreeSdkTransport``."""

    def __init__(self, states, stale_from: int | None = None):
        self.states = list(states)
        self.i = 0
        self.stale_from = stale_from
        self.last = None
        self.written: list[Go2LowCmd] = []

    def read(self):
        if self.stale_from is not None and self.i >= self.stale_from and self.last is not None:
            self.i += 1
            return self.last
        s = self.states[min(self.i, len(self.states) - 1)]
        self.last = dataclasses.replace(s, tick=s.tick + 20 * self.i)
        self.i += 1
        return self.last

    def write(self, c):
        self.written.append(c)


class FakeClock:
    def __init__(self):
        self.t = 0.0
        self.sleeps: list[float] = []

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.sleeps.append(dt)
        self.t += dt


def _sdk_state(q_ours, quat=(1.0, 0, 0, 0), dq_ours=None, tick=0):
    dq = np.zeros(12) if dq_ours is None else dq_ours
    return Go2LowState(q=to_sdk_order(np.asarray(q_ours, np.float32)),
                       dq=to_sdk_order(np.asarray(dq, np.float32)),
                       quat=np.asarray(quat, np.float32), gyro=np.zeros(3, np.float32), tick=tick)


def test_sdk_order_mapping():
    for i, name in enumerate(go2.JOINT_NAMES):
        assert SDK_NAMES[SDK_INDEX[i]] == name
    assert list(SDK_INDEX) == [3, 4, 5, 0, 1, 2, 9, 10, 11, 6, 7, 8]
    x = np.arange(12.0)
    np.testing.assert_array_equal(from_sdk_order(to_sdk_order(x)), x)
    np.testing.assert_array_equal(to_sdk_order(x)[:3], [3, 4, 5])  # SDK FR = our FR (3..5)


def _dds_controller(transport, params, clock, **cfg):
    robot = Go2DdsRobot(transport, clock=clock, sleep=clock.sleep)
    pose = RecordedPoseSource([Pose(np.array([-1.5, 0.0, 0.28]), np.array([1.0, 0, 0, 0]))],
                              clock=clock)
    hmap = MocapHeightMap(BoxPose((0.0, 0.0), (0.8, 1.4, 0.2)))
    ctl = Controller(lambda o: np.linspace(-0.5, 0.5, 12).astype(np.float32), robot, pose,
                     hmap, WaypointCommander(WAYPOINTS, 0.6), params, ControllerConfig(**cfg))
    return ctl, robot


def test_dds_commands_in_sdk_order(params):
    q = go2.Q_NOM + np.linspace(0, 0.11, 12, dtype=np.float32)
    tr_ = FakeTransport([_sdk_state(q)])
    clock = FakeClock()
    ctl, robot = _dds_controller(tr_, params, clock)
    for _ in range(3):
        rec = ctl.step()
        robot.step_time(0.02)
    assert len(tr_.written) == 3 and not rec.stopped
    # the observation saw the state in our order
    np.testing.assert_allclose(rec.obs[:12], q - go2.Q_NOM, atol=1e-6)
    sent = tr_.written[-1]
    want = go2.Q_NOM + 0.3 * np.linspace(-0.5, 0.5, 12)
    # SDK slot 3 is FL_hip = our joint 0; slot 0 is FR_hip = our joint 3
    assert sent.q[3] == pytest.approx(want[0]) and sent.q[0] == pytest.approx(want[3])
    np.testing.assert_allclose(from_sdk_order(sent.q), want, rtol=1e-6)
    np.testing.assert_array_equal(sent.kp, np.full(12, 20.0))
    np.testing.assert_array_equal(sent.kd, np.full(12, 0.5))
    # 50 Hz pacing: the fake clock slept 0.02 s per step
    np.testing.assert_allclose(clock.sleeps, [0.02] * 3)


def test_dds_torque_limited_target(params):
    """A target 3 rad away would ask 60 N m; it is moved so that kp (q* - q) - kd qd = limit."""
    from parkour.deploy import JointCommand

    q = go2.Q_NOM.copy()
    dq = np.full(12, 2.0, np.float32)
    tr_ = FakeTransport([_sdk_state(q, dq_ours=dq)])
    robot = Go2DdsRobot(tr_)
    robot.read_state()
    target = q + 3.0
    robot.send_command(JointCommand(q_target=target, kp=np.full(12, 20.0, np.float32),
                                    kd=np.full(12, 0.5, np.float32)))
    sent_q = from_sdk_order(tr_.written[0].q)
    tau = 20.0 * (sent_q - q) - 0.5 * dq
    np.testing.assert_allclose(tau, go2.TORQUE_LIMITS, rtol=1e-5)


def test_dds_tilt_stop_latches_damping(params):
    upright = _sdk_state(go2.Q_NOM)
    tilted = _sdk_state(go2.Q_NOM, quat=ob.euler_to_quat(1.2, 0.0, 0.0))  # roll 1.2 rad
    tr_ = FakeTransport([upright, tilted, upright, upright])
    clock = FakeClock()
    ctl, robot = _dds_controller(tr_, params, clock)
    recs = []
    for _ in range(4):
        recs.append(ctl.step())
        robot.step_time(0.02)
    assert [r.stopped for r in recs] == [False, True, True, True]  # latched
    assert recs[1].tilt == pytest.approx(1.2, abs=1e-5) and "tilt" in ctl.stop_reason
    for c in tr_.written[1:]:
        np.testing.assert_array_equal(c.kp, np.zeros(12))
        np.testing.assert_array_equal(c.kd, np.full(12, DAMPING_KD))
        np.testing.assert_array_equal(c.tau, np.zeros(12))
        np.testing.assert_allclose(from_sdk_order(c.q), go2.Q_NOM)  # hold where it is
    ctl.reset()
    assert not ctl.step().stopped


def test_dds_dry_run_sends_nothing(params):
    tr_ = FakeTransport([_sdk_state(go2.Q_NOM)])
    clock = FakeClock()
    ctl, robot = _dds_controller(tr_, params, clock, dry_run=True)
    for _ in range(5):
        rec = ctl.step()
        robot.step_time(0.02)
    assert tr_.written == [] and not rec.sent
    np.testing.assert_allclose(rec.command.q_target,
                               go2.Q_NOM + 0.3 * np.linspace(-0.5, 0.5, 12), rtol=1e-6)


def test_lost_pose_stops(params):
    tr_ = FakeTransport([_sdk_state(go2.Q_NOM)])
    clock = FakeClock()
    robot = Go2DdsRobot(tr_, clock=clock, sleep=clock.sleep)
    src = PushPoseSource(max_age_s=0.05, clock=clock)
    src.update([-1.5, 0.0, 0.28], [1.0, 0, 0, 0])
    ctl = Controller(ZERO_POLICY, robot, src, MocapHeightMap(BoxPose((0, 0), (0.8, 1.4, 0.2))),
                     WaypointCommander(WAYPOINTS, 0.6), params)
    assert not ctl.step().stopped
    clock.t += 0.1  # no mocap update for 0.1 s
    rec = ctl.step()
    assert rec.stopped and "old" in ctl.stop_reason
    np.testing.assert_array_equal(tr_.written[-1].kp, np.zeros(12))


def test_stale_lowstate_stops_with_damping(params):
    """A dead rt/lowstate stream (the transport repeats its last message): the controller
    latches the stop and sends damping at the last known q instead of running the policy."""
    q = (go2.Q_NOM + np.linspace(-0.05, 0.05, 12)).astype(np.float32)
    tr_ = FakeTransport([_sdk_state(q)], stale_from=3)
    clock = FakeClock()
    ctl, robot = _dds_controller(tr_, params, clock)
    recs = []
    for _ in range(12):  # 0.24 s; stale from t = 0.06 s, limit 0.1 s
        recs.append(ctl.step())
        robot.step_time(0.02)
    stopped = [r.stopped for r in recs]
    first = stopped.index(True)
    # reads 0-2 fresh (t = 0, 0.02, 0.04); read 2's tick is repeated from t = 0.06 on and is
    # 'unchanged for > 0.1 s' at t = 0.16 (step 8)
    assert first == 8 and all(stopped[first:]) and not any(stopped[:first])
    assert "stale" in ctl.stop_reason and "tick" in ctl.stop_reason
    assert np.isnan(recs[first].tilt) and recs[first].obs.size == 0
    assert len(tr_.written) == 12  # a command every step, the stop included
    for c in tr_.written[first:]:
        np.testing.assert_array_equal(c.kp, np.zeros(12))
        np.testing.assert_array_equal(c.kd, np.full(12, DAMPING_KD))
        np.testing.assert_allclose(from_sdk_order(c.q), q)  # the last known q
    assert not np.all(tr_.written[first - 1].kp == 0)  # the policy ran until then


def test_no_lowstate_at_all_still_sends_damping(params):
    """No message ever arrives: read_state raises after state_timeout_s, and the damping
    command (kp = 0, q_nom as its unused target) still goes out."""

    class Silent(FakeTransport):
        def read(self):
            return None

    tr_ = Silent([])
    clock = FakeClock()
    ctl, robot = _dds_controller(tr_, params, clock)
    rec = ctl.step()
    assert rec.stopped and "no rt/lowstate message" in ctl.stop_reason
    assert clock.t > 0.5  # waited the timeout
    assert len(tr_.written) == 1
    np.testing.assert_array_equal(tr_.written[0].kp, np.zeros(12))
    np.testing.assert_allclose(from_sdk_order(tr_.written[0].q), go2.Q_NOM)


def test_stale_state_error_direct():
    from parkour.deploy.dds import StaleStateError

    tr_ = FakeTransport([_sdk_state(go2.Q_NOM)], stale_from=1)
    clock = FakeClock()
    robot = Go2DdsRobot(tr_, clock=clock, sleep=clock.sleep, stale_after_s=0.05)
    robot.read_state()
    clock.t = 0.05
    robot.read_state()  # exactly at the limit: still accepted
    clock.t = 0.051
    with pytest.raises(StaleStateError, match="unchanged for 0.051 s"):
        robot.read_state()
    assert isinstance(StaleStateError("x"), RuntimeError)
    with pytest.raises(ValueError):
        Go2DdsRobot(tr_, stale_after_s=0.0)


def test_dds_robot_for_params_uses_the_sidecar_limits(params):
    limits = np.full(12, 5.0, np.float32)
    p = dataclasses.replace(params, torque_limits=limits)
    tr_ = FakeTransport([_sdk_state(go2.Q_NOM)])
    robot = Go2DdsRobot.for_params(tr_, p)
    np.testing.assert_array_equal(robot.torque_limits, limits)
    robot.read_state()
    from parkour.deploy import JointCommand

    robot.send_command(JointCommand(q_target=go2.Q_NOM + 1.0, kp=np.full(12, 20.0, np.float32),
                                    kd=np.full(12, 0.5, np.float32)))
    # 20 N m/rad * 1 rad asked; 5 N m allowed: q* - q = 5 / 20
    np.testing.assert_allclose(from_sdk_order(tr_.written[0].q) - go2.Q_NOM, 0.25, rtol=1e-5)


def test_state_without_orientation_is_a_clear_error(params):
    from parkour.deploy import RobotState

    class NoImu:
        def read_state(self):
            return RobotState(q=go2.Q_NOM, qd=np.zeros(12), gyro=np.zeros(3))

        def send_command(self, cmd):
            pass

    pose = RecordedPoseSource([Pose(np.array([-1.5, 0.0, 0.28]), np.array([1.0, 0, 0, 0]))])
    ctl = Controller(ZERO_POLICY, NoImu(), pose, MocapHeightMap(BoxPose((0, 0), (0.8, 1.4, 0.2))),
                     WaypointCommander(WAYPOINTS, 0.6), params)
    with pytest.raises(ValueError, match="quaternion or a projected gravity"):
        ctl.step()


# ------------------------------------------------------------------------------------------------
# Pose files and sim2sim
# ------------------------------------------------------------------------------------------------


def test_recorded_pose_files(tmp_path):
    rows = [{"t": 0.0, "position": [0, 0, 0.3], "quat": [1, 0, 0, 0]},
            {"t": 0.1, "position": [0.1, 0, 0.3], "quat": [2, 0, 0, 0]}]
    (tmp_path / "p.json").write_text(json.dumps(rows))
    with open(tmp_path / "p.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "x", "y", "z", "qw", "qx", "qy", "qz"])
        w.writerow([0.1, 0.1, 0, 0.3, 2, 0, 0, 0])
        w.writerow([0.0, 0, 0, 0.3, 1, 0, 0, 0])
    for name in ("p.json", "p.csv"):
        poses = load_poses(tmp_path / name)
        assert [p.time for p in poses] == [0.0, 0.1]
        np.testing.assert_allclose(poses[1].quat, [1, 0, 0, 0])  # normalized
        clock = FakeClock()
        src = RecordedPoseSource(poses, clock=clock)
        assert src.read_pose().position[0] == 0.0
        clock.t = 0.15
        assert src.read_pose().position[0] == pytest.approx(0.1)
    (tmp_path / "bad.csv").write_text("t,x\n0,1\n")
    with pytest.raises(ValueError, match="missing CSV columns"):
        load_poses(tmp_path / "bad.csv")


def test_sim2sim_main(onnx_policy, tmp_path, capsys):
    out = tmp_path / "s2s"
    rc = sim2sim_main([str(onnx_policy.path), "--out", str(out), "--heights", "0.1",
                       "--velocities", "0.6", "--orientations", "width", "--trials", "1",
                       "--episode-s", "1.0"])
    assert rc == 0
    with open(out / "height_sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:6] == ["height_m", "v_target", "orientation", "trials", "successes",
                                 "success_rate"]
    from parkour.evaluation.tables import HEIGHT_COLUMNS, VELOCITY_COLUMNS

    assert list(rows[0]) == list(HEIGHT_COLUMNS)  # exactly evaluate's table
    with open(out / "velocity_sweep.csv") as f:
        assert list(next(csv.DictReader(f))) == list(VELOCITY_COLUMNS)
    # 0 / 1: upper = z^2 / (1 + z^2) = 3.841459 / 4.841459
    assert rows[0]["v_target"] == "U(0.4,1.0)" and rows[0]["ci_high"] == "0.793451"
    assert json.loads((out / "height_sweep.json").read_text())["rows"][0]["trials"] == 1
    assert [r["orientation"] for r in rows] == ["width", "all"]
    assert rows[0]["height_m"] == "0.1" and rows[0]["trials"] == "1"
    assert rows[0]["timeout_rate"] == "1" and rows[0]["mean_duration_s"] == "1"
    doc = json.loads((out / "sim2sim.json").read_text())
    ep = doc["height_episodes"][0]
    assert ep["timeout"] and not ep["success"] and ep["steps"] == 50  # stands for 1 s
    assert doc["velocity_sweep"][0]["v_target_mps"] == 0.6
    assert sim2sim_main([str(onnx_policy.path), "--orientations", "diagonal"]) == 2
    assert "error:" in capsys.readouterr().err
    assert sim2sim_main([str(tmp_path / "nope")]) == 2
    for bad in (["--velocities", "0.5", "0"], ["--velocity-height", "0"],
                ["--velocity-height", "-0.1"]):
        assert sim2sim_main([str(onnx_policy.path), "--out", str(tmp_path / "b"), *bad]) == 2
        assert "must" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_the_sweep_statistics_are_shared():
    from parkour.evaluation import tables
    from parkour.sim2sim import sweep as sim2sim

    assert sim2sim.summarize is tables.summarize_arrays
    assert sim2sim.HEIGHT_COLUMNS is tables.HEIGHT_COLUMNS


def test_episode_setup_reads_the_configs():
    from parkour.sim2sim.sweep import episode_setup

    t = pc.TerrainConfig(long_side=(2.0, 2.0), short_side=(0.5, 0.5))
    c = tc.CommandConfig(start_gap=2.0, start_lateral=0.0, beyond_box=0.3, final_gap=0.7,
                          waypoint_lateral=0.0, v_min=0.5, v_max=0.5)
    for orient, sx in (("width", 0.5), ("length", 2.0)):
        s = episode_setup(np.random.default_rng(0), 0.2, orient, None, terrain=t, commands=c)
        assert s.box.size[0] == pytest.approx(sx) and s.box.size[2] == 0.2
        assert s.start_xy == pytest.approx((-sx / 2 - 2.0, 0.0))
        np.testing.assert_allclose(s.waypoints, [[0, 0], [sx / 2 + 0.3, 0], [sx / 2 + 1.0, 0]])
        assert s.v_target == 0.5 and s.yaw == pytest.approx(0.0)
    # defaults = the dataclass defaults, and the same draws as before the configs were read
    d = episode_setup(np.random.default_rng([3, 1, 2]), 0.3, "width", None)
    rng = np.random.default_rng([3, 1, 2])
    long, short = rng.uniform(1.2, 1.6), rng.uniform(0.6, 1.0)
    assert d.box.size[:2] == (short, long)
    assert d.start_xy == (-short / 2 - 1.2, rng.uniform(-0.2, 0.2))
    np.testing.assert_array_equal(d.waypoints[:, 1], rng.uniform(-0.1, 0.1, 3))
    assert d.v_target == rng.uniform(0.4, 1.0)


def test_real_robot_path_does_not_import_jax():
    import subprocess
    import sys

    code = ("import sys; import parkour.deploy, parkour.deploy.dds; "
            "print('jax' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"


def test_sim2sim_robot_uses_the_sidecar_torque_limits(params):
    from parkour.sim2sim.sweep import EpisodeSetup, run_episode, sweep

    p = dataclasses.replace(params, torque_limits=np.full(12, 1.0, np.float32))
    rows, eps = sweep(ZERO_POLICY, p, [{"height_m": 0.1, "orientation": "width",
                                        "v_target": 0.5}], 1, 0, 0.4)
    assert rows[0]["trials"] == 1
    robot = MujocoRobot(torque_limits=p.torque_limits)
    setup = EpisodeSetup(BoxPose((0.0, 0.0), (0.8, 1.4, 0.1)), (-1.6, 0.0), 0.0, WAYPOINTS, 0.5)
    run_episode(ZERO_POLICY, p, robot, setup, episode_s=0.1)
    assert np.abs(robot.data.ctrl).max() <= 1.0 + 1e-9  # 1 N m cannot hold the stand


# ------------------------------------------------------------------------------------------------
# sim2sim --dr-scale: Table V randomization in plain MuJoCo
# ------------------------------------------------------------------------------------------------
def test_dr_sample_is_written_into_the_model_and_read_back(params):
    """Scale 1: every model row of the sample is in the MjModel (read back), the broadphase
    radii and boxes follow the sizes, the box stays where set_box put it, and None restores
    the nominal model exactly."""
    from parkour.sim2sim.randomize import EpisodeDR
    from parkour.task.dr_config import DRConfig
    from parkour.task.randomization import nominal_from_model

    robot = MujocoRobot(torque_limits=params.torque_limits)
    box = BoxPose((0.0, 0.0), (0.8, 1.4, 0.3))
    robot.set_box(box)
    before = {k: np.array(getattr(robot.model, k)) for k in ("geom_size", "body_mass",
                                                             "dof_damping", "geom_rbound",
                                                             "geom_aabb")}
    nominal = nominal_from_model(robot.model, robot.ids, 0.02)
    ep = EpisodeDR.draw(np.random.default_rng(3), DRConfig(), nominal, 1.0)
    robot.randomize(ep)
    m, ids, s = robot.model, robot.ids, ep.sample
    feet, dofs = np.asarray(ids.foot_geoms), np.asarray(ids.qvel_joints)
    np.testing.assert_allclose(m.geom_size[feet, 0], s["foot_radius"], rtol=1e-6)
    np.testing.assert_allclose(m.geom_rbound[feet], s["foot_radius"], rtol=1e-6)
    # sphere r: half-extents (r, r, r); capsule (r, l): rbound r + l, half-extents (r, r, r + l)
    np.testing.assert_allclose(m.geom_aabb[feet, 3:], np.repeat(s["foot_radius"][:, None], 3, 1),
                               rtol=1e-6)
    r, half_len = s["trunk_radius"], s["trunk_half_length"]
    np.testing.assert_allclose(m.geom_rbound[ids.trunk_geom], r + half_len, rtol=1e-6)
    np.testing.assert_allclose(m.geom_aabb[ids.trunk_geom, 3:], [r, r, r + half_len], rtol=1e-6)
    np.testing.assert_allclose(m.geom_size[ids.trunk_geom, :2],
                               [s["trunk_radius"], s["trunk_half_length"]], rtol=1e-6)
    np.testing.assert_allclose(m.geom_friction[feet], np.tile(s["foot_friction"], (4, 1)),
                               rtol=1e-6)
    np.testing.assert_allclose(m.body_mass[ids.base_body],
                               before["body_mass"][ids.base_body] + s["trunk_mass_delta"],
                               rtol=1e-6)
    np.testing.assert_allclose(m.dof_damping[dofs], s["joint_damping"], rtol=1e-6)
    np.testing.assert_allclose(m.dof_frictionloss[dofs], s["joint_frictionloss"], rtol=1e-6)
    np.testing.assert_allclose(m.opt.gravity, s["gravity"], rtol=1e-6)
    assert not np.allclose(m.dof_damping[dofs], before["dof_damping"][dofs])  # it did change
    np.testing.assert_allclose(m.geom_size[ids.box_geom], [0.4, 0.7, 0.15])  # box kept
    robot.randomize(None)
    for k, v in before.items():
        np.testing.assert_array_equal(np.asarray(getattr(m, k)), v, err_msg=k)


def test_dr_pd_law_equals_the_training_pd_law():
    """The plain-MuJoCo PD law with the control hooks against parkour.physics.mjx.pd_torque (JAX).
    """
    import jax.numpy as jnp

    from parkour.deploy import JointCommand
    from parkour.deploy.safety import pd_torque as np_pd
    from parkour.physics.config import SimConfig
    from parkour.physics.interface import PDParams
    from parkour.physics.pd import pd_torque as jax_pd

    rng = np.random.default_rng(0)
    q, qd, a = rng.normal(0, 0.3, 12), rng.normal(0, 3, 12), rng.uniform(-1, 1, 12)
    hooks = {"motor_strength": rng.uniform(0.5, 1.5, 12), "kp_factor": rng.uniform(0.8, 1.2, 12),
             "kd_factor": rng.uniform(0.8, 1.2, 12), "asymmetry": rng.uniform(0.98, 1.02, 12),
             "joint_offset": rng.uniform(-0.02, 0.02, 12)}
    cfg = SimConfig()
    q_nom = np.asarray(go2.Q_NOM)
    command = JointCommand(q_target=q_nom + cfg.action_scale * a, kp=np.full(12, cfg.kp),
                           kd=np.full(12, cfg.kd))
    limit = np.asarray(go2.TORQUE_LIMITS)
    ours = np_pd(command, q, qd, limit, hooks)
    # targets within q_nom +- 0.3 lie inside the joint ranges: the training clamp is inactive
    jr = ControlParams.default().joint_range
    ref = jax_pd(jnp.asarray(q), jnp.asarray(qd), jnp.asarray(a),
                 PDParams(**{k: jnp.asarray(v) for k, v in hooks.items()}), cfg,
                 jnp.asarray(q_nom), jnp.asarray(limit), jnp.asarray(jr))
    np.testing.assert_allclose(ours, np.asarray(ref), rtol=1e-5, atol=1e-5)


def test_sim2sim_dr_scale(onnx_policy, tmp_path):
    out = tmp_path / "dr"
    rc = sim2sim_main([str(onnx_policy.path), "--out", str(out), "--heights", "0.1",
                       "--orientations", "width", "--trials", "2", "--episode-s", "0.5",
                       "--no-velocity-sweep", "--dr-scale", "1"])
    assert rc == 0
    proto = json.loads((out / "height_sweep.json").read_text())["protocol"]
    assert proto["dr_scale"] == 1.0 and "Table V" in proto["domain_randomization"]
    assert sim2sim_main([str(onnx_policy.path), "--out", str(tmp_path / "x"),
                         "--dr-scale", "2"]) == 2
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("bound", [1.0, 4.0])
def test_deploy_target_is_the_training_target(params, bound):
    """The controller's joint target for any action equals the training physics' target
    (``parkour.physics.mjx.joint_target``: clip(q_nom + s clip(a, -c, c)) into the joint ranges) for
    the policy's bound c; with c = 4 targets reach +- 1.2 rad where the ranges allow."""
    import jax.numpy as jnp

    from parkour.physics.config import SimConfig
    from parkour.physics.interface import PDParams
    from parkour.physics.pd import joint_target

    p = dataclasses.replace(params, action_bound=bound)
    ctl, _ = _dds_controller(FakeTransport([]), p, FakeClock())
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1.5 * bound, 1.5 * bound, 12).astype(np.float32)
        got = ctl.target_command(a).q_target
        want = joint_target(jnp.clip(jnp.asarray(a), -bound, bound), PDParams.nominal(),
                            SimConfig(), jnp.asarray(go2.Q_NOM), jnp.asarray(p.joint_range))
        np.testing.assert_allclose(got, np.asarray(want), atol=1e-6)
    big = ctl.target_command(np.full(12, 10.0, np.float32)).q_target
    np.testing.assert_allclose(big[1], go2.Q_NOM[1] + 0.3 * bound, atol=1e-6)  # thigh: in range
