"""OptiTrack Motive's NatNet stream as :class:`~parkour.deploy.interfaces.PoseSource` s.

A NatNet reader of this project's own (standard library + numpy, no dependency): it reads the
rigid bodies of NatNet 3.0-4.x frames (Motive 2.x and 3.x) and skips everything else, so the
robot computer needs nothing beyond the runtime. It was preferred to the ``natnet`` package
(0.3.0) because that client (a) parses every marker of every frame, (b) ends its receive
thread on the first malformed packet, which looks like a frozen stream, (c) prints to stdout
and (d) reads no precision timestamps of NatNet 4.1 (which the NatNet SDK's C++ PacketClient
does), while this module counts bad packets and keeps running, and names every problem.

Protocol (all little-endian; a message is ``uint16 id, uint16 payload bytes, payload``):

- the client sends ``NAT_CONNECT`` to Motive's command port (1510); Motive answers
  ``NAT_SERVERINFO`` (application name [256], its version [4], the NatNet version [4], ...);
  ``NAT_REQUEST_MODELDEF`` gets ``NAT_MODELDEF`` (the asset list: rigid-body names and ids);
- frames (``NAT_FRAMEOFDATA``): frame number, marker sets, legacy markers, rigid bodies (id,
  x y z, qx qy qz qw, mean marker error, params: bit 0 = tracking valid), skeletons, assets
  (4.1+), labeled markers, force plates, devices, then the suffix (timecode, the Motive
  timestamp in s, three high-resolution stamps, precision stamps (4.1+), params: bit 1 = the
  asset list changed). From NatNet 4.1 each section's count is followed by its size in bytes.
- unicast: Motive sends the frames to the address the connect request came from (the command
  socket, kept alive by ``NAT_KEEPALIVE``); multicast: to the group (239.255.42.99) on the data
  port (1511).

Freshness: each rigid body keeps the latest sample with tracking valid, its NatNet frame number
(``Pose.frame_id``) and the local receive time (``Pose.time``, the client's clock). A frame
number that repeats the body's last one (a frozen stream re-sending a frame) does not refresh
it; :meth:`NatNetPoseSource.read_pose` raises once the sample is older than ``max_age_s``.

Axes: Motive streams Y up (its default) or Z up. With ``up_axis="y"`` positions and orientations
are turned into Z up by the +90 degree rotation about x, p = (x, -z, y), applied to the world
and the body frame alike (q = (qx, -qz, qy, qw)), so a rigid body that was created level reads
the identity in both settings.
"""

from __future__ import annotations

import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from parkour.deploy.interfaces import Pose

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_KEEPALIVE = 10
MIN_VERSION = (3, 0)
"""Oldest NatNet version read (Motive 2.0, 2017)."""
UP_AXES = ("y", "z")


class NatNetError(ValueError):
    """A NatNet packet that is malformed, truncated or of an unsupported version."""


class _Reader:
    """Sequential little-endian reads from one payload; a short payload is a NatNetError."""

    def __init__(self, data: bytes):
        self.data, self.pos = data, 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise NatNetError(f"truncated packet: needs {self.pos + n} bytes, has "
                              f"{len(self.data)}")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def unpack(self, fmt: str) -> tuple[Any, ...]:
        return struct.unpack("<" + fmt, self.take(struct.calcsize("<" + fmt)))

    def i32(self) -> int:
        return int(self.unpack("i")[0])

    def count(self, what: str) -> int:
        n = self.i32()
        if not 0 <= n <= 100_000:
            raise NatNetError(f"implausible {what} count {n}")
        return n

    def cstr(self) -> str:
        end = self.data.find(b"\0", self.pos)
        if end < 0:
            raise NatNetError("unterminated string")
        s = self.data[self.pos:end].decode("utf-8", "replace")
        self.pos = end + 1
        return s


@dataclass(frozen=True)
class ServerInfo:
    app_name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]


@dataclass(frozen=True)
class RigidBodySample:
    """One rigid body of one frame, as streamed (Motive's axes)."""

    id: int
    position: tuple[float, float, float]  # m
    quat_xyzw: tuple[float, float, float, float]
    mean_error: float  # m
    tracking_valid: bool


@dataclass(frozen=True)
class MocapFrame:
    frame_number: int
    timestamp: float  # s, Motive's clock
    bodies: tuple[RigidBodySample, ...]
    models_changed: bool  # the asset list changed (re-read the model definitions)


def parse_server_info(payload: bytes) -> ServerInfo:
    r = _Reader(payload)
    name = r.take(256).split(b"\0", 1)[0].decode("utf-8", "replace")
    app, nn = r.unpack("4B"), r.unpack("4B")
    return ServerInfo(name, (app[0], app[1], app[2], app[3]), (nn[0], nn[1], nn[2], nn[3]))


def _check_version(version: tuple[int, int]) -> None:
    if tuple(version) < MIN_VERSION:
        raise NatNetError(f"NatNet {version[0]}.{version[1]} is not supported (needs >= "
                          f"{MIN_VERSION[0]}.{MIN_VERSION[1]}: Motive 2.0 or later)")


def _sized(version: tuple[int, int]) -> bool:
    """From NatNet 4.1 every frame section and model description carries its byte count."""
    return tuple(version) >= (4, 1)


def _section(r: _Reader, version: tuple[int, int], what: str) -> tuple[int, int | None]:
    """(count, byte size or None) at the head of a frame section."""
    n = r.count(what)
    return n, (r.i32() if _sized(version) else None)


def _skip_marker_sets(r: _Reader, version: tuple[int, int]) -> None:
    n, size = _section(r, version, "marker set")
    if size is not None:
        r.take(size)
        return
    for _ in range(n):
        r.cstr()
        r.take(12 * r.count("marker"))


def _skip_points(r: _Reader, version: tuple[int, int], what: str, nbytes: int) -> None:
    n, size = _section(r, version, what)
    r.take(size if size is not None else nbytes * n)


def _read_body(r: _Reader) -> RigidBodySample:
    i, x, y, z, qx, qy, qz, qw, err, params = r.unpack("i7ffh")
    return RigidBodySample(i, (x, y, z), (qx, qy, qz, qw), err, bool(params & 0x01))


def _read_rigid_bodies(r: _Reader, version: tuple[int, int]) -> tuple[RigidBodySample, ...]:
    n, size = _section(r, version, "rigid body")
    start = r.pos
    bodies = tuple(_read_body(r) for _ in range(n))
    if size is not None and r.pos - start != size:
        raise NatNetError(f"rigid-body section is {size} bytes, {n} bodies take {r.pos - start}")
    return bodies


def _skip_skeletons(r: _Reader, version: tuple[int, int]) -> None:
    n, size = _section(r, version, "skeleton")
    if size is not None:
        r.take(size)
        return
    for _ in range(n):
        r.i32()
        for _ in range(r.count("bone")):
            _read_body(r)


def _skip_channels(r: _Reader, version: tuple[int, int], what: str) -> None:
    """Force plates / devices: per item an id and channels of (n frames, n floats)."""
    n, size = _section(r, version, what)
    if size is not None:
        r.take(size)
        return
    for _ in range(n):
        r.i32()
        for _ in range(r.count("channel")):
            r.take(4 * r.count("channel frame"))


def parse_frame(payload: bytes, version: tuple[int, int]) -> MocapFrame:
    """A ``NAT_FRAMEOFDATA`` payload (after the 4-byte header) of NatNet ``version``."""
    _check_version(version)
    r = _Reader(payload)
    frame_number = r.i32()
    _skip_marker_sets(r, version)
    _skip_points(r, version, "legacy marker", 12)
    bodies = _read_rigid_bodies(r, version)
    _skip_skeletons(r, version)
    if _sized(version):  # assets (Motive 3.1)
        _skip_points(r, version, "asset", 0)
    _skip_points(r, version, "labeled marker", 26)  # id, xyz, size, params, residual
    _skip_channels(r, version, "force plate")
    _skip_channels(r, version, "device")
    r.unpack("II")  # timecode, subframe
    (timestamp,) = r.unpack("d")
    r.take(24)  # camera mid-exposure, data received, transmit (high-resolution clock)
    if _sized(version):
        r.take(8)  # precision timestamp (s, fraction)
    params = r.unpack("h")[0] if len(payload) - r.pos >= 2 else 0
    return MocapFrame(frame_number, float(timestamp), bodies, bool(params & 0x02))


def _skip_rigid_body_description(r: _Reader, version: tuple[int, int]) -> tuple[str, int]:
    """An unsized (NatNet < 4.1) rigid-body description; 4.2 added an orientation, which only
    sized descriptions carry."""
    name, rid = r.cstr(), r.i32()
    r.take(4 + 12)  # parent id, offset from the parent
    n = r.count("marker")
    r.take(16 * n)  # marker offsets (xyz) and active labels
    if tuple(version) >= (4, 0):
        for _ in range(n):
            r.cstr()
    return name, rid


def _skip_unsized_description(r: _Reader, kind: int, version: tuple[int, int],
                              names: dict[str, int]) -> bool:
    """One model description of NatNet 3.0 / 4.0 (no byte count); False for a kind this reader
    cannot step over (the rest of the list is then left unread)."""
    if kind == 0:  # marker set: name, marker names
        r.cstr()
        for _ in range(r.count("marker")):
            r.cstr()
    elif kind == 1:
        name, rid = _skip_rigid_body_description(r, version)
        names[name] = rid
    elif kind == 2:  # skeleton: name, id, bones
        r.cstr()
        r.i32()
        for _ in range(r.count("bone")):
            _skip_rigid_body_description(r, version)
    elif kind == 3:  # force plate: id, serial, size, origin, calibration, corners, types
        r.i32()
        r.cstr()
        r.take(8 + 12 + 576 + 48 + 8)
        for _ in range(r.count("channel")):
            r.cstr()
    elif kind == 4:  # device: id, name, serial, types, channel names
        r.i32()
        r.cstr()
        r.cstr()
        r.take(8)
        for _ in range(r.count("channel")):
            r.cstr()
    elif kind == 5:  # camera: name, position, orientation
        r.cstr()
        r.take(28)
    else:
        return False
    return True


def parse_model_def(payload: bytes, version: tuple[int, int]) -> dict[str, int]:
    """Rigid-body name -> id from a ``NAT_MODELDEF`` payload."""
    _check_version(version)
    r = _Reader(payload)
    names: dict[str, int] = {}
    for _ in range(r.count("model description")):
        kind = r.i32()
        if _sized(version):
            size = r.i32()
            body = _Reader(r.take(size))
            if kind == 1:
                name, rid = body.cstr(), body.i32()
                names[name] = rid
        elif not _skip_unsized_description(r, kind, version, names):
            break
    return names


def message(msg_id: int, payload: bytes = b"") -> bytes:
    return struct.pack("<HH", msg_id, len(payload)) + payload


def split_message(data: bytes) -> tuple[int, bytes]:
    """(message id, payload) of one datagram; the header's size must match."""
    if len(data) < 4:
        raise NatNetError(f"a {len(data)}-byte datagram has no NatNet header")
    msg_id, size = struct.unpack_from("<HH", data)
    if size != len(data) - 4:
        raise NatNetError(f"message {msg_id}: header says {size} payload bytes, datagram has "
                          f"{len(data) - 4}")
    return msg_id, data[4:]


def to_z_up(position: tuple[float, float, float], quat_xyzw: tuple[float, float, float, float],
            up_axis: str) -> tuple[np.ndarray, np.ndarray]:
    """(position [3], quaternion [4] (w, x, y, z)) in the Z-up world from Motive's axes."""
    x, y, z = position
    qx, qy, qz, qw = quat_xyzw
    if up_axis == "y":
        return np.array([x, -z, y]), np.array([qw, qx, -qz, qy])
    if up_axis == "z":
        return np.array([x, y, z]), np.array([qw, qx, qy, qz])
    raise ValueError(f"up_axis must be one of {UP_AXES}, got {up_axis!r}")


@dataclass(frozen=True)
class NatNetConfig:
    """Where Motive streams and how (Motive: Edit > Settings > Streaming)."""

    server_ip: str = "127.0.0.1"
    """Motive's address ("Local Interface" in its streaming settings)."""
    local_ip: str = "127.0.0.1"
    """This computer's address on the mocap network (the interface the frames come in on)."""
    command_port: int = 1510
    data_port: int = 1511
    multicast_group: str | None = None
    """Motive's multicast group (its default is "239.255.42.99"); None: unicast."""
    up_axis: str = "z"
    """Motive's "Up Axis" streaming setting: "z" or "y" (converted to Z up)."""
    connect_timeout_s: float = 2.0
    keepalive_s: float = 0.5
    """Unicast: how often to tell Motive that this client is still there."""

    def __post_init__(self) -> None:
        if self.up_axis not in UP_AXES:
            raise ValueError(f"up_axis must be one of {UP_AXES}, got {self.up_axis!r}")
        if not (self.connect_timeout_s > 0 and self.keepalive_s > 0):
            raise ValueError("connect_timeout_s and keepalive_s must be > 0")


@dataclass(frozen=True)
class TrackedBody:
    """The latest valid sample of one rigid body, converted to Z up."""

    position: np.ndarray  # [3] m
    quat: np.ndarray  # [4] (w, x, y, z), unit
    frame_number: int
    motive_time: float  # s, Motive's timestamp of the frame
    received_at: float  # s, the client's clock
    mean_error: float  # m


class NatNetClient:
    """Receives Motive's stream on a background thread; see the module docstring.

    ``connect()`` opens the sockets, asks for the server info (raises ``TimeoutError`` without
    an answer within ``connect_timeout_s``) and the asset list, then starts the thread;
    ``close()`` (or leaving the ``with`` block) stops it. Counters: ``frames``, ``bad_packets``
    (with ``last_error``), ``invalid_samples`` (untracked or non-finite bodies)."""

    def __init__(self, cfg: NatNetConfig | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.cfg = cfg or NatNetConfig()
        self._clock = clock
        self._lock = threading.Lock()
        self._bodies: dict[int, TrackedBody] = {}
        self.names: dict[str, int] = {}
        self.server: ServerInfo | None = None
        self.frames = self.bad_packets = self.invalid_samples = 0
        self.last_error = ""
        self._socks: list[socket.socket] = []
        self._cmd: socket.socket | None = None
        self._sel: selectors.BaseSelector | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._modeldef = threading.Event()

    # --- connection ------------------------------------------------------------------------
    def __enter__(self) -> NatNetClient:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def connect(self) -> ServerInfo:
        self._open_sockets()
        deadline = self._clock() + self.cfg.connect_timeout_s
        self._send(NAT_CONNECT, b"Ping\0")
        while self.server is None:
            if self._clock() > deadline:
                self.close()
                raise TimeoutError(f"no NatNet server info from {self.cfg.server_ip}:"
                                   f"{self.cfg.command_port} within "
                                   f"{self.cfg.connect_timeout_s} s (is Motive streaming?)")
            self._poll(0.05)
        try:
            _check_version(self.version)
        except NatNetError:
            self.close()
            raise
        self.request_model_def()
        while not self._modeldef.is_set() and self._clock() < deadline:
            self._poll(0.05)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="natnet", daemon=True)
        self._thread.start()
        return self.server

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None
        if self._sel is not None:
            self._sel.close()
        for s in self._socks:
            s.close()
        self._socks, self._cmd, self._sel = [], None, None

    def request_model_def(self) -> None:
        self._modeldef.clear()
        self._send(NAT_REQUEST_MODELDEF)

    def _open_sockets(self) -> None:
        c = self.cfg
        self._sel = selectors.DefaultSelector()
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cmd.bind((c.local_ip if c.multicast_group is None else "", 0))
        self._cmd = cmd
        self._socks = [cmd]
        if c.multicast_group is not None:
            data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            data.bind(("", c.data_port))
            data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                            socket.inet_aton(c.multicast_group) + socket.inet_aton(c.local_ip))
            self._socks.append(data)
        for s in self._socks:
            s.setblocking(False)
            self._sel.register(s, selectors.EVENT_READ)

    def _send(self, msg_id: int, payload: bytes = b"") -> None:
        if self._cmd is not None:
            self._cmd.sendto(message(msg_id, payload), (self.cfg.server_ip, self.cfg.command_port))

    # --- receiving -------------------------------------------------------------------------
    def _run(self) -> None:
        next_keepalive = self._clock()
        while not self._stop.is_set():
            if self.cfg.multicast_group is None and self._clock() >= next_keepalive:
                self._send(NAT_KEEPALIVE)
                next_keepalive = self._clock() + self.cfg.keepalive_s
            try:
                self._poll(0.02)
            except OSError as err:  # the sockets were closed under us
                if not self._stop.is_set():
                    self.last_error = f"socket error: {err}"
                return

    def _poll(self, timeout: float) -> None:
        if self._sel is None:
            return
        for key, _ in self._sel.select(timeout):
            sock: socket.socket = key.fileobj  # type: ignore[assignment]
            while True:
                try:
                    data = sock.recv(65536)
                except BlockingIOError:
                    break
                self.handle_datagram(data, self._clock())

    def handle_datagram(self, data: bytes, received_at: float) -> None:
        """Process one datagram (public for replaying captured traffic); a bad one is counted
        in ``bad_packets`` with ``last_error`` and otherwise ignored."""
        try:
            msg_id, payload = split_message(data)
            if msg_id == NAT_SERVERINFO:
                self.server = parse_server_info(payload)
            elif msg_id == NAT_MODELDEF and self.server is not None:
                self.names = parse_model_def(payload, self.version)
                self._modeldef.set()
            elif msg_id == NAT_FRAMEOFDATA and self.server is not None:
                self._on_frame(parse_frame(payload, self.version), received_at)
        except NatNetError as err:
            self.bad_packets += 1
            self.last_error = str(err)

    @property
    def version(self) -> tuple[int, int]:
        if self.server is None:
            raise RuntimeError("not connected: no NatNet server info yet")
        return self.server.natnet_version[0], self.server.natnet_version[1]

    def _on_frame(self, frame: MocapFrame, received_at: float) -> None:
        self.frames += 1
        for b in frame.bodies:
            self._update_body(b, frame, received_at)
        if frame.models_changed:
            self.request_model_def()

    def _update_body(self, b: RigidBodySample, frame: MocapFrame, received_at: float) -> None:
        pos, quat = to_z_up(b.position, b.quat_xyzw, self.cfg.up_axis)
        norm = float(np.linalg.norm(quat))
        if not (b.tracking_valid and np.all(np.isfinite(pos)) and np.isfinite(norm)
                and norm > 1e-6):
            self.invalid_samples += 1
            return
        with self._lock:
            last = self._bodies.get(b.id)
            if last is not None and last.frame_number == frame.frame_number:
                return  # the same frame again: not new
            self._bodies[b.id] = TrackedBody(pos, quat / norm, frame.frame_number,
                                             frame.timestamp, received_at, b.mean_error)

    # --- queries ---------------------------------------------------------------------------
    def body_id(self, body: str | int) -> int:
        """The streaming id of a rigid body given by name (Motive's asset list) or id."""
        if isinstance(body, int):
            return body
        if body not in self.names:
            known = ", ".join(f"{n!r} (id {i})" for n, i in sorted(self.names.items()))
            raise KeyError(f"no rigid body named {body!r} in Motive's asset list "
                           f"({known or 'empty'})")
        return self.names[body]

    def latest(self, body_id: int) -> TrackedBody | None:
        with self._lock:
            return self._bodies.get(body_id)

    def pose_source(self, body: str | int, max_age_s: float = 0.1) -> NatNetPoseSource:
        return NatNetPoseSource(self, body, max_age_s)


class NatNetPoseSource:
    """A :class:`~parkour.deploy.interfaces.PoseSource` of one rigid body of a
    :class:`NatNetClient` (the robot's trunk, or the box for ``MocapHeightMap(box_source=)``).
    ``read_pose`` raises RuntimeError before the first valid sample and once the latest one is
    older than ``max_age_s`` (lost tracking, a dead or frozen stream)."""

    def __init__(self, client: NatNetClient, body: str | int, max_age_s: float = 0.1):
        if not max_age_s > 0:
            raise ValueError(f"max_age_s must be > 0, got {max_age_s}")
        self.client, self.body, self.max_age_s = client, body, max_age_s
        self.body_id = client.body_id(body)

    def read_pose(self) -> Pose:
        s = self.client.latest(self.body_id)
        label = f"rigid body {self.body!r}" + ("" if isinstance(self.body, int)
                                                 else f" (id {self.body_id})")
        if s is None:
            raise RuntimeError(f"no tracked pose of {label} received yet")
        age = self.client._clock() - s.received_at
        if age > self.max_age_s:
            c = self.client
            raise RuntimeError(f"{label}: the latest pose (frame {s.frame_number}) is "
                               f"{age:.3f} s old (> {self.max_age_s} s; {c.frames} frames, "
                               f"{c.invalid_samples} untracked or non-finite samples, "
                               f"{c.bad_packets} bad packets received)")
        return Pose(position=s.position.astype(np.float32), quat=s.quat.astype(np.float32),
                    time=s.received_at, frame_id=s.frame_number)
