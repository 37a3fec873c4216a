"""The Go2's ``LowCmd_`` message (unitree_go IDL): its checksum and how a command fills it.

The Go2 drops a ``rt/lowcmd`` whose ``crc`` field is wrong. The checksum is CRC-32 with the
polynomial 0x04C11DB7, initial value 0xFFFFFFFF, no reflection and no final XOR (the
CRC-32/MPEG-2 parameters), taken over the message packed as its C struct (812 bytes,
little-endian, natural alignment) read as 32-bit little-endian words, each word fed most
significant bit first, the last word (the crc field itself) left out. It is computed here with
numpy, so the transport does not need the SDK's compiled ``crc_amd64.so`` / ``crc_aarch64.so``,
which the index's ``unitree-sdk2`` wheel lacks; ``tests/deploy/test_dds.py`` checks it against
the SDK's own pure-Python ``CRC._crc_py`` and against its compiled library where that loads.

The C layout of ``LowCmd_`` (offsets in bytes):

    0   head uint8[2], level_flag uint8, frame_reserve uint8
    4   sn uint32[2], version uint32[2]
    20  bandwidth uint16, 2 padding
    24  motor_cmd[20]: mode uint8, 3 padding, q dq tau kp kd float32, reserve uint32[3] (36 each)
    744 bms_cmd: off uint8, reserve uint8[3]
    748 wireless_remote uint8[40], led uint8[12], fan uint8[2], gpio uint8, 1 padding
    804 reserve uint32
    808 crc uint32
"""

from __future__ import annotations

import functools
import struct
from typing import Any

import numpy as np

LOW_CMD_FORMAT = "<4B4IH2x" + "B3x5f3I" * 20 + "4B" + "40B12B2BBx" + "2I"
LOW_CMD_BYTES = 812
POLYNOMIAL = 0x04C11DB7
NUM_MOTORS = 20  # LowCmd_ carries 20 motor slots; the Go2 uses the first 12
POS_STOP = 2.146e9  # the SDK's "no position command" value
VEL_STOP = 16000.0  # the SDK's "no velocity command" value
MODE_SERVO = 0x01  # motor mode: PD servo (0x00: off)

assert struct.calcsize(LOW_CMD_FORMAT) == LOW_CMD_BYTES


@functools.lru_cache(maxsize=1)
def _table() -> np.ndarray:
    """CRC of each byte value shifted to the top of the register [256] uint32."""
    crc = np.arange(256, dtype=np.uint64) << np.uint64(24)
    for _ in range(8):
        top = (crc & np.uint64(0x80000000)) != 0
        crc = ((crc << np.uint64(1)) & np.uint64(0xFFFFFFFF)) ^ np.where(
            top, np.uint64(POLYNOMIAL), np.uint64(0))
    return crc.astype(np.uint32)


def crc32_mpeg2(data: bytes, crc: int = 0xFFFFFFFF) -> int:
    """CRC-32/MPEG-2 of ``data`` (the catalogue's check value of b"123456789" is 0x0376E6E7)."""
    table = _table()
    for byte in data:
        crc = ((crc << 8) & 0xFFFFFFFF) ^ int(table[((crc >> 24) ^ byte) & 0xFF])
    return crc


def words_crc(words: np.ndarray) -> int:
    """The Go2 checksum of 32-bit words, each fed most significant bit first."""
    return crc32_mpeg2(np.asarray(words, np.uint32).astype(">u4").tobytes())


def pack_low_cmd(msg: Any) -> bytes:
    """The 812 bytes of a ``LowCmd_`` (any object with its fields) as its C struct."""
    values: list[Any] = [*msg.head, msg.level_flag, msg.frame_reserve, *msg.sn, *msg.version,
                         msg.bandwidth]
    for i in range(NUM_MOTORS):
        m = msg.motor_cmd[i]
        values += [m.mode, m.q, m.dq, m.tau, m.kp, m.kd, *m.reserve]
    values += [msg.bms_cmd.off, *msg.bms_cmd.reserve, *msg.wireless_remote, *msg.led, *msg.fan,
               msg.gpio, msg.reserve, msg.crc]
    return struct.pack(LOW_CMD_FORMAT, *values)


def low_cmd_crc(msg: Any) -> int:
    """The ``crc`` field a ``LowCmd_`` must carry: over every 32-bit word but the last."""
    words = np.frombuffer(pack_low_cmd(msg), dtype="<u4")
    return words_crc(words[:-1])


def fill_low_cmd(msg: Any, q: np.ndarray, dq: np.ndarray, kp: np.ndarray, kd: np.ndarray,
                 tau: np.ndarray) -> Any:
    """Write one command (SDK motor order, [12] each) into a default ``LowCmd_``: the header
    bytes 0xFE 0xEF, level flag 0xFF (low level), the 12 Go2 motors in servo mode, the other 8
    slots off with the "no command" values, then the crc. Returns ``msg``."""
    msg.head[0], msg.head[1] = 0xFE, 0xEF
    msg.level_flag = 0xFF
    msg.gpio = 0
    for i in range(NUM_MOTORS):
        mc = msg.motor_cmd[i]
        if i < 12:
            mc.mode, mc.q, mc.dq = MODE_SERVO, float(q[i]), float(dq[i])
            mc.kp, mc.kd, mc.tau = float(kp[i]), float(kd[i]), float(tau[i])
        else:
            mc.mode, mc.q, mc.dq, mc.kp, mc.kd, mc.tau = 0x00, POS_STOP, VEL_STOP, 0.0, 0.0, 0.0
    msg.crc = low_cmd_crc(msg)
    return msg
