"""The actor as an ONNX graph, two ways: node by node from its arrays (``onnx.helper``, fast) or
traced from the JAX ``apply_fn`` (jax2onnx). The graph is the one in
:mod:`parkour.export`'s docstring."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from parkour.export.arrays import ActorArrays
from parkour.export.schema import INPUT_NAME, LAYERNORM_EPS, OPSET, OUTPUT_NAME


def build_onnx_graph(a: ActorArrays, name: str = "parkour_actor") -> Any:  # onnx.ModelProto
    """The actor as an ``onnx.ModelProto`` written node by node (opset 17)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inits: list = []
    nodes: list = []

    def const(n: str, x: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.asarray(x), n))
        return n

    def node(op: str, inputs: list[str], out: str, **attrs: Any) -> str:
        nodes.append(helper.make_node(op, inputs, [out], name=out, **attrs))
        return out

    def dense(x: str, layer: tuple[np.ndarray, np.ndarray], n: str) -> str:
        w, b = layer
        return node("Gemm", [x, const(f"{n}/kernel", w), const(f"{n}/bias", b)], n)

    def slice_cols(x: str, start: int, stop: int, n: str) -> str:
        i64 = lambda v: np.asarray([v], np.int64)
        return node(
            "Slice",
            [x, const(f"{n}/starts", i64(start)), const(f"{n}/ends", i64(stop)),
             const(f"{n}/axes", i64(1))],
            n,
        )

    p, h = a.proprio_dim, a.height_dim
    proprio = slice_cols(INPUT_NAME, 0, p, "proprio")
    std = (np.sqrt(a.var) + np.float32(a.std_eps)).astype(np.float32)
    centred = node("Sub", [proprio, const("norm/mean", a.mean)], "norm/centred")
    x = node("Div", [centred, const("norm/std", std)], "norm/proprio")
    if a.obs_clip is not None:  # clip(x_hat, -c, c)
        lo, hi = (np.asarray(v, np.float32) for v in (-a.obs_clip, a.obs_clip))
        x = node("Clip", [x, const("norm/clip_lo", lo), const("norm/clip_hi", hi)],
                 "norm/clipped")
    if h > 0:
        z = slice_cols(INPUT_NAME, p, p + h, "height")
        for i, layer in enumerate(a.encoder):
            z = dense(z, layer, f"encoder/dense_{i}")
            if i < len(a.encoder) - 1:
                z = node("Elu", [z], f"encoder/elu_{i}", alpha=1.0)
        x = node("Concat", [x, z], "concat", axis=1)
    for i, layer in enumerate(a.mlp):
        x = dense(x, layer, f"mlp/dense_{i}")
        if i == 0 and a.layernorm is not None:
            scale, bias = a.layernorm
            x = node(
                "LayerNormalization",
                [x, const("mlp/ln/scale", scale), const("mlp/ln/bias", bias)],
                "mlp/layernorm",
                axis=-1,
                epsilon=LAYERNORM_EPS,
            )
        x = node("Elu", [x], f"mlp/elu_{i}", alpha=1.0)
    head = dense(x, a.head, "head")
    mu = slice_cols(head, 0, a.action_size, "mean")
    if a.action_bound == 1.0:
        node("Tanh", [mu], OUTPUT_NAME)
    else:  # c tanh(mu / c)
        c = np.asarray(a.action_bound, np.float32)
        t = node("Tanh", [node("Div", [mu, const("bound", c)], "mean_over_bound")], "tanh")
        node("Mul", [t, const("bound_out", c)], OUTPUT_NAME)

    graph = helper.make_graph(
        nodes,
        name,
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", a.obs_dim])],
        [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["batch", a.action_size])],
        initializer=inits,
    )
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="parkour"
    )
    model.ir_version = 8  # readable by onnxruntime >= 1.10
    onnx.checker.check_model(model)
    return model


def build_jax2onnx_graph(apply_fn: Callable, params: Any, normalizer: Any, obs_dim: int,
                         name: str = "parkour_actor") -> Any:  # onnx.ModelProto
    """The actor traced from the JAX ``apply_fn`` by jax2onnx (dynamic batch)."""
    from jax2onnx import to_onnx

    fn = lambda obs: apply_fn(params, normalizer, obs)
    return to_onnx(
        fn,
        inputs=[("batch", obs_dim)],
        input_names=[INPUT_NAME],
        output_names=[OUTPUT_NAME],
        model_name=name,
    )

