"""Simulation core: model building, backend choice, the PD law (paper eq. 1), decimation, and
per-env physical parameters carried as batched model fields, and the :class:`Readout` every
backend returns.

One MJX model is compiled once. Every environment carries its own :class:`PhysicsParams` (masses,
COM, damping, armature, friction, contact parameters, gravity, geom sizes and positions, and the
heightfield data when that backend is used); :meth:`Sim.model_for` writes them into the shared
model with ``tree_replace`` inside the vmapped step, so changing their values never recompiles.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from parkour.common.versions import check_installed

# A mismatched MuJoCo / MJX pair fails inside MJX with an AttributeError; say so in one line
# (parkour.common.versions.VersionMismatch) before importing it.
check_installed()

# Without warp (an optional GPU extra), importing mujoco.mjx prints "Failed to import warp" /
# "... mujoco_warp" to stdout. The lines are kept and shown only when the warp backend is asked
# for (_put_model), so every other command and benchmark keeps a clean stdout.
with contextlib.redirect_stdout(io.StringIO()) as _mjx_import_output:
    from mujoco import mjx
WARP_IMPORT_MESSAGE = _mjx_import_output.getvalue().strip()
"""What importing MJX printed about warp ('' when warp imported cleanly)."""

from parkour.physics.config import Backend, SimConfig, TerrainBackend, TerrainConfig  # noqa: E402
from parkour.physics.terrain import hfield_shape  # noqa: E402
from parkour.robot import go2  # noqa: E402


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


def joint_target(
    action: jax.Array, pd: PDParams, cfg: SimConfig, q_nom: jax.Array, joint_range: jax.Array
) -> jax.Array:
    """The position target [12] of eq. 1 for an action [12]:

    target = clip(q_nom + s * a, lo, hi) + offset

    The joint ranges ``joint_range`` [12, 2] are the outer bound of the target (as the deploy
    controller clamps it); the policy's own bound (``NetworkConfig.action_bound``) lies inside
    them or not. ``offset`` is Table V's encoder bias, which the robot does not know of."""
    return jnp.clip(q_nom + cfg.action_scale * action, joint_range[:, 0],
                    joint_range[:, 1]) + pd.joint_offset


def pd_torque(
    q: jax.Array,
    qd: jax.Array,
    action: jax.Array,
    pd: PDParams,
    cfg: SimConfig,
    q_nom: jax.Array,
    torque_limit: jax.Array,
    joint_range: jax.Array,
) -> jax.Array:
    """Joint torques [12], paper eq. 1 with the Table V control hooks.

    tau_pd = p * kp_f * (target - q) - d * kd_f * qd        (eq. 1, target: joint_target)
    tau    = clip(strength * where(tau_pd > 0, asym, 2 - asym) * tau_pd, -limit, limit)
    """
    target = joint_target(action, pd, cfg, q_nom, joint_range)
    tau = cfg.kp * pd.kp_factor * (target - q) - cfg.kd * pd.kd_factor * qd
    tau = tau * jnp.where(tau > 0, pd.asymmetry, 2.0 - pd.asymmetry) * pd.motor_strength
    return jnp.clip(tau, -torque_limit, torque_limit)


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


COLLIDE_GEOM_NAMES: tuple[str, ...] = (*go2.FOOT_GEOMS, "trunk", "lidar", *go2.LEG_GEOMS)
"""The geoms [14] whose pose the task reads (below-ground depth), in :class:`Readout` order:
feet [4], trunk, lidar, the thigh / shin capsules [8]."""


def collide_geoms(ids: go2.Go2Ids) -> np.ndarray:
    """The ids [14] of :data:`COLLIDE_GEOM_NAMES`, in its order."""
    return np.array([*ids.foot_geoms, ids.trunk_geom, ids.lidar_geom, *ids.leg_geoms])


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


def mjx_readout(data: Any, ids: go2.Go2Ids) -> Readout:
    """:class:`Readout` of one env's MJX data (the one place that reads MJX's contact array,
    ``data._impl.contact``: MJX has no public per-pair query)."""
    con = data._impl.contact
    touching = con.dist < 0.0
    g1, g2 = con.geom1, con.geom2

    def pair(a: int, others: tuple[int, ...]) -> jax.Array:
        o = jnp.asarray(others)
        hit = ((g1 == a)[:, None] & (g2[:, None] == o)) | ((g2 == a)[:, None] & (g1[:, None] == o))
        return jnp.any(hit.any(-1) & touching)

    terrain = ids.terrain_geoms
    body = (ids.trunk_geom, ids.lidar_geom)
    only = lambda g: (g,) if g >= 0 else ()
    flags = lambda geoms, others: (jnp.stack([pair(g, others) for g in geoms]) if others
                                   else jnp.zeros(len(geoms), bool))
    col = collide_geoms(ids)
    return Readout(
        foot_terrain=flags(ids.foot_geoms, terrain),
        leg_terrain=flags(ids.leg_geoms, terrain),
        body_terrain=flags(body, terrain),
        body_box=flags(body, only(ids.box_geom)),
        body_floor=flags(body, only(ids.floor_geom)),
        foot_pos=data.site_xpos[np.asarray(ids.foot_sites)],
        geom_pos=data.geom_xpos[col],
        geom_zaxis=data.geom_xmat[col][:, :, 2],
    )


def default_params(m: mujoco.MjModel, terrain: TerrainBackend) -> PhysicsParams:
    """The compiled model's own values (one env)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return PhysicsParams(
        geom_size=f32(m.geom_size),
        geom_pos=f32(m.geom_pos),
        geom_friction=f32(m.geom_friction),
        geom_solref=f32(m.geom_solref),
        body_mass=f32(m.body_mass),
        body_ipos=f32(m.body_ipos),
        dof_damping=f32(m.dof_damping),
        dof_armature=f32(m.dof_armature),
        dof_frictionloss=f32(m.dof_frictionloss),
        gravity=f32(m.opt.gravity),
        impratio=f32(m.opt.impratio),
        hfield_data=f32(m.hfield_data) if terrain == "hfield" else None,
    )


class Sim:
    """The compiled model, its ids, the MJX model and the physics step (backends 'jax' and
    'warp'; :func:`make_sim` picks the class for a config)."""

    def __init__(self, cfg: SimConfig | None = None, terrain: TerrainConfig | None = None):
        self.cfg = cfg or SimConfig()
        if self.cfg.backend == "mujoco":
            raise ValueError("Sim is the MJX physics; backend 'mujoco' is "
                             "parkour.physics.mujoco_c.MujocoSim "
                             "(parkour.physics.backends.make_sim picks)")
        self.impl: Backend = "jax" if self.cfg.backend == "auto" else self.cfg.backend
        """MJX implementation ('jax' or 'warp'; 'auto' means 'jax' for this class)."""
        self.terrain_cfg = terrain or TerrainConfig()
        self.mj_model = build_model(self.cfg, self.terrain_cfg)
        self.ids = go2.lookup_ids(self.mj_model)
        self.mjx_model = _put_model(self.mj_model, self.impl)
        self.q_nom = jnp.asarray(go2.Q_NOM)
        self.torque_limit = jnp.asarray(go2.TORQUE_LIMITS)
        self.joint_range = jnp.asarray(self.ids.joint_range)  # [12, 2]

    # -- per-env parameters ------------------------------------------------------------------
    def default_params(self) -> PhysicsParams:
        """The compiled model's own values (one env)."""
        return default_params(self.mj_model, self.cfg.terrain)

    def model_for(self, p: PhysicsParams) -> Any:  # mjx.Model
        """The shared MJX model with one env's parameters written in (call inside vmap)."""
        fields = {
            "geom_size": p.geom_size,
            "geom_pos": p.geom_pos,
            "geom_friction": p.geom_friction,
            "geom_solref": p.geom_solref,
            "body_mass": p.body_mass,
            "body_ipos": p.body_ipos,
            "dof_damping": p.dof_damping,
            "dof_armature": p.dof_armature,
            "dof_frictionloss": p.dof_frictionloss,
            "opt.gravity": p.gravity,
            "opt.impratio": p.impratio,
        }
        if p.hfield_data is not None:
            fields["hfield_data"] = p.hfield_data
        return self.mjx_model.tree_replace(fields)

    # -- state --------------------------------------------------------------------------------
    def make_data(self) -> Any:  # mjx.Data
        """A fresh MJX data for one env."""
        return mjx.make_data(self.mj_model, impl=self.impl, device=_local_device())

    def init_data(self, params: PhysicsParams, qpos: jax.Array, qvel: jax.Array) -> Any:
        """Data at (qpos [19], qvel [18]) with kinematics computed (one env)."""
        d = self.make_data().replace(qpos=qpos, qvel=qvel, ctrl=jnp.zeros(self.mj_model.nu))
        return mjx.forward(self.model_for(params), d)

    def step(self, params: PhysicsParams, data: Any, action: jax.Array,
             pd: PDParams) -> tuple[Any, jax.Array, Readout]:
        """One control step (one env): the PD law recomputed at each of the n substeps.
        Returns (data, torques [12] of the last substep, :class:`Readout`)."""
        model = self.model_for(params)
        j_q = np.asarray(self.ids.qpos_joints)
        j_v = np.asarray(self.ids.qvel_joints)

        def substep(d: Any, _: None) -> tuple[Any, jax.Array]:
            tau = pd_torque(
                d.qpos[j_q], d.qvel[j_v], action, pd, self.cfg, self.q_nom, self.torque_limit,
                self.joint_range,
            )
            d = mjx.step(model, d.replace(ctrl=tau))
            return d, tau

        data, taus = jax.lax.scan(substep, data, None, length=self.cfg.n_substeps)
        return data, taus[-1], mjx_readout(data, self.ids)


def resolve_backend(cfg: SimConfig) -> SimConfig:
    """``cfg`` with backend 'auto' replaced by what runs here: 'jax' (MJX) where JAX's default
    device is an accelerator, 'mujoco' (MuJoCo C on a thread pool) where it is the CPU."""
    if cfg.backend != "auto":
        return cfg
    on_cpu = jax.default_backend() == "cpu"
    return dataclasses.replace(cfg, backend="mujoco" if on_cpu and cfg.terrain == "box" else "jax")


def warp_available() -> bool:
    """Whether MJX's warp implementation can run: ``warp`` (warp-lang, the optional GPU extra)
    and the MuJoCo Warp that MJX ships (``mujoco.mjx.third_party.mujoco_warp``) imported."""
    from mujoco.mjx import warp as mjx_warp

    return bool(getattr(mjx_warp, "WARP_INSTALLED", False)) and (
        getattr(mjx_warp, "mujoco_warp", None) is not None
    )


def _put_model(m: mujoco.MjModel, backend: Backend) -> Any:  # mjx.Model
    if backend == "warp" and not warp_available():
        said = f" (importing MJX said: {'; '.join(WARP_IMPORT_MESSAGE.splitlines())})" if (
            WARP_IMPORT_MESSAGE) else ""
        raise RuntimeError(
            "backend 'warp' needs warp-lang (pip install 'curriculum-parkour[warp]') and a CUDA "
            f"GPU{said}; use backend='jax' otherwise"
        )
    return mjx.put_model(m, impl=backend, device=_local_device())


def _local_device() -> jax.Device:
    """This process's first device. MJX's own default is ``jax.devices()[0]``, which with
    several processes (:mod:`parkour.common.distributed`) is process 0's: every other process's
    train step then closed over a model array on a device it cannot address ("Closing over
    jax.Array that spans non-addressable ... devices")."""
    return jax.local_devices()[0]
