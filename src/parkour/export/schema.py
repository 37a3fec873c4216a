"""The exported policy's format: file and tensor names, opset, tolerances, the sidecar's name
and format tag, and :class:`ExportError`. numpy-, JAX- and onnx-free: the exporter, the sidecar
builder and the deployment loader all read it."""

from __future__ import annotations

import hashlib
from pathlib import Path

FORMAT = "parkour-onnx-policy"


FORMAT_VERSION = 1


INPUT_NAME = "obs"


OUTPUT_NAME = "actions"


ONNX_FILE = "policy.onnx"


OPSET = 17  # LayerNormalization needs >= 17


PARITY_TOL = 1e-5


LAYERNORM_EPS = 1e-6  # flax.linen.LayerNorm default


class ExportError(ValueError):
    """The run cannot be exported, or an exported policy / sidecar is invalid."""


def sidecar_path(onnx_path: str | Path) -> Path:
    p = Path(onnx_path)
    return p.with_name(p.name + ".json")



def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()

