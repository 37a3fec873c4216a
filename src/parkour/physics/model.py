"""The Go2 + terrain model every backend compiles (MuJoCo only: no JAX, no MJX), and the
collision geoms whose poses the task reads."""

from __future__ import annotations

import mujoco
import numpy as np

from parkour.physics.config import SimConfig, TerrainConfig
from parkour.physics.terrain import hfield_shape
from parkour.robot import go2


def build_model(cfg: SimConfig, terrain: TerrainConfig) -> mujoco.MjModel:
    """Compile the Go2 + terrain model (:func:`build_spec`)."""
    return build_spec(cfg, terrain).compile()


def build_spec(cfg: SimConfig, terrain: TerrainConfig) -> mujoco.MjSpec:
    """The Go2 + terrain model as an editable spec.

    The box geom is compiled at the largest box the terrain can ask for (so every quantity MuJoCo
    derives once from the compiled size, e.g. bounding radii, covers every per-env box); with
    ``terrain='hfield'`` the floor and box are replaced by one heightfield over the arena.
    """
    spec = mujoco.MjSpec.from_file(go2.model_path())
    spec.option.timestep = cfg.sim_dt
    spec.option.iterations = cfg.solver_iterations
    spec.option.ls_iterations = cfg.ls_iterations
    if cfg.cone == "elliptic":
        spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        spec.option.impratio = 10.0
    # Contact bits: floor contype 1, box contype 3 (bits 1 + 2), robot geoms conaffinity 1 (touch
    # both). Leg capsules get conaffinity 2 (box only) or 1 (floor and box), or stay inert.
    leg_affinity = {"off": 0, "box": 2, "all": 1}[cfg.leg_collision]
    for name in go2.LEG_GEOMS:
        spec.geom(name).conaffinity = leg_affinity
    for name in go2.FOOT_GEOMS:  # priority 1: the foot's condim sets the contact's
        spec.geom(name).condim = cfg.foot_condim
    box = spec.geom("box")
    half = terrain.max_half_extent
    box.size = [half, half, terrain.max_height / 2]
    box.pos = [0.0, 0.0, terrain.max_height / 2]
    if cfg.terrain == "hfield":
        floor = spec.geom("floor")
        cls_friction = list(floor.friction)
        spec.delete(box)
        spec.delete(floor)
        nrow, ncol = hfield_shape(terrain)
        spec.add_hfield(
            name="terrain",
            nrow=nrow,
            ncol=ncol,
            size=[terrain.arena_half, terrain.arena_half, terrain.max_height, 0.1],
            userdata=[0.0] * (nrow * ncol),
        )
        spec.worldbody.add_geom(
            name="terrain_hfield",
            type=mujoco.mjtGeom.mjGEOM_HFIELD,
            hfieldname="terrain",
            contype=3,
            conaffinity=0,
            condim=3,
            friction=cls_friction,
            rgba=[0.55, 0.55, 0.6, 1.0],
        )
    return spec


COLLIDE_GEOM_NAMES: tuple[str, ...] = (*go2.FOOT_GEOMS, "trunk", "lidar", *go2.LEG_GEOMS)
"""The geoms [14] whose pose the task reads (below-ground depth), in :class:`Readout` order:
feet [4], trunk, lidar, the thigh / shin capsules [8]."""


def collide_geoms(ids: go2.Go2Ids) -> np.ndarray:
    """The ids [14] of :data:`COLLIDE_GEOM_NAMES`, in its order."""
    return np.array([*ids.foot_geoms, ids.trunk_geom, ids.lidar_geom, *ids.leg_geoms])
