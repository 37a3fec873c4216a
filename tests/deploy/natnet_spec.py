"""NatNet packets written from the NatNet specification's byte layout (the NatNet SDK's
PacketClient / NatNetClient unpacking order), independently of ``parkour.deploy.natnet``: the
test server and the simulated Go2 send these to the client under test.

Everything little-endian. Header: uint16 message id, uint16 payload size. Version-dependent
parts are marked with the NatNet version that introduced them.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field

CONNECT, SERVERINFO, REQUEST_MODELDEF, MODELDEF, FRAMEOFDATA, KEEPALIVE = 0, 1, 4, 5, 7, 10


def header(msg_id: int, payload: bytes) -> bytes:
    return struct.pack("<HH", msg_id, len(payload)) + payload


def cstring(s: str) -> bytes:
    return s.encode() + b"\0"


def server_info(version: tuple[int, int], app: str = "Motive") -> bytes:
    """sSender: szName[256], Version[4], NatNetVersion[4]; 3.0+: high-resolution clock
    frequency (uint64), data port (uint16), multicast (bool), multicast group (4 bytes)."""
    body = app.encode().ljust(256, b"\0") + bytes([3, 1, 0, 0])
    body += bytes([version[0], version[1], 0, 0])
    body += struct.pack("<QH?4B", 10_000_000, 1511, False, 239, 255, 42, 99)
    return header(SERVERINFO, body)


@dataclass
class Body:
    id: int
    pos: tuple[float, float, float]
    quat_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    valid: bool = True
    error: float = 0.0004


def rigid_body(b: Body) -> bytes:
    """ID, x y z, qx qy qz qw, mean marker error (2.0+), params (2.6+, bit 0 tracking valid)."""
    return struct.pack("<i3f4ff", b.id, *b.pos, *b.quat_xyzw, b.error) + struct.pack(
        "<h", 1 if b.valid else 0)


def counted(version: tuple[int, int], n: int, items: bytes) -> bytes:
    """A frame section: int32 count, from 4.1 an int32 byte count, the items."""
    size = struct.pack("<i", len(items)) if version >= (4, 1) else b""
    return struct.pack("<i", n) + size + items


@dataclass
class Frame:
    number: int
    bodies: list[Body]
    timestamp: float = 12.5
    models_changed: bool = False
    extras: bool = True  # fill the other sections too (markers, skeleton, plates, devices)


def frame(f: Frame, version: tuple[int, int]) -> bytes:
    v = version
    xyz = struct.pack("<3f", 0.1, 0.2, 0.3)
    k = 1 if f.extras else 0
    out = struct.pack("<i", f.number)
    out += counted(v, k, (cstring("all") + struct.pack("<i", 2) + xyz * 2) * k)  # marker sets
    out += counted(v, 3 * k, xyz * 3 * k)  # legacy "other" markers
    out += counted(v, len(f.bodies), b"".join(rigid_body(b) for b in f.bodies))
    bones = struct.pack("<ii", 7, 2) + rigid_body(Body(701, (1, 2, 3))) + rigid_body(
        Body(702, (4, 5, 6)))
    out += counted(v, k, bones * k)  # skeletons (2.1+)
    if v >= (4, 1):  # assets (4.1+): id, rigid bodies, markers
        asset = struct.pack("<ii", 9, 1) + rigid_body(Body(901, (0, 0, 0))) + struct.pack(
            "<i", 1) + struct.pack("<i3ffhf", 5, 0, 0, 0, 0.01, 0, 0.0)
        out += counted(v, k, asset * k)
    labeled = struct.pack("<i3ffhf", 65537, 0.5, 0.5, 0.5, 0.014, 0, 0.0002)  # 3.0+ residual
    out += counted(v, 2 * k, labeled * 2 * k)
    channels = struct.pack("<ii", 3, 2) + (struct.pack("<i", 2) + struct.pack("<2f", 1, 2)) * 2
    out += counted(v, k, channels * k)  # force plates: id, channels of (frames, floats)
    out += counted(v, k, channels * k)  # devices (2.11+)
    out += struct.pack("<IId", 0, 0, f.timestamp)  # timecode, subframe, timestamp (2.7+ double)
    out += struct.pack("<3Q", 1, 2, 3)  # 3.0+: mid-exposure, data received, transmit
    if v >= (4, 1):
        out += struct.pack("<II", 1_700_000_000, 0)  # precision timestamp
    out += struct.pack("<h", 0x02 if f.models_changed else 0)
    out += struct.pack("<i", 0)  # end of data
    return header(FRAMEOFDATA, out)


def rigid_body_description(name: str, rid: int, version: tuple[int, int]) -> bytes:
    """Name, id, parent id, parent offset, (4.2+) orientation, markers: (3.0+) count, offsets,
    active labels, (4.0+) names."""
    out = cstring(name) + struct.pack("<ii3f", rid, -1, 0, 0, 0)
    if version >= (4, 2):
        out += struct.pack("<4f", 0, 0, 0, 1)
    out += struct.pack("<i", 2) + struct.pack("<3f", 0.1, 0, 0) * 2 + struct.pack("<2i", 0, 0)
    if version >= (4, 0):
        out += cstring("m1") + cstring("m2")
    return out


def model_def(bodies: dict[str, int], version: tuple[int, int]) -> bytes:
    """int32 count; per description: int32 type, (4.1+) int32 byte count, the description.
    A marker set (type 0) and a force plate (type 3) come first, as Motive lists them."""
    descs: list[tuple[int, bytes]] = [(0, cstring("ms") + struct.pack("<i", 1) + cstring("a"))]
    plate = struct.pack("<i", 1) + cstring("FP-1") + struct.pack("<2f", 0.6, 0.4)
    plate += struct.pack("<3f", 0, 0, 0) + struct.pack("<144f", *[0.0] * 144)
    plate += struct.pack("<12f", *[0.0] * 12) + struct.pack("<iii", 1, 0, 1) + cstring("Fz")
    descs.append((3, plate))
    descs += [(1, rigid_body_description(n, i, version)) for n, i in bodies.items()]
    out = struct.pack("<i", len(descs))
    for kind, d in descs:
        out += struct.pack("<i", kind)
        if version >= (4, 1):
            out += struct.pack("<i", len(d))
        out += d
    return header(MODELDEF, out)


@dataclass
class FakeMotive:
    """A unicast NatNet server on 127.0.0.1: answers connect and model-definition requests and
    sends frames to the client's address (where its connect request came from)."""

    version: tuple[int, int]
    bodies: dict[str, int] = field(default_factory=dict)
    sock: socket.socket = field(init=False)
    client: tuple[str, int] | None = None
    keepalives: int = 0

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(65536)
            except (TimeoutError, OSError):
                continue
            msg_id = struct.unpack_from("<H", data)[0]
            if msg_id == CONNECT:
                self.client = addr
                self.sock.sendto(server_info(self.version), addr)
            elif msg_id == REQUEST_MODELDEF:
                self.sock.sendto(model_def(self.bodies, self.version), addr)
            elif msg_id == KEEPALIVE:
                self.keepalives += 1

    def send(self, packet: bytes) -> None:
        assert self.client is not None, "no client connected"
        self.sock.sendto(packet, self.client)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.sock.close()


@contextlib.contextmanager
def silent_motive() -> Iterator[int]:
    """The port of a UDP socket bound on 127.0.0.1 that never answers (Motive not streaming)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    try:
        yield int(sock.getsockname()[1])
    finally:
        sock.close()
