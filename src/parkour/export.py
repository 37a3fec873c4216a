"""Export a trained actor to ONNX with a JSON sidecar, and load it back for deployment.

The exported graph is the deterministic policy of ``parkour.ppo.policy.load_policy``:

    x = obs [B, P + H]                                            (raw, unnormalized)
    proprio = (x[:, :P] - mean) / (sqrt(var) + std_eps)           (observation normalization)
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
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from parkour.spec import ACTOR_PROPRIO, observation_layout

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


# ------------------------------------------------------------------------------------------------
# Reading a run
# ------------------------------------------------------------------------------------------------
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
    (``parkour.config.load_env_config``: ``extra.train.env``).

    The run dir is ``run_dir_or_ckpt`` itself or, for a checkpoint ``RUN/checkpoints/step_N``,
    ``RUN``. Only a run without any ``config.json`` gets the defaults (``SimConfig()``,
    ``TerrainConfig()``); a ``config.json`` that is not valid JSON, lacks ``extra.train.env`` or
    holds unknown fields raises :class:`ExportError`.
    """
    from parkour.config import load_env_config
    from parkour.physics_config import SimConfig, TerrainConfig
    from parkour.runs import run_dir_of

    try:
        run = run_dir_of(run_dir_or_ckpt)
    except FileNotFoundError:
        return SimConfig(), TerrainConfig()
    try:
        env = load_env_config(run)
    except (OSError, ValueError, TypeError) as err:
        raise ExportError(f"cannot read the env config of {run}: {err}") from err
    return env.sim, env.terrain


# ------------------------------------------------------------------------------------------------
# Building the graph
# ------------------------------------------------------------------------------------------------
def build_onnx_graph(a: ActorArrays, name: str = "parkour_actor"):
    """The actor as an ``onnx.ModelProto`` written node by node (opset 17)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inits: list = []
    nodes: list = []

    def const(n: str, x: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.asarray(x), n))
        return n

    def node(op: str, inputs: list[str], out: str, **attrs) -> str:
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
    node("Tanh", [mu], OUTPUT_NAME)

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


def build_jax2onnx_graph(apply_fn, params, normalizer, obs_dim: int, name: str = "parkour_actor"):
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


# ------------------------------------------------------------------------------------------------
# Sidecar
# ------------------------------------------------------------------------------------------------
def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def robot_section(sim_cfg: Any) -> dict[str, Any]:
    """Go2 low-level control constants (paper eq. 1) for the deployment side."""
    from parkour.physics_config import TerrainConfig
    from parkour.robot import go2
    from parkour.sim import build_model

    ids = go2.lookup_ids(build_model(sim_cfg, TerrainConfig()))
    return {
        "name": "unitree_go2",
        "joint_names": list(go2.JOINT_NAMES),
        "joint_order": "FL, FR, RL, RR legs; (hip, thigh, calf) each; = MuJoCo qpos[7:]",
        "q_nom": [float(v) for v in go2.Q_NOM],
        "action_scale": float(sim_cfg.action_scale),
        "kp": float(sim_cfg.kp),
        "kd": float(sim_cfg.kd),
        "pd_law": "tau = clip(kp * (q_nom + action_scale * a - q) - kd * qd, -limit, limit)",
        "torque_limits": [float(v) for v in go2.TORQUE_LIMITS],
        "velocity_limits": [float(v) for v in go2.VELOCITY_LIMITS],
        "joint_range": [[float(lo), float(hi)] for lo, hi in ids.joint_range],
        "control_dt": float(sim_cfg.ctrl_dt),
        "physics_dt": float(sim_cfg.sim_dt),
        "mujoco": {"iterations": int(sim_cfg.solver_iterations),
                   "ls_iterations": int(sim_cfg.ls_iterations), "cone": str(sim_cfg.cone)},
    }


def height_map_section(terrain_cfg: Any, sim_cfg: Any) -> dict[str, Any]:
    from parkour.robot import go2
    from parkour.sim import build_model

    m = build_model(sim_cfg, terrain_cfg)
    site = go2.lookup_ids(m).lidar_site
    return {
        "size": int(terrain_cfg.map_size),
        "spacing": float(terrain_cfg.map_spacing),
        "centre": "lidar site (base frame offset lidar_offset), grid axes along the robot's yaw",
        "lidar_offset": [float(v) for v in m.site_pos[site]],
        "relative_to_trunk": bool(terrain_cfg.map_relative_to_trunk),
        "ordering": "k = i * size + j; offset ((i - (size-1)/2) * spacing, (j - (size-1)/2) * "
        "spacing) in the yaw frame: i back -> front, j right -> left",
    }


def is_go2_layout(arrays: ActorArrays) -> bool:
    """The Go2 actor (45 proprio + height map -> 12 joints): its sidecar gets the robot section
    and the lidar height-map section, both from the run's SimConfig / TerrainConfig."""
    return arrays.proprio_dim == ACTOR_PROPRIO and arrays.action_size == 12


def make_sidecar(
    onnx_name: str,
    onnx_bytes: bytes,
    arrays: ActorArrays,
    sim_cfg: Any,
    terrain_cfg: Any,
    *,
    source: str,
    builder: str,
    max_abs_diff: float,
    check_batch: int,
) -> dict[str, Any]:
    """The sidecar document for the ONNX file ``onnx_name`` holding ``onnx_bytes``.

    ``sim_cfg`` / ``terrain_cfg`` are read only for a Go2 layout (:func:`is_go2_layout`); any
    other layout (the toy envs) gets ``robot = height_map = None`` and may pass None for them.
    """
    go2_like = is_go2_layout(arrays)
    from parkour.robot import go2

    obs: dict[str, Any] = {
        "dim": arrays.obs_dim,
        "proprio_dim": arrays.proprio_dim,
        "height_dim": arrays.height_dim,
        "blocks": observation_layout(arrays.proprio_dim, arrays.height_dim),
        "normalization": "folded into the graph: (x - mean) / (sqrt(var) + std_eps) on the "
        "proprio blocks; the height map is not normalized",
        "std_eps": arrays.std_eps,
    }
    if go2_like:
        obs["qd_max"] = [float(v) for v in go2.VELOCITY_LIMITS]
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "onnx_file": onnx_name,
        "sha256": hashlib.sha256(onnx_bytes).hexdigest(),
        "source": source,
        "builder": builder,
        "opset": OPSET,
        "input": {"name": INPUT_NAME, "shape": ["batch", arrays.obs_dim], "dtype": "float32"},
        "output": {"name": OUTPUT_NAME, "shape": ["batch", arrays.action_size],
                   "dtype": "float32", "meaning": "deterministic action tanh(mean) in [-1, 1]"},
        "observation": obs,
        "height_map": (height_map_section(terrain_cfg, sim_cfg)
                       if go2_like and arrays.height_dim else None),
        "robot": robot_section(sim_cfg) if go2_like else None,
        "parity": {"max_abs_diff": max_abs_diff, "batch": check_batch, "tolerance": PARITY_TOL,
                   "reference": "parkour.ppo.policy.load_policy(deterministic=True)"},
    }


def sidecar_path(onnx_path: str | Path) -> Path:
    p = Path(onnx_path)
    return p.with_name(p.name + ".json")


# ------------------------------------------------------------------------------------------------
# Export
# ------------------------------------------------------------------------------------------------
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


def onnx_session(model_bytes: bytes):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(model_bytes, opts, providers=["CPUExecutionProvider"])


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

    from parkour.ppo.checkpoint import CheckpointError
    from parkour.ppo.policy import load_policy
    from parkour.runs import RunFileError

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
def _shape_of(value_info) -> list[int | str]:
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
