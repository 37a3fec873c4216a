"""Simulation core: model building, backend choice, the PD law (paper eq. 1), decimation, and
per-env physical parameters carried as batched model fields.

One MJX model is compiled once. Every environment carries its own :class:`PhysicsParams` (masses,
COM, damping, armature, friction, contact parameters, gravity, geom sizes and positions, and the
heightfield data when that backend is used); :meth:`Sim.model_for` writes them into the shared
model with ``tree_replace`` inside the vmapped step, so changing their values never recompiles.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from parkour import checks
from parkour.versions import check_installed

# A mismatched MuJoCo / MJX pair fails inside MJX with an AttributeError; say so in one line
# (parkour.versions.VersionMismatch) before importing it.
check_installed()

# Without warp (an optional GPU extra), importing mujoco.mjx prints "Failed to import warp" /
# "... mujoco_warp" to stdout. The lines are kept and shown only when the warp backend is asked
# for (_put_model), so every other command and benchmark keeps a clean stdout.
with contextlib.redirect_stdout(io.StringIO()) as _mjx_import_output:
    from mujoco import mjx
WARP_IMPORT_MESSAGE = _mjx_import_output.getvalue().strip()
"""What importing MJX printed about warp ('' when warp imported cleanly)."""

from parkour.robot import go2  # noqa: E402
from parkour.terrain import TerrainConfig, hfield_shape  # noqa: E402

Backend = Literal["jax", "warp"]
TerrainBackend = Literal["box", "hfield"]


@dataclass(frozen=True)
class SimConfig:
    """Physics and low-level control settings."""

    backend: Backend = "jax"
    """MJX implementation: 'jax' (default, runs anywhere) or 'warp' (needs mujoco-warp, GPU)."""
    terrain: TerrainBackend = "box"
    """Terrain representation: a resizable box geom (fast) or a per-env heightfield."""
    ctrl_dt: float = 0.02
    """Control period (s): the policy acts at 50 Hz."""
    sim_dt: float = 0.005
    """Physics time step (s); ctrl_dt / sim_dt substeps per control step."""
    kp: float = 20.0
    """Proportional gain p of eq. 1 (N m / rad)."""
    kd: float = 0.5
    """Derivative gain d of eq. 1 (N m s / rad)."""
    action_scale: float = 0.3
    """Action scale s of eq. 1: target = q_nom + s * a."""
    solver_iterations: int = 2
    """Newton solver iterations per physics step."""
    ls_iterations: int = 6
    """Line-search iterations per solver iteration."""
    cone: Literal["pyramidal", "elliptic"] = "pyramidal"
    """Friction cone. Elliptic (with impratio 10) stops the slow foot creep of soft contacts but
    measured 1.8x slower in MJX on CPU (2.2k vs 3.9k env-steps/s at 1,024 envs)."""

    leg_collision: Literal["off", "box", "all"] = "box"
    """Thigh and shin capsules (4 + 4): 'box' collides them with the box only (a shin or knee
    hitting the box edge is real contact, the legs never meet the floor in a stance), 'all' with
    the floor too, 'off' leaves feet, trunk and lidar as the only collision geoms."""

    foot_condim: Literal[3, 4, 6] = 3
    """Contact dimensionality of the foot spheres: 3 (sliding friction; the torsional / rolling
    friction of Table V then has no effect), 4 (+ torsional) or 6 (+ rolling). Each extra
    dimension adds two pyramidal constraint rows per foot contact."""

    def __post_init__(self) -> None:
        checks.require_finite(self)
        checks.positive(self, "ctrl_dt", "sim_dt", "action_scale")
        checks.non_negative(self, "kp", "kd")
        checks.int_between(self, "solver_iterations", 1, 1000)
        checks.int_between(self, "ls_iterations", 1, 1000)
        if self.foot_condim not in (3, 4, 6):
            raise ValueError(f"foot_condim must be 3, 4 or 6, got {self.foot_condim!r}")
        if self.leg_collision not in ("off", "box", "all"):
            raise ValueError(
                f"leg_collision must be 'off', 'box' or 'all', got {self.leg_collision!r}"
            )
        if self.backend not in ("jax", "warp"):
            raise ValueError(f"backend must be 'jax' or 'warp', got {self.backend!r}")
        if self.terrain not in ("box", "hfield"):
            raise ValueError(f"terrain must be 'box' or 'hfield', got {self.terrain!r}")
        ratio = self.ctrl_dt / self.sim_dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(
                f"ctrl_dt ({self.ctrl_dt}) must be a positive integer multiple of sim_dt "
                f"({self.sim_dt})"
            )
        if self.cone not in ("pyramidal", "elliptic"):
            raise ValueError(f"cone must be 'pyramidal' or 'elliptic', got {self.cone!r}")

    @property
    def n_substeps(self) -> int:
        return int(round(self.ctrl_dt / self.sim_dt))


def build_model(cfg: SimConfig, terrain: TerrainConfig) -> mujoco.MjModel:
    """Compile the Go2 + terrain model.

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
    return spec.compile()


@struct.dataclass
class PDParams:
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


def pd_torque(
    q: jax.Array,
    qd: jax.Array,
    action: jax.Array,
    pd: PDParams,
    cfg: SimConfig,
    q_nom: jax.Array,
    torque_limit: jax.Array,
) -> jax.Array:
    """Joint torques [12], paper eq. 1 with the Table V control hooks.

    tau_pd = p * kp_f * ((q_nom + s * a + offset) - q) - d * kd_f * qd        (eq. 1)
    tau    = clip(strength * where(tau_pd > 0, asym, 2 - asym) * tau_pd, -limit, limit)
    """
    target = q_nom + cfg.action_scale * action + pd.joint_offset
    tau = cfg.kp * pd.kp_factor * (target - q) - cfg.kd * pd.kd_factor * qd
    tau = tau * jnp.where(tau > 0, pd.asymmetry, 2.0 - pd.asymmetry) * pd.motor_strength
    return jnp.clip(tau, -torque_limit, torque_limit)


@struct.dataclass
class PhysicsParams:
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


class Sim:
    """The compiled model, its ids, the MJX model and the physics step."""

    def __init__(self, cfg: SimConfig | None = None, terrain: TerrainConfig | None = None):
        self.cfg = cfg or SimConfig()
        self.terrain_cfg = terrain or TerrainConfig()
        self.mj_model = build_model(self.cfg, self.terrain_cfg)
        self.ids = go2.lookup_ids(self.mj_model)
        self.mjx_model = _put_model(self.mj_model, self.cfg.backend)
        self.q_nom = jnp.asarray(go2.Q_NOM)
        self.torque_limit = jnp.asarray(go2.TORQUE_LIMITS)

    # -- per-env parameters ------------------------------------------------------------------
    def default_params(self) -> PhysicsParams:
        """The compiled model's own values (one env)."""
        m = self.mj_model
        hfield = None
        if self.cfg.terrain == "hfield":
            hfield = jnp.asarray(m.hfield_data, jnp.float32)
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
            hfield_data=hfield,
        )

    def model_for(self, p: PhysicsParams):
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
    def make_data(self):
        """A fresh MJX data for one env."""
        return mjx.make_data(self.mj_model, impl=self.cfg.backend)

    def init_data(self, model, qpos: jax.Array, qvel: jax.Array):
        """Data at (qpos [19], qvel [18]) with kinematics computed (one env)."""
        d = self.make_data().replace(qpos=qpos, qvel=qvel, ctrl=jnp.zeros(self.mj_model.nu))
        return mjx.forward(model, d)

    def step(self, model, data, action: jax.Array, pd: PDParams):
        """One control step (one env): the PD law recomputed at each of the n substeps."""
        j_q = np.asarray(self.ids.qpos_joints)
        j_v = np.asarray(self.ids.qvel_joints)

        def substep(d, _):
            tau = pd_torque(
                d.qpos[j_q], d.qvel[j_v], action, pd, self.cfg, self.q_nom, self.torque_limit
            )
            d = mjx.step(model, d.replace(ctrl=tau))
            return d, tau

        data, taus = jax.lax.scan(substep, data, None, length=self.cfg.n_substeps)
        return data, taus[-1]


def warp_available() -> bool:
    """Whether MJX's warp implementation can run: ``warp`` (warp-lang, the optional GPU extra)
    and the MuJoCo Warp that MJX ships (``mujoco.mjx.third_party.mujoco_warp``) imported."""
    from mujoco.mjx import warp as mjx_warp

    return bool(getattr(mjx_warp, "WARP_INSTALLED", False)) and (
        getattr(mjx_warp, "mujoco_warp", None) is not None
    )


def _put_model(m: mujoco.MjModel, backend: Backend):
    if backend == "warp" and not warp_available():
        said = f" (importing MJX said: {'; '.join(WARP_IMPORT_MESSAGE.splitlines())})" if (
            WARP_IMPORT_MESSAGE) else ""
        raise RuntimeError(
            "backend 'warp' needs warp-lang (pip install 'curriculum-parkour[warp]') and a CUDA "
            f"GPU{said}; use backend='jax' otherwise"
        )
    return mjx.put_model(m, impl=backend)
