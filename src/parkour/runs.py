"""Run directories: names, the one-writer lock, what ``--overwrite`` may delete, and the error
class of every run-file reader. JAX-free (imported by the CLI before anything heavy).

Safety rules (users' folders are never touched outside the run they named):
- a run name is one path component: not empty, no separator, not ``.`` / ``..``, not absolute;
  the resolved run dir must lie inside the resolved runs dir;
- ``--overwrite`` deletes the contents of a directory only when it is a run dir of this tool
  (it holds :data:`RUN_MARKER`, or the ``config.json`` a trainer writes), never the runs dir
  or anything above it;
- one process writes a run: :class:`RunLock` holds an exclusive OS lock (``fcntl.flock``) on
  ``RUN/.lock`` for the life of the trainer; the OS releases it on any exit (a crash or kill -9
  included), so a stale lock file never blocks. A second trainer, ``--overwrite`` or
  ``--resume`` on a locked run fails at once with a line naming the holder's pid.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

RUN_MARKER = ".parkour-run"
"""Written into every run dir the trainer creates: the proof that ``--overwrite`` may clear it."""
LOCK_FILE = ".lock"
"""The lock file inside a run dir (holds the writer's pid and start time)."""
CONFIG_FILE = "config.json"
"""The resolved config of a run (written by the trainer)."""


class RunFileError(ValueError):
    """A run file (config.json, policy.npz / policy.json, a sidecar, metrics) is missing a key,
    has the wrong type or shape, or cannot be parsed. The message is one line naming the file."""

    def __init__(self, path: str | Path, problem: str):
        self.path = Path(path)
        super().__init__(f"{path}: {problem}")


class RunLockedError(RuntimeError):
    """Another process holds the run dir's lock."""


def check_run_name(name: str) -> str:
    """``name`` if it is one plain path component; ValueError otherwise."""
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"run name must be a non-empty folder name, got {name!r}")
    if name in (".", "..") or "/" in name or "\\" in name or os.path.isabs(name):
        raise ValueError(
            f"run name must be one folder name inside the runs dir (no '/', '.', '..' or "
            f"absolute path), got {name!r}"
        )
    if "\x00" in name:
        raise ValueError(f"run name must not hold a NUL byte, got {name!r}")
    return name


def run_dir_in(runs_dir: str | Path, name: str) -> Path:
    """``runs_dir / name``, checked: a valid run name, a runs dir that is not a file, and a
    resolved run dir inside the resolved runs dir (a symlink named like a run cannot lead out)."""
    check_run_name(name)
    root = Path(runs_dir)
    if root.exists() and not root.is_dir():
        raise ValueError(f"runs dir {root} exists and is not a directory")
    run = root / name
    inside = run.resolve().is_relative_to(root.resolve())
    if not inside or run.resolve() == root.resolve():
        raise ValueError(f"run dir {run} resolves to {run.resolve()}, outside the runs dir "
                         f"{root.resolve()}")
    return run


def is_run_dir(path: str | Path) -> bool:
    """Whether ``path`` is a run dir of this tool: it holds :data:`RUN_MARKER`, or a
    ``config.json`` with the trainer's keys (runs written before the marker existed)."""
    path = Path(path)
    if (path / RUN_MARKER).is_file():
        return True
    try:
        doc = json.loads((path / CONFIG_FILE).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and "ppo" in doc and "policy_spec" in doc


def read_json(path: str | Path, kind: type = dict) -> Any:
    """A JSON file whose top level is ``kind``; :class:`RunFileError` otherwise."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFileError(path, "missing") from None
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise RunFileError(path, f"not readable JSON ({type(err).__name__}: {err})") from None
    if not isinstance(doc, kind):
        raise RunFileError(path, f"holds a JSON {type(doc).__name__}, expected an object")
    return doc


def get_key(doc: dict[str, Any], path: str | Path, *keys: str, kind: type | tuple = object) -> Any:
    """``doc[k1][k2]...`` checked: every level present and the value of type ``kind``."""
    node: Any = doc
    for i, k in enumerate(keys):
        if not isinstance(node, dict) or k not in node:
            where = ".".join(keys[: i + 1])
            raise RunFileError(path, f"lacks the key {where!r}")
        node = node[k]
    if not isinstance(node, kind):
        raise RunFileError(path, f"{'.'.join(keys)} is a {type(node).__name__}, expected "
                                 f"{getattr(kind, '__name__', kind)}")
    return node


class RunLock:
    """An exclusive lock on ``run_dir/.lock`` for one writer (context manager).

    ``acquire`` creates the run dir if needed and raises :class:`RunLockedError` at once when
    another process holds the lock; ``release`` (or the process ending, however it ends)
    frees it. The lock file is left in place; it holds the holder's pid for the error line.
    """

    def __init__(self, run_dir: str | Path):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_FILE
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        import fcntl

        self.run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(fd, 200).decode(errors="replace").split()
            os.close(fd)
            pid = holder[0] if holder else "unknown"
            raise RunLockedError(
                f"run dir {self.run_dir} is in use by another parkour process (pid {pid}); "
                "wait for it to finish or stop it"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()} {time.strftime('%Y-%m-%dT%H:%M:%S')}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def clear_run_dir(run_dir: str | Path) -> None:
    """Delete everything inside a run dir of this tool except its lock file (``--overwrite``);
    ValueError when ``run_dir`` is not one (see :func:`is_run_dir`)."""
    import shutil

    run_dir = Path(run_dir)
    if not is_run_dir(run_dir):
        raise ValueError(
            f"{run_dir} is not a parkour run directory (no {RUN_MARKER} or trainer "
            f"{CONFIG_FILE}); --overwrite deletes only runs this tool wrote. Choose another "
            "--run-name or --runs-dir"
        )
    for child in run_dir.iterdir():
        if child.name == LOCK_FILE:
            continue
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()


def mark_run_dir(run_dir: str | Path) -> None:
    """Write :data:`RUN_MARKER` (a run dir of this tool from now on)."""
    (Path(run_dir) / RUN_MARKER).write_text("parkour run directory\n")


def only_lock(run_dir: str | Path) -> bool:
    """Whether ``run_dir`` holds nothing but (possibly) our lock file and marker."""
    return all(c.name in (LOCK_FILE, RUN_MARKER) for c in Path(run_dir).iterdir())
