"""The safety rules of parkour.deploy.monitor one by one, on hand-made poses and states, the
remote's button bits, and the deploy runtime importing with JAX / flax / optax / orbax /
MuJoCo blocked."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from parkour.deploy.interfaces import Pose, RobotState
from parkour.deploy.monitor import Response, SafetyConfig, SafetyMonitor
from parkour.deploy.operator import ESTOP, START, RemoteButtons, remote_buttons
from tests.cli.test_base_install import TRAINING_STACK, absent

ROOT = Path(__file__).resolve().parents[2]
Q = np.array([1.0, 0, 0, 0], np.float32)


def _pose(x=0.0, t=0.0, frame=None):
    return Pose(np.array([x, 0.0, 0.28], np.float32), Q, time=t, frame_id=frame)


def _state(**kw):
    base = dict(q=np.zeros(12, np.float32), qd=np.zeros(12, np.float32),
                gyro=np.zeros(3, np.float32), quat=Q, gravity=np.array([0, 0, -1.0], np.float32))
    return RobotState(**{**base, **kw})


def test_a_frozen_frame_id_holds_then_damps():
    """frame 7 arrives at t = 0 and is sent again and again (new time stamps, same id): fine
    up to 50 ms, hold after, damp after 300 ms; a new id clears it."""
    m = SafetyMonitor()
    assert m.check_pose(_pose(frame=7, t=0.0), 0.0) is None
    assert m.check_pose(_pose(frame=7, t=0.04), 0.04) is None
    f = m.check_pose(_pose(frame=7, t=0.06), 0.06)
    assert (f.rule, f.response) == ("mocap_frozen", Response.HOLD) and "60 ms" in f.message
    f = m.check_pose(_pose(frame=7, t=0.31), 0.31)
    assert (f.rule, f.response) == ("mocap_lost", Response.DAMP) and "310 ms" in f.message
    assert m.check_pose(_pose(frame=8, t=0.32), 0.32) is None
    assert m.pose_age_s(0.35) == pytest.approx(0.03)


def test_without_a_frame_id_the_time_stamp_decides():
    m = SafetyMonitor()
    assert m.check_pose(_pose(t=1.0), 0.0) is None
    assert m.check_pose(_pose(t=1.0), 0.06).rule == "mocap_frozen"  # same stamp
    assert m.check_pose(_pose(t=1.02), 0.07) is None  # a new stamp is a new frame


def test_a_source_that_raises_is_a_mocap_loss():
    m = SafetyMonitor()
    assert m.check_pose(None, 0.0, "no pose received yet").rule == "mocap_lost"  # never one
    m.check_pose(_pose(t=0.0), 0.0)
    f = m.check_pose(None, 0.1, "tracking lost")
    assert f.response is Response.HOLD and "tracking lost" in f.message
    m.check_pose(_pose(t=0.2), 0.2)
    f = m.check_pose(None, 0.21, "a bad packet")  # fresh a moment ago: still no pose to use
    assert (f.rule, f.response) == ("mocap_frozen", Response.HOLD) and "a bad packet" in f.message


def test_a_pose_jump_damps():
    m = SafetyMonitor(SafetyConfig(jump_m=0.15, max_speed_mps=0.0))
    m.check_pose(_pose(0.0, t=0.0), 0.0)
    assert m.check_pose(_pose(0.14, t=0.01), 0.01) is None
    f = m.check_pose(_pose(0.34, t=0.02), 0.02)
    assert (f.rule, f.response) == ("pose_jump", Response.DAMP) and "0.200 m" in f.message


def test_after_a_gap_the_jump_limit_grows_with_the_speed():
    """jump_m 0.15 + 2 m/s: 10 ms after the last fresh frame 0.17 m, after a 200 ms loss
    0.55 m. A trunk at 1 m/s that comes back after 200 ms (0.2 m away) is no jump."""
    m = SafetyMonitor(SafetyConfig(jump_m=0.15, max_speed_mps=2.0))
    m.check_pose(_pose(0.0, frame=1), 0.0)
    f = m.check_pose(_pose(0.18, frame=2), 0.01)
    assert f.rule == "pose_jump" and "> 0.170 m" in f.message
    m = SafetyMonitor(SafetyConfig(jump_m=0.15, max_speed_mps=2.0))
    m.check_pose(_pose(0.0, frame=1), 0.0)
    assert m.check_pose(_pose(0.0, frame=1), 0.1).rule == "mocap_frozen"
    assert m.check_pose(_pose(0.2, frame=2), 0.2) is None
    assert m.check_pose(_pose(0.76, frame=3), 0.4).rule == "pose_jump"  # > 0.15 + 0.4


@pytest.mark.parametrize("field, value", [("position", [np.nan, 0, 0.28]),
                                          ("position", [0, np.inf, 0.28]),
                                          ("quat", [np.nan, 0, 0, 1])])
def test_a_non_finite_pose_damps(field, value):
    pose = Pose(**{"position": np.array([0, 0, 0.28], np.float32), "quat": Q,
                   field: np.array(value, np.float32)})
    f = SafetyMonitor().check_pose(pose, 0.0)
    assert (f.rule, f.response) == ("pose_nonfinite", Response.DAMP)


def test_state_rules():
    m = SafetyMonitor(SafetyConfig(tilt_limit=1.0))
    assert m.check_state(_state()) is None
    assert m.check_state(_state(qd=np.full(12, np.nan, np.float32))).rule == "state_nonfinite"
    g = np.array([np.sin(1.1), 0, -np.cos(1.1)], np.float32)  # tilted 1.1 rad
    f = m.check_state(_state(gravity=g))
    assert (f.rule, f.response) == ("tilt", Response.DAMP) and "1.10 rad" in f.message
    g = np.array([np.sin(0.9), 0, -np.cos(0.9)], np.float32)
    assert m.check_state(_state(gravity=g)) is None


def test_observation_and_action_rules():
    m = SafetyMonitor()
    obs = np.zeros(829, np.float32)
    assert m.check_observation(obs) is None
    obs[100] = np.inf
    f = m.check_observation(obs)
    assert f.rule == "obs_nonfinite" and "first 100" in f.message
    assert m.check_action(np.zeros(12)) is None
    assert m.check_action(np.array([0.0] * 11 + [np.nan])).rule == "action_nonfinite"


def test_overruns_are_counted_and_a_run_of_them_damps():
    m = SafetyMonitor(SafetyConfig(max_overruns=3))
    assert [m.check_timing(x) for x in (True, True, False, True, True)] == [None] * 5
    assert (m.overruns, m.overruns_in_a_row) == (4, 2)
    f = m.check_timing(True)
    assert (f.rule, f.response) == ("overruns", Response.DAMP)
    assert "3 loop overruns in a row (5 in all)" in f.message


def test_safety_config_rejects_bad_thresholds():
    with pytest.raises(ValueError, match="lost_ms"):
        SafetyConfig(frozen_ms=100.0, lost_ms=50.0)
    with pytest.raises(ValueError, match="max_overruns"):
        SafetyConfig(max_overruns=0)
    with pytest.raises(ValueError, match="jump_m"):
        SafetyConfig(jump_m=float("nan"))


def _remote(*buttons):
    bits = {"start": 2, "select": 3, "A": 8}
    keys = sum(1 << bits[b] for b in buttons)
    return bytes([0, 0]) + keys.to_bytes(2, "little") + bytes(36)


def test_remote_buttons():
    """Bytes 2-3 of wireless_remote, little endian: start = bit 2, select = bit 3, A = bit 8."""
    assert remote_buttons(_remote("A")) == {"A"}
    assert remote_buttons(bytes([0, 0, 0b1100, 0x01]) + bytes(36)) == {"start", "select", "A"}
    assert remote_buttons(b"") == set()
    seq = iter([_remote("start"), _remote(), _remote("start"), _remote("start"),
                _remote("select"), _remote("select")])
    r = RemoteButtons(lambda: next(seq))
    # start held at launch is no press; a press is the edge; select holds the e-stop
    assert [r.poll() for _ in range(6)] == [set(), set(), {START}, set(), {ESTOP}, {ESTOP}]


def test_the_deploy_runtime_and_command_run_with_jax_and_mujoco_blocked(tmp_path):
    """A fresh interpreter that refuses jax / flax / optax / orbax / mujoco imports every
    deploy module and runs ``parkour deploy`` up to the network check (policy loaded with
    onnxruntime, the sidecar read): one error line, exit code 2."""
    import pkgutil

    import parkour.deploy

    mods = [f"parkour.deploy.{m.name}" for m in pkgutil.iter_modules(parkour.deploy.__path__)]
    assert {"parkour.deploy.session", "parkour.deploy.monitor"} <= set(mods)
    code = absent(*TRAINING_STACK) + "".join(f"import {m}\n" for m in mods) + (
        "from parkour.deploy.controller import ControlParams; ControlParams.default()\n"
        "from parkour.cli import main\n"
        f"sys.exit(main(['deploy', {str(ROOT / 'policies' / 'climb-dr_rp')!r}, "
        "'--network-interface', 'no-such-if0', '--box', '0', '0', '0.8', '1.4', '0.1', '0']))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        out.stderr.strip()] and "network interface 'no-such-if0' does not exist" in out.stderr
