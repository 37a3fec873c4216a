"""Export a trained actor to ONNX with a JSON sidecar, and load it back for deployment.

The exported graph is the deterministic policy of ``parkour.ppo.policy.load_policy``:

    x = obs [B, P + H]                                            (raw, unnormalized)
    proprio = (x[:, :P] - mean) / (sqrt(var) + std_eps)           (observation normalization)
    proprio = clip(proprio, -obs_clip, obs_clip)                  (when the policy has a bound)
    height  = x[:, P:]                                            (passed through)
    latent  = Dense(ELU(Dense(ELU(Dense(height)))))               (the actor's height encoder)
    z = concat(proprio, latent) -> Dense LayerNorm ELU -> Dense ELU -> Dense ELU -> Dense(2A)
                                  (H = 0, no height map: no encoder branch, z from proprio alone)
    actions = tanh(z[:, :A])                                      (tanh of the mean)

Input ``"obs"`` [batch, P + H] float32, output ``"actions"`` [batch, A] float32. Two builders
produce it: ``"onnx"`` writes the graph node by node with ``onnx.helper`` from the trained arrays
(fast, under a second), ``"jax2onnx"`` traces the JAX ``apply_fn`` with jax2onnx (tens of seconds
on a loaded 2-core CPU). Either way the export checks onnxruntime against JAX on a random batch and
records the largest difference in the sidecar.

Sidecar ``<name>.onnx.json``: the sha256 of the ONNX file, input/output names and shapes, the
observation layout (every block's name and index range, the qd_max used for the joint-velocity
block), and for the Go2 the height-map grid and the low-level control constants (q_nom, action
scale, PD gains, torque limits, joint names/order and ranges, control and physics dt), taken from
the run's ``config.json`` (:func:`env_settings`). The sidecar is built in memory first; then both
files are written to temp files and replaced, so a failed export leaves the previous pair.

Parts: ``schema`` (names, format, :class:`ExportError`), ``arrays`` (reading a run),
``graph`` (the two builders), ``sidecar``, ``loader`` (what deployment uses: onnxruntime, no
JAX); this module joins them in :func:`export_policy`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from parkour.export.arrays import ActorArrays, actor_arrays, env_settings, read_policy_spec
from parkour.export.graph import build_jax2onnx_graph, build_onnx_graph
from parkour.export.loader import OnnxPolicy, load_onnx_policy, onnx_session, read_sidecar
from parkour.export.schema import (
    INPUT_NAME,
    ONNX_FILE,
    OUTPUT_NAME,
    PARITY_TOL,
    ExportError,
    sidecar_path,
)
from parkour.export.sidecar import is_go2_layout, make_sidecar

__all__ = ["ONNX_FILE", "ExportError", "ExportResult", "OnnxPolicy", "export_policy",
           "load_onnx_policy", "read_sidecar", "sidecar_path"]


@dataclass(frozen=True)
class ExportResult:
    onnx_path: Path
    sidecar_path: Path
    max_abs_diff: float
    builder: str


def parity_batch(arrays: ActorArrays, batch: int, seed: int = 0) -> np.ndarray:
    """Random raw observations [batch, obs_dim] at the scale the normalizer saw (proprio ~
    N(mean, var)) and a height map in [-0.6, 0.2] m."""
    rng = np.random.default_rng(seed)
    prop = arrays.mean + np.sqrt(arrays.var) * rng.standard_normal((batch, arrays.proprio_dim))
    hmap = rng.uniform(-0.6, 0.2, (batch, arrays.height_dim))
    return np.concatenate([prop, hmap], axis=1).astype(np.float32)


def export_policy(
    run_dir_or_ckpt: str | Path,
    out_dir: str | Path | None = None,
    *,
    builder: str = "onnx",
    check_batch: int = 256,
    tolerance: float = PARITY_TOL,
) -> ExportResult:
    """Export the deterministic actor of a run to ``<out_dir>/policy.onnx`` + sidecar.

    ``out_dir`` defaults to ``run_dir_or_ckpt``. The ONNX outputs are compared with JAX's
    ``apply_fn`` on ``check_batch`` random observations; a difference above ``tolerance``
    raises :class:`ExportError`, and so does a run config the sidecar cannot be built from
    (nothing is written then: an existing export in ``out_dir`` stays as it was).
    """
    import jax.numpy as jnp

    from parkour.common.runs import RunFileError
    from parkour.ppo.checkpoint import CheckpointError
    from parkour.ppo.policy import load_policy

    if builder not in ("onnx", "jax2onnx"):
        raise ExportError(f"builder must be 'onnx' or 'jax2onnx', got {builder!r}")
    src = Path(run_dir_or_ckpt)
    if not src.is_dir():
        raise ExportError(f"{src} is not a run directory or checkpoint directory")
    try:
        spec = read_policy_spec(src)
        apply_fn, params, norm = load_policy(src, deterministic=True)
    except (CheckpointError, FileNotFoundError, KeyError, RunFileError) as err:
        raise ExportError(f"cannot load the policy in {src}: {err}") from err
    arrays = actor_arrays(params, norm.mean, norm.var, spec)
    if builder == "onnx":
        model = build_onnx_graph(arrays)
    else:
        model = build_jax2onnx_graph(apply_fn, params, norm, arrays.obs_dim)
    data = model.SerializeToString()

    obs = parity_batch(arrays, check_batch)
    ref = np.asarray(apply_fn(params, norm, jnp.asarray(obs)))
    got = onnx_session(data).run([OUTPUT_NAME], {INPUT_NAME: obs})[0]
    diff = float(np.max(np.abs(got - ref)))
    if not diff <= tolerance:
        raise ExportError(f"ONNX and JAX disagree by {diff:.3g} > {tolerance:g}")

    doc = _sidecar_for(src, data, arrays, builder=builder, max_abs_diff=diff,
                       check_batch=check_batch)
    out = Path(out_dir) if out_dir is not None else src
    onnx_path = out / ONNX_FILE
    side = sidecar_path(onnx_path)
    _write_pair(onnx_path, data, side, json.dumps(doc, indent=1) + "\n")
    return ExportResult(onnx_path, side, diff, builder)


def _sidecar_for(
    src: Path, data: bytes, arrays: ActorArrays, *, builder: str, max_abs_diff: float,
    check_batch: int,
) -> dict[str, Any]:
    """The sidecar of ``data`` exported from ``src``; every failure is an :class:`ExportError`
    (raised before anything is written)."""
    sim_cfg = terrain_cfg = None
    if is_go2_layout(arrays):
        sim_cfg, terrain_cfg = env_settings(src)
    try:
        return make_sidecar(
            ONNX_FILE, data, arrays, sim_cfg, terrain_cfg, source=str(src.resolve()),
            builder=builder, max_abs_diff=max_abs_diff, check_batch=check_batch,
        )
    except ExportError:
        raise
    except (ValueError, TypeError, KeyError, RuntimeError, OSError) as err:  # build_model, ...
        raise ExportError(
            f"cannot build the sidecar of {src} ({type(err).__name__}: {err}); nothing written"
        ) from err


def _write_pair(onnx_path: Path, data: bytes, side: Path, side_text: str) -> None:
    """Write the ONNX file and its sidecar to temp files, then rename both into place: a
    failure while writing (disk full, permissions) leaves the previous pair (or nothing) as it
    was; only the two renames lie between the old pair and the new one."""
    try:
        onnx_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ExportError(f"cannot create {onnx_path.parent}: {err}") from err
    tmp_onnx = onnx_path.with_name(f".{onnx_path.name}.tmp")
    tmp_side = side.with_name(f".{side.name}.tmp")
    try:
        tmp_onnx.write_bytes(data)
        tmp_side.write_text(side_text)
        tmp_onnx.replace(onnx_path)
        tmp_side.replace(side)
    except OSError as err:
        raise ExportError(f"cannot write {onnx_path} / {side}: {err}") from err
    finally:
        tmp_onnx.unlink(missing_ok=True)
        tmp_side.unlink(missing_ok=True)


# ------------------------------------------------------------------------------------------------
# Loading
# ------------------------------------------------------------------------------------------------


