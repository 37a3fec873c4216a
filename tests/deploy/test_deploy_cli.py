"""``parkour deploy``'s robot-side inputs that fail before anything moves, each one ``error:``
line and exit code 2: a silent Motive, an unknown rigid body, the box arguments, the SDK
missing; and a tracked box that cannot be read refuses START (the MuJoCo robot keeps standing)
until it can. Motive is the fake NatNet server of tests/deploy/natnet_spec.py on 127.0.0.1."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from parkour.cli import main as cli_main
from parkour.deploy.dds import SDK_INSTALL
from parkour.deploy.interfaces import BoxPose, Pose
from parkour.deploy.observation import MocapBox, box_from_pose
from tests.cli.test_base_install import absent
from tests.deploy import natnet_spec as spec

ROOT = Path(__file__).resolve().parents[2]
POLICY = str(ROOT / "policies" / "climb-dr_rp")
LIVE = [POLICY, "--network-interface", "lo", "--natnet-server", "127.0.0.1"]
TRACKED = ["--box-body", "box", "--box-size", "0.8", "1.4", "0.1"]


@pytest.fixture
def motive() -> Iterator[spec.FakeMotive]:
    server = spec.FakeMotive((4, 1), {"Go2": 1, "box": 2})
    yield server
    server.close()


def _needs_sdk() -> None:
    """The live path checks the SDK before it waits for Motive (a missing SDK is known at once):
    past that check only where the SDK is installed (docs/deployment.md, the one command)."""
    pytest.importorskip("unitree_sdk2py", reason="unitree_sdk2py not installed: the live "
                        "deploy path stops at the SDK check before NatNet")


def _one_line(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert cli_main(["deploy", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    return err


def test_a_silent_motive_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    _needs_sdk()
    with spec.silent_motive() as port:
        err = _one_line(capsys, [*LIVE, "--natnet-port", str(port), "--natnet-timeout-s", "0.3",
                                 *TRACKED])
    assert "no NatNet server info from 127.0.0.1" in err and "is Motive streaming?" in err


@pytest.mark.parametrize("flag", ["--robot-body", "--box-body"])
def test_an_unknown_rigid_body_lists_the_known_ones(motive: spec.FakeMotive, flag: str,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    _needs_sdk()
    args = [*LIVE, "--natnet-port", str(motive.port), *TRACKED, flag, "robot"]
    err = _one_line(capsys, args)
    assert "no rigid body named 'robot'" in err and "'Go2' (id 1), 'box' (id 2)" in err, err


@pytest.mark.parametrize("args, message", [
    (["--box-body", "box"], "--box-body and --box-size go together"),
    (["--box", "0", "0", "0.8", "1.4", "0.1", "0", *TRACKED], "one of the two"),
    ([], "give the box"),
    (["--box-body", "box", "--box-size", "0.8", "0", "0.1"], "positive sizes"),
])
def test_the_box_arguments_are_one_line(args: list[str], message: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert message in _one_line(capsys, [*LIVE, *args])


def test_without_the_sdk_one_line_gives_the_install_command(tmp_path: Path) -> None:
    code = (absent("unitree_sdk2py") + "from parkour.cli import main\n"
            f"sys.exit(main(['deploy', {POLICY!r}, '--network-interface', 'lo', "
            "'--box', '0', '0', '0.8', '1.4', '0.1', '0']))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, cwd=tmp_path)
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1, out.stderr
    assert "needs unitree_sdk2py" in lines[0] and lines[0].endswith(SDK_INSTALL)


def _pose(z: float = 0.0, roll: float = 0.0, yaw: float = 0.3) -> Pose:
    """A box pivot at (1, 2, z): yaw about z, then roll about x."""
    qz = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    qx = np.array([np.cos(roll / 2), np.sin(roll / 2), 0, 0])
    w1, x1, y1, z1 = qz
    w2, x2, y2, z2 = qx
    q = [w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2]
    return Pose(np.array([1.0, 2.0, z], np.float32), np.array(q, np.float32))


def test_the_box_of_its_rigid_body() -> None:
    """Centre xy and yaw from the pivot; a pivot 0.06 m up (at the centre of a 0.12 m box, not
    on the floor) or a box tilted 0.15 rad is refused."""
    box = box_from_pose(_pose(), (0.8, 1.4, 0.1))
    assert box.center == pytest.approx((1.0, 2.0)) and box.yaw == pytest.approx(0.3, abs=1e-6)
    assert box.size == (0.8, 1.4, 0.1)
    with pytest.raises(ValueError, match="pivot is at z = 0.060 m, not on the floor"):
        box_from_pose(_pose(z=0.06), (0.8, 1.4, 0.12))
    with pytest.raises(ValueError, match="tilted 0.15 rad"):
        box_from_pose(_pose(roll=0.15), (0.8, 1.4, 0.1))


def test_a_box_that_cannot_be_read_refuses_start(tmp_path: Path) -> None:
    """The session with the MuJoCo robot and a tracked box whose first two reads fail (no
    frame yet, then a bad pivot): START is refused with one line each, the third START runs
    the policy on the box read then, and the session ends normally."""
    from parkour.deploy import ControlParams
    from parkour.deploy.log import DeployLog
    from parkour.deploy.operator import START
    from parkour.deploy.session import EXIT_OK, DeploySession, SessionConfig
    from parkour.sim2sim.bringup import lying_robot, sim_side

    class BoxSource:
        reads = 0

        def read_pose(self) -> Pose:
            self.reads += 1
            if self.reads == 1:
                raise RuntimeError("no tracked pose of rigid body 'box' received yet")
            return _pose(z=0.2 if self.reads == 2 else 0.0, yaw=0.0)

    class Start:
        def poll(self) -> set[str]:
            return {START}

    params = ControlParams.default()
    known = BoxPose((1.0, 2.0), (0.8, 1.4, 0.1))
    robot = lying_robot(known, (-0.6, 2.0), 0.0, params)
    side = sim_side(robot, known, params, Start())
    tracked = MocapBox(BoxSource(), (0.8, 1.4, 0.1))
    side.box, side.height_map = tracked.read, tracked.height_map
    lines: list[str] = []
    cfg = SessionConfig(stand_s=1.0, settle_s=0.2, run_s=0.2, lie_s=0.2, damp_hold_s=0.1)
    s = DeploySession(lambda obs: np.zeros(12, np.float32), params, side, cfg,
                      DeployLog(tmp_path / "deploy.jsonl"), say=lines.append)
    assert s.run() == EXIT_OK
    refused = [ln for ln in lines if "START refused: the box:" in ln]
    assert len(refused) == 2 and "received yet" in refused[0] and "not on the floor" in refused[1]
    assert tracked.box == BoxPose((1.0, 2.0), (0.8, 1.4, 0.1), 0.0)
    assert any("box at (1.00, 2.00) yaw 0.00 rad" in ln for ln in lines)
