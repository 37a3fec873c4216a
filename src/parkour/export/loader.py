"""Loading an exported policy for deployment (:func:`load_onnx_policy`): onnxruntime + numpy,
no JAX; the sidecar is checked against the file it describes."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from parkour.export.schema import (
    FORMAT,
    FORMAT_VERSION,
    INPUT_NAME,
    ONNX_FILE,
    OUTPUT_NAME,
    ExportError,
    sha256_file,
    sidecar_path,
)


def onnx_session(model_bytes: bytes) -> Any:  # onnxruntime.InferenceSession
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(model_bytes, opts, providers=["CPUExecutionProvider"])


def _shape_of(value_info: Any) -> list[int | str]:  # onnx.ValueInfoProto
    dims = value_info.type.tensor_type.shape.dim
    return [d.dim_value if d.HasField("dim_value") else (d.dim_param or "?") for d in dims]


def _check_io(name: str, got: list, want: Mapping[str, Any], path: Path) -> None:
    """A graph input/output against the sidecar: same name, same fixed last dimension."""
    if len(got) != 1:
        raise ExportError(f"{path}: the graph has {len(got)} {name}s, expected 1")
    vi = got[0]
    shape = _shape_of(vi)
    want_shape = list(want["shape"])
    if vi.name != want["name"]:
        raise ExportError(f"{path}: graph {name} is {vi.name!r}, sidecar says {want['name']!r}")
    if len(shape) != len(want_shape) or shape[-1] != want_shape[-1]:
        raise ExportError(f"{path}: graph {name} shape {shape}, sidecar says {want_shape}")


class OnnxPolicy:
    """An exported policy: ``policy(obs) -> actions``, obs [obs_dim] or [B, obs_dim]."""

    def __init__(self, path: Path, meta: dict[str, Any], session: Any):
        self.path = path
        self.meta = meta
        self._session = session
        self.obs_dim = int(meta["input"]["shape"][-1])
        self.action_dim = int(meta["output"]["shape"][-1])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32)
        single = x.ndim == 1
        x2 = x[None] if single else x
        if x2.ndim != 2 or x2.shape[1] != self.obs_dim:
            raise ValueError(f"expected obs [{self.obs_dim}] or [B, {self.obs_dim}], got {x.shape}")
        y = self._session.run([OUTPUT_NAME], {INPUT_NAME: x2})[0]
        return y[0] if single else y

    @property
    def robot(self) -> dict[str, Any] | None:
        return self.meta.get("robot")


def read_sidecar(path: str | Path) -> dict[str, Any]:
    side = sidecar_path(path)
    if not side.is_file():
        raise ExportError(f"no sidecar {side} beside {path}")
    try:
        meta = json.loads(side.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ExportError(f"sidecar {side} is not valid JSON: {err}") from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ExportError(f"sidecar {side} is not a {FORMAT} file")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ExportError(
            f"sidecar {side} has format_version {meta.get('format_version')}, "
            f"this code reads {FORMAT_VERSION}"
        )
    for key in ("sha256", "input", "output", "observation"):
        if key not in meta:
            raise ExportError(f"sidecar {side} lacks {key!r}")
    return meta


def load_onnx_policy(path: str | Path) -> OnnxPolicy:
    """Load ``policy.onnx`` (or a directory holding it) after checking its sidecar.

    Raises :class:`ExportError` when the sidecar is missing or invalid, the file's sha256 differs
    from the sidecar's, the file does not parse as ONNX, or its input/output names or shapes do
    not match the sidecar (and the observation layout does not add up to the input size).
    """
    import onnx

    p = Path(path)
    if p.is_dir():
        p = p / ONNX_FILE
    if not p.is_file():
        raise ExportError(f"no ONNX policy at {p}")
    meta = read_sidecar(p)
    digest = sha256_file(p)
    if digest != meta["sha256"]:
        raise ExportError(
            f"{p} does not match its sidecar (sha256 {digest[:12]}... vs {meta['sha256'][:12]}...):"
            " the file is corrupted or the sidecar belongs to another export"
        )
    data = p.read_bytes()
    try:
        model = onnx.load_from_string(data)
        onnx.checker.check_model(model)
    except Exception as err:  # onnx raises DecodeError / ValidationError / ...
        raise ExportError(f"{p} is not a valid ONNX model: {err}") from err
    _check_io("input", list(model.graph.input), meta["input"], p)
    _check_io("output", list(model.graph.output), meta["output"], p)
    blocks = meta["observation"].get("blocks", [])
    if blocks and blocks[-1]["stop"] != meta["input"]["shape"][-1]:
        raise ExportError(f"{p}: the sidecar's observation blocks do not cover the input")
    return OnnxPolicy(p, meta, onnx_session(data))

