"""Resuming a ``parkour train`` run as it was started.

A run dir's ``config.json`` records the whole :class:`TrainConfig` (``ppo`` + ``extra.train``),
so ``parkour train --resume --runs-dir D --run-name R`` needs no other flag: the saved config
is the default that the flags given override (:func:`saved_config`). What a resumed run may
change is checked on both halves: the PPO config by
:func:`parkour.ppo.rundir.check_resume_config` (``RESUMABLE_FIELDS``), the task by
:func:`check_resume_env` (:data:`RESUMABLE_ENV_FIELDS`): a resumed run continues the same
experiment, and a changed DR scale or level count is one error line, never a run that
silently trains on another task.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from parkour.common.runs import CONFIG_FILE, RunFileError, config_from_dict, get_key, read_json
from parkour.ppo.config import PPOConfig
from parkour.task.config import EnvConfig
from parkour.training.config import TrainConfig, load_env_config, to_dict

RESUMABLE_ENV_FIELDS = frozenset({"sim.threads"})
"""Env fields (dotted paths) a resumed run may change: the MuJoCo C pool's size changes the
speed, not the numbers."""


def saved_config(run_dir: str | Path) -> TrainConfig | None:
    """The :class:`TrainConfig` that ``run_dir/config.json`` records (its ``ppo`` and
    ``extra.train``); None when the run dir has no ``config.json`` (nothing to resume; the
    trainer says so). A RunFileError naming the file when it is not a ``parkour train`` run's."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        return None
    doc = read_json(path)
    train = dict(get_key(doc, path, "extra", "train", kind=dict))
    ppo = get_key(doc, path, "ppo", kind=dict)
    train.pop("ppo", None)  # recorded once, at the top level
    try:  # the env too: config_from_dict rebuilds nested configs, retired fields dropped
        base = config_from_dict(TrainConfig(), train)
        return dataclasses.replace(base, ppo=PPOConfig.from_dict(ppo))
    except (TypeError, ValueError) as err:
        raise RunFileError(path, f"does not hold a valid training config: {err}") from None


def saved_processes(run_dir: str | Path) -> int | None:
    """The number of processes the run in ``run_dir`` trained on (``config.json``'s
    ``processes``; 1 for a run that predates the field); None without ``config.json``."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        return None
    n = read_json(path).get("processes", 1)
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise RunFileError(path, f"'processes' must be a positive integer, got {n!r}")
    return n


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    """{dotted path: leaf} of a nested dict (lists compared whole)."""
    if not isinstance(d, dict):
        return {prefix[:-1]: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out |= _flat(v, f"{prefix}{k}.")
    return out


def env_changes(old: EnvConfig, new: EnvConfig) -> list[str]:
    """``"path: old -> new"`` for every env field that differs, outside
    :data:`RESUMABLE_ENV_FIELDS`, in path order."""
    a, b = (_flat(json.loads(json.dumps(to_dict(c)))) for c in (old, new))
    return [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in sorted(set(a) | set(b))
            if k not in RESUMABLE_ENV_FIELDS and a.get(k) != b.get(k)]


def check_resume_env(run_dir: str | Path, env: EnvConfig) -> None:
    """A ValueError naming every task field that ``env`` changes against the run's saved one
    (nothing when the run has no ``config.json``: the trainer reports the missing run)."""
    if not (Path(run_dir) / CONFIG_FILE).is_file():
        return
    changed = env_changes(load_env_config(run_dir), env)
    if changed:
        raise ValueError(
            f"cannot resume {run_dir}: the task differs from the saved one in env."
            f"{', env.'.join(changed)} (only {sorted(RESUMABLE_ENV_FIELDS)} may change; drop "
            "the flag to continue the run as it was)"
        )
