"""The NatNet client against packets built from the NatNet layout (tests/deploy/natnet_spec.py),
sent over UDP on 127.0.0.1 by a fake Motive, and the pose-source rules (freshness, tracking
validity, axes, bad packets)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest

from parkour.deploy.geometry import yaw_of
from parkour.deploy.interfaces import Pose, PoseSource
from parkour.deploy.natnet import NatNetClient, NatNetConfig, NatNetError
from parkour.deploy.pose import PushPoseSource, load_poses
from tests.deploy import natnet_spec as spec

BODIES = {"Go2": 1, "box": 2}
VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]


def _wait(cond, timeout: float = 2.0) -> None:  # type: ignore[no-untyped-def]
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout, "timed out"
        time.sleep(0.005)


@pytest.fixture
def motive(request: pytest.FixtureRequest) -> Iterator[spec.FakeMotive]:
    server = spec.FakeMotive(getattr(request, "param", (4, 1)), dict(BODIES))
    yield server
    server.close()


def _client(server: spec.FakeMotive, up_axis: str = "z") -> NatNetClient:
    return NatNetClient(NatNetConfig(command_port=server.port, up_axis=up_axis,
                                     connect_timeout_s=2.0, keepalive_s=0.05))


@pytest.mark.parametrize("motive", VERSIONS, indirect=True)
def test_rigid_bodies_by_name_over_udp(motive: spec.FakeMotive) -> None:
    """Every supported version: names from the model definitions, both bodies' poses, the
    frame number as Pose.frame_id, the other frame sections skipped correctly."""
    q = (0.0, 0.0, math.sin(0.3), math.cos(0.3))  # yaw 0.6 about z
    with _client(motive) as client:
        assert client.server is not None and client.server.natnet_version[:2] == motive.version
        assert client.names == BODIES
        robot, box = client.pose_source("Go2"), client.pose_source("box")
        assert isinstance(robot, PoseSource)
        motive.send(spec.frame(spec.Frame(41, [spec.Body(1, (0.5, -0.25, 0.31), q),
                                               spec.Body(2, (2.0, 0.0, 0.1))]), motive.version))
        _wait(lambda: client.latest(2) is not None)
        p = robot.read_pose()
        np.testing.assert_allclose(p.position, [0.5, -0.25, 0.31], atol=1e-7)
        np.testing.assert_allclose(p.quat, [math.cos(0.3), 0, 0, math.sin(0.3)], atol=1e-7)
        assert p.frame_id == 41 and abs(yaw_of(p.quat) - 0.6) < 1e-6
        np.testing.assert_allclose(box.read_pose().position, [2.0, 0.0, 0.1], atol=1e-7)
        assert client.bad_packets == 0, client.last_error
        _wait(lambda: motive.keepalives > 0)  # unicast: the client keeps itself registered


def test_motive_y_up_is_turned_into_z_up(motive: spec.FakeMotive) -> None:
    """Motive Y up: p = (x, y, z) -> (x, -z, y); a rotation of 0.8 rad about Motive's up axis
    (+y) is a yaw of 0.8 rad about +z."""
    q_yup = (0.0, math.sin(0.4), 0.0, math.cos(0.4))
    with _client(motive, up_axis="y") as client:
        motive.send(spec.frame(spec.Frame(5, [spec.Body(1, (1.0, 0.3, -2.0), q_yup)]),
                               motive.version))
        _wait(lambda: client.latest(1) is not None)
        p = client.pose_source(1).read_pose()
    np.testing.assert_allclose(p.position, [1.0, 2.0, 0.3], atol=1e-7)
    np.testing.assert_allclose(p.quat, [math.cos(0.4), 0, 0, math.sin(0.4)], atol=1e-7)
    assert abs(yaw_of(p.quat) - 0.8) < 1e-6


def test_asset_list_change_requests_the_model_definitions_again(
        motive: spec.FakeMotive) -> None:
    with _client(motive) as client:
        motive.bodies["Go2"] = 11  # re-created in Motive: a new id
        motive.send(spec.frame(spec.Frame(3, [], models_changed=True), motive.version))
        _wait(lambda: client.names.get("Go2") == 11)


def test_unknown_name_lists_the_known_bodies(motive: spec.FakeMotive) -> None:
    with _client(motive) as client, pytest.raises(KeyError, match="'Go2' \\(id 1\\)"):
        client.pose_source("robot")


@pytest.mark.parametrize("motive", [(2, 9)], indirect=True)
def test_old_natnet_is_refused_in_one_line(motive: spec.FakeMotive) -> None:
    with pytest.raises(NatNetError, match="NatNet 2.9 is not supported"):
        _client(motive).connect()


def test_no_server_times_out_in_one_line() -> None:
    with spec.silent_motive() as port:
        cfg = NatNetConfig(command_port=port, connect_timeout_s=0.2)
        with pytest.raises(TimeoutError, match="no NatNet server info"):
            NatNetClient(cfg).connect()


# --- the rules, on datagrams handed over directly (a fake clock) -------------------------------
class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _offline(version: tuple[int, int] = (4, 1)) -> tuple[NatNetClient, _Clock]:
    clock = _Clock()
    client = NatNetClient(NatNetConfig(), clock=clock)
    client.handle_datagram(spec.server_info(version), clock.t)
    client.handle_datagram(spec.model_def(BODIES, version), clock.t)
    return client, clock


def _feed(client: NatNetClient, clock: _Clock, number: int, *bodies: spec.Body) -> None:
    client.handle_datagram(spec.frame(spec.Frame(number, list(bodies)), (4, 1)), clock.t)


def test_stale_and_repeated_frames_stop_the_pose() -> None:
    client, clock = _offline()
    src = client.pose_source("Go2", max_age_s=0.1)
    with pytest.raises(RuntimeError, match="no tracked pose of rigid body 'Go2'"):
        src.read_pose()
    _feed(client, clock, 10, spec.Body(1, (0, 0, 0.3)))
    clock.t += 0.08
    _feed(client, clock, 10, spec.Body(1, (0, 0, 0.3)))  # the same frame again: not new
    assert src.read_pose().frame_id == 10
    clock.t += 0.04  # 0.12 s after frame 10 arrived
    with pytest.raises(RuntimeError, match="frame 10\\) is 0.120 s old"):
        src.read_pose()
    _feed(client, clock, 11, spec.Body(1, (0, 0, 0.3)))
    assert src.read_pose().frame_id == 11


def test_untracked_or_non_finite_bodies_do_not_update() -> None:
    client, clock = _offline()
    _feed(client, clock, 1, spec.Body(1, (0, 0, 0.3)))
    _feed(client, clock, 2, spec.Body(1, (5, 5, 5), valid=False),
          spec.Body(2, (float("nan"), 0, 0)))
    assert client.latest(1) is not None and client.latest(1).frame_number == 1  # type: ignore[union-attr]
    assert client.latest(2) is None and client.invalid_samples == 2


def test_bad_packets_are_counted_and_skipped() -> None:
    client, clock = _offline()
    good = spec.frame(spec.Frame(7, [spec.Body(1, (0, 0, 0.3))]), (4, 1))
    client.handle_datagram(good[:-9], clock.t)  # header size no longer matches
    truncated = spec.header(spec.FRAMEOFDATA, good[4:40])
    client.handle_datagram(truncated, clock.t)
    assert client.bad_packets == 2 and "truncated" in client.last_error
    client.handle_datagram(good, clock.t)
    assert client.latest(1) is not None


# --- PushPoseSource / recorded poses: non-finite positions ------------------------------------
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_push_pose_source_rejects_non_finite_positions(bad: float) -> None:
    src = PushPoseSource()
    with pytest.raises(ValueError, match="invalid position"):
        src.update([bad, 0.0, 0.28], [1, 0, 0, 0])
    with pytest.raises(RuntimeError, match="no pose received yet"):
        src.read_pose()  # nothing was stored


def test_recorded_poses_reject_non_finite_positions(tmp_path) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "poses.csv"
    f.write_text("t,x,y,z,qw,qx,qy,qz\n0,0,0,0.3,1,0,0,0\n0.02,nan,0,0.3,1,0,0,0\n")
    with pytest.raises(ValueError, match="t=0.02: invalid position"):
        load_poses(f)


def test_pose_frame_id_defaults_to_none() -> None:
    assert Pose(np.zeros(3), np.array([1.0, 0, 0, 0])).frame_id is None
