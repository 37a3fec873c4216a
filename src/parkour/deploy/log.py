"""The log of one ``parkour deploy`` session: JSON lines, one per control step and one per
event, flushed as they are written (a crash or a kill keeps everything up to the last line).

Line kinds (key ``kind``):

- ``header`` (first line): ``format`` :data:`FORMAT`, ``version``, the policy, the settings;
- ``step``: ``t`` (s, session clock), ``phase``, ``q`` / ``qd`` [12] (our joint order),
  ``q_target`` / ``kp`` / ``kd`` [12] (the command computed, sent or not), ``sent``,
  ``obs`` [obs_dim] and ``action`` [12] (RUN only, else empty), ``pose`` [7] (x, y, z, qw, qx,
  qy, qz; empty when none), ``pose_age_ms`` (since the last fresh mocap frame; null before the
  first), ``work_ms`` (the tick's computation), ``overrun``, ``waypoint``, ``fault`` (the rule
  of a fault this tick, else "");
- ``transition``: ``t``, ``from``, ``to``, ``message``;
- ``fault``: ``t``, ``rule``, ``response`` (hold / damp), ``message``;
- ``box``: ``t``, ``center`` [2], ``size`` [3], ``yaw``: the box of the run (``--box``, or
  the box rigid body read at START);
- ``summary`` (last line): ``exit_code``, ``reason``, ``steps``, ``overruns``.

Non-finite numbers are written as null (strict JSON); :func:`read_deploy_log` reads them back
as NaN.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

FORMAT = "parkour-deploy-log"
VERSION = 1


def _plain(x: Any) -> Any:
    """JSON-ready: arrays to lists, non-finite floats to None."""
    if isinstance(x, np.ndarray):
        return [_plain(v) for v in x.astype(np.float64).reshape(-1).tolist()]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer, np.bool_)):
        return x.item()
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


class DeployLog:
    """Writes the lines of one session to ``path`` (``None``: keeps nothing)."""

    def __init__(self, path: str | Path | None, header: dict[str, Any] | None = None):
        self.path = None if path is None else Path(path)
        self._f: IO[str] | None = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "w", buffering=1)  # line buffered
        self.write("header", format=FORMAT, version=VERSION, **(header or {}))

    def write(self, kind: str, **data: Any) -> None:
        if self._f is not None:
            self._f.write(json.dumps(_plain({"kind": kind, **data}), allow_nan=False) + "\n")

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


@dataclass
class DeployRecord:
    """A log read back: the step columns as arrays (NaN where the log has null or nothing)
    and the event lines as they are."""

    path: Path
    header: dict[str, Any]
    steps: dict[str, np.ndarray]  # t [N], q [N, 12], q_target [N, 12], pose_age_ms [N], ...
    phases: list[str]  # [N]
    transitions: list[dict[str, Any]] = field(default_factory=list)
    faults: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] | None = None


STEP_ARRAYS = {"q": 12, "qd": 12, "q_target": 12, "kp": 12, "kd": 12, "action": 12, "pose": 7}
STEP_SCALARS = ("t", "pose_age_ms", "work_ms", "overrun", "sent", "waypoint")


def _column(rows: list[dict[str, Any]], key: str, width: int | None) -> np.ndarray:
    def value(r: dict[str, Any]) -> Any:
        v = r.get(key)
        if width is None:
            return np.nan if v is None else float(v)
        if not v:
            return np.full(width, np.nan)
        return np.array([np.nan if x is None else x for x in v], np.float64)
    return np.array([value(r) for r in rows], np.float64).reshape(len(rows), *(
        () if width is None else (width,)))


def read_deploy_log(path: str | Path) -> DeployRecord:
    """Read a log file (or the :data:`~parkour.common.runs.DEPLOY_LOG` in a folder). Raises
    ValueError naming the file and line when it is not a deploy log."""
    from parkour.common.runs import DEPLOY_LOG

    p = Path(path)
    if p.is_dir():
        p = p / DEPLOY_LOG
    if not p.is_file():
        raise FileNotFoundError(f"no deploy log at {p}")
    lines = _parse_lines(p)
    if not lines or lines[0].get("kind") != "header" or lines[0].get("format") != FORMAT:
        raise ValueError(f"{p} is not a {FORMAT} file (its first line is no header)")
    by_kind: dict[str, list[dict[str, Any]]] = {}
    for line in lines[1:]:
        by_kind.setdefault(str(line.get("kind")), []).append(line)
    rows = by_kind.get("step", [])
    steps = {k: _column(rows, k, w) for k, w in STEP_ARRAYS.items()}
    steps.update({k: _column(rows, k, None) for k in STEP_SCALARS})
    summary = by_kind.get("summary", [None])[-1]
    return DeployRecord(p, lines[0], steps, [str(r.get("phase")) for r in rows],
                        by_kind.get("transition", []), by_kind.get("fault", []), summary)


def _parse_lines(p: Path) -> list[dict[str, Any]]:
    from parkour.common.runs import RunFileError, json_lines

    out = []
    for i, row in json_lines(p):
        if not isinstance(row, dict):
            raise RunFileError(p, f"line {i} is not a JSON object")
        out.append(row)
    return out
