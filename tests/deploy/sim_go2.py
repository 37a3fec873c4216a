"""A simulated Go2 on DDS, as Unitree's unitree_mujoco bridge runs one: MuJoCo C physics (the
sim2sim robot, ``parkour.sim2sim.robot.MujocoRobot``) that publishes ``rt/lowstate`` and applies
``rt/lowcmd`` (PD at every 0.005 s physics step: tau = kp (q* - q) + kd (dq* - dq) + tau_ff,
clipped at the torque limits), in real time, plus a NatNet server (tests/deploy/natnet_spec.py)
that streams the trunk and the box as rigid bodies "Go2" (id 1) and "box" (id 2) at 100 Hz.

A command whose crc is wrong (checked with the SDK's own CRC) is counted and dropped, as the
Go2 drops it. The physics starts
with the first valid command (until then the robot hangs in its start pose, the state stream
already running). ``--lying``: the robot starts lying (go2.Q_LIE, settled on the floor), as
before a stand-up. ``--sport-mode``: a sport mode is active, as on a Go2 that was just
switched on: the ``motion_switcher`` RPC service answers CheckMode / ReleaseMode (what
``parkour deploy`` calls through the SDK's MotionSwitcherClient) and low-level commands are
ignored (counted) until it is released. ``--natnet-fault nan|freeze|kill`` spoils the robot's
NatNet stream ``--fault-after-s`` after the first command (NaN positions, the same frame
re-sent, no frames at all).

Run as ``python -m tests.deploy.sim_go2 --domain D --out summary.json``; it prints
``natnet_port=P`` once ready, stops after ``--max-s`` seconds of wall time or on SIGTERM,
and then writes its summary (commands, bad crc, sport mode, trunk height, tilt and furthest
x, the last command received, our joint order) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from parkour.deploy.geometry import projected_gravity, tilt_angle
from parkour.deploy.interfaces import BoxPose, JointCommand
from parkour.robot import go2
from parkour.sim2sim.robot import MujocoRobot
from tests.deploy import natnet_spec as spec

PHYSICS_DT = 0.005
MOTORS = ("FR_hip", "FR_thigh", "FR_calf", "FL_hip", "FL_thigh", "FL_calf",
          "RR_hip", "RR_thigh", "RR_calf", "RL_hip", "RL_thigh", "RL_calf")
"""The Go2's motor slots 0-11 (Unitree's order), spelled out here independently of
``parkour.deploy.dds``."""
OURS = np.array([go2.JOINT_NAMES.index(f"{m}_joint") for m in MOTORS])
"""OURS[slot] = the index of that motor's joint in the model's (our) order."""


def from_slots(x: np.ndarray) -> np.ndarray:
    out = np.empty(12, np.float32)
    out[OURS] = x
    return out


def to_slots(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, np.float32)[OURS]


class _Commands:
    """The latest valid ``rt/lowcmd`` (the SDK's reader thread writes, the loop reads)."""

    def __init__(self, crc: Callable[[Any], int], sport_mode: str = "") -> None:
        self.crc = crc
        self.lock = threading.Lock()
        self.latest: JointCommand | None = None
        self.received = self.bad_crc = self.ignored_in_sport = self.damping = 0
        self.sport_mode = sport_mode  # "": released (low-level commands act)
        self.first_at: float | None = None  # time.monotonic() of the first command applied

    def on_cmd(self, msg: Any) -> None:
        if msg.crc != self.crc(msg):
            self.bad_crc += 1
            return
        if self.sport_mode:
            self.ignored_in_sport += 1
            return
        m = [msg.motor_cmd[i] for i in range(12)]
        f = lambda k: from_slots(np.array([getattr(x, k) for x in m], np.float32))
        cmd = JointCommand(q_target=f("q"), kp=f("kp"), kd=f("kd"), qd_target=f("dq"),
                           tau_ff=f("tau"), damping=not np.any(f("kp") > 0))
        with self.lock:
            self.latest, self.received = cmd, self.received + 1
            self.damping += cmd.damping
            if self.first_at is None:
                self.first_at = time.monotonic()


def _motion_switcher(cmds: _Commands) -> Any:
    """The Go2's ``motion_switcher`` RPC service (CheckMode 1001, ReleaseMode 1003)."""
    import contextlib

    from unitree_sdk2py.rpc.server import Server

    server = Server("motion_switcher")
    server._RegistHandler(1001, lambda p: (0, json.dumps({"form": "0",
                                                          "name": cmds.sport_mode})), False)

    def release(parameter: str) -> tuple[int, str]:
        cmds.sport_mode = ""
        return 0, ""

    server._RegistHandler(1003, release, False)
    with contextlib.redirect_stdout(sys.stderr):  # the SDK prints; stdout is the handshake
        server._SetApiVersion("1.0.0.1")
        server.Start()
    return server


def _sdk_crc() -> Callable[[Any], int]:
    """The SDK's own LowCmd checksum (its compiled library, else its pure-Python _crc_py), an
    independent check of the one the transport computes."""
    import platform

    from unitree_sdk2py.utils.crc import CRC

    try:
        return CRC().Crc  # type: ignore[no-any-return]
    except OSError:  # no crc_amd64.so: the SDK's code path off Linux
        system = platform.system
        platform.system = lambda: "Darwin"
        try:
            return CRC().Crc  # type: ignore[no-any-return]
        finally:
            platform.system = system


def _low_state(factory: Any, robot: MujocoRobot, tick_ms: int) -> Any:
    s = robot.read_state()
    msg = factory()
    q, dq = to_slots(s.q), to_slots(s.qd)
    for i in range(12):
        msg.motor_state[i].q, msg.motor_state[i].dq = float(q[i]), float(dq[i])
    msg.imu_state.quaternion = [float(v) for v in robot.data.qpos[3:7]]
    msg.imu_state.gyroscope = [float(v) for v in s.gyro]
    msg.tick = tick_ms
    return msg


def _natnet_frame(robot: MujocoRobot, box: BoxPose, number: int, nan: bool = False) -> bytes:
    p = robot.data.qpos
    x = float("nan") if nan else float(p[0])
    body = spec.Body(1, (x, float(p[1]), float(p[2])),
                     (float(p[4]), float(p[5]), float(p[6]), float(p[3])))
    half = box.yaw / 2
    box_body = spec.Body(2, (box.center[0], box.center[1], 0.0),
                         (0.0, 0.0, float(np.sin(half)), float(np.cos(half))))
    return spec.frame(spec.Frame(number, [body, box_body], timestamp=number / 100,
                                 extras=False), (4, 1))


def _loop(args: argparse.Namespace, robot: MujocoRobot, box: BoxPose, cmds: _Commands,
          pub: Any, factory: Any, motive: spec.FakeMotive, stop: threading.Event
          ) -> dict[str, Any]:
    t0 = time.monotonic()
    steps = frames = loops = 0
    min_z, max_tilt, max_x = np.inf, 0.0, -np.inf
    while not stop.is_set() and time.monotonic() - t0 < args.max_s:
        with cmds.lock:
            cmd = cmds.latest
        if cmd is not None:
            robot.send_command(cmd)
            robot.step_time(PHYSICS_DT)
            steps += 1
        if cmd is not None and not cmd.damping and (
                time.monotonic() - (cmds.first_at or 0.0) > args.stand_grace_s):
            min_z = min(min_z, float(robot.data.qpos[2]))  # position-controlled, stood up
            max_tilt = max(max_tilt, tilt_angle(projected_gravity(robot.data.qpos[3:7])))
        tick = int((time.monotonic() - t0) * 1000)
        pub.Write(_low_state(factory, robot, tick))
        loops += 1
        max_x = max(max_x, float(robot.data.qpos[0]))
        fault = args.natnet_fault if cmds.first_at is not None and (
            time.monotonic() - cmds.first_at > args.fault_after_s) else "none"
        if motive.client is not None and loops % 2 == 0 and fault != "kill":
            frames += fault != "freeze"
            motive.send(_natnet_frame(robot, box, frames, nan=fault == "nan"))
        next_t = t0 + (int((time.monotonic() - t0) / PHYSICS_DT) + 1) * PHYSICS_DT
        time.sleep(max(0.0, next_t - time.monotonic()))
    last = cmds.latest
    return {"commands": cmds.received, "bad_crc": cmds.bad_crc, "physics_steps": steps,
            "ignored_in_sport": cmds.ignored_in_sport, "sport_mode": cmds.sport_mode,
            "damping_commands": cmds.damping, "max_trunk_x": max_x,
            "natnet_frames": frames, "min_trunk_z": float(min_z), "max_tilt": max_tilt,
            "trunk_xyz": [float(v) for v in robot.data.qpos[:3]],
            "last_command": None if last is None else {
                "q_target": [float(v) for v in last.q_target], "kp": [float(v) for v in last.kp],
                "kd": [float(v) for v in last.kd]}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim_go2")
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--max-s", type=float, default=30.0)
    ap.add_argument("--box", type=float, nargs=4, default=(0.0, 0.0, 0.8, 1.4),
                    metavar=("CX", "CY", "SX", "SY"))
    ap.add_argument("--height", type=float, default=0.10)
    ap.add_argument("--start", type=float, nargs=3, default=(-1.6, 0.0, 0.0),
                    metavar=("X", "Y", "YAW"))
    ap.add_argument("--lying", action="store_true")
    ap.add_argument("--sport-mode", action="store_true")
    ap.add_argument("--natnet-fault", choices=("none", "nan", "freeze", "kill"),
                    default="none")
    ap.add_argument("--fault-after-s", type=float, default=0.0)
    ap.add_argument("--stand-grace-s", type=float, default=0.0,
                    help="min_trunk_z counts from this long after the first command")
    args = ap.parse_args(argv)
    from unitree_sdk2py.core.channel import (
        ChannelFactoryInitialize,
        ChannelPublisher,
        ChannelSubscriber,
    )
    from unitree_sdk2py.idl.default import unitree_go_msg_dds__LowState_
    from unitree_sdk2py.idl.unitree_go.msg.dds_ import LowCmd_, LowState_

    ChannelFactoryInitialize(args.domain, "lo")
    box = BoxPose((args.box[0], args.box[1]), (args.box[2], args.box[3], args.height))
    if args.lying:
        from parkour.deploy.controller import ControlParams
        from parkour.sim2sim.bringup import lying_robot

        robot = lying_robot(box, (args.start[0], args.start[1]), args.start[2],
                            ControlParams.default())
    else:
        robot = MujocoRobot(box=box)
        robot.reset((args.start[0], args.start[1]), args.start[2])
    cmds = _Commands(_sdk_crc(), "normal" if args.sport_mode else "")
    if args.sport_mode:
        server = _motion_switcher(cmds)  # noqa: F841 (kept alive for the run)
    sub = ChannelSubscriber("rt/lowcmd", LowCmd_)
    sub.Init(cmds.on_cmd, 10)
    pub = ChannelPublisher("rt/lowstate", LowState_)
    pub.Init()
    motive = spec.FakeMotive((4, 1), {"Go2": 1, "box": 2})
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"natnet_port={motive.port}", flush=True)
    summary = _loop(args, robot, box, cmds, pub, unitree_go_msg_dds__LowState_, motive, stop)
    motive.close()
    with open(args.out, "w") as f:
        json.dump(summary, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
