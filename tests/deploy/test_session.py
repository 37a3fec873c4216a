"""``parkour deploy``'s state machine (parkour.deploy.session) against the plain-MuJoCo Go2:
the whole sequence, the e-stop from every state (remote, Ctrl-C, SIGTERM, any exception),
the mocap faults (hold vs damp), non-finite data, loop overruns, the dry run, the log, the
command line and ``parkour plot`` of a log. Physics is real MuJoCo throughout; only the
operator, the pose stream's faults and the policy are scripted."""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from parkour.cli import main as cli_main
from parkour.deploy import BoxPose, Controller, ControlParams
from parkour.deploy.log import DeployLog, read_deploy_log
from parkour.deploy.monitor import SafetyConfig
from parkour.deploy.observation import MocapHeightMap, WaypointCommander
from parkour.deploy.operator import ESTOP, START, NoSportMode
from parkour.deploy.session import (
    EXIT_FAULT,
    EXIT_INTERRUPT,
    EXIT_OK,
    EXIT_SIGTERM,
    DeploySession,
    Phase,
    SessionConfig,
    box_waypoints,
)
from parkour.robot import go2
from parkour.sim2sim.bringup import lying_robot, sim_side
from parkour.sim2sim.robot import MujocoRobot, SimPoseSource

ROOT = Path(__file__).resolve().parents[2]
BOX = BoxPose((0.0, 0.0), (0.8, 1.4, 0.1))
START_XY = (-1.6, 0.0)
FAST = SessionConfig(stand_s=1.5, settle_s=0.5, run_s=0.6, lie_s=0.5, damp_hold_s=0.2)
Q_NOM_POLICY = lambda obs: np.zeros(12, np.float32)  # q* = q_nom


@pytest.fixture(scope="module")
def params() -> ControlParams:
    return ControlParams.default()


class Operator:
    """START once WAIT_START is reached; ``estop_in``: ESTOP in that phase; ``raise_in``:
    raise that exception (a Ctrl-C / SIGTERM / bug) in that phase."""

    def __init__(self, estop_in=None, raise_in=None, exc=None):
        self.session: DeploySession | None = None
        self.estop_in, self.raise_in, self.exc = estop_in, raise_in, exc

    def poll(self):
        phase = self.session.phase
        if phase is self.raise_in:
            _throw(self.exc)
        if phase is self.estop_in:
            return {ESTOP}
        return {START} if phase is Phase.WAIT_START else set()


def _throw(exc):
    if exc == "sigterm":
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1.0)  # the handler raises in the main thread before this returns
    raise exc


class Faulty:
    """The robot's ground-truth pose, spoiled from policy tick ``start`` for ``ticks``
    ticks: 'freeze' repeats the last frame, 'nan' / 'jump' spoil the position."""

    def __init__(self, robot, kind, start=3, ticks=10**9):
        self.src, self.kind, self.start, self.ticks = SimPoseSource(robot), kind, start, ticks
        self.session: DeploySession | None = None
        self.n, self.last = 0, None

    def read_pose(self):
        pose = self.src.read_pose()
        if self.session.phase not in (Phase.RUN, Phase.HOLD):
            self.last = pose
            return pose
        self.n += 1
        if not self.start <= self.n < self.start + self.ticks:
            self.last = pose
            return pose
        if self.kind == "freeze":
            return self.last
        dx = np.nan if self.kind == "nan" else 0.5
        return dataclasses.replace(pose, position=pose.position + np.float32([dx, 0, 0]))


def _session(params, tmp_path, policy=Q_NOM_POLICY, cfg=FAST, operator=None, pose=None,
             robot=None, sport=None, hmap=None):
    robot = robot or lying_robot(BOX, START_XY, 0.0, params)
    op = operator or Operator()
    side = sim_side(robot, BOX, params, op, pose(robot) if pose else None)
    if sport is not None:
        side.sport = sport
    if hmap is not None:
        side.height_map = hmap
    lines: list[str] = []
    s = DeploySession(policy, params, side, cfg, DeployLog(tmp_path / "deploy.jsonl"),
                      say=lines.append)
    for x in (op, side.pose_source, side.sport):
        if hasattr(x, "session"):
            x.session = s
    return s, robot, lines


def _run(s):
    code = s.run()
    s.log.close()
    return code, read_deploy_log(s.log.path)


def _ends_in_damping(robot: MujocoRobot, rec, phase="DAMP"):
    """The robot holds kp 0 / kd 8 (what it keeps when the process ends), the log's last
    steps are that phase's damping commands."""
    cmd = robot.command
    assert cmd is not None and cmd.damping
    np.testing.assert_array_equal(cmd.kp, np.zeros(12))
    np.testing.assert_array_equal(cmd.kd, np.full(12, 8.0))  # unitree_rl_gym's damping mode
    assert rec.phases[-1] == phase and rec.steps["kd"][-1, 0] == 8.0


def test_the_whole_sequence_stands_runs_and_lies_down(params, tmp_path):
    s, robot, lines = _session(params, tmp_path)
    z = {}
    s.enter = _record_height(s, robot, z)
    code, rec = _run(s)
    order = [t["to"] for t in rec.transitions]
    assert order == ["WAIT_STATE", "RELEASE_SPORT", "STAND_UP", "WAIT_START", "RUN",
                     "LIE_DOWN", "DONE"], order
    assert code == EXIT_OK and rec.summary["exit_code"] == 0 and not rec.faults
    assert z["STAND_UP"] < 0.12 and 0.22 < z["WAIT_START"] < 0.32 and 0.22 < z["LIE_DOWN"]
    assert float(robot.data.qpos[2]) < 0.13  # lying again
    _ends_in_damping(robot, rec, "DONE")
    # every transition printed on one line, with the clock
    printed = [ln for ln in lines if "->" in ln]
    assert len(printed) == 7 and all(ln.startswith("deploy ") for ln in printed)
    # the stand-up ramp: linear from the measured pose to q_nom in stand_s / dt ticks
    stand = np.flatnonzero(np.array(rec.phases) == "STAND_UP")
    n = int(round(FAST.stand_s / params.control_dt))
    q0 = rec.steps["q"][stand[0]]
    np.testing.assert_allclose(rec.steps["q_target"][stand[0]], q0 + (go2.Q_NOM - q0) / n,
                               atol=1e-6)
    np.testing.assert_allclose(rec.steps["q_target"][stand[n - 1]], go2.Q_NOM, atol=1e-6)
    run = np.flatnonzero(np.array(rec.phases) == "RUN")
    assert len(run) == 30 and np.isfinite(rec.steps["pose_age_ms"][run]).all()
    assert s.sent == len(rec.phases)  # one command per step


def _record_height(s, robot, z):
    enter = s.enter

    def wrapped(phase, message):
        z[phase.value] = float(robot.data.qpos[2])
        enter(phase, message)
    return wrapped


@pytest.mark.parametrize("phase", [Phase.STAND_UP, Phase.WAIT_START, Phase.RUN, Phase.HOLD,
                                   Phase.LIE_DOWN])
def test_the_remote_estop_damps_from_every_state(params, tmp_path, phase):
    pose = (lambda r: Faulty(r, "freeze", start=2)) if phase is Phase.HOLD else None
    cfg = dataclasses.replace(FAST, safety=SafetyConfig(lost_ms=10_000))
    s, robot, lines = _session(params, tmp_path, cfg=cfg, operator=Operator(estop_in=phase),
                               pose=pose)
    code, rec = _run(s)
    assert code == EXIT_FAULT
    assert rec.faults[-1]["rule"] == "estop" and rec.transitions[-1]["from"] == phase.value
    _ends_in_damping(robot, rec)
    n = int(round(FAST.damp_hold_s / params.control_dt))
    assert rec.phases[-n:] == ["DAMP"] * n and "DAMP" not in rec.phases[:-n]


@pytest.mark.parametrize("phase", [Phase.WAIT_STATE, Phase.RELEASE_SPORT, Phase.STAND_UP,
                                   Phase.WAIT_START, Phase.RUN, Phase.LIE_DOWN])
@pytest.mark.parametrize("exc, code", [(KeyboardInterrupt, EXIT_INTERRUPT),
                                       ("sigterm", EXIT_SIGTERM),
                                       (ZeroDivisionError("a bug"), EXIT_FAULT)])
def test_ctrl_c_sigterm_and_any_exception_damp_from_every_state(params, tmp_path, phase, exc,
                                                                code):
    robot = lying_robot(BOX, START_XY, 0.0, params)
    box = {}

    class Trapped(MujocoRobot):  # the real physics, a trap in read_state / release
        def read_state(self):
            if box["s"].phase is phase:
                _throw(exc)
            return MujocoRobot.read_state(self)

    robot.__class__ = Trapped

    class Sport(NoSportMode):
        def release(self):
            return Trapped.read_state(robot) and "released"

    s, robot, lines = _session(params, tmp_path, robot=robot, sport=Sport())
    box["s"] = s
    got, rec = _run(s)
    assert got == code
    assert rec.transitions[-1]["to"] == "DAMP" and rec.transitions[-1]["from"] == phase.value
    assert len(rec.faults) == 1 and rec.faults[0]["rule"] in ("interrupt", "sigterm",
                                                              "exception")
    robot.__class__ = MujocoRobot
    _ends_in_damping(robot, rec)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is put back


def test_a_short_mocap_loss_holds_the_last_target_and_the_policy_resumes(params, tmp_path):
    """Frozen for 8 ticks (160 ms, between frozen_ms 50 and lost_ms 300): HOLD from the 3rd
    frozen tick (age 60 ms), the held command is the last policy target, then RUN again."""
    rng = np.random.default_rng(0)
    policy = lambda obs: rng.uniform(-0.2, 0.2, 12).astype(np.float32)
    s, robot, lines = _session(params, tmp_path, policy=policy,
                               pose=lambda r: Faulty(r, "freeze", start=5, ticks=8))
    code, rec = _run(s)
    assert code == EXIT_OK
    assert [f["rule"] for f in rec.faults] == ["mocap_frozen"]
    ph = np.array(rec.phases)
    hold = np.flatnonzero(ph == "HOLD")
    assert len(hold) == 6 and (ph[hold[0] - 1], ph[hold[-1] + 1]) == ("RUN", "RUN")
    held = rec.steps["q_target"][hold]
    np.testing.assert_array_equal(held, np.repeat(rec.steps["q_target"][hold[0] - 1][None], 6, 0))
    assert (rec.steps["kp"][hold] == params.kp).all()  # PD, not damping
    np.testing.assert_allclose(rec.steps["pose_age_ms"][hold], 20.0 * np.arange(3, 9), atol=1e-6)
    assert [t["to"] for t in rec.transitions].count("RUN") == 2


def test_a_long_mocap_loss_damps(params, tmp_path):
    s, robot, lines = _session(params, tmp_path, pose=lambda r: Faulty(r, "freeze", start=3))
    code, rec = _run(s)
    assert code == EXIT_FAULT and [f["rule"] for f in rec.faults] == ["mocap_frozen",
                                                                       "mocap_lost"]
    ph = rec.phases
    assert ph.count("HOLD") == 13  # ages 60 .. 300 ms hold, 320 ms damps
    _ends_in_damping(robot, rec)


@pytest.mark.parametrize("kind, rule", [("nan", "pose_nonfinite"), ("jump", "pose_jump")])
def test_bad_pose_frames_damp(params, tmp_path, kind, rule):
    s, robot, lines = _session(params, tmp_path, pose=lambda r: Faulty(r, kind, start=4))
    code, rec = _run(s)
    assert code == EXIT_FAULT and [f["rule"] for f in rec.faults] == [rule]
    assert rec.phases.count("RUN") == 3  # the 4th policy tick damps
    assert any(f"FAULT {rule} (damp)" in ln for ln in lines)
    _ends_in_damping(robot, rec)


def test_a_non_finite_observation_or_action_stops_the_policy(params, tmp_path):
    hmap = MocapHeightMap(BOX)
    bad_map = lambda pose: np.where(np.arange(784) == 5, np.nan, hmap(pose))
    s, robot, _ = _session(params, tmp_path, hmap=bad_map)
    code, rec = _run(s)
    assert code == EXIT_FAULT and [f["rule"] for f in rec.faults] == ["obs_nonfinite"]
    _ends_in_damping(robot, rec)
    nan_policy = lambda obs: np.full(12, np.nan, np.float32)
    s, robot, _ = _session(params, tmp_path / "b", policy=nan_policy)
    code, rec = _run(s)
    assert code == EXIT_FAULT and [f["rule"] for f in rec.faults] == ["action_nonfinite"]
    assert rec.phases.count("RUN") == 0  # the first policy tick damps, nothing else was sent
    _ends_in_damping(robot, rec)


def test_loop_overruns_are_counted_and_a_run_of_them_damps(params, tmp_path):
    """A policy that takes 25 ms (> the 20 ms tick) on ticks 3-4: two overruns, reported, no
    fault; from tick 10 on every tick: the 5th in a row damps. The tick's work is timed on
    the session's work timer, here one that only the slow policy advances, so a loaded
    machine's other ticks do not overrun."""
    calls, work = {"n": 0}, {"s": 0.0}

    def slow(obs):
        calls["n"] += 1
        if calls["n"] in (3, 4) or calls["n"] >= 10:
            work["s"] += 0.025
        return np.zeros(12, np.float32)

    s, robot, lines = _session(params, tmp_path, policy=slow)
    s.side.work_timer = lambda: work["s"]
    code, rec = _run(s)
    assert code == EXIT_FAULT and [f["rule"] for f in rec.faults] == ["overruns"]
    assert rec.summary["overruns"] == 7 and np.nansum(rec.steps["overrun"]) == 7
    assert sum("  loop overrun: the tick took" in ln for ln in lines) == 7
    assert calls["n"] == 14
    _ends_in_damping(robot, rec)


def test_dry_run_runs_every_state_and_sends_nothing(params, tmp_path):
    cfg = dataclasses.replace(FAST, dry_run=True)
    s, robot, lines = _session(params, tmp_path, cfg=cfg)
    code, rec = _run(s)
    assert code == EXIT_OK and robot.command is None and s.sent == 0
    assert [t["to"] for t in rec.transitions][-3:] == ["RUN", "LIE_DOWN", "DONE"]
    assert not np.nansum(rec.steps["sent"]) and len(rec.phases) > 100
    assert float(robot.data.qpos[2]) < 0.1  # it never stood up
    assert any("dry run" in ln for ln in lines)


def test_box_waypoints_follow_the_training_layout():
    """Robot at (-2, 0): box top centre, 0.6 m past the far face, 1.0 m further (CommandConfig
    defaults). Approached along world y the box is 1.4 m deep, 0.8 m once turned 90 degrees
    (its x side then lies along y); at 45 degrees (0.8 + 1.4) / (2 sqrt 2) from the centre."""
    box = BoxPose((0.0, 0.0), (0.8, 1.4, 0.2))
    np.testing.assert_allclose(box_waypoints(box, np.array([-2.0, 0.0])),
                               [[0, 0], [1.0, 0], [2.0, 0]], atol=1e-6)
    moved = dataclasses.replace(box, center=(1.0, 1.0))
    np.testing.assert_allclose(box_waypoints(moved, np.array([1.0, -2.0])),
                               [[1, 1], [1, 1 + 0.7 + 0.6], [1, 1 + 0.7 + 1.6]], atol=1e-6)
    turned = dataclasses.replace(moved, yaw=np.pi / 2)
    np.testing.assert_allclose(box_waypoints(turned, np.array([1.0, -2.0])),
                               [[1, 1], [1, 1 + 0.4 + 0.6], [1, 1 + 0.4 + 1.6]], atol=1e-6)
    w = box_waypoints(dataclasses.replace(box, yaw=np.pi / 4), np.array([-2.0, 0.0]))
    assert w[1, 0] == pytest.approx(2.2 / (2 * np.sqrt(2)) + 0.6, abs=1e-6)
    with pytest.raises(ValueError, match="box centre"):
        box_waypoints(box, np.array([0.0, 0.0]))


def test_the_runtime_facts_equal_the_model():
    m = mujoco.MjModel.from_xml_path(go2.model_path())
    ids = go2.lookup_ids(m)
    np.testing.assert_array_equal(go2.JOINT_RANGE, ids.joint_range)
    np.testing.assert_array_equal(go2.LIDAR_OFFSET, m.site_pos[ids.lidar_site])
    lo, hi = go2.JOINT_RANGE[:, 0], go2.JOINT_RANGE[:, 1]
    assert ((go2.Q_LIE > lo) & (go2.Q_LIE < hi)).all()


def test_controller_run_sends_damping_when_interrupted(params):
    """Ctrl-C inside the policy step: the last command is damping (kp 0, kd 8), not the
    policy target at kp 20 (issue 37)."""
    robot = MujocoRobot(BOX)
    robot.reset(START_XY, 0.0)
    n = {"i": 0}

    def policy(obs):
        n["i"] += 1
        if n["i"] == 3:
            raise KeyboardInterrupt
        return np.zeros(12, np.float32)

    ctl = Controller(policy, robot, SimPoseSource(robot), MocapHeightMap(BOX),
                     WaypointCommander(np.array([[0, 0], [1, 0], [2, 0]]), 0.5), params)
    with pytest.raises(KeyboardInterrupt):
        ctl.run(1.0)
    assert robot.command.damping and (robot.command.kd == 8.0).all()


def test_the_log_reader_skips_a_torn_last_line_and_names_a_bad_one(tmp_path):
    """A session killed while writing leaves a torn last line: read as if it were not there;
    a bad line elsewhere is one ValueError naming the file and the line."""
    log = DeployLog(tmp_path / "deploy.jsonl", {"robot": "sim"})
    log.write("step", t=0.0, phase="RUN")
    log.close()
    path = tmp_path / "deploy.jsonl"
    good = path.read_text()
    path.write_text(good + '{"kind": "st')
    rec = read_deploy_log(path)
    assert rec.header["robot"] == "sim" and rec.phases == ["RUN"]
    path.write_text(good + '{"kind": "st\n[1]\n')
    with pytest.raises(ValueError, match=r"deploy.jsonl: line 3 is not valid JSON"):
        read_deploy_log(path)
    path.write_text(good + "[1]\n")
    with pytest.raises(ValueError, match=r"deploy.jsonl: line 3 is not a JSON object"):
        read_deploy_log(path)


# --- the command line ----------------------------------------------------------------------
POLICY = ROOT / "policies" / "climb-dr_rp"


def test_parkour_deploy_sim_climbs_the_box_and_plots(tmp_path, capsys):
    """The shipped policy through ``parkour deploy --sim`` on a 0.10 m box (its success rate
    there is 0.93): every waypoint reached, exit 0, the log written; ``parkour plot`` of it."""
    out = tmp_path / "session"
    code = cli_main(["deploy", str(POLICY), "--sim", "--box", "0", "0", "0.8", "1.4", "0.1",
                     "0", "--auto-start-s", "0", "--out", str(out), "--stand-s", "2"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "all 3 waypoints reached" in text and f"log: {out}" in text
    rec = read_deploy_log(out)
    assert rec.header["robot"] == "sim" and rec.summary["exit_code"] == 0
    run = np.array(rec.phases) == "RUN"
    assert rec.steps["waypoint"][run].max() == 3 and run.sum() < 14 / 0.02
    assert cli_main(["plot", str(out)]) == 0
    png = out / "deploy.png"
    assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("args, message", [
    (["nowhere", "--sim"], "no ONNX policy at nowhere"),
    ([str(POLICY), "--network-interface", "no-such-if0"], "network interface 'no-such-if0'"),
    ([str(POLICY), "--sim", "--network-interface", "lo"], "exactly one of"),
    ([str(POLICY), "--sim", "--box", "0", "0", "0", "1", "1", "0"], "positive sizes"),
    ([str(POLICY), "--sim", "--run-s", "0"], "run_s must be > 0"),
    ([str(POLICY), "--sim", "--frozen-ms", "400"], "lost_ms must exceed"),
])
def test_bad_deploy_arguments_give_one_line(args, message, capsys):
    box = [] if "--box" in args else ["--box", "0", "0", "0.8", "1.4", "0.1", "0"]
    assert cli_main(["deploy", *args, *box]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and message in err, err
