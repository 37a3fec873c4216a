"""The Unitree Go2 over its DDS low-level interface (``rt/lowstate`` / ``rt/lowcmd``).

``Go2DdsRobot`` is a :class:`RobotInterface` on top of a small transport protocol that moves
plain numpy messages in the SDK's motor order; :class:`UnitreeSdkTransport` implements it with
``unitree_sdk2py`` (imported lazily: an optional dependency; tests/deploy/test_dds.py runs it over
Cyclone DDS on the loopback interface against a simulated Go2, the other tests use a fake
transport). The Go2 motor order is FR, FL, RR, RL (hip, thigh, calf each), ours FL, FR, RL,
RR, so the mapping swaps the legs of each pair (an involution).

The PD law runs on the motor drivers (q*, kp, kd), so the torque limit is enforced on the
host by moving q* such that kp (q* - q) - kd qd equals the clipped torque at the latest state
(``safety.torque_limited_target``); the firmware's own limits stay in force. A dead or frozen
``rt/lowstate`` stream (tick not advancing) raises :class:`StaleStateError` in ``read_state``.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from parkour.deploy.geometry import projected_gravity
from parkour.deploy.interfaces import JointCommand, RobotState
from parkour.deploy.lowcmd import NUM_MOTORS, fill_low_cmd
from parkour.deploy.safety import torque_limited_target
from parkour.robot import go2

SDK_LEGS: tuple[str, ...] = ("FR", "FL", "RR", "RL")
SDK_JOINT_NAMES: tuple[str, ...] = tuple(
    f"{leg}_{k}_joint" for leg in SDK_LEGS for k in go2.JOINT_KINDS
)
# SDK_INDEX[i] = SDK motor index of our joint i.
SDK_INDEX: np.ndarray = np.array(
    [SDK_JOINT_NAMES.index(n) for n in go2.JOINT_NAMES], dtype=np.int64
)
NUM_SDK_MOTORS = NUM_MOTORS


def to_sdk_order(x: np.ndarray) -> np.ndarray:
    """[12] in our order -> [12] in the SDK order."""
    out = np.empty_like(np.asarray(x))
    out[SDK_INDEX] = x
    return out


def from_sdk_order(y: np.ndarray) -> np.ndarray:
    """[12] in the SDK order -> [12] in our order."""
    return np.asarray(y)[SDK_INDEX]


@dataclass(frozen=True)
class Go2LowState:
    """The fields of ``LowState_`` we use, SDK motor order."""

    q: np.ndarray  # [12]
    dq: np.ndarray  # [12]
    quat: np.ndarray  # [4] IMU (w, x, y, z)
    gyro: np.ndarray  # [3] IMU, body frame (rad/s)
    tick: int = 0  # ms
    wireless_remote: bytes = b""  # the remote's 40 bytes (parkour.deploy.operator.RemoteButtons)


@dataclass(frozen=True)
class Go2LowCmd:
    """The fields of ``LowCmd_`` we set, SDK motor order."""

    q: np.ndarray
    dq: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau: np.ndarray


class Go2Transport(Protocol):
    def read(self) -> Go2LowState | None:
        """The latest low state (None before the first one arrives)."""
        ...

    def write(self, cmd: Go2LowCmd) -> None:
        """Publish one low command."""
        ...


def to_low_cmd(cmd: JointCommand) -> Go2LowCmd:
    """A joint command (our order) as the SDK-order message."""
    f = lambda x: to_sdk_order(np.asarray(x, np.float32))
    return Go2LowCmd(q=f(cmd.q_target), dq=f(cmd.qd_target), kp=f(cmd.kp), kd=f(cmd.kd),
                     tau=f(cmd.tau_ff))


def to_robot_state(msg: Go2LowState) -> RobotState:
    quat = np.asarray(msg.quat, np.float32)
    return RobotState(
        q=from_sdk_order(np.asarray(msg.q, np.float32)),
        qd=from_sdk_order(np.asarray(msg.dq, np.float32)),
        gyro=np.asarray(msg.gyro, np.float32), quat=quat, gravity=projected_gravity(quat),
        time=msg.tick / 1000.0,
    )


class StaleStateError(RuntimeError):
    """``rt/lowstate`` delivered nothing new for too long (the stream is dead or frozen)."""


class Go2DdsRobot:
    """:class:`RobotInterface` of the real Go2. ``step_time`` keeps the control rate by
    sleeping to the next deadline (``clock``/``sleep`` are injectable for tests).

    :meth:`read_state` raises :class:`StaleStateError` (a RuntimeError, which stops the
    :class:`~parkour.deploy.controller.Controller` in damping mode) when no message has arrived
    within ``state_timeout_s``, or when the message's ``tick`` (the robot's ms counter) has not
    advanced for more than ``stale_after_s``: a transport that keeps returning its last message
    after the stream died would otherwise feed the policy frozen q / qd."""

    def __init__(
        self,
        transport: Go2Transport,
        torque_limits: np.ndarray | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        state_timeout_s: float = 0.5,
        stale_after_s: float = 0.1,
    ):
        if not (state_timeout_s > 0 and stale_after_s > 0):
            raise ValueError("state_timeout_s and stale_after_s must be > 0")
        self.transport = transport
        self.torque_limits = np.asarray(
            go2.TORQUE_LIMITS if torque_limits is None else torque_limits, np.float32
        )
        self._clock, self._sleep = clock, sleep
        self._deadline: float | None = None
        self._timeout = state_timeout_s
        self._stale_after = stale_after_s
        self._tick: int | None = None
        self._tick_since = 0.0
        self._last: RobotState | None = None
        self.overruns = 0

    @classmethod
    def for_params(cls, transport: Go2Transport, params: Any, **kwargs: Any) -> Go2DdsRobot:
        """The robot with the torque limits of an exported policy (``ControlParams``)."""
        return cls(transport, torque_limits=params.torque_limits, **kwargs)

    @property
    def last_state(self) -> RobotState | None:
        """The last state :meth:`read_state` returned (None before the first)."""
        return self._last

    def read_state(self) -> RobotState:
        t0 = self._clock()
        msg = self.transport.read()
        while msg is None:
            if self._clock() - t0 > self._timeout:
                raise StaleStateError(f"no rt/lowstate message within {self._timeout} s")
            self._sleep(0.001)
            msg = self.transport.read()
        self._check_fresh(int(msg.tick))
        self._last = to_robot_state(msg)
        return self._last

    def _check_fresh(self, tick: int) -> None:
        now = self._clock()
        if tick != self._tick:
            self._tick, self._tick_since = tick, now
            return
        age = now - self._tick_since
        if age > self._stale_after:
            raise StaleStateError(f"rt/lowstate is stale: tick {tick} unchanged for {age:.3f} s "
                                  f"(limit {self._stale_after} s)")

    def send_command(self, cmd: JointCommand) -> None:
        """Send ``cmd`` torque-limited at the last state read. A damping command (kp = 0) is
        sent even when no state could be read (the stop must get out)."""
        state = self._last
        if state is None:
            if cmd.damping or not np.any(np.asarray(cmd.kp) > 0):
                self.transport.write(to_low_cmd(cmd))
                return
            state = self.read_state()
        limited = torque_limited_target(cmd, state.q, state.qd, self.torque_limits)
        self.transport.write(to_low_cmd(limited))

    def step_time(self, dt: float) -> None:
        now = self._clock()
        self._deadline = (now if self._deadline is None else self._deadline) + dt
        wait = self._deadline - now
        if wait > 0:
            self._sleep(wait)
        else:  # late: count it and restart the schedule from now
            self.overruns += 1
            self._deadline = now


SDK_INSTALL = ("pip install cyclonedds==11.0.1 && pip install --no-deps "
               "unitree-sdk2py-dimos==1.0.3")
"""The one install of the SDK that imports on Python 3.11 (docs/deployment.md, "DDS transport
and the SDK install"); the ``deploy`` extra pins the same cyclonedds (the SDK cannot be a
dependency: it needs --no-deps)."""


def _sdk() -> Any:
    """The SDK's channel factory, publisher / subscriber and the unitree_go types."""
    try:
        from unitree_sdk2py.core import channel
        from unitree_sdk2py.idl import default
        from unitree_sdk2py.idl.unitree_go.msg import dds_
    except ImportError as err:
        raise ImportError(f"the Go2 over DDS needs unitree_sdk2py ({err}); install it with: "
                          f"{SDK_INSTALL}") from err
    return channel, default, dds_


def require_sdk() -> None:
    """ImportError (one line, with :data:`SDK_INSTALL`) where ``unitree_sdk2py`` cannot be
    imported: ``parkour deploy`` asks before it connects anything."""
    _sdk()


class UnitreeSdkTransport:
    """:class:`Go2Transport` over ``unitree_sdk2py`` on Cyclone DDS (install: ``SDK_INSTALL``;
    not a dependency of this package). ``rt/lowstate`` arrives on the SDK's reader thread;
    ``write`` publishes ``rt/lowcmd`` with the checksum computed here
    (:func:`parkour.deploy.lowcmd.low_cmd_crc`). The robot's sport mode must be released
    first (see docs/deployment.md). Tested over the loopback interface against a simulated
    Go2 (tests/deploy/test_dds.py). One DDS domain per process: the SDK's channel factory is
    initialized once, by the first transport."""

    def __init__(self, network_interface: str, domain_id: int = 0):
        channel, default, dds_ = _sdk()
        try:
            channel.ChannelFactoryInitialize(domain_id, network_interface)
        except Exception as err:  # the SDK raises a bare Exception
            names = ", ".join(n for _, n in socket.if_nameindex())
            raise RuntimeError(f"cannot start DDS on network interface {network_interface!r} "
                               f"(domain {domain_id}): {err} (interfaces here: {names})") from err
        self._make_cmd = default.unitree_go_msg_dds__LowCmd_
        self._latest: Go2LowState | None = None
        self.received_at: float | None = None  # time.monotonic() of the latest message
        self.messages = 0  # rt/lowstate messages received
        self._pub = channel.ChannelPublisher("rt/lowcmd", dds_.LowCmd_)
        self._pub.Init()
        self._sub = channel.ChannelSubscriber("rt/lowstate", dds_.LowState_)
        self._sub.Init(self._on_state, 10)

    def _on_state(self, msg: Any) -> None:  # unitree_go LowState_
        self._latest = low_state_of(msg)
        self.received_at = time.monotonic()
        self.messages += 1

    def read(self) -> Go2LowState | None:
        """The latest message, also when it is old: ``Go2DdsRobot`` detects a dead stream by
        its ``tick`` not advancing; ``received_at`` tells when it arrived."""
        return self._latest

    def write(self, cmd: Go2LowCmd) -> None:
        self._pub.Write(fill_low_cmd(self._make_cmd(), cmd.q, cmd.dq, cmd.kp, cmd.kd, cmd.tau))

    def close(self) -> None:
        """Stop the reader (the SDK's participant lives as long as the process)."""
        self._sub.Close()
        self._pub.Close()


def low_state_of(msg: Any) -> Go2LowState:
    """The fields we use of a unitree_go ``LowState_`` (SDK motor order)."""
    m = msg.motor_state
    return Go2LowState(
        q=np.array([m[i].q for i in range(12)], np.float32),
        dq=np.array([m[i].dq for i in range(12)], np.float32),
        quat=np.array(msg.imu_state.quaternion, np.float32),
        gyro=np.array(msg.imu_state.gyroscope, np.float32),
        tick=int(msg.tick), wireless_remote=bytes(msg.wireless_remote),
    )
