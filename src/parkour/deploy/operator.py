"""The operator's inputs to ``parkour deploy`` (start, e-stop) and the robot's sport mode.

:class:`OperatorInput` is polled once per control tick in every state and returns the set of
requests it holds (:data:`START`, :data:`ESTOP`). Sources:

- :class:`RemoteButtons`: the Go2 remote, read from ``LowState.wireless_remote`` (40 bytes;
  bytes 2-3 are the 16 button bits, little endian: R1 0, L1 1, start 2, select 3, R2 4, L2 5,
  F1 6, F2 7, A 8, B 9, X 10, Y 11, up 12, right 13, down 14, left 15, the layout
  unitree_rl_gym's deploy_real reads). start = :data:`START`, select = :data:`ESTOP` (its
  damping button).
- :class:`KeyboardInput`: Enter on the terminal = :data:`START`; ``q`` then Enter =
  :data:`ESTOP` (Ctrl-C always e-stops, through the session's signal handling).
- :class:`AutoStart`: :data:`START` once ``after_s`` of clock time passed (rehearsals in
  simulation, loopback tests).
- :class:`AnyInput` joins several.

:class:`SportMode` is what must be released before low-level commands reach the motors (the
Go2's sport-mode service, through MotionSwitcher as Unitree's go2_stand_example does):
:class:`UnitreeMotionSwitcher` on the robot, :class:`NoSportMode` for a simulator.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, Protocol

START = "start"
ESTOP = "estop"

REMOTE_BUTTON_BITS = {"R1": 0, "L1": 1, "start": 2, "select": 3, "R2": 4, "L2": 5, "F1": 6,
                      "F2": 7, "A": 8, "B": 9, "X": 10, "Y": 11, "up": 12, "right": 13,
                      "down": 14, "left": 15}
"""Bit of each button in bytes 2-3 (little endian) of ``LowState.wireless_remote``."""


class OperatorInput(Protocol):
    def poll(self) -> set[str]:
        """The requests (:data:`START`, :data:`ESTOP`) made since the last poll (a held e-stop
        button is reported at every poll)."""
        ...


def remote_buttons(data: bytes) -> set[str]:
    """The names of the buttons pressed in a ``wireless_remote`` message (empty when the
    message is shorter than 4 bytes: no remote connected)."""
    if len(data) < 4:
        return set()
    keys = int.from_bytes(bytes(data[2:4]), "little")
    return {name for name, bit in REMOTE_BUTTON_BITS.items() if keys >> bit & 1}


class RemoteButtons:
    """start (on its press) = START, select (while held) = ESTOP, from ``read()``: the latest
    ``wireless_remote`` bytes (None before the first low state)."""

    def __init__(self, read: Callable[[], bytes | None]):
        self._read = read
        self._start_was_down = True  # a start held at launch is not a press

    def poll(self) -> set[str]:
        data = self._read()
        pressed = remote_buttons(data or b"")
        out = {ESTOP} if "select" in pressed else set()
        start_down = "start" in pressed
        if start_down and not self._start_was_down:
            out.add(START)
        self._start_was_down = start_down
        return out


class KeyboardInput:
    """Lines typed on stdin, read by a daemon thread: an empty line = START, ``q`` = ESTOP."""

    def __init__(self, stream: Any = None):
        self._lines: queue.Queue[str] = queue.Queue()
        self._stream = sys.stdin if stream is None else stream
        threading.Thread(target=self._read, daemon=True, name="parkour-keyboard").start()

    def _read(self) -> None:
        try:
            for line in self._stream:
                self._lines.put(line.strip().lower())
        except (OSError, ValueError):  # no terminal (closed or captured stdin): no keyboard
            return

    def poll(self) -> set[str]:
        out: set[str] = set()
        while not self._lines.empty():
            out.add(ESTOP if self._lines.get_nowait() == "q" else START)
        return out


class AutoStart:
    """START once ``after_s`` seconds of ``clock`` passed since the first poll."""

    def __init__(self, after_s: float, clock: Callable[[], float] = time.monotonic):
        self.after_s, self._clock = after_s, clock
        self._t0: float | None = None

    def poll(self) -> set[str]:
        now = self._clock()
        if self._t0 is None:
            self._t0 = now
        return {START} if now - self._t0 >= self.after_s else set()


class AnyInput:
    """The union of several inputs."""

    def __init__(self, inputs: Iterable[OperatorInput]):
        self.inputs = list(inputs)

    def poll(self) -> set[str]:
        out: set[str] = set()
        for i in self.inputs:
            out |= i.poll()
        return out


class SportMode(Protocol):
    def release(self) -> str:
        """Stop the robot's own controller so that low-level commands act; returns one line
        saying what was done. Raises RuntimeError when it cannot."""
        ...


class NoSportMode:
    """A robot without a sport mode (the simulator)."""

    def release(self) -> str:
        return "no sport mode on this robot"


class UnitreeMotionSwitcher:
    """The Go2's sport mode released through ``unitree_sdk2py``'s MotionSwitcherClient: ask
    the active mode (CheckMode) and release it (ReleaseMode) until none is active, as Unitree's
    go2_stand_example does. Needs ``ChannelFactoryInitialize`` first (the DDS transport)."""

    def __init__(self, attempts: int = 10, wait_s: float = 1.0):
        self.attempts, self.wait_s = attempts, wait_s

    def release(self) -> str:
        try:
            from unitree_sdk2py.comm.motion_switcher.motion_switcher_client import (
                MotionSwitcherClient,
            )
        except ImportError as err:
            raise RuntimeError(f"releasing sport mode needs unitree_sdk2py: {err}") from err
        client = MotionSwitcherClient()
        client.SetTimeout(5.0)
        client.Init()
        for _ in range(self.attempts):
            code, result = client.CheckMode()
            name = (result or {}).get("name", "") if code == 0 else "?"
            if code == 0 and not name:
                return "sport mode released"
            client.ReleaseMode()
            time.sleep(self.wait_s)
        raise RuntimeError(f"sport mode still active after {self.attempts} release attempts")
