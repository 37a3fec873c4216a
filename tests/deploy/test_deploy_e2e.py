"""``parkour deploy`` end to end, the command a lab runs, against the simulated Go2 of
tests/deploy/sim_go2.py (MuJoCo C in real time, a second process): Cyclone DDS on the loopback
interface (rt/lowstate, rt/lowcmd, the motion_switcher service), the robot and the box over
NatNet on 127.0.0.1, the robot lying in sport mode at the start. The climb of a 0.10 m box,
and the pose stream spoiled mid-run (NaN positions, a frozen frame, a killed stream): each
ends in damping (kp 0, kd 8 the last command the robot received) and one FAULT line. Slow
(real time, about 20 s for the climb, 10 s a fault); skipped with one line where
unitree_sdk2py cannot be imported."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from parkour.deploy.dds import SDK_INSTALL
from tests.deploy.test_dds import POLICY, ROOT, _env, _start_sim, _stop_sim

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", autouse=True)
def sdk() -> None:
    """A one-line skip where the SDK cannot be imported."""
    try:
        import unitree_sdk2py.core.channel  # noqa: F401
    except ImportError as err:
        pytest.skip(f"unitree_sdk2py cannot be imported ({err}); install: {SDK_INSTALL}")
# The shared 2-core test machine misses 20 ms deadlines in bursts; the overrun rule has its own
# tests (tests/deploy/test_session.py), so it is loosened here to keep these about the rest.
COMMON = ["--box-body", "box", "--box-size", "0.8", "1.4", "0.10", "--auto-start-s", "0",
          "--stand-s", "1.5", "--damp-hold-s", "1", "--max-overruns", "50"]


def _deploy(tmp: Path, extra_sim: list[str], extra: list[str] | None = None
            ) -> tuple[subprocess.CompletedProcess[str], dict[str, Any]]:
    domain = 100 + (os.getpid() + len(extra_sim)) % 100
    proc, port = _start_sim(tmp, domain, "--lying", "--sport-mode", *extra_sim)
    try:
        cmd = [sys.executable, "-m", "parkour.cli", "deploy", str(POLICY.parent),
               "--network-interface", "lo", "--domain-id", str(domain),
               "--natnet-server", "127.0.0.1", "--natnet-port", str(port),
               "--robot-body", "Go2", *COMMON, "--out", str(tmp / "log"), *(extra or [])]
        out = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=90,
                             cwd=ROOT, stdin=subprocess.DEVNULL)
        summary = _stop_sim(proc, tmp)
    finally:
        if proc.poll() is None:
            proc.kill()
    return out, summary


def _damped(summary: dict[str, Any]) -> None:
    last = summary["last_command"]
    assert last["kp"] == [0.0] * 12 and last["kd"] == [8.0] * 12, last
    assert summary["bad_crc"] == 0 and summary["sport_mode"] == "", summary


def test_parkour_deploy_climbs_a_box_over_dds_and_natnet(tmp_path: Path) -> None:
    """Sport mode released through the SDK, the stand-up from lying, the box from its rigid
    body, the shipped policy over the 0.10 m box to the last waypoint (the trunk ends past the
    box's far face at x = 0.4 m), lie-down, damping, exit 0."""
    out, summary = _deploy(tmp_path, [])
    text = out.stdout
    assert out.returncode == 0, text + out.stderr
    for line in ("sport mode released", "natnet: Motive", "'Go2' (id 1), 'box' (id 2)",
                 "box at (0.00, 0.00) yaw 0.00 rad", "all 3 waypoints reached",
                 "LIE_DOWN -> DONE", "end: done (exit code 0"):
        assert line in text, (line, text)
    assert "FAULT" not in text, text
    _damped(summary)
    assert summary["max_trunk_x"] > 1.0 and summary["max_tilt"] < 1.0, summary  # no fall


@pytest.mark.parametrize("fault", ["nan", "freeze", "kill"])
def test_a_spoiled_pose_stream_damps_with_one_line(tmp_path: Path, fault: str) -> None:
    """From 3.5 s after the first command (1 s into RUN) the robot's NatNet stream carries NaN
    positions / re-sends one frame / stops. The client takes no new frame from any of them:
    HOLD past 50 ms, then one damp FAULT line naming the cause past 300 ms, exit 1."""
    out, summary = _deploy(tmp_path, ["--natnet-fault", fault, "--fault-after-s", "3.5"])
    text = out.stdout
    assert out.returncode == 1, text + out.stderr
    damp = [ln for ln in text.splitlines() if "FAULT" in ln and "(damp)" in ln]
    assert len(damp) == 1 and "FAULT mocap_lost (damp): no new mocap frame for" in damp[0], text
    assert "RUN -> HOLD" in text and "-> DAMP: mocap_lost: damping kd 8" in text, text
    if fault == "nan":
        assert " 0 untracked or non-finite" not in damp[0] and "non-finite samples" in damp[0]
    _damped(summary)
    assert summary["damping_commands"] >= 40  # --damp-hold-s 1 at 50 Hz
