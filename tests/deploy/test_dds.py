"""The Go2 DDS transport for real: the LowCmd checksum against the SDK's own, and
``UnitreeSdkTransport`` over Cyclone DDS on the loopback interface against a simulated Go2
(tests/deploy/sim_go2.py: MuJoCo C physics, rt/lowstate out, rt/lowcmd in, the trunk and box
over NatNet), closing the loop with the shipped ONNX policy."""

from __future__ import annotations

import json
import os
import platform
import select
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from parkour.deploy.dds import SDK_INDEX, SDK_INSTALL, to_low_cmd
from parkour.deploy.interfaces import JointCommand
from parkour.deploy.lowcmd import (
    LOW_CMD_BYTES,
    POS_STOP,
    crc32_mpeg2,
    fill_low_cmd,
    low_cmd_crc,
    pack_low_cmd,
    words_crc,
)

ROOT = Path(__file__).resolve().parents[2]
POLICY = ROOT / "policies" / "climb-dr_rp" / "policy.onnx"


@pytest.fixture(scope="module")
def sdk() -> Any:
    """The SDK's modules, or a one-line skip where it cannot be imported."""
    try:
        from unitree_sdk2py.idl import default
        from unitree_sdk2py.utils import crc
    except ImportError as err:
        pytest.skip(f"unitree_sdk2py cannot be imported ({err}); install: {SDK_INSTALL}")
    return default, crc


def test_crc_is_crc32_mpeg2() -> None:
    """The catalogue check value of CRC-32/MPEG-2 (poly 0x04C11DB7, init 0xFFFFFFFF, no
    reflection, no final XOR), and a word fed MSB first equals its big-endian bytes."""
    assert crc32_mpeg2(b"123456789") == 0x0376E6E7
    assert words_crc(np.array([0x31323334], np.uint32)) == crc32_mpeg2(b"1234")


def _random_msg(default: Any, seed: int) -> Any:
    rng = np.random.default_rng(seed)
    msg = default.unitree_go_msg_dds__LowCmd_()
    msg = fill_low_cmd(msg, *rng.uniform(-3, 3, (5, 12)).astype(np.float32))
    msg.wireless_remote[3], msg.led[0], msg.fan[1], msg.sn[1] = 7, 200, 9, 123456
    msg.crc = low_cmd_crc(msg)
    return msg


def _sdk_crc_py(crc: Any, msg: Any, monkeypatch: pytest.MonkeyPatch) -> tuple[list[int], int]:
    """The SDK's own packing into words and its pure-Python _crc_py (used off Linux)."""
    with monkeypatch.context() as m:
        m.setattr(platform, "system", lambda: "Darwin")  # no compiled library needed
        c = crc.CRC()
    words = c._CRC__PackLowCmd(msg)
    return words, c._crc_py(words)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_low_cmd_crc_equals_the_sdks(sdk: Any, seed: int, monkeypatch: pytest.MonkeyPatch
                                     ) -> None:
    default, crc = sdk
    msg = _random_msg(default, seed)
    words, expected = _sdk_crc_py(crc, msg, monkeypatch)
    ours = np.frombuffer(pack_low_cmd(msg), "<u4")
    assert len(pack_low_cmd(msg)) == LOW_CMD_BYTES and list(ours[:-1]) == list(words)
    assert msg.crc == expected
    try:
        compiled = crc.CRC().Crc(msg)  # the SDK's crc_amd64.so / crc_aarch64.so
    except OSError:
        return
    assert msg.crc == compiled


def test_fill_low_cmd_motor_slots(sdk: Any) -> None:
    default, _ = sdk
    q = np.arange(12, dtype=np.float32) / 10
    cmd = to_low_cmd(JointCommand(q_target=q, kp=np.full(12, 20, np.float32),
                                  kd=np.full(12, 0.5, np.float32)))
    msg = fill_low_cmd(default.unitree_go_msg_dds__LowCmd_(), cmd.q, cmd.dq, cmd.kp, cmd.kd,
                       cmd.tau)
    assert (msg.head[0], msg.head[1], msg.level_flag) == (0xFE, 0xEF, 0xFF)
    for i in range(12):  # our joint i sits in SDK slot SDK_INDEX[i]
        mc = msg.motor_cmd[int(SDK_INDEX[i])]
        assert mc.mode == 1 and mc.q == pytest.approx(q[i]) and mc.kp == 20
    assert all(msg.motor_cmd[i].mode == 0 and msg.motor_cmd[i].q == POS_STOP
               for i in range(12, 20))


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT / "src"), str(ROOT),
                                         env.get("PYTHONPATH", "")])
    return env


def test_wrong_network_interface_is_one_line(sdk: Any) -> None:
    code = ("from parkour.deploy.dds import UnitreeSdkTransport\n"
            "try:\n    UnitreeSdkTransport('nosuchif0', 7)\n"
            "except RuntimeError as e:\n    print('ERR', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=_env(), timeout=60, cwd=ROOT)
    line = [x for x in out.stdout.splitlines() if x.startswith("ERR")]
    assert line and "cannot start DDS on network interface 'nosuchif0'" in line[0], out


def _start_sim(tmp: Path, domain: int, *extra: str) -> tuple[subprocess.Popen[str], int]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.deploy.sim_go2", "--domain", str(domain), "--out",
         str(tmp / "sim.json"), "--max-s", "40", *extra],
        cwd=ROOT, env=_env(), stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 60)
    line = proc.stdout.readline() if ready else ""
    if not line.startswith("natnet_port="):
        proc.kill()
        pytest.fail(f"the simulated Go2 did not start: {line!r}")
    return proc, int(line.split("=")[1])


def _stop_sim(proc: subprocess.Popen[str], tmp: Path) -> dict[str, Any]:
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the simulated Go2 did not stop")
    return dict(json.loads((tmp / "sim.json").read_text()))


def _controller(transport: Any, natnet_port: int) -> Any:
    from parkour.deploy.controller import Controller, ControlParams
    from parkour.deploy.dds import Go2DdsRobot
    from parkour.deploy.interfaces import BoxPose
    from parkour.deploy.natnet import NatNetClient, NatNetConfig
    from parkour.deploy.observation import MocapHeightMap, WaypointCommander
    from parkour.export import load_onnx_policy

    policy = load_onnx_policy(POLICY)
    params = ControlParams.from_sidecar(policy.meta)
    robot = Go2DdsRobot.for_params(transport, params, state_timeout_s=15.0)
    robot.read_state()  # waits for the first rt/lowstate (DDS discovery)
    client = NatNetClient(NatNetConfig(command_port=natnet_port, connect_timeout_s=10.0))
    client.connect()
    t0 = time.monotonic()
    while client.latest(1) is None or client.latest(2) is None:  # the first NatNet frame
        assert time.monotonic() - t0 < 5.0, "no NatNet frame from the simulated Go2"
        time.sleep(0.01)
    box = BoxPose((0.0, 0.0), (0.8, 1.4, 0.10))
    hmap = MocapHeightMap(box, params.map_size, params.map_spacing,
                          params.map_relative_to_trunk, params.lidar_offset,
                          box_source=client.pose_source("box", 0.2))
    wps = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], np.float32)
    ctl = Controller(policy, robot, client.pose_source("Go2", 0.1), hmap,
                     WaypointCommander(wps, 0.6), params)
    return ctl, client


@pytest.mark.slow
def test_policy_over_dds_on_loopback_against_a_simulated_go2(sdk: Any, tmp_path: Path
                                                              ) -> None:
    """0.6 s of the climb policy at 50 Hz over real DDS (rt/lowstate in, rt/lowcmd out, on lo)
    and NatNet (UDP on 127.0.0.1), then the damping command; the simulated Go2 checks every
    command's crc, stays up, and its last command is the damping one, bit for bit."""
    from parkour.deploy.dds import UnitreeSdkTransport
    from parkour.deploy.safety import damping_command

    domain = 100 + os.getpid() % 100
    proc, port = _start_sim(tmp_path, domain)
    try:
        transport = UnitreeSdkTransport("lo", domain_id=domain)
        ctl, client = _controller(transport, port)
        records = []
        ctl.run(0.6, on_step=lambda r: records.append(r) is not None)
        stop = damping_command(ctl.last_state.q, 1.0)
        ctl.robot.send_command(stop)
        time.sleep(0.2)
        client.close()
        summary = _stop_sim(proc, tmp_path)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert [r.stopped for r in records] == [False] * 30, ctl.stop_reason
    assert summary["bad_crc"] == 0 and summary["commands"] >= 31, summary
    assert summary["min_trunk_z"] > 0.2 and summary["max_tilt"] < 0.5, summary
    last = summary["last_command"]
    assert last["kp"] == [0.0] * 12 and last["kd"] == [1.0] * 12
    np.testing.assert_array_equal(np.float32(last["q_target"]), stop.q_target)
    assert transport.messages > 100  # rt/lowstate at 200 Hz
    print(f"loop overruns {ctl.robot.overruns} / 30, mean latency "
          f"{1e3 * np.mean([r.latency_s for r in records]):.2f} ms")
