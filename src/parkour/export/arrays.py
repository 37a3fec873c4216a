"""Reading a run for export: the actor's trained arrays (:class:`ActorArrays`), its policy spec
and the physics settings its sidecar records."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from parkour.common.spec import spec_obs_clip
from parkour.export.schema import ExportError


@dataclass(frozen=True)
class ActorArrays:
    """Everything the exported graph holds, as float32 numpy arrays."""

    encoder: tuple[tuple[np.ndarray, np.ndarray], ...]  # (kernel [in, out], bias [out]) each
    mlp: tuple[tuple[np.ndarray, np.ndarray], ...]  # hidden Dense layers after the concat
    layernorm: tuple[np.ndarray, np.ndarray] | None  # (scale, bias) after mlp[0]
    head: tuple[np.ndarray, np.ndarray]  # [last, 2A], [2A]
    mean: np.ndarray  # [P]
    var: np.ndarray  # [P]
    std_eps: float
    proprio_dim: int
    height_dim: int
    action_size: int
    action_bound: float = 1.0  # actions = c tanh(mean / c) (NetworkConfig.action_bound)
    obs_clip: float | None = None  # normalized proprio bounded to +-obs_clip (PPOConfig.obs_clip)

    @property
    def obs_dim(self) -> int:
        return self.proprio_dim + self.height_dim


def _dense(p: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(p["kernel"], np.float32), np.asarray(p["bias"], np.float32)


def actor_arrays(
    actor_params: Mapping[str, Any], mean: Any, var: Any, spec: Mapping[str, Any]
) -> ActorArrays:
    """Pull the actor's layers out of its flax params (``networks.ObsMLP`` naming)."""
    proprio, height = (int(v) for v in spec["obs_layout"]["actor"])
    net = spec["network"]
    encoder: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    if height > 0:  # a run without a height map has no encoder params at all
        enc = actor_params["encoder"]
        encoder = tuple(_dense(enc[f"Dense_{i}"]) for i in range(len(net["encoder_hidden"]) + 1))
    mlp = tuple(_dense(actor_params[f"dense_{i}"]) for i in range(len(net["actor_hidden"])))
    ln = None
    if net.get("actor_layernorm", False):
        p = actor_params["layernorm"]
        ln = (np.asarray(p["scale"], np.float32), np.asarray(p["bias"], np.float32))
    return ActorArrays(
        encoder=encoder,
        mlp=mlp,
        layernorm=ln,
        head=_dense(actor_params["head"]),
        mean=np.asarray(mean, np.float32),
        var=np.asarray(var, np.float32),
        std_eps=float(spec["normalizer_std_eps"]),
        proprio_dim=proprio,
        height_dim=height,
        action_size=int(spec["action_size"]),
        action_bound=float(net.get("action_bound", 1.0)),
        obs_clip=spec_obs_clip(spec),
    )


def read_policy_spec(run_dir_or_ckpt: str | Path) -> dict[str, Any]:
    """The policy spec of a run dir (``policy.json``) or checkpoint (``meta.json``), resolved
    the same way as ``load_policy``."""
    from parkour.ppo.policy import load_policy_spec

    try:
        return load_policy_spec(run_dir_or_ckpt)
    except FileNotFoundError as err:
        raise ExportError(str(err)) from err


def env_settings(run_dir_or_ckpt: str | Path) -> tuple[Any, Any]:
    """(SimConfig, TerrainConfig) the run trained with, read strictly from its ``config.json``
    (``parkour.training.config.load_env_config``: ``extra.train.env``).

    The run dir is ``run_dir_or_ckpt`` itself or, for a checkpoint ``RUN/checkpoints/step_N``,
    ``RUN``. Only a run without any ``config.json`` gets the defaults (``SimConfig()``,
    ``TerrainConfig()``); a ``config.json`` that is not valid JSON, lacks ``extra.train.env`` or
    holds unknown fields raises :class:`ExportError`.
    """
    from parkour.common.runs import run_dir_of
    from parkour.physics.config import SimConfig, TerrainConfig
    from parkour.training.config import load_env_config

    try:
        run = run_dir_of(run_dir_or_ckpt)
    except FileNotFoundError:
        return SimConfig(), TerrainConfig()
    try:
        env = load_env_config(run)
    except (OSError, ValueError, TypeError) as err:
        raise ExportError(f"cannot read the env config of {run}: {err}") from err
    return env.sim, env.terrain

