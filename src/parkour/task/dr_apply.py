"""Writing one domain-randomization sample into an env's physics (Table V, model and contact
rows): :func:`apply_dr`, pure, one env (``vmap`` it). The sample is drawn by
:mod:`parkour.task.randomization` from :class:`parkour.task.dr_config.DRConfig`; the control
rows (motor strength, gains, asymmetry, offsets) go to :class:`parkour.physics.mjx.PDParams`
instead,
and the initial-state rows to the env's reset.

Every row but the trunk mass and COM sets an absolute value (the sample already holds
nominal x factor or a range draw):

    geom_size[foot, 0]  = foot_radius          geom_friction[foot] = foot_friction
    geom_size[trunk, :2] = (radius, half_len)  geom_solref[all]    = solref
    geom_size[lidar, 0] = lidar_radius         body_mass[trunk]    = m_nom + trunk_mass_delta
    dof_damping / armature / frictionloss[joints] = sample   body_ipos[trunk] += com_offset
    gravity = sample gravity                   impratio = sample impratio

Table V's "Joint Stiffness" row is 0 - 0 N m/rad: no spring, so no model row carries it
(``DRConfig`` refuses any other range).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from parkour.physics.interface import PhysicsParams
from parkour.robot.go2 import Go2Ids
from parkour.task.randomization import DRSample


def apply_dr(p: PhysicsParams, s: DRSample, ids: Go2Ids, trunk_mass: float) -> PhysicsParams:
    """``p`` with the sample's model rows written in; ``trunk_mass`` is the nominal trunk mass
    (kg) that ``trunk_mass_delta`` is added to."""
    feet = np.asarray(ids.foot_geoms)  # [4]
    dofs = np.asarray(ids.qvel_joints)  # [12]
    b = ids.base_body
    size = p.geom_size.at[feet, 0].set(s.foot_radius)
    size = size.at[ids.trunk_geom, 0].set(s.trunk_radius)
    size = size.at[ids.trunk_geom, 1].set(s.trunk_half_length)
    size = size.at[ids.lidar_geom, 0].set(s.lidar_radius)
    return p.replace(
        geom_size=size,
        geom_friction=p.geom_friction.at[feet].set(s.foot_friction),
        geom_solref=jnp.broadcast_to(s.solref, p.geom_solref.shape),
        body_mass=p.body_mass.at[b].set(trunk_mass + s.trunk_mass_delta),
        body_ipos=p.body_ipos.at[b].add(s.com_offset),
        dof_damping=p.dof_damping.at[dofs].set(s.joint_damping),
        dof_armature=p.dof_armature.at[dofs].set(s.joint_armature),
        dof_frictionloss=p.dof_frictionloss.at[dofs].set(s.joint_frictionloss),
        gravity=s.gravity,
        impratio=s.impratio,
    )
