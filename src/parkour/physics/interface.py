"""The interface between the physics and the task, the same on every backend: the per-env
physical parameters (:class:`PhysicsParams`, written into the model), the PD-law hooks
(:class:`PDParams`), what the task reads back (:class:`Readout`), and the :class:`Physics`
protocol both backends satisfy."""

from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp
import mujoco
from flax import struct

from parkour.physics.config import SimConfig, TerrainBackend, TerrainConfig
from parkour.robot import go2


class PDParams(struct.PyTreeNode):
    """Per-env hooks of the PD law (Table V control randomization); nominal = ones / zeros."""

    motor_strength: jax.Array  # [12] torque multiplier
    kp_factor: jax.Array  # [12] multiplies p
    kd_factor: jax.Array  # [12] multiplies d
    asymmetry: jax.Array  # [12] positive torques x a, negative x (2 - a)
    joint_offset: jax.Array  # [12] rad, added to the position target (encoder bias)

    @staticmethod
    def nominal() -> PDParams:
        one, zero = jnp.ones(go2.NUM_JOINTS), jnp.zeros(go2.NUM_JOINTS)
        return PDParams(one, one, one, one, zero)


class PhysicsParams(struct.PyTreeNode):
    """Per-env model fields. Every field has the shape of the model field it replaces."""

    geom_size: jax.Array  # [ngeom, 3]
    geom_pos: jax.Array  # [ngeom, 3]
    geom_friction: jax.Array  # [ngeom, 3]
    geom_solref: jax.Array  # [ngeom, 2]
    body_mass: jax.Array  # [nbody]
    body_ipos: jax.Array  # [nbody, 3]
    dof_damping: jax.Array  # [nv]
    dof_armature: jax.Array  # [nv]
    dof_frictionloss: jax.Array  # [nv]
    gravity: jax.Array  # [3]
    impratio: jax.Array  # []
    hfield_data: jax.Array | None = None  # [nhfielddata] only for the heightfield backend


MODEL_FIELDS: dict[str, str] = {
    "geom_size": "geom_size",
    "geom_pos": "geom_pos",
    "geom_friction": "geom_friction",
    "geom_solref": "geom_solref",
    "body_mass": "body_mass",
    "body_ipos": "body_ipos",
    "dof_damping": "dof_damping",
    "dof_armature": "dof_armature",
    "dof_frictionloss": "dof_frictionloss",
    "gravity": "opt.gravity",
    "impratio": "opt.impratio",
}
"""The one list of the physical parameters an env carries: :class:`PhysicsParams` field ->
the model attribute it replaces (the heightfield's data, only on that terrain backend, apart).
Every backend reads and writes them through this table."""

ARRAY_FIELDS: tuple[str, ...] = tuple(n for n, p in MODEL_FIELDS.items() if "." not in p)
"""The :data:`MODEL_FIELDS` that are arrays of the model itself (not of ``opt``), in order."""

assert set(MODEL_FIELDS) | {"hfield_data"} == set(PhysicsParams.__dataclass_fields__), (
    "PhysicsParams and MODEL_FIELDS name different fields")


class Readout(struct.PyTreeNode):
    """What the task reads from the physics after a control step, the same on every backend:
    the values MuJoCo computed at the start of the last substep (``mj_forward`` before the
    integration), as ``mjx.step`` and ``mj_step`` leave them. A contact flag is true when some
    contact between the pair has a negative distance."""

    foot_terrain: jax.Array  # [4] bool foot touches a terrain geom (floor, box or heightfield)
    leg_terrain: jax.Array  # [8] bool thigh / shin capsule touches a terrain geom
    body_terrain: jax.Array  # [2] bool trunk, lidar touch a terrain geom
    body_box: jax.Array  # [2] bool trunk, lidar touch the box geom (False on a heightfield)
    body_floor: jax.Array  # [2] bool trunk, lidar touch the floor geom (False on a heightfield)
    foot_pos: jax.Array  # [4, 3] foot site positions (world)
    geom_pos: jax.Array  # [14, 3] centres of the collide_geoms (world)
    geom_zaxis: jax.Array  # [14, 3] their z axes (world; a capsule's axis)


def default_params(m: mujoco.MjModel, terrain: TerrainBackend) -> PhysicsParams:
    """The compiled model's own values (one env), read through :data:`MODEL_FIELDS`."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    fields = {name: f32(model_attr(m, path)) for name, path in MODEL_FIELDS.items()}
    return PhysicsParams(**fields,
                         hfield_data=f32(m.hfield_data) if terrain == "hfield" else None)


def model_attr(m: Any, path: str) -> Any:
    """``m.<path>`` for a dotted path such as ``opt.gravity`` (MjModel or mjx.Model)."""
    for part in path.split("."):
        m = getattr(m, part)
    return m


class Physics(Protocol):
    """What the task needs of a physics backend; :class:`parkour.physics.mjx.MjxSim` (MJX,
    'jax' / 'warp') and :class:`parkour.physics.mujoco_c.MujocoSim` (MuJoCo C) both are one,
    and :func:`parkour.physics.backends.make_sim` picks. ``data`` is the backend's own
    per-env state (an ``mjx.Data`` or the C backend's carried state); the task only resets
    ``qpos`` / ``qvel`` through :meth:`init_data` and reads :class:`Readout` and the torques."""

    cfg: SimConfig
    terrain_cfg: TerrainConfig
    mj_model: mujoco.MjModel  # the compiled model (ids, sizes, nominal values)
    ids: go2.Go2Ids
    q_nom: jax.Array  # [12]
    torque_limit: jax.Array  # [12]
    joint_range: jax.Array  # [12, 2]

    def default_params(self) -> PhysicsParams:
        """The compiled model's own values (one env)."""
        ...

    def make_data(self) -> Any:
        """A fresh per-env state."""
        ...

    def init_data(self, params: PhysicsParams, qpos: jax.Array, qvel: jax.Array) -> Any:
        """The state at (qpos [19], qvel [18]) of one env."""
        ...

    def step(self, params: PhysicsParams, data: Any, action: jax.Array,
             pd: PDParams) -> tuple[Any, jax.Array, Readout]:
        """One control step of one env: (data, torques [12] of the last substep, readout)."""
        ...
