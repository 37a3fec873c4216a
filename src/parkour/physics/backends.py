"""The physics backend of a config: MJX (:class:`parkour.physics.mjx.Sim`, backends 'jax' / 'warp')
or MuJoCo C (:class:`parkour.physics.mujoco_c.MujocoSim`, backend 'mujoco'); 'auto' resolved by
:func:`parkour.physics.mjx.resolve_backend`."""

from __future__ import annotations

from parkour.physics.config import SimConfig, TerrainConfig
from parkour.physics.mjx import Sim, resolve_backend
from parkour.physics.mujoco_c import MujocoSim


def make_sim(cfg: SimConfig | None = None, terrain: TerrainConfig | None = None) -> Sim | MujocoSim:
    """The physics of a config (both classes have the same interface: ``mj_model``, ``ids``,
    ``default_params``, ``make_data``, ``init_data``, ``step`` returning a ``Readout``)."""
    cfg = resolve_backend(cfg or SimConfig())
    if cfg.backend == "mujoco":
        return MujocoSim(cfg, terrain)
    return Sim(cfg, terrain)
