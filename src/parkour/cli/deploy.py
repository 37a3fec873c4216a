"""``parkour deploy``: an exported policy on the Go2 (or the simulated Go2 with ``--sim``),
through the state machine of :mod:`parkour.deploy.session`. Imports no JAX: the robot's
computer needs only ``pip install 'curriculum-parkour[deploy]'``."""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import tyro

from parkour.common import runs as run_files
from parkour.common.cliargs import parse as parse_cli
from parkour.deploy.controller import ControlParams
from parkour.deploy.interfaces import BoxPose, PoseSource
from parkour.deploy.log import DeployLog
from parkour.deploy.monitor import SafetyConfig
from parkour.deploy.observation import MocapHeightMap
from parkour.deploy.operator import AnyInput, AutoStart, KeyboardInput, OperatorInput
from parkour.deploy.session import DeploySession, RobotSide, SessionConfig


@dataclasses.dataclass(frozen=True)
class DeployArgs:
    policy: tyro.conf.Positional[str]
    """policy.onnx or the folder holding it (with its policy.onnx.json)."""
    box: tuple[float, float, float, float, float, float] | None = None
    """CX CY SX SY SZ YAW: the box's footprint centre (m, mocap world frame), full sizes (m)
    and yaw (rad). Needed."""
    network_interface: str | None = None
    """The network interface wired to the Go2 (e.g. enp3s0); not with --sim."""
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
    max_overruns: int = SafetyConfig.max_overruns


def deploy_main(argv: list[str]) -> int:
    """Run an exported policy on the Go2: bring-up, the policy, lie-down, e-stop."""
    a = parse_cli(DeployArgs, args=argv, prog="parkour deploy",
                  description="Stand the Go2 up, run the policy over the box, lie it down.")
    try:
        session = build_session(a)
    except (ValueError, FileNotFoundError, ImportError) as err:  # ExportError is a ValueError
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    try:
        return session.run()
    finally:
        session.log.close()
        print(f"log: {session.log.path}", flush=True)


def build_session(a: DeployArgs) -> DeploySession:
    """Check the arguments, load the policy, wire the robot side and the log."""
    from parkour.export.loader import load_onnx_policy

    if a.box is None:
        raise ValueError("--box CX CY SX SY SZ YAW is needed (the box's footprint centre, "
                         "full sizes and yaw in the mocap frame)")
    if not all(math.isfinite(x) for x in a.box) or min(a.box[2:5]) <= 0:
        raise ValueError(f"--box needs finite values and positive sizes, got {list(a.box)}")
    if a.sim == (a.network_interface is not None):
        raise ValueError("give exactly one of --network-interface IF (the Go2) and --sim")
    cfg = SessionConfig(dry_run=a.dry_run, v_target=a.v_target, run_s=a.run_s,
                        stand_s=a.stand_s, damp_hold_s=a.damp_hold_s, safety=SafetyConfig(
                            frozen_ms=a.frozen_ms, lost_ms=a.lost_ms, jump_m=a.jump_m,
                            max_overruns=a.max_overruns))
    policy = load_onnx_policy(a.policy)
    params = ControlParams.from_sidecar(policy.meta)
    box = BoxPose((a.box[0], a.box[1]), (a.box[2], a.box[3], a.box[4]), a.box[5])
    side = _sim_side(a, box, params) if a.sim else _go2_side(a, box, params)
    log = DeployLog(_log_path(a, Path(policy.path)), {
        "policy": str(policy.path), "sha256": policy.meta.get("sha256"),
        "robot": "sim" if a.sim else f"go2 on {a.network_interface}",
        "args": dataclasses.asdict(a), "control_dt": params.control_dt})
    return DeploySession(policy, params, side, cfg, log)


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


def _sim_side(a: DeployArgs, box: BoxPose, params: ControlParams) -> RobotSide:
    import numpy as np

    from parkour.sim2sim.bringup import lying_robot, sim_side

    start = a.sim_start or (box.center[0] - box.size[0] / 2 - 1.2, box.center[1])
    yaw = float(np.arctan2(box.center[1] - start[1], box.center[0] - start[0]))
    robot = lying_robot(box, start, yaw, params)
    clock = lambda: float(robot.data.time)
    return sim_side(robot, box, params, _operator(a, clock, []), _pose_file(a))


def _go2_side(a: DeployArgs, box: BoxPose, params: ControlParams) -> RobotSide:
    """The real Go2: DDS on ``--network-interface``, the remote's buttons, MotionSwitcher."""
    from parkour.deploy.dds import Go2DdsRobot, UnitreeSdkTransport
    from parkour.deploy.operator import RemoteButtons, UnitreeMotionSwitcher

    iface = str(a.network_interface)
    check_interface(iface)
    pose = _pose_file(a) or live_mocap(a)
    holder: dict[str, UnitreeSdkTransport] = {}

    def connect() -> Go2DdsRobot:
        holder["t"] = UnitreeSdkTransport(iface, a.domain_id)
        return Go2DdsRobot.for_params(holder["t"], params)

    def remote() -> bytes | None:
        msg = holder["t"].read() if "t" in holder else None
        return None if msg is None else msg.wireless_remote

    hmap = MocapHeightMap(box, params.map_size, params.map_spacing,
                          params.map_relative_to_trunk, params.lidar_offset)
    return RobotSide(connect, pose, hmap, lambda: box,
                     _operator(a, time.monotonic, [RemoteButtons(remote)]),
                     UnitreeMotionSwitcher())


def check_interface(name: str, root: Path = Path("/sys/class/net")) -> None:
    """ValueError naming the interfaces there are when ``name`` is not one (Linux)."""
    if not root.is_dir() or (root / name).exists():
        return
    have = sorted(p.name for p in root.iterdir())
    raise ValueError(f"network interface {name!r} does not exist (this computer has: "
                     f"{', '.join(have)})")


def live_mocap(a: DeployArgs) -> PoseSource:
    """The OptiTrack (NatNet) pose source. Placeholder until the NatNet client lands (issue
    37, item 3): until then live motion capture is refused with one line."""
    raise ValueError("no live motion-capture client is installed yet (the OptiTrack NatNet "
                     "source, docs/deployment.md); use --pose-file FILE with --dry-run, or --sim")
