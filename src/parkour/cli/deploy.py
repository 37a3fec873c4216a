"""``parkour deploy``: an exported policy on the Go2 (or the simulated Go2 with ``--sim``),
through the state machine of :mod:`parkour.deploy.session`. Imports no JAX: the robot's
computer needs only ``pip install 'curriculum-parkour[deploy]'``."""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any, Literal

import tyro

from parkour.common import runs as run_files
from parkour.common.cliargs import parse as parse_cli
from parkour.common.versions import missing_extra
from parkour.deploy.controller import ControlParams
from parkour.deploy.interfaces import BoxPose, PoseSource
from parkour.deploy.log import DeployLog
from parkour.deploy.monitor import SafetyConfig
from parkour.deploy.observation import MocapBox, MocapHeightMap
from parkour.deploy.operator import AnyInput, AutoStart, KeyboardInput, OperatorInput
from parkour.deploy.session import DeploySession, RobotSide, SessionConfig


@dataclasses.dataclass(frozen=True)
class DeployArgs:
    policy: tyro.conf.Positional[str]
    """policy.onnx or the folder holding it (with its policy.onnx.json)."""
    box: tuple[float, float, float, float, float, float] | None = None
    """CX CY SX SY SZ YAW: the box's footprint centre (m, mocap world frame), full sizes (m)
    and yaw (rad). Needed unless --box-body gives the box from the motion capture."""
    network_interface: str | None = None
    """The network interface wired to the Go2 (e.g. enp3s0); not with --sim."""
    robot_body: str = "Go2"
    """The robot's rigid body in Motive: its name (the asset list) or its streaming id."""
    box_body: str | None = None
    """The box's rigid body in Motive (name or id; pivot at the footprint centre, on the
    floor): its centre and yaw are read at START; give its sizes with --box-size."""
    box_size: tuple[float, float, float] | None = None
    """SX SY SZ: the tracked box's full sizes (m), SX along the rigid body's x axis."""
    natnet_server: str = "127.0.0.1"
    """Motive's address (its streaming "Local Interface")."""
    natnet_local: str = "0.0.0.0"
    """This computer's address on the motion-capture network (0.0.0.0: any)."""
    natnet_multicast: str | None = None
    """Motive's multicast group (e.g. 239.255.42.99); unset: unicast."""
    natnet_port: int = 1510
    """Motive's command port (frames come back on it in unicast)."""
    natnet_data_port: int = 1511
    """Motive's data port (multicast)."""
    up_axis: Literal["z", "y"] = "z"
    """Motive's streaming "Up Axis" (y: turned into z up here)."""
    natnet_timeout_s: float = 2.0
    """Longest wait for Motive's answer to the connect request."""
    dry_run: bool = False
    """Run every state and compute every command, send nothing (sport mode left as it is)."""
    sim: bool = False
    """The plain-MuJoCo Go2 instead of the real one (ground-truth pose as the mocap)."""
    sim_start: tuple[float, float] | None = None
    """--sim: the robot's start xy (default 1.2 m before the box's -x face, facing it)."""
    pose_file: str | None = None
    """Replay a recorded pose file (JSON / CSV, parkour.deploy.pose) instead of live motion
    capture: dry runs on the robot's computer."""
    auto_start_s: float | None = None
    """Press START by itself this many seconds after the stand-up began (acted on once
    standing; rehearsals without a button)."""
    out: str | None = None
    """Folder of the log (default: POLICY's folder / deploy / <date-time>)."""
    domain_id: int = 0
    """DDS domain of the Go2 (0)."""
    v_target: float = 0.5
    run_s: float = 14.0
    stand_s: float = 3.0
    damp_hold_s: float = 2.0
    frozen_ms: float = SafetyConfig.frozen_ms
    lost_ms: float = SafetyConfig.lost_ms
    jump_m: float = SafetyConfig.jump_m
    max_speed_mps: float = SafetyConfig.max_speed_mps
    max_overruns: int = SafetyConfig.max_overruns


def deploy_main(argv: list[str]) -> int:
    """Run an exported policy on the Go2: bring-up, the policy, lie-down, e-stop."""
    a = parse_cli(DeployArgs, args=argv, prog="parkour deploy",
                  description="Stand the Go2 up, run the policy over the box, lie it down.")
    try:
        session = build_session(a)
    except (ValueError, FileNotFoundError, ImportError, TimeoutError, OSError) as err:
        # ExportError and NatNetError are ValueErrors
        if isinstance(err, ModuleNotFoundError) and missing_extra("deploy", err):
            raise  # an extra not installed: parkour.cli.main names it and the pip command
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    try:
        return session.run()
    finally:
        session.side.close()
        session.log.close()
        print(f"log: {session.log.path}", flush=True)


def build_session(a: DeployArgs) -> DeploySession:
    """Check the arguments, load the policy, wire the robot side and the log."""
    from parkour.export.loader import load_onnx_policy

    _check_box_args(a)
    if a.sim == (a.network_interface is not None):
        raise ValueError("give exactly one of --network-interface IF (the Go2) and --sim")
    if a.sim and a.box_body is not None:
        raise ValueError("--box-body needs the motion capture: not with --sim (give --box)")
    cfg = SessionConfig(dry_run=a.dry_run, v_target=a.v_target, run_s=a.run_s,
                        stand_s=a.stand_s, damp_hold_s=a.damp_hold_s, safety=SafetyConfig(
                            frozen_ms=a.frozen_ms, lost_ms=a.lost_ms, jump_m=a.jump_m,
                            max_speed_mps=a.max_speed_mps,
                            max_overruns=a.max_overruns))
    policy = load_onnx_policy(a.policy)
    params = ControlParams.from_sidecar(policy.meta)
    box = None if a.box is None else BoxPose((a.box[0], a.box[1]), (a.box[2], a.box[3],
                                                                  a.box[4]), a.box[5])
    side = _sim_side(a, box, params) if a.sim else _go2_side(a, box, params, cfg.safety)
    log = DeployLog(_log_path(a, Path(policy.path)), {
        "policy": str(policy.path), "sha256": policy.meta.get("sha256"),
        "robot": "sim" if a.sim else f"go2 on {a.network_interface}",
        "args": dataclasses.asdict(a), "control_dt": params.control_dt})
    return DeploySession(policy, params, side, cfg, log)


def _check_box_args(a: DeployArgs) -> None:
    """Exactly one box: --box, or --box-body with --box-size."""
    if (a.box is None) == (a.box_body is None):
        raise ValueError("give the box: --box CX CY SX SY SZ YAW (its footprint centre, full "
                         "sizes and yaw in the mocap frame) or --box-body NAME --box-size SX "
                         "SY SZ (tracked by the motion capture), one of the two")
    if (a.box_body is None) != (a.box_size is None):
        raise ValueError("--box-body and --box-size go together")
    values = list(a.box or a.box_size or ())
    sizes = values[2:5] if a.box is not None else values
    if not all(math.isfinite(x) for x in values) or min(sizes) <= 0:
        raise ValueError(f"--box / --box-size need finite values and positive sizes, got "
                         f"{values}")


def _log_path(a: DeployArgs, policy_path: Path) -> Path:
    out = Path(a.out) if a.out else (policy_path.parent / run_files.DEPLOY_DIR
                                     / time.strftime("%Y%m%d-%H%M%S"))
    return out / run_files.DEPLOY_LOG


def _operator(a: DeployArgs, clock: Any, extra: list[OperatorInput]) -> OperatorInput:
    inputs: list[OperatorInput] = [*extra, KeyboardInput()]
    if a.auto_start_s is not None:
        inputs.append(AutoStart(a.auto_start_s, clock))
    return AnyInput(inputs)


def _pose_file(a: DeployArgs) -> PoseSource | None:
    from parkour.deploy.pose import RecordedPoseSource

    return None if a.pose_file is None else RecordedPoseSource.from_file(a.pose_file)


def _sim_side(a: DeployArgs, box: BoxPose | None, params: ControlParams) -> RobotSide:
    import numpy as np

    from parkour.sim2sim.bringup import lying_robot, sim_side

    assert box is not None  # --sim takes --box (_check_box_args, build_session)

    start = a.sim_start or (box.center[0] - box.size[0] / 2 - 1.2, box.center[1])
    yaw = float(np.arctan2(box.center[1] - start[1], box.center[0] - start[0]))
    robot = lying_robot(box, start, yaw, params)
    clock = lambda: float(robot.data.time)
    return sim_side(robot, box, params, _operator(a, clock, []), _pose_file(a))


def _go2_side(a: DeployArgs, box: BoxPose | None, params: ControlParams,
              safety: SafetyConfig) -> RobotSide:
    """The real Go2: DDS on ``--network-interface``, the remote's buttons, MotionSwitcher; the
    poses from Motive (NatNet) or ``--pose-file``."""
    from parkour.deploy.dds import Go2DdsRobot, UnitreeSdkTransport, require_sdk
    from parkour.deploy.operator import RemoteButtons, UnitreeMotionSwitcher

    iface = str(a.network_interface)
    check_interface(iface)
    require_sdk()
    closers: list[Any] = []
    recorded = _pose_file(a)
    if recorded is not None:
        if box is None:
            raise ValueError("--pose-file replays the robot's pose only: give the box with --box")
        pose: PoseSource = recorded
    else:
        pose, tracked = live_mocap(a, safety, closers)
    holder: dict[str, UnitreeSdkTransport] = {}

    def connect() -> Go2DdsRobot:
        holder["t"] = UnitreeSdkTransport(iface, a.domain_id)
        closers.append(holder["t"])
        return Go2DdsRobot.for_params(holder["t"], params)

    def remote() -> bytes | None:
        msg = holder["t"].read() if "t" in holder else None
        return None if msg is None else msg.wireless_remote

    args: dict[str, Any] = {"size": params.map_size, "spacing": params.map_spacing,
            "relative_to_trunk": params.map_relative_to_trunk,
            "lidar_offset": params.lidar_offset}
    if box is not None:
        hmap: Any = MocapHeightMap(box, **args)
        known = box
        box_of: Any = lambda: known
    else:
        assert a.box_size is not None and tracked is not None
        mbox = MocapBox(tracked, a.box_size, args)
        hmap, box_of = mbox.height_map, mbox.read
    def close() -> None:
        for c in closers:
            c.close()

    return RobotSide(connect, pose, hmap, box_of,
                     _operator(a, time.monotonic, [RemoteButtons(remote)]),
                     UnitreeMotionSwitcher(), close=close)


def check_interface(name: str, root: Path = Path("/sys/class/net")) -> None:
    """ValueError naming the interfaces there are when ``name`` is not one (Linux)."""
    if not root.is_dir() or (root / name).exists():
        return
    have = sorted(p.name for p in root.iterdir())
    raise ValueError(f"network interface {name!r} does not exist (this computer has: "
                     f"{', '.join(have)})")


def _body(name: str) -> str | int:
    """A rigid body given on the command line: digits are its streaming id, else its name."""
    return int(name) if name.isdigit() else name


def live_mocap(a: DeployArgs, safety: SafetyConfig, closers: list[Any]
               ) -> tuple[PoseSource, PoseSource | None]:
    """Motive's NatNet stream (:mod:`parkour.deploy.natnet`): the robot's pose source and the
    box's (None without --box-body). Each source raises once its body's latest frame is older
    than ``--frozen-ms`` (the monitor then holds, and damps past ``--lost-ms``). A silent
    Motive, an old NatNet or an unknown rigid body is one ValueError / TimeoutError line."""
    from parkour.deploy.natnet import NatNetClient, NatNetConfig

    client = NatNetClient(NatNetConfig(
        server_ip=a.natnet_server, local_ip=a.natnet_local, command_port=a.natnet_port,
        data_port=a.natnet_data_port, multicast_group=a.natnet_multicast, up_axis=a.up_axis,
        connect_timeout_s=a.natnet_timeout_s))
    try:
        server = client.connect()
    except OSError as err:  # TimeoutError included: its message says what to check
        client.close()
        if isinstance(err, TimeoutError):
            raise
        raise ValueError(f"NatNet on {a.natnet_local} to {a.natnet_server}:{a.natnet_port}: "
                         f"{err}") from None
    closers.append(client)
    max_age = safety.frozen_ms / 1e3
    try:
        robot = client.pose_source(_body(a.robot_body), max_age)
        box = None if a.box_body is None else client.pose_source(_body(a.box_body), max_age)
    except KeyError as err:
        client.close()
        raise ValueError(f"--robot-body / --box-body: {err.args[0]}") from None
    names = ", ".join(f"{n!r} (id {i})" for n, i in sorted(client.names.items()))
    v = server.natnet_version
    print(f"natnet: {server.app_name} {'.'.join(map(str, server.app_version[:2]))} (NatNet "
          f"{v[0]}.{v[1]}) at {a.natnet_server}, up axis {a.up_axis}; rigid bodies: "
          f"{names or 'none'}", flush=True)
    return robot, box
