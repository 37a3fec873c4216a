"""Pose sources: a recording (JSON / CSV) and a push-fed source for a live
motion-capture client (see docs/deployment.md for wiring an OptiTrack NatNet client to it)."""

from __future__ import annotations

import bisect
import csv
import json
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from parkour.deploy.interfaces import Pose

CSV_COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")


def _pose(t: float, pos: Sequence[float], quat: Sequence[float]) -> Pose:
    p = np.asarray(pos, np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"pose at t={t}: invalid position {list(np.ravel(p))}")
    q = np.asarray(quat, np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-6:
        raise ValueError(f"pose at t={t}: invalid quaternion {list(quat)}")
    return Pose(position=p.astype(np.float32), quat=(q / n).astype(np.float32), time=t)


def load_poses(path: str | Path) -> list[Pose]:
    """Read poses from JSON (a list of {"t", "position": [3], "quat": [w, x, y, z]}) or CSV
    (header t,x,y,z,qw,qx,qy,qz); sorted by time."""
    p = Path(path)
    if p.suffix.lower() == ".json":
        rows = json.loads(p.read_text())
        poses = [_pose(float(r["t"]), r["position"], r["quat"]) for r in rows]
    elif p.suffix.lower() == ".csv":
        with open(p, newline="") as f:
            reader = csv.DictReader(f)
            missing = set(CSV_COLUMNS) - set(reader.fieldnames or ())
            if missing:
                raise ValueError(f"{p}: missing CSV columns {sorted(missing)}")
            poses = [
                _pose(float(r["t"]), [float(r[k]) for k in "xyz"],
                      [float(r[k]) for k in ("qw", "qx", "qy", "qz")])
                for r in reader
            ]
    else:
        raise ValueError(f"{p}: pose files must be .json or .csv")
    if not poses:
        raise ValueError(f"{p} holds no poses")
    return sorted(poses, key=lambda q: q.time)


class RecordedPoseSource:
    """Replays recorded poses: the latest pose with time <= clock() - start (zero-order hold)."""

    def __init__(self, poses: Sequence[Pose], clock: Callable[[], float] | None = None):
        self.poses = list(poses)
        self._times = [p.time for p in self.poses]
        self._clock = clock or time.monotonic
        self._t0 = self._clock()

    @staticmethod
    def from_file(path: str | Path, clock: Callable[[], float] | None = None) -> RecordedPoseSource:
        return RecordedPoseSource(load_poses(path), clock)

    def read_pose(self) -> Pose:
        t = self._clock() - self._t0 + self._times[0]
        i = max(0, bisect.bisect_right(self._times, t) - 1)
        return self.poses[i]


class PushPoseSource:
    """Thread-safe latest-pose holder fed by a live client's callback via :meth:`update`;
    :meth:`read_pose` refuses poses older than ``max_age_s`` (a dropped mocap stream)."""

    def __init__(self, max_age_s: float = 0.1, clock: Callable[[], float] | None = None):
        self.max_age_s = max_age_s
        self._clock = clock or time.monotonic
        self._lock = threading.Lock()
        self._pose: Pose | None = None
        self._stamp = -np.inf

    def update(self, position: Sequence[float], quat_wxyz: Sequence[float]) -> None:
        pose = _pose(self._clock(), position, quat_wxyz)
        with self._lock:
            self._pose, self._stamp = pose, pose.time

    def read_pose(self) -> Pose:
        with self._lock:
            pose, stamp = self._pose, self._stamp
        if pose is None:
            raise RuntimeError("no pose received yet")
        age = self._clock() - stamp
        if age > self.max_age_s:
            raise RuntimeError(f"the latest pose is {age:.3f} s old (> {self.max_age_s} s)")
        return pose
