"""Table V domain randomization for the plain-MuJoCo robot (``parkour sim2sim --dr-scale``).

The samples are training's own (:func:`parkour.task.randomization.sample_dr` and
``sample_initial_state``, drawn with JAX from a numpy-seeded key) at one DR scale s; this module
only turns them into numpy and writes them where plain MuJoCo keeps them:

- model rows (:meth:`EpisodeDR.write`): the env's own :func:`parkour.task.dr_apply.apply_dr`
  on the nominal model's :class:`parkour.physics.mjx.PhysicsParams`, written by the MuJoCo C
  backend's :func:`parkour.physics.mujoco_c.write_params` (with the collision bounds that follow the
  sizes), so sim2sim runs the physics training's C backend runs (float32 model rows included);
  each episode starts from the nominal model, so nothing accumulates;
- the PD hooks (:attr:`EpisodeDR.pd`, for ``parkour.deploy.safety.pd_torque``), the action
  delay and the pushes (:meth:`EpisodeDR.maybe_push`), applied by
  :class:`parkour.sim2sim.robot.MujocoRobot`;
- the initial state (:meth:`EpisodeDR.initial_state`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from parkour.physics.interface import ARRAY_FIELDS
from parkour.physics.mujoco_c import resizable_geoms, write_params
from parkour.robot import go2
from parkour.task.dr_config import DRConfig

if TYPE_CHECKING:  # (sim2sim only: the real-robot path never imports this module)
    from parkour.task import randomization as dr

MODEL_ROWS = (*ARRAY_FIELDS, "geom_rbound", "geom_aabb")
"""MjModel arrays a DR sample writes (saved once as the nominal model)."""


def nominal_rows(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Copies of the rows :meth:`EpisodeDR.write` changes, plus gravity and impratio."""
    rows = {k: np.array(getattr(model, k), copy=True) for k in MODEL_ROWS}
    rows["gravity"] = np.array(model.opt.gravity, copy=True)
    rows["impratio"] = np.array(model.opt.impratio, copy=True)
    return rows


def restore(model: mujoco.MjModel, rows: dict[str, np.ndarray]) -> None:
    """Write the nominal rows back."""
    for k in MODEL_ROWS:
        getattr(model, k)[:] = rows[k]
    model.opt.gravity[:] = rows["gravity"]
    model.opt.impratio = float(rows["impratio"])


def _numpy(tree: Any) -> dict[str, np.ndarray]:
    return {f.name: np.asarray(getattr(tree, f.name), np.float64) for f in fields(tree)}


@dataclass(frozen=True)
class EpisodeDR:
    """One episode's randomization at DR scale ``scale`` (numpy arrays)."""

    scale: float
    sample: dict[str, np.ndarray]  # the DRSample fields
    init: dict[str, np.ndarray]  # the InitSample fields
    cfg: DRConfig
    push_key: int  # seed of this episode's push stream

    @staticmethod
    def draw(rng: np.random.Generator, cfg: DRConfig, nominal: dr.NominalParams,
             scale: float) -> EpisodeDR:
        """Sample the model / control rows and the initial state of one episode."""
        import jax

        from parkour.task import randomization as dr

        key = jax.random.PRNGKey(int(rng.integers(2**31)))
        k_dr, k_init = jax.random.split(key)
        s = dr.sample_dr(k_dr, cfg, nominal, scale)
        init = dr.sample_initial_state(k_init, cfg, nominal, scale)
        return EpisodeDR(float(scale), _numpy(s), _numpy(init), cfg, int(rng.integers(2**31)))

    @property
    def pd(self) -> dict[str, np.ndarray]:
        """The PD hooks of ``parkour.deploy.safety.pd_torque``."""
        return {k: self.sample[k] for k in ("motor_strength", "kp_factor", "kd_factor",
                                            "asymmetry", "joint_offset")}

    @property
    def delay_prob(self) -> float:
        return float(self.sample["delay_prob"])

    def write(self, model: mujoco.MjModel, ids: go2.Go2Ids, nominal: dict[str, np.ndarray]) -> None:
        """The model rows of this sample, written over the nominal ones exactly as the env
        writes a sample into its physics (:func:`parkour.task.dr_apply.apply_dr`)."""
        import jax.numpy as jnp

        from parkour.physics.interface import default_params
        from parkour.task import randomization as dr
        from parkour.task.dr_apply import apply_dr

        restore(model, nominal)
        sample = dr.DRSample(**{k: jnp.asarray(v) for k, v in self.sample.items()})
        trunk_mass = float(nominal["body_mass"][ids.base_body])
        p = apply_dr(default_params(model, "box"), sample, ids, trunk_mass)
        rows = {k: np.asarray(getattr(p, k), np.float64) for k in ARRAY_FIELDS}
        write_params(model, rows, np.asarray(p.gravity, np.float64), float(p.impratio),
                     resizable_geoms(ids))

    def initial_state(self, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(trunk quaternion [4] facing ``yaw`` plus the sampled yaw / roll / pitch, joint
        positions [12], qvel [18] = linear world velocity, body angular velocity, joints)."""
        from parkour.task.observations import euler_to_quat

        i = self.init
        quat = np.asarray(euler_to_quat(i["roll"], i["pitch"], yaw + i["yaw"]), np.float64)
        qvel = np.concatenate([i["lin_vel"], i["ang_vel"], i["joint_vel"]])
        return quat, i["joint_pos"], qvel

    def maybe_push(self, step: int, base_linvel: np.ndarray, dt: float) -> np.ndarray:
        """The trunk's linear velocity after this control step's possible push
        (``parkour.task.randomization.maybe_push`` with this episode's push stream)."""
        import jax

        from parkour.task import randomization as dr

        key = jax.random.fold_in(jax.random.PRNGKey(self.push_key), step)
        v, _ = dr.maybe_push(key, base_linvel, self.cfg, float(self.sample["push_scale"]), dt)
        return np.asarray(v, np.float64)
