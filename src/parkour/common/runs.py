"""Run directories: the one owner of their layout (file names, config / metrics readers, run
names), the one-writer lock, what ``--overwrite`` may delete, and the error class of every
run-file reader. JAX-free (imported by the CLI before anything heavy).

Layout of a run dir ``RUN`` (every other module takes these names from here)::

    RUN/config.json            CONFIG_FILE       resolved config (ppo, env under extra.train.env)
    RUN/metrics.jsonl          METRICS_FILE      one JSON row per iteration (env_steps, ...)
    RUN/checkpoints/step_N/    CHECKPOINT_DIR    orbax checkpoints (parkour.ppo.checkpoint)
    RUN/policy.npz             POLICY_FILE       final actor params + normalizer (no pickle)
    RUN/policy.json            POLICY_SPEC_FILE  what builds the actor from policy.npz
    RUN/tb/                    TB_DIR            TensorBoard events
    RUN/eval/height_sweep.json EVAL_DIR, HEIGHT_SWEEP / VELOCITY_SWEEP (.json, .csv): parkour eval
    RUN/curves.png             CURVES_FILE       training curves
    RUN/deploy/<stamp>/deploy.jsonl  DEPLOY_DIR, DEPLOY_LOG: one ``parkour deploy`` session
    RUN/deploy/<stamp>/deploy.png    DEPLOY_PLOT: ``parkour plot`` of that log
    RUN/.parkour-run, RUN/.lock                  marker and one-writer lock (below)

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

import dataclasses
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
METRICS_FILE = "metrics.jsonl"
"""One JSON row per training iteration."""
CHECKPOINT_DIR = "checkpoints"
"""Folder of the run's orbax checkpoints ``step_NNNNNNNNN``."""
POLICY_FILE = "policy.npz"
"""The final (or last good) actor params and normalizer, plain npz."""
POLICY_SPEC_FILE = "policy.json"
"""What builds the actor network for :data:`POLICY_FILE` (network config, layout, eps)."""
TB_DIR = "tb"
"""TensorBoard event folder."""
EVAL_DIR = "eval"
"""``parkour eval``'s default output folder inside a run."""
REACHED_DR_DIR = "dr-reached"
"""``parkour ablate``'s second evaluation inside ``RUN/eval``: at the DR scale the run reached
(its last rows' mean ``env/dr_scale``), for the variants whose DR scale follows the
curriculum."""
HEIGHT_SWEEP = "height_sweep"
"""Stem of the height sweep's files (``.json`` / ``.csv``) in an eval folder."""
VELOCITY_SWEEP = "velocity_sweep"
"""Stem of the velocity sweep's files in an eval folder."""
CURVES_FILE = "curves.png"
"""The training curves ``parkour train`` / ``parkour plot RUN`` draw."""
DEPLOY_DIR = "deploy"
"""``parkour deploy``'s folder inside the policy's folder: one sub-folder per session."""
DEPLOY_LOG = "deploy.jsonl"
"""The step-by-step log of one ``parkour deploy`` session (``parkour.deploy.log``)."""
DEPLOY_PLOT = "deploy.png"
"""``parkour plot`` of a deploy log: joint tracking, pose age, loop timing."""
ENV_CONFIG_KEYS = ("extra", "train", "env")
"""Where the env config sits inside :data:`CONFIG_FILE`."""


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


# ------------------------------------------------------------------------------------------------
# Reading a run
# ------------------------------------------------------------------------------------------------
def has_metrics(run_dir: str | Path) -> bool:
    """Whether ``run_dir`` holds a :data:`METRICS_FILE` (a training run, finished or not)."""
    return (Path(run_dir) / METRICS_FILE).is_file()


def has_config(run_dir: str | Path) -> bool:
    """Whether ``run_dir`` holds a trainer's :data:`CONFIG_FILE`."""
    return (Path(run_dir) / CONFIG_FILE).is_file()


def sweep_file(run_dir: str | Path, stem: str, sub: str | None = None) -> Path:
    """``RUN/eval/<stem>.json``: a sweep :func:`parkour.evaluation.evaluate.evaluate` writes by
    default
    (``RUN/eval/<sub>/<stem>.json`` with ``sub``, e.g. :data:`REACHED_DR_DIR`)."""
    folder = Path(run_dir) / EVAL_DIR
    return (folder / sub if sub else folder) / f"{stem}.json"


def run_dir_of(source: str | Path) -> Path:
    """The run directory of a run dir or of one of its checkpoints (``RUN/checkpoints/step_N``).
    FileNotFoundError when ``source`` is neither."""
    p = Path(source)
    if has_config(p):
        return p
    if p.parent.name == CHECKPOINT_DIR and has_config(p.parent.parent):
        return p.parent.parent
    raise FileNotFoundError(f"{p} is neither a run directory (with {CONFIG_FILE}) nor a "
                            "checkpoint inside one")


def env_config_dict(run_dir: str | Path) -> dict[str, Any]:
    """The env config a run was trained with, as the JSON dict the trainer wrote
    (``config.json`` -> extra -> train -> env); a RunFileError when it has none."""
    path = Path(run_dir) / CONFIG_FILE
    doc = read_json(path)
    extra = doc.get("extra")
    if not isinstance(extra, dict) or not isinstance(extra.get("train"), dict) or (
            extra["train"].get("env") is None):
        raise RunFileError(path, "has no extra.train.env: not a 'parkour train' run")
    return get_key(doc, path, *ENV_CONFIG_KEYS, kind=dict)


RETIRED_FIELDS: dict[tuple[str, str], Any] = {
    ("CurriculumConfig", "num_waypoints"): 3,
    ("CurriculumConfig", "min_height"): 0.02,
    ("CurriculumConfig", "max_height_range"): 0.43,
}
"""Config fields that older runs' ``config.json`` hold and this version no longer has, with the
value they always had (the curriculum's copies of the terrain's box bounds, now only
``TerrainConfig``, and of the waypoint count, now ``spec.NUM_WAYPOINTS``). Read at that value they
are dropped; any other value is a ValueError (this version cannot reproduce that run)."""


def _drop_retired(cls: str, value: dict) -> dict:
    """``value`` without the :data:`RETIRED_FIELDS` of config class ``cls``."""
    out = dict(value)
    for (owner, name), old in RETIRED_FIELDS.items():
        if owner == cls and name in out:
            if out[name] != old:
                raise ValueError(f"{cls}.{name} = {out[name]!r} in the run config: the field is "
                                 f"retired and only its old value {old!r} can be read")
            del out[name]
    return out


def config_from_dict(default: Any, value: Any) -> Any:
    """Rebuild a (nested, frozen) dataclass config from its JSON dict (the inverse of
    ``parkour.training.config.to_dict``): fields not in ``value`` keep ``default``'s, lists become
    tuples, :data:`RETIRED_FIELDS` at their old value are dropped; a field the dataclass does
    not have is a ValueError naming it."""
    is_instance = dataclasses.is_dataclass(default) and not isinstance(default, type)
    if is_instance and isinstance(value, dict):
        value = _drop_retired(type(default).__name__, value)
        names = {f.name for f in dataclasses.fields(default) if f.init}
        unknown = sorted(set(value) - names)
        if unknown:
            raise ValueError(
                f"unknown {type(default).__name__} fields in the run config: {unknown}"
            )
        kw = {k: config_from_dict(getattr(default, k), v) for k, v in value.items()}
        return dataclasses.replace(default, **kw)
    if isinstance(value, list):
        return tuple(config_from_dict(None, v) for v in value)
    return value


def read_metrics(run_dir: str | Path) -> list[dict]:
    """The rows of :data:`METRICS_FILE`; a missing file is a FileNotFoundError naming the run, a
    bad line a RunFileError naming file and line (a torn LAST line, what a killed trainer
    leaves, is skipped)."""
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: is {run_dir} a training run directory?")
    rows = []
    for i, row in json_lines(path):
        if not isinstance(row, dict) or not isinstance(row.get("env_steps"), int):
            raise RunFileError(path, f"line {i} is not a metrics row (no integer env_steps)")
        rows.append(row)
    return rows


def json_lines(path: Path) -> list[tuple[int, Any]]:
    """(line number, value) of each non-blank line of a JSON-lines file this tool appends to
    (metrics, a deploy log); a torn LAST line, what a killed writer leaves, is skipped; any other
    line that is not JSON is a RunFileError naming file and line."""
    lines = path.read_text().splitlines()
    out = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            out.append((i, json.loads(line)))
        except json.JSONDecodeError as err:
            if i == len(lines):
                break
            raise RunFileError(path, f"line {i} is not valid JSON: {err}") from None
    return out


def read_metrics_or_empty(run_dir: str | Path) -> list[dict]:
    """:func:`read_metrics`, or [] when the run has no metrics file yet."""
    return read_metrics(run_dir) if has_metrics(run_dir) else []


def trained_env_steps(source: str | Path | None) -> int | None:
    """Env steps of the last metrics row of the run of ``source`` (a run dir or one of its
    checkpoints); None without a source or metrics. A torn or bad line is skipped."""
    if source is None:
        return None
    path = run_dir_of(source) / METRICS_FILE
    if not path.is_file():
        return None
    last = None
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict):
            last = row.get("env_steps", last)
    return last
