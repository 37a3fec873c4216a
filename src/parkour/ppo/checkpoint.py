"""Training checkpoints (orbax) and the final policy file (plain npz, no pickle).

Layout under ``<run_dir>/checkpoints``::

    step_000000100/          one complete checkpoint (iteration 100)
        state/               orbax StandardCheckpointHandler output (the full TrainState)
        meta.json            iteration, env steps, policy spec; written LAST
    .tmp-step_000000200-*/   a checkpoint being written (ignored)
    .del-step_000000050-*/   a rotated checkpoint being deleted (ignored)

Atomicity: a checkpoint is written into a ``.tmp-*`` directory (orbax itself also writes to a
temporary name and renames on finalize), ``meta.json`` is written and fsynced after the arrays,
and only then is the directory renamed to ``step_XXXXXXXXX`` with ``os.replace`` (atomic on POSIX
filesystems). :func:`list_checkpoints` accepts only ``step_*`` directories that hold both
``meta.json`` and orbax's ``_CHECKPOINT_METADATA``, so a crash at any point leaves either the old
set of checkpoints or the old set plus the complete new one. Rotation renames a checkpoint to
``.del-*`` before deleting it, so an interrupted deletion never leaves a half-deleted
``step_*``; :func:`clean_leftovers` (called by the trainer, under the run's lock, when a run is
resumed) removes the ``.tmp-*`` / ``.del-*`` folders and incomplete ``step_*`` folders a crash
left. :func:`restore_newest` falls back from an unreadable newest checkpoint to the previous
complete one and reports what it skipped.

Earlier layouts: when a checkpoint's tree is not the target's, a ``migrate`` function (the env's
``migrate_state`` hook, :class:`parkour.ppo.protocol.MigrateStateEnv`) may map the saved arrays,
read as nested dicts by name, onto the current layout; every array must then match the target's
shape and dtype, else the restore fails as before.

Several processes (:mod:`parkour.common.distributed`): saves and restores are collective, every
process calls them with the same state; orbax writes each process's shards into one temporary
folder (a fixed name, ``.tmp-step_*-multi``, so that all processes name the same one), then
process 0 alone writes ``meta.json``, renames and rotates, between barriers. This assumes a
filesystem all processes see (one host, NFS, a cluster file system).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import uuid
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import traverse_util
from jax.sharding import NamedSharding, PartitionSpec

from parkour.common import distributed
from parkour.common.runs import POLICY_FILE, POLICY_SPEC_FILE, RunFileError, read_json

META_FILE = "meta.json"
STATE_DIR = "state"
_STEP_RE = re.compile(r"^step_(\d{9})$")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete, corrupt or does not match the current setup."""


def checkpoint_path(root: Path, iteration: int) -> Path:
    return Path(root) / f"step_{iteration:09d}"


def _is_complete(path: Path) -> bool:
    return (path / META_FILE).is_file() and (path / STATE_DIR / "_CHECKPOINT_METADATA").is_file()


def list_checkpoints(root: Path) -> list[tuple[int, Path]]:
    """Complete checkpoints under ``root`` as (iteration, path), oldest first."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = []
    for child in root.iterdir():
        m = _STEP_RE.match(child.name)
        if m and child.is_dir() and _is_complete(child):
            found.append((int(m.group(1)), child))
    return sorted(found)


def latest_checkpoint(root: Path) -> Path | None:
    """The newest complete checkpoint under ``root``, or None."""
    ckpts = list_checkpoints(root)
    return ckpts[-1][1] if ckpts else None


def read_meta(path: Path) -> dict[str, Any]:
    path = Path(path)
    try:
        return json.loads((path / META_FILE).read_text())
    except (OSError, ValueError) as err:
        raise CheckpointError(f"checkpoint {path} has no readable {META_FILE}: {err}") from err


# --- typed PRNG keys <-> raw key data (orbax stores plain arrays) -------------------------------
def _is_typed_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_savable(tree: Any) -> Any:
    """Typed keys -> raw key data; zero-size arrays (e.g. MJX's empty ``act``), which orbax
    cannot write, -> a scalar placeholder restored from the template's shape."""

    def out(x: Any) -> Any:
        if _is_typed_key(x):
            return jax.random.key_data(x)
        if getattr(x, "size", 1) == 0:
            return _placeholder(x)
        return x

    return jax.tree.map(out, tree)


def _placeholder(x: Any) -> jax.Array:
    """A scalar int8 0 in the place of a zero-size array, replicated over the mesh ``x`` lies
    on: with several processes orbax writes only global arrays (a process-local placeholder is
    refused: "Cannot serialize host local jax.Array ... in multi-host setting")."""
    sharding = getattr(x, "sharding", None)
    if isinstance(sharding, NamedSharding):
        replicated = NamedSharding(sharding.mesh, PartitionSpec())
        return jax.make_array_from_callback((), replicated, lambda _: np.zeros((), np.int8))
    return jnp.zeros((), jnp.int8)


def _from_savable(restored: Any, like: Any) -> Any:
    def back(r: Any, t: Any) -> Any:
        if _is_typed_key(t):
            return jax.random.wrap_key_data(r, impl=jax.random.key_impl(t))
        if getattr(t, "size", 1) == 0:
            return jnp.zeros(t.shape, t.dtype)
        return r

    return jax.tree.map(back, restored, like)


def _fsync_write(path: Path, text: str) -> None:
    with open(path, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def save_checkpoint(
    root: Path, iteration: int, state: Any, meta: dict[str, Any], keep: int = 0
) -> Path:
    """Atomically save ``state`` (any pytree of jax arrays) as checkpoint ``iteration``.

    ``keep > 0`` deletes all but the ``keep`` newest complete checkpoints afterwards.
    """
    root = Path(root).absolute()  # orbax (tensorstore) needs absolute paths
    final = checkpoint_path(root, iteration)
    multi, main = distributed.process_count() > 1, distributed.is_main()
    tmp = root / (f".tmp-{final.name}-multi" if multi
                  else f".tmp-{final.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    if main:
        root.mkdir(parents=True, exist_ok=True)
        if multi and tmp.exists():  # what a crashed multi-process save of this step left
            shutil.rmtree(tmp)
        tmp.mkdir()
    distributed.barrier("parkour: checkpoint folder")
    try:
        checkpointer = ocp.Checkpointer(ocp.StandardCheckpointHandler())
        checkpointer.save(tmp / STATE_DIR, _to_savable(state))
        distributed.barrier("parkour: checkpoint arrays written")
        if main:
            _fsync_write(tmp / META_FILE,
                         json.dumps({**meta, "iteration": int(iteration)}, indent=1))
            if final.exists():  # a stale, incomplete directory of the same name
                shutil.rmtree(final)
            os.replace(tmp, final)
    except BaseException:
        if main:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    if keep > 0 and main:
        for _, old in list_checkpoints(root)[:-keep]:
            _delete(old)
    distributed.barrier("parkour: checkpoint saved")
    return final


def _delete(path: Path) -> None:
    """Rename to ``.del-*`` (atomic), then delete: never a half-deleted ``step_*``."""
    gone = path.parent / f".del-{path.name}-{uuid.uuid4().hex[:8]}"
    os.replace(path, gone)
    shutil.rmtree(gone, ignore_errors=True)


def clean_leftovers(root: Path) -> list[Path]:
    """Delete what interrupted saves and rotations left under ``root``: ``.tmp-*`` and
    ``.del-*`` folders and ``step_*`` folders that are not complete. Only call it while
    holding the run's lock (no other process is writing). Returns the deleted paths."""
    root = Path(root)
    if not root.is_dir():
        return []
    removed = []
    for child in sorted(root.iterdir()):
        stale = child.name.startswith((".tmp-", ".del-"))
        broken = bool(_STEP_RE.match(child.name)) and not _is_complete(child)
        if child.is_dir() and (stale or broken):
            shutil.rmtree(child, ignore_errors=True)
            removed.append(child)
    return removed


Migrate = Callable[[dict[str, Any]], dict[str, Any]]
"""A saved state as nested dicts of arrays (by field name), earlier layout -> current layout."""


def restore_newest(
    root: Path, like: Any, check: Any = None, migrate: Migrate | None = None
) -> tuple[Path, Any, dict[str, Any], list[str]]:
    """Restore the newest checkpoint under ``root`` that reads back, falling back to older
    complete ones. ``check(state, meta)`` may raise :class:`CheckpointError` to reject one.
    Returns (path, state, meta, skipped: one line per checkpoint skipped and why); raises
    CheckpointError when none is usable (with the newest one's reason)."""
    skipped: list[str] = []
    first_error: CheckpointError | None = None
    for _, path in reversed(list_checkpoints(root)):
        try:
            meta = read_meta(path)
            state = restore_checkpoint(path, like, migrate)
            if check is not None:
                check(state, meta)
            return path, state, meta, skipped
        except CheckpointError as err:
            first_error = first_error or err
            skipped.append(f"skipped checkpoint {path.name}: {str(err).splitlines()[0]}")
    if first_error is None:
        raise CheckpointError(f"{root} holds no complete checkpoint")
    raise first_error


def restore_checkpoint(path: Path, like: Any, migrate: Migrate | None = None) -> Any:
    """Restore the full state saved at ``path`` into the structure, dtypes and shardings of
    ``like`` (a state of the same setup, e.g. a freshly initialized one); a checkpoint of
    another tree is read through ``migrate`` when one is given (module docstring)."""
    path = Path(path).absolute()
    if not path.is_dir():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if not _is_complete(path):
        raise CheckpointError(
            f"checkpoint {path} is incomplete (no {META_FILE} or orbax metadata); it was "
            "probably interrupted while being written"
        )
    savable = _to_savable(like)
    abstract = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), savable
    )
    try:
        checkpointer = ocp.Checkpointer(ocp.StandardCheckpointHandler())
        restored = checkpointer.restore(path / STATE_DIR, abstract)
    except Exception as err:  # orbax/tensorstore raise many types
        if migrate is not None:
            migrated = _restore_migrated(path, savable, migrate)
            if migrated is not None:
                return _from_savable(migrated, like)
        # orbax's messages run over several lines (a tree dump): keep the first, one line in all
        first = (str(err).strip().splitlines() or [""])[0].strip().rstrip(":")
        raise CheckpointError(
            f"could not restore checkpoint {path} ({type(err).__name__}: {first}): it is "
            "corrupt, or was written by a different config / env or another version of parkour "
            "(shapes or tree structure differ). A corrupt one: delete that directory to resume "
            "from the previous checkpoint; another version: resume with that version, or start "
            "a new run."
        ) from err
    return _from_savable(restored, like)


def _key_name(k: Any) -> Any:
    """The name a pytree path entry has in a restored nested dict."""
    for attr in ("name", "key", "idx"):  # GetAttrKey, DictKey, SequenceKey
        if hasattr(k, attr):
            return getattr(k, attr)
    raise TypeError(f"unsupported pytree path entry {k!r}")


def _restore_migrated(path: Path, savable: Any, migrate: Migrate) -> Any | None:
    """The checkpoint's arrays through ``migrate``, placed into ``savable``'s tree (its
    shardings); None when an array is missing or differs in shape or dtype."""
    try:
        tree = migrate(restore_raw(path))
        leaves, treedef = jax.tree_util.tree_flatten_with_path(savable)
        out = []
        for key_path, target in leaves:
            node: Any = tree
            for k in key_path:
                node = node[_key_name(k)]
            value = np.asarray(node)
            if value.shape != target.shape or value.dtype != target.dtype:
                return None
            out.append(jax.device_put(value, target.sharding))
    except (CheckpointError, KeyError, IndexError, TypeError, ValueError):
        return None
    return jax.tree_util.tree_unflatten(treedef, out)


def restore_raw(path: Path) -> dict[str, Any]:
    """Restore a checkpoint's state as nested dicts of numpy arrays (no target needed)."""
    path = Path(path)
    if not _is_complete(path):
        raise CheckpointError(f"checkpoint {path} is missing or incomplete")
    try:
        checkpointer = ocp.Checkpointer(ocp.StandardCheckpointHandler())
        restored = checkpointer.restore(path / STATE_DIR)
    except Exception as err:
        raise CheckpointError(f"could not read checkpoint {path}: {err}") from err
    return jax.tree.map(np.asarray, restored)


# --- final policy as plain data ----------------------------------------------------------------
def save_policy(
    run_dir: Path, params: Any, normalizer: dict[str, Any], spec: dict[str, Any]
) -> Path:
    """Write ``policy.npz`` (actor+critic params and normalizer stats, flat "a/b/c" keys) and
    ``policy.json`` (the spec needed to rebuild the networks) into ``run_dir`` atomically."""
    run_dir = Path(run_dir)
    flat: dict[str, np.ndarray] = {}
    for k, v in traverse_util.flatten_dict(params, sep="/").items():
        flat[f"params/{k}"] = np.asarray(v)
    for name, stats in normalizer.items():
        for field in ("mean", "var", "count"):
            flat[f"normalizer/{name}/{field}"] = np.asarray(getattr(stats, field))
    tmp = run_dir / f".{POLICY_FILE}.tmp"
    with open(tmp, "wb") as f:
        np.savez(f, allow_pickle=False, **flat)
    os.replace(tmp, run_dir / POLICY_FILE)
    _fsync_write(run_dir / f".{POLICY_SPEC_FILE}.tmp", json.dumps(spec, indent=1))
    os.replace(run_dir / f".{POLICY_SPEC_FILE}.tmp", run_dir / POLICY_SPEC_FILE)
    return run_dir / POLICY_FILE


def read_policy_file(run_dir: Path) -> tuple[dict, dict[str, dict[str, np.ndarray]], dict]:
    """Inverse of :func:`save_policy`: (params, {"actor": {mean, var, count}, ...}, spec)."""
    run_dir = Path(run_dir)
    path = run_dir / POLICY_FILE
    try:
        with np.load(path, allow_pickle=False) as data:
            flat = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise RunFileError(path, "missing") from None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:
        raise RunFileError(path, f"not a readable npz archive ({type(err).__name__}: "
                                 f"{err}); it is truncated or not a policy file") from None
    spec = read_json(run_dir / POLICY_SPEC_FILE)
    for k in flat:
        if not (k.startswith("params/") or (k.startswith("normalizer/") and k.count("/") == 2)):
            raise RunFileError(path, f"unexpected array {k!r} (not params/... or "
                                     "normalizer/<obs>/<stat>)")
    params = traverse_util.unflatten_dict(
        {k[len("params/") :]: v for k, v in flat.items() if k.startswith("params/")}, sep="/"
    )
    norm: dict[str, dict[str, np.ndarray]] = {}
    for k, v in flat.items():
        if k.startswith("normalizer/"):
            _, name, field = k.split("/")
            norm.setdefault(name, {})[field] = v
    return params, norm, spec
