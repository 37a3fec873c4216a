"""Mocap faults of sim2sim (``FaultyPoseSource``): each fault against hand-computed values, and
the dropout rule through the controller with the shipped policy in real MuJoCo."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from parkour.deploy.geometry import quat_from_yaw
from parkour.deploy.interfaces import Pose
from parkour.sim2sim.mocap import FaultyPoseSource, MocapFaults

ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "policies" / "climb-dr_rp" / "policy.onnx"


class _Truth:
    """x = 0.5 t, yaw = 0.2 t; ``time`` is advanced by the test (20 ms control steps)."""

    def __init__(self) -> None:
        self.time = 0.0

    def read_pose(self) -> Pose:
        t = self.time
        return Pose(np.array([0.5 * t, 0.0, 0.3], np.float32), quat_from_yaw(0.2 * t), time=t)


def _reads(src: FaultyPoseSource, truth: _Truth, n: int) -> list[Pose]:
    out = []
    for i in range(n):
        truth.time = 0.02 * i
        out.append(src.read_pose())
    return out


def test_delay_gives_the_pose_of_that_long_ago() -> None:
    truth = _Truth()
    src = FaultyPoseSource(truth, MocapFaults(delay_s=0.05), np.random.default_rng(0))
    p = _reads(src, truth, 11)  # the last read at t = 0.20: the truth at 0.15
    assert p[-1].position[0] == pytest.approx(0.5 * 0.15, abs=1e-6)
    assert p[-1].time == pytest.approx(0.15)
    np.testing.assert_allclose(p[-1].quat, quat_from_yaw(0.2 * 0.15), atol=1e-6)
    assert p[1].position[0] == 0.0  # before t = delay: the first pose


def test_pivot_offset_is_fixed_in_the_body() -> None:
    truth = _Truth()
    src = FaultyPoseSource(truth, MocapFaults(pivot_offset_m=0.03), np.random.default_rng(3))
    o = src.offset_body
    assert np.linalg.norm(o) == pytest.approx(0.03)
    truth.time = 7.853981633974483  # yaw = pi / 2: R o = (-o_y, o_x, o_z)
    p = src.read_pose()
    expected = np.array([0.5 * truth.time - o[1], o[0], 0.3 + o[2]])
    np.testing.assert_allclose(p.position, expected, atol=1e-6)


def test_jitter_has_the_asked_std() -> None:
    truth = _Truth()
    src = FaultyPoseSource(truth, MocapFaults(jitter_m=0.005), np.random.default_rng(1))
    err = np.array([src.read_pose().position - truth.read_pose().position for _ in range(4000)])
    assert np.all(np.abs(err.std(axis=0) - 0.005) < 0.0003)
    assert np.all(np.abs(err.mean(axis=0)) < 0.0003)


def test_dropout_holds_the_frame_then_stops_past_the_max_age() -> None:
    truth = _Truth()
    src = FaultyPoseSource(truth, MocapFaults(dropout=0.3, max_age_s=10.0),
                           np.random.default_rng(2))
    frames = [p.frame_id for p in _reads(src, truth, 3000)]
    assert src.dropped / 2999 == pytest.approx(0.3, abs=0.03)
    assert len(set(frames)) == 3000 - src.dropped  # a dropped step repeats the held frame
    always = FaultyPoseSource(_Truth(), MocapFaults(dropout=0.999999, max_age_s=0.1),
                              np.random.default_rng(0))
    truth = always.truth
    held = _reads(always, truth, 6)  # t = 0 .. 0.10: the frame of t = 0, 0.10 s old at most
    assert {p.frame_id for p in held} == {1}
    truth.time = 0.12  # type: ignore[attr-defined]
    with pytest.raises(RuntimeError, match="mocap dropout.*0.120 s old"):
        always.read_pose()


@pytest.mark.parametrize("kwargs", [{"dropout": 1.0}, {"delay_s": -0.01},
                                    {"jitter_m": float("nan")}, {"max_age_s": 0.0}])
def test_bad_faults_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="mocap"):
        MocapFaults(**kwargs)


def test_bad_fault_flag_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    from parkour.cli.sim2sim import sim2sim_main

    code = sim2sim_main([str(POLICY), "--mocap-dropout", "1.5", "--no-velocity-sweep"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == ["error: --mocap-* / --pivot-offset-mm: mocap dropout must lie "
                                 "in [0, 1), got 1.5"]


def _shipped():  # type: ignore[no-untyped-def]
    from parkour.deploy.controller import ControlParams
    from parkour.export import load_onnx_policy
    from parkour.sim2sim.robot import MujocoRobot
    from parkour.sim2sim.sweep import sim_config

    policy = load_onnx_policy(POLICY)
    params = ControlParams.from_sidecar(policy.meta)
    robot = MujocoRobot(sim_cfg=sim_config(params, (policy.robot or {}).get("mujoco")),
                        torque_limits=params.torque_limits)
    return policy, params, robot


def test_a_long_mocap_loss_damps_after_holding_in_sim2sim() -> None:
    """parkour deploy's rules in sim2sim, with the shipped policy in real MuJoCo: every frame
    after the first dropped, so the pose is 20 k ms old at step k; it holds from 60 ms (past
    frozen_ms 50) to 140 ms (5 steps) and damps at 160 ms (past lost_ms 150, off the 20 ms
    grid), kp 0 / kd 8; with no faults the same episode runs without a hold or a stop."""
    from parkour.deploy.monitor import SafetyConfig
    from parkour.sim2sim.sweep import episode_setup, run_episode

    policy, params, robot = _shipped()
    setup = episode_setup(np.random.default_rng(0), 0.1, "width", 0.6)
    faults = MocapFaults(dropout=0.999999, max_age_s=0.05)
    bad = run_episode(policy, params, robot, setup, episode_s=1.0, faults=faults,
                      safety=SafetyConfig(lost_ms=150.0))
    assert bad.stop_reason.startswith("FAULT mocap_lost (damp): no new mocap frame for 160 ms")
    assert bad.hold_steps == 5 and not bad.success
    cmd = robot.command
    assert cmd is not None and cmd.damping and (cmd.kd == 8.0).all() and (cmd.kp == 0).all()
    good = run_episode(policy, params, robot, setup, episode_s=1.0)
    assert good.stop_reason == "" and good.hold_steps == 0 and not good.fell


class _Freezing:
    """The ground truth, its frame repeated on control steps [start, start + n)."""

    def __init__(self, robot, start: int, n: int) -> None:  # type: ignore[no-untyped-def]
        from parkour.sim2sim.robot import SimPoseSource

        self.src, self.start, self.n, self.k = SimPoseSource(robot), start, n, 0
        self.last: Pose | None = None

    def read_pose(self) -> Pose:
        self.k += 1
        if self.last is None or not self.start <= self.k < self.start + self.n:
            self.last = self.src.read_pose()
        return self.last


def test_a_short_mocap_loss_holds_the_last_policy_target_in_sim2sim() -> None:
    """Frozen for 6 steps (ages 20-120 ms): the steps at 60-120 ms of age hold the last policy
    command exactly (the policy's kp / kd, not damping), then the policy resumes."""
    from parkour.deploy.monitor import SafetyMonitor
    from parkour.sim2sim.sweep import control_step, episode_setup, start_episode

    policy, params, robot = _shipped()
    setup = episode_setup(np.random.default_rng(0), 0.1, "width", 0.6)
    src = _Freezing(robot, start=5, n=6)
    ctl = start_episode(policy, params, robot, setup, pose_source=src, monitor=SafetyMonitor())
    recs = [control_step(ctl, robot, k + 1)[0] for k in range(15)]
    held = [r.held for r in recs]
    assert held == [False] * 6 + [True] * 4 + [False] * 5, held  # ages 60, 80, 100, 120 ms
    for r in recs[6:10]:
        np.testing.assert_array_equal(r.command.q_target, recs[5].command.q_target)
        assert (r.command.kp == params.kp).all() and r.fault.rule == "mocap_frozen"
    assert not ctl.stopped and recs[10].obs.size == 829
    assert not np.array_equal(recs[10].command.q_target, recs[5].command.q_target)
