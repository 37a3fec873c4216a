"""The JSON sidecar of an exported policy (``<name>.onnx.json``): hash, tensors, observation
layout and, for the Go2, the height-map grid and the low-level control constants."""

from __future__ import annotations

import hashlib
from typing import Any

from parkour.common.spec import ACTOR_PROPRIO, observation_layout
from parkour.export.arrays import ActorArrays
from parkour.export.schema import (
    FORMAT,
    FORMAT_VERSION,
    INPUT_NAME,
    OPSET,
    OUTPUT_NAME,
    PARITY_TOL,
)


def robot_section(sim_cfg: Any, action_bound: float = 1.0) -> dict[str, Any]:
    """Go2 low-level control constants (paper eq. 1) for the deployment side; ``action_bound``
    is the policy's bound c (its actions lie in (-c, c))."""
    from parkour.physics.config import TerrainConfig
    from parkour.physics.model import build_model
    from parkour.robot import go2

    ids = go2.lookup_ids(build_model(sim_cfg, TerrainConfig()))
    return {
        "name": "unitree_go2",
        "joint_names": list(go2.JOINT_NAMES),
        "joint_order": "FL, FR, RL, RR legs; (hip, thigh, calf) each; = MuJoCo qpos[7:]",
        "q_nom": [float(v) for v in go2.Q_NOM],
        "action_scale": float(sim_cfg.action_scale),
        "action_bound": float(action_bound),
        "kp": float(sim_cfg.kp),
        "kd": float(sim_cfg.kd),
        "pd_law": "tau = clip(kp * (clip(q_nom + action_scale * a, joint_range) - q) - kd * qd, "
                  "-limit, limit), a in [-action_bound, action_bound]",
        "torque_limits": [float(v) for v in go2.TORQUE_LIMITS],
        "velocity_limits": [float(v) for v in go2.VELOCITY_LIMITS],
        "joint_range": [[float(lo), float(hi)] for lo, hi in ids.joint_range],
        "control_dt": float(sim_cfg.ctrl_dt),
        "physics_dt": float(sim_cfg.sim_dt),
        "mujoco": {"iterations": int(sim_cfg.solver_iterations),
                   "ls_iterations": int(sim_cfg.ls_iterations), "cone": str(sim_cfg.cone)},
    }


def height_map_section(terrain_cfg: Any, sim_cfg: Any) -> dict[str, Any]:
    from parkour.physics.model import build_model
    from parkour.robot import go2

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
        "normalization": "folded into the graph: clip((x - mean) / (sqrt(var) + std_eps), "
        "-obs_clip, obs_clip) on the proprio blocks (obs_clip null: no clip); the height map "
        "is not normalized",
        "std_eps": arrays.std_eps,
        "obs_clip": arrays.obs_clip,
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
                   "dtype": "float32",
                   "meaning": f"deterministic action c tanh(mean / c) in [-c, c], c = "
                              f"{arrays.action_bound:g}"},
        "observation": obs,
        "height_map": (height_map_section(terrain_cfg, sim_cfg)
                       if go2_like and arrays.height_dim else None),
        "robot": robot_section(sim_cfg, arrays.action_bound) if go2_like else None,
        "parity": {"max_abs_diff": max_abs_diff, "batch": check_batch, "tolerance": PARITY_TOL,
                   "reference": "parkour.ppo.policy.load_policy(deterministic=True)"},
    }

