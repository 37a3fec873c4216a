"""``parkour export``: a run's deterministic actor as ONNX + JSON sidecar
(:func:`parkour.export.export_policy`)."""

from __future__ import annotations

import dataclasses
import sys

import tyro

from parkour.common.cliargs import parse as parse_cli
from parkour.export import ExportError, export_policy


def export_main(argv: list[str]) -> int:
    """Export a run's actor to ONNX (+ JSON sidecar) for deployment."""
    @dataclasses.dataclass(frozen=True)
    class Args:
        run: tyro.conf.Positional[str]
        """A run directory (policy.npz or checkpoints/) or one checkpoint directory."""
        out: str | None = None
        """Output directory for policy.onnx and policy.onnx.json (default: RUN)."""
        builder: str = "onnx"
        """Graph builder: 'onnx' (onnx.helper, fast) or 'jax2onnx' (traces the JAX function)."""
        check_batch: int = 256
        """Random observations used to compare onnxruntime with JAX."""

    a = parse_cli(Args, args=argv, prog="parkour export",
                 description="Export the deterministic actor of a run to ONNX.")
    if a.check_batch < 1:
        print("error: --check-batch must be >= 1", file=sys.stderr)
        return 2
    try:
        res = export_policy(a.run, a.out, builder=a.builder, check_batch=a.check_batch)
    except ExportError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    diff = res.max_abs_diff
    print(f"onnx: {res.onnx_path}\nsidecar: {res.sidecar_path}\n"
          f"max |onnx - jax| = {diff:.3g} over {a.check_batch} observations ({res.builder})")
    return 0
