"""The physics backend of a config: MJX (:class:`parkour.physics.mjx.MjxSim`, backends 'jax' /
'warp') or MuJoCo C (:class:`parkour.physics.mujoco_c.MujocoSim`, backend 'mujoco'), both a
:class:`parkour.physics.interface.Physics`; 'auto' resolved by :func:`resolve_backend`."""

from __future__ import annotations

import dataclasses

import jax

from parkour.physics.config import SimConfig, TerrainConfig
from parkour.physics.interface import Physics
from parkour.physics.mjx import MjxSim
from parkour.physics.mujoco_c import MujocoSim


def resolve_backend(cfg: SimConfig) -> SimConfig:
    """``cfg`` with backend 'auto' replaced by what runs here: 'jax' (MJX) where JAX's default
    device is an accelerator, 'mujoco' (MuJoCo C on a thread pool) where it is the CPU."""
    if cfg.backend != "auto":
        return cfg
    on_cpu = jax.default_backend() == "cpu"
    return dataclasses.replace(cfg, backend="mujoco" if on_cpu and cfg.terrain == "box" else "jax")


def make_sim(cfg: SimConfig | None = None, terrain: TerrainConfig | None = None) -> Physics:
    """The physics of a config. Both backends are imported with this module: importing the C
    backend turns JAX's CPU async dispatch off, which must happen before JAX's CPU client
    exists (``parkour.cpu_dispatch_inline``)."""
    cfg = resolve_backend(cfg or SimConfig())
    if cfg.backend == "mujoco":
        return MujocoSim(cfg, terrain)
    return MjxSim(cfg, terrain)
