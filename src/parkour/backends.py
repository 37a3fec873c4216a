"""The physics backend of a config: MJX (:class:`parkour.sim.Sim`, backends 'jax' / 'warp')
or MuJoCo C (:class:`parkour.sim_mujoco.MujocoSim`, backend 'mujoco'); 'auto' resolved by
:func:`parkour.sim.resolve_backend`."""

from __future__ import annotations

from parkour.physics_config import SimConfig, TerrainConfig
from parkour.sim import Sim, resolve_backend
from parkour.sim_mujoco import MujocoSim


def make_sim(cfg: SimConfig | None = None, terrain: TerrainConfig | None = None) -> Sim | MujocoSim:
    """The physics of a config (both classes have the same interface: ``mj_model``, ``ids``,
    ``default_params``, ``make_data``, ``init_data``, ``step`` returning a ``Readout``)."""
    cfg = resolve_backend(cfg or SimConfig())
    if cfg.backend == "mujoco":
        return MujocoSim(cfg, terrain)
    return Sim(cfg, terrain)
