"""Loading a trained policy (``policy.npz`` + ``policy.json``, or a checkpoint) as a pure
inference function: what evaluation, export and play build on."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from parkour.common import runs
from parkour.common.spec import OBS_CLIP_KEY, spec_obs_clip
from parkour.ppo import checkpoint as ckpt
from parkour.ppo.config import NetworkConfig
from parkour.ppo.networks import PPONetworks, make_inference_fn, make_networks
from parkour.ppo.normalizer import RunningStats


def _networks_from_spec(spec: dict[str, Any], path: Path) -> PPONetworks:
    """The networks a policy spec describes; :class:`parkour.common.runs.RunFileError` naming
    ``path`` (the file holding the spec) when a key is missing or of the wrong type."""
    net = runs.get_key(spec, path, "network", kind=dict)
    layout = runs.get_key(spec, path, "obs_layout", kind=dict)
    action_size = runs.get_key(spec, path, "action_size", kind=int)
    runs.get_key(spec, path, "normalizer_std_eps", kind=(int, float))
    clip = spec.get(OBS_CLIP_KEY)
    if clip is not None and (isinstance(clip, bool) or not isinstance(clip, (int, float))
                             or not clip > 0):
        raise runs.RunFileError(path, f"{OBS_CLIP_KEY} must be a number > 0 or null, got "
                                      f"{clip!r}")
    sizes = {}
    for name in ("actor", "critic"):
        v = runs.get_key(layout, path, name, kind=list)
        if len(v) != 2 or not all(isinstance(x, int) and x >= 0 for x in v):
            raise runs.RunFileError(path, f"obs_layout.{name} must be [proprio, height] "
                                          f"integers, got {v!r}")
        sizes[name] = (int(v[0]), int(v[1]))
    try:
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in net.items()}
        cfg = NetworkConfig(**kw)
        return make_networks(sizes, action_size, cfg)
    except (TypeError, ValueError) as err:
        raise runs.RunFileError(path, f"network spec is not valid: {err}") from None


def _check_arrays(got: Any, want: Any, path: Path, what: str) -> None:
    """``got`` has the tree of keys and the array shapes of ``want`` (RunFileError if not)."""
    from flax import traverse_util

    flat_got = traverse_util.flatten_dict(got, sep="/") if isinstance(got, dict) else {}
    flat_want = traverse_util.flatten_dict(want, sep="/")
    missing = sorted(set(flat_want) - set(flat_got))
    if missing:
        raise runs.RunFileError(path, f"lacks the {what} array {missing[0]!r}")
    for k, ref in flat_want.items():
        shape = tuple(np.shape(flat_got[k]))
        if shape != tuple(ref.shape):
            raise runs.RunFileError(path, f"{what} array {k!r} has shape {shape}, the policy "
                                          f"spec needs {tuple(ref.shape)}")
        if not np.all(np.isfinite(flat_got[k])):
            raise runs.RunFileError(path, f"{what} array {k!r} holds non-finite values")


def policy_source(run_dir_or_ckpt: str | Path) -> tuple[str, Path]:
    """Where a policy is read from: ``("policy", RUN)`` when ``RUN/policy.npz`` exists, else
    ``("checkpoint", DIR)`` for a checkpoint directory itself or a run's latest complete
    checkpoint. Raises ``FileNotFoundError`` when there is neither."""
    path = Path(run_dir_or_ckpt)
    if (path / ckpt.POLICY_FILE).is_file():
        return "policy", path
    if (path / ckpt.META_FILE).is_file():
        return "checkpoint", path
    latest = ckpt.latest_checkpoint(path / runs.CHECKPOINT_DIR)
    if latest is None:
        raise FileNotFoundError(
            f"{path} holds neither {ckpt.POLICY_FILE} nor a complete checkpoint"
        )
    return "checkpoint", latest


def load_policy_spec(run_dir_or_ckpt: str | Path) -> dict[str, Any]:
    """The ``policy_spec`` :func:`load_policy` builds its networks from (``policy.json``, or a
    checkpoint's ``meta.json``; see :func:`policy_source`), checked by building them."""
    kind, path = policy_source(run_dir_or_ckpt)
    if kind == "policy":
        spec_file = path / ckpt.POLICY_SPEC_FILE
        spec = runs.read_json(spec_file)
    else:
        spec_file = path / ckpt.META_FILE
        spec = runs.get_key(ckpt.read_meta(path), spec_file, "policy_spec", kind=dict)
    _networks_from_spec(spec, spec_file)
    return spec


def load_policy(
    run_dir_or_ckpt: str | Path, *, deterministic: bool = True
) -> tuple[Callable, Any, RunningStats]:
    """Load a trained policy: ``(apply_fn, actor_params, actor_normalizer)``.

    ``run_dir_or_ckpt`` is a run dir (its ``policy.npz``, or else its latest checkpoint) or one
    checkpoint directory (``.../checkpoints/step_XXXXXXXXX``). ``apply_fn(params, normalizer,
    actor_obs, key=None) -> action`` takes RAW actor observations [..., A_obs] and returns
    actions in (-c, c) (c tanh(mu / c) when ``deterministic``; c = the network's action_bound).
    """
    kind, path = policy_source(run_dir_or_ckpt)
    if kind == "policy":
        params, norm, spec = ckpt.read_policy_file(path)
        spec_file, array_file = path / ckpt.POLICY_SPEC_FILE, path / ckpt.POLICY_FILE
    else:
        spec_file = array_file = path / ckpt.META_FILE
        spec = runs.get_key(ckpt.read_meta(path), spec_file, "policy_spec", kind=dict)
        raw = ckpt.restore_raw(path)
        params, norm = raw["params"], raw["normalizer"]
        array_file = path
    networks = _networks_from_spec(spec, spec_file)
    want = jax.eval_shape(networks.init, jax.random.PRNGKey(0))
    _check_arrays(params.get("actor") if isinstance(params, dict) else None, want["actor"],
                  array_file, "params/actor")
    p = networks.obs_layout["actor"][0]
    stat = jax.ShapeDtypeStruct((p,), jnp.float32)
    _check_arrays(norm.get("actor") if isinstance(norm, dict) else None,
                  {"mean": stat, "var": stat, "count": jax.ShapeDtypeStruct((), jnp.float32)},
                  array_file, "normalizer/actor")
    actor_norm = RunningStats(**{k: jnp.asarray(norm["actor"][k]) for k in ("mean", "var",
                                                                            "count")})
    actor_params = jax.tree.map(jnp.asarray, params["actor"])
    apply_fn = make_inference_fn(
        networks, deterministic=deterministic, std_eps=float(spec["normalizer_std_eps"]),
        obs_clip=spec_obs_clip(spec),
    )
    return apply_fn, actor_params, actor_norm
