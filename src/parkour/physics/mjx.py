"""The MJX backend (``SimConfig.backend`` 'jax' or 'warp'): the version guard, the MJX model
on this process's device, the physics step with the PD law at every substep, and the one
reader of MJX's contact array.

One MJX model is compiled once. Every environment carries its own
:class:`parkour.physics.interface.PhysicsParams`; :meth:`MjxSim.model_for` writes them into the
shared model with ``tree_replace`` inside the vmapped step (through the one field table,
``MODEL_FIELDS``), so changing their values never recompiles.
"""

from __future__ import annotations

import contextlib
import io
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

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

from parkour.physics.config import Backend, SimConfig, TerrainConfig  # noqa: E402
from parkour.physics.interface import (  # noqa: E402
    MODEL_FIELDS,
    PDParams,
    PhysicsParams,
    Readout,
    default_params,
)
from parkour.physics.model import build_model, collide_geoms  # noqa: E402
from parkour.physics.pd import pd_torque  # noqa: E402
from parkour.robot import go2  # noqa: E402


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



class MjxSim:
    """The compiled model, its ids, the MJX model and the physics step (backends 'jax' and
    'warp'; :func:`make_sim` picks the class for a config)."""

    def __init__(self, cfg: SimConfig | None = None, terrain: TerrainConfig | None = None):
        self.cfg = cfg or SimConfig()
        if self.cfg.backend == "mujoco":
            raise ValueError("MjxSim is the MJX physics; backend 'mujoco' is "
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
        return default_params(self.mj_model, self.cfg.terrain)

    def model_for(self, p: PhysicsParams) -> Any:  # mjx.Model
        """The shared MJX model with one env's parameters written in (call inside vmap)."""
        fields = {path: getattr(p, name) for name, path in MODEL_FIELDS.items()}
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
