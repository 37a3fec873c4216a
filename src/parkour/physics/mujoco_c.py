"""MuJoCo C physics behind the :class:`parkour.physics.interface.Physics` protocol
(``SimConfig.backend='mujoco'``).

The task (observations, rewards, terminations, DR sampling, curriculum, auto-reset) stays the one
JAX implementation; only the control step's physics leaves XLA, through ``jax.pure_callback``
inside the jitted program. Per call, for a batch of B envs:

1. Each env's model row (its :class:`PhysicsParams` and PD gains) is compared with what its own
   ``MjModel`` copy holds; only the rows that changed (new episodes) are written, together with
   the collision data MuJoCo derives from sizes (``geom_rbound``, ``geom_aabb``).
2. ``mujoco.rollout`` steps all B envs ``n_substeps`` times on a thread pool (one ``MjData`` per
   thread), from the carried (time, qpos, qvel) and warm start.
3. The last substep's sensors give the :class:`parkour.physics.interface.Readout` and the
   joint torques.

The PD law of eq. 1 runs inside MuJoCo at every substep as two affine actuators per joint, one
for each sign of the torque:

    f_+ = clip(a * m * (p' (c - q) - d' qd), 0, L),   f_- = clip((2 - a) * m * (...), -L, 0)

with c = :func:`parkour.physics.pd.joint_target` the held target (the control), p' = p kp_f, d'
= d kd_f,
m the motor strength, a the asymmetry and L the torque limit. Because a, 2 - a > 0, exactly one
of f_+, f_- is non-zero and f_+ + f_- equals :func:`parkour.physics.pd.pd_torque` (float64 here).

What differs from MJX, by construction: MuJoCo C runs in float64 and the carried state is
rounded to float32 between control steps (the JAX side holds it); the solver's warm start is
carried as (qvel_n - qvel_{n-1}) / h, the last substep's acceleration (exact for the Euler
integrator without implicit damping that go2.xml uses, up to rounding). An unstable step (MuJoCo
resets the data and restarts its clock) comes back as NaN, which the env handles as on MJX.
"""

from __future__ import annotations

import copy
import os
import sys
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import rollout as mj_rollout

from parkour import cpu_dispatch_inline
from parkour.physics.config import SimConfig, TerrainConfig
from parkour.physics.interface import ARRAY_FIELDS, PDParams, PhysicsParams, Readout, default_params
from parkour.physics.model import COLLIDE_GEOM_NAMES, build_spec, collide_geoms
from parkour.physics.pd import joint_target
from parkour.robot import go2

cpu_dispatch_inline()  # the physics callback below hung under async dispatch (parkour docs)

_POS, _NEG = "_pos", "_neg"  # suffixes of the two actuators of a joint


class CState(struct.PyTreeNode):
    """One env's carried MuJoCo state (the fields the env's reset writes, as on MJX)."""

    qpos: jax.Array  # [nq]
    qvel: jax.Array  # [nv]
    qacc_warmstart: jax.Array  # [nv]
    time: jax.Array  # []
    ctrl: jax.Array  # [12] the last held PD target (rad)


def default_threads() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def build_c_model(cfg: SimConfig, terrain: TerrainConfig) -> mujoco.MjModel:
    """:func:`parkour.physics.model.build_spec`'s model with the PD actuators and the readout
    sensors.

    Actuators [24]: per joint (go2.JOINT_NAMES order) '<joint>_pos' then '<joint>_neg', affine
    (force = g c - g q - g_d qd), force-limited to [0, L] / [-L, 0]; the per-env gains are
    written by :class:`_Pool`. Sensors: 'tau' (jointactuatorfrc [12]), 'foot_pos' (framepos of
    the foot sites [4 x 3]), 'geom_pos' / 'geom_zaxis' (framepos / framezaxis of the
    collide_geoms [14 x 3]), and contact sensors (found, min distance) of each foot, leg capsule,
    trunk and lidar against the terrain (the world body), of trunk / lidar against the box and
    against the floor.
    """
    spec = build_spec(cfg, terrain)
    for act in list(spec.actuators):
        spec.delete(act)
    for name, limit in zip(go2.JOINT_NAMES, go2.TORQUE_LIMITS, strict=True):
        for suffix, rng in ((_POS, [0.0, float(limit)]), (_NEG, [-float(limit), 0.0])):
            spec.add_actuator(
                name=name + suffix, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                gaintype=mujoco.mjtGain.mjGAIN_FIXED, biastype=mujoco.mjtBias.mjBIAS_AFFINE,
                gainprm=[cfg.kp] + [0.0] * 9, biasprm=[0.0, -cfg.kp, -cfg.kd] + [0.0] * 7,
                ctrllimited=mujoco.mjtLimited.mjLIMITED_FALSE,
                forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE, forcerange=rng,
            )
    s = mujoco.mjtSensor
    obj = mujoco.mjtObj
    for name in go2.JOINT_NAMES:
        spec.add_sensor(name=f"tau/{name}", type=s.mjSENS_JOINTACTFRC,
                        objtype=obj.mjOBJ_JOINT, objname=name)
    for name in go2.FOOT_SITES:
        spec.add_sensor(name=f"foot_pos/{name}", type=s.mjSENS_FRAMEPOS,
                        objtype=obj.mjOBJ_SITE, objname=name)
    for kind, stype in (("geom_pos", s.mjSENS_FRAMEPOS), ("geom_zaxis", s.mjSENS_FRAMEZAXIS)):
        for name in COLLIDE_GEOM_NAMES:
            spec.add_sensor(name=f"{kind}/{name}", type=stype, objtype=obj.mjOBJ_GEOM,
                            objname=name)
    # Contact sensors: intprm = (data bits found | dist, reduce = min distance, num = 1).
    field = mujoco.mjtConDataField
    found_dist = (1 << int(field.mjCONDATA_FOUND)) | (1 << int(field.mjCONDATA_DIST))
    contacts = [(f"terrain/{g}", g, obj.mjOBJ_BODY, "world")
                for g in (*go2.FOOT_GEOMS, *go2.LEG_GEOMS, "trunk", "lidar")]
    contacts += [(f"{t}/{g}", g, obj.mjOBJ_GEOM, t) for t in ("box", "floor")
                 for g in ("trunk", "lidar")]
    for name, geom, reftype, ref in contacts:
        spec.add_sensor(name=f"contact/{name}", type=s.mjSENS_CONTACT, objtype=obj.mjOBJ_GEOM,
                        objname=geom, reftype=reftype, refname=ref, intprm=[found_dist, 1, 1])
    return spec.compile()


@dataclass(frozen=True)
class _Layout:
    """Where each readout lives in sensordata, and the state vector's time / qpos / qvel."""

    tau: slice
    foot_pos: slice
    geom_pos: slice
    geom_zaxis: slice
    contact: dict[str, int]  # sensor name -> address of its 'found' value (dist at +1)
    nq: int
    nv: int

    @staticmethod
    def of(m: mujoco.MjModel) -> _Layout:
        def adr(name: str) -> int:
            return int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)])

        def block(prefix: str, names: list[str], dim: int) -> slice:
            start = adr(f"{prefix}/{names[0]}")
            assert adr(f"{prefix}/{names[-1]}") == start + dim * (len(names) - 1)
            return slice(start, start + dim * len(names))

        contact = {m.sensor(i).name: int(m.sensor_adr[i]) for i in range(m.nsensor)
                   if m.sensor(i).name.startswith("contact/")}
        return _Layout(
            tau=block("tau", list(go2.JOINT_NAMES), 1),
            foot_pos=block("foot_pos", list(go2.FOOT_SITES), 3),
            geom_pos=block("geom_pos", list(COLLIDE_GEOM_NAMES), 3),
            geom_zaxis=block("geom_zaxis", list(COLLIDE_GEOM_NAMES), 3),
            contact=contact, nq=m.nq, nv=m.nv,
        )


def resizable_geoms(ids: go2.Go2Ids) -> np.ndarray:
    """The geoms [7] whose size DR or the terrain changes (feet, trunk, lidar, box): their
    collision bounds must follow their size."""
    return np.array([*ids.foot_geoms, ids.trunk_geom, ids.lidar_geom, ids.box_geom])


def _geom_bounds(gtype: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding radius [G] and local half-extents [G, 3] MuJoCo derives from primitive sizes:
    sphere r: (r, [r, r, r]); capsule (r, l): (r + l, [r, r, r + l]); box h: (|h|, h)."""
    r, half_len = size[:, 0], size[:, 1]
    sphere = gtype == mujoco.mjtGeom.mjGEOM_SPHERE
    capsule = gtype == mujoco.mjtGeom.mjGEOM_CAPSULE
    rbound = np.where(sphere, r, np.where(capsule, r + half_len, np.linalg.norm(size, axis=-1)))
    half = np.where(sphere[:, None], r[:, None],
                    np.where(capsule[:, None], np.stack([r, r, r + half_len], -1), size))
    return rbound, half


def write_params(m: mujoco.MjModel, fields: Mapping[str, np.ndarray], gravity: np.ndarray,
                 impratio: float, resizable: np.ndarray) -> None:
    """Write one env's physics parameters into a plain ``MjModel``: the :data:`ARRAY_FIELDS`
    arrays, gravity and impratio, and the collision bounds MuJoCo derives from the sizes of the
    ``resizable`` geoms (``geom_rbound``, ``geom_aabb`` half-extents, which MuJoCo computes
    only when it compiles a model)."""
    for name in ARRAY_FIELDS:
        getattr(m, name)[:] = fields[name]
    m.opt.gravity[:] = gravity
    m.opt.impratio = impratio
    rbound, half = _geom_bounds(m.geom_type[resizable], m.geom_size[resizable])
    m.geom_rbound[resizable] = rbound
    m.geom_aabb[resizable, 3:] = half


class _Pool:
    """B model copies (one per env), one MjData per thread, the thread pool and the buffers."""

    def __init__(self, base: mujoco.MjModel, batch: int, threads: int, nstep: int,
                 resizable: np.ndarray):
        self.models = [copy.copy(base) for _ in range(batch)]
        self.datas = [mujoco.MjData(base) for _ in range(max(threads, 1))]
        self.pool = mj_rollout.Rollout(nthread=threads if threads > 1 else 0)
        self.rows: np.ndarray | None = None  # [B, F] what each model holds
        self.resizable = resizable  # geoms whose rbound / aabb follow their size
        nstate = mujoco.mj_stateSize(base, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        template = np.empty(nstate)
        d = mujoco.MjData(base)
        mujoco.mj_getState(base, d, template, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.state0 = np.tile(template, (batch, 1))  # [B, nstate]
        self.state = np.empty((batch, nstep, nstate))
        self.sensordata = np.empty((batch, nstep, base.nsensordata))

    def write(self, rows: np.ndarray, unpack: Callable[[np.ndarray], Any]) -> None:
        """Write each changed row [F] into its env's model (``unpack`` splits a row)."""
        changed = (np.arange(rows.shape[0]) if self.rows is None
                   else np.nonzero(np.any(rows != self.rows, axis=1))[0])
        for i in changed:
            m = self.models[i]
            fields, opt, gains = unpack(rows[i])
            write_params(m, fields, opt[:3], opt[3], self.resizable)
            m.actuator_gainprm[:, 0] = gains[0]
            m.actuator_biasprm[:, 1] = -gains[0]
            m.actuator_biasprm[:, 2] = -gains[1]
        if self.rows is None:
            self.rows = rows.copy()
        else:
            self.rows[changed] = rows[changed]


class _Warnings:
    """While stepping, MuJoCo's warnings go to this handler instead of MuJoCo's default (stdout
    and a MUJOCO_LOG.TXT in the working directory, outside any run directory). An instability
    ("... The simulation is unstable") is already reported, as NaN physics and then
    ``env/nan_resets``; any other warning is printed to stderr once per kind."""

    def __init__(self) -> None:
        self._said: set[str] = set()
        self._previous: object = None

    def _handle(self, message: str) -> None:
        kind = message.split(" Time =")[0]
        if "simulation is unstable" in kind or kind in self._said:
            return
        self._said.add(kind)
        print(f"MuJoCo warning: {message}", file=sys.stderr)

    def __enter__(self) -> None:
        self._previous = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(self._handle)

    def __exit__(self, *exc: object) -> None:
        mujoco.set_mju_user_warning(self._previous)


class MujocoSim:
    """The :class:`parkour.physics.interface.Physics` protocol over MuJoCo C
    (``SimConfig.backend='mujoco'``)."""

    def __init__(self, cfg: SimConfig | None = None, terrain: TerrainConfig | None = None):
        self.cfg = cfg or SimConfig(backend="mujoco")
        self.terrain_cfg = terrain or TerrainConfig()
        self.mj_model = build_c_model(self.cfg, self.terrain_cfg)
        self.ids = go2.lookup_ids(self.mj_model)
        self.threads = self.cfg.threads or default_threads()
        self.q_nom = jnp.asarray(go2.Q_NOM)
        self.torque_limit = jnp.asarray(go2.TORQUE_LIMITS)
        self.joint_range = jnp.asarray(self.ids.joint_range)  # [12, 2]
        self._layout = _Layout.of(self.mj_model)
        m = self.mj_model
        self._sizes = [(name, getattr(m, name).shape) for name in ARRAY_FIELDS]
        ids = self.ids
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in collide_geoms(ids)]
        assert names == list(COLLIDE_GEOM_NAMES), names  # ids and sensors in one order
        self._resizable = resizable_geoms(ids)
        self._pools: dict[int, _Pool] = {}
        # One host step at a time: the shards of a multi-device run call back from several
        # threads and share the pool of their batch size (correct, if slower: rows rewritten).
        self._lock = threading.Lock()
        self._warnings = _Warnings()

    # -- per-env parameters (as MjxSim) -----------------------------------------------------------
    def default_params(self) -> PhysicsParams:
        return default_params(self.mj_model, self.cfg.terrain)

    def model_row(self, p: PhysicsParams, pd: PDParams) -> jax.Array:
        """One env's model row [F]: the PhysicsParams fields, gravity, impratio, then the
        actuator gains g [24] and damping gains g_d [24] (pos / neg actuator of each joint):
        g_+ = p kp_f m a, g_- = p kp_f m (2 - a); g_d likewise with d kd_f."""
        m_a = pd.motor_strength * pd.asymmetry
        m_b = pd.motor_strength * (2.0 - pd.asymmetry)
        pair = lambda x, a, b: jnp.stack([x * a, x * b], axis=-1).reshape(-1)  # [24]
        gain = pair(self.cfg.kp * pd.kp_factor, m_a, m_b)
        damp = pair(self.cfg.kd * pd.kd_factor, m_a, m_b)
        parts = [getattr(p, name).reshape(-1) for name in ARRAY_FIELDS]
        parts += [p.gravity.reshape(-1), p.impratio.reshape(1), gain, damp]
        return jnp.concatenate(parts).astype(jnp.float32)

    def _unpack(self, row: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
        fields, at = {}, 0
        for name, shape in self._sizes:
            n = int(np.prod(shape))
            fields[name] = row[at:at + n].reshape(shape)
            at += n
        opt = row[at:at + 4]
        gains = row[at + 4:].reshape(2, -1)
        return fields, opt, gains

    # -- state ---------------------------------------------------------------------------------
    def make_data(self) -> CState:
        m = self.mj_model
        return CState(
            qpos=jnp.asarray(m.qpos0, jnp.float32), qvel=jnp.zeros(m.nv, jnp.float32),
            qacc_warmstart=jnp.zeros(m.nv, jnp.float32), time=jnp.zeros((), jnp.float32),
            ctrl=jnp.zeros(go2.NUM_JOINTS, jnp.float32),
        )

    def init_data(self, params: PhysicsParams, qpos: jax.Array, qvel: jax.Array) -> CState:
        del params  # MuJoCo computes the kinematics inside the step
        return self.make_data().replace(qpos=qpos, qvel=qvel)

    def step(self, params: PhysicsParams, data: CState, action: jax.Array,
             pd: PDParams) -> tuple[CState, jax.Array, Readout]:
        """One control step (one env; batch it with vmap): returns (data, torques [12] of the
        last substep, :class:`Readout`), as :meth:`parkour.physics.interface.Physics.step`."""
        target = joint_target(action, pd, self.cfg, self.q_nom, self.joint_range)  # [12]
        row = self.model_row(params, pd)
        f32, m = jnp.float32, self.mj_model
        n_con, n_geom = len(self._layout.contact), len(COLLIDE_GEOM_NAMES)
        shapes = (
            jax.ShapeDtypeStruct((), f32), jax.ShapeDtypeStruct((m.nq,), f32),
            jax.ShapeDtypeStruct((m.nv,), f32), jax.ShapeDtypeStruct((m.nv,), f32),
            jax.ShapeDtypeStruct((go2.NUM_JOINTS,), f32),  # tau
            jax.ShapeDtypeStruct((n_con, 2), f32),  # terrain [4 + 8 + 2], box [2], floor [2]
            jax.ShapeDtypeStruct((len(go2.FOOT_SITES), 3), f32),
            jax.ShapeDtypeStruct((n_geom, 3), f32), jax.ShapeDtypeStruct((n_geom, 3), f32),
        )
        args = (row, data.time, data.qpos, data.qvel, data.qacc_warmstart, target)
        t, qpos, qvel, warm, tau, con, foot, gpos, gz = jax.pure_callback(
            self._host_step, shapes, *[jnp.asarray(a, f32) for a in args],
            vmap_method="broadcast_all",
        )
        touching = (con[:, 0] > 0) & (con[:, 1] < 0)  # [18] found and min distance < 0
        readout = Readout(
            foot_terrain=touching[:4], leg_terrain=touching[4:12], body_terrain=touching[12:14],
            body_box=touching[14:16], body_floor=touching[16:18],
            foot_pos=foot, geom_pos=gpos, geom_zaxis=gz,
        )
        data = CState(qpos=qpos, qvel=qvel, qacc_warmstart=warm, time=t, ctrl=target)
        return data, tau, readout

    # -- host side -----------------------------------------------------------------------------
    def _pool(self, batch: int) -> _Pool:
        if batch not in self._pools:
            self._pools[batch] = _Pool(self.mj_model, batch, self.threads,
                                       self.cfg.n_substeps, self._resizable)
        return self._pools[batch]

    def _host_step(self, *args: np.ndarray) -> tuple[np.ndarray, ...]:
        with self._lock:
            return self._host_step_locked(*args)

    def _host_step_locked(self, row: np.ndarray, time: np.ndarray, qpos: np.ndarray,
                          qvel: np.ndarray, warm: np.ndarray,
                          target: np.ndarray) -> tuple[np.ndarray, ...]:
        lead = qpos.shape[:-1]  # () for one env, (B,) under vmap
        b = int(np.prod(lead, dtype=int))
        pool = self._pool(b)
        pool.write(np.asarray(row, np.float64).reshape(b, -1), self._unpack)
        lay, n = self._layout, self.cfg.n_substeps
        state0 = pool.state0
        t0 = np.asarray(time, np.float64).reshape(b)
        state0[:, 0] = t0
        state0[:, 1:1 + lay.nq] = np.asarray(qpos).reshape(b, -1)
        v0 = np.asarray(qvel, np.float64).reshape(b, -1)
        state0[:, 1 + lay.nq:1 + lay.nq + lay.nv] = v0
        ctrl = np.repeat(np.asarray(target, np.float64).reshape(b, 1, -1), 2, axis=-1)
        ctrl = np.ascontiguousarray(np.broadcast_to(ctrl, (b, n, ctrl.shape[-1])))
        with self._warnings:
            pool.pool.rollout(
                pool.models, pool.datas, state0, ctrl, skip_checks=True, nstep=n,
                control_spec=mujoco.mjtState.mjSTATE_CTRL.value,
                initial_warmstart=np.asarray(warm, np.float64).reshape(b, -1),
                state=pool.state, sensordata=pool.sensordata,
                chunk_size=max(1, b // (4 * max(self.threads, 1))),
            )
        last = pool.state[:, -1]
        t = last[:, 0]
        q = last[:, 1:1 + lay.nq].copy()
        v = last[:, 1 + lay.nq:1 + lay.nq + lay.nv].copy()
        v_prev = pool.state[:, -2, 1 + lay.nq:1 + lay.nq + lay.nv] if n > 1 else v0
        acc = (v - v_prev) / self.cfg.sim_dt
        # MuJoCo resets an unstable data (and its clock): report it as non-finite physics.
        bad = t < t0 + (n - 0.5) * self.cfg.sim_dt
        q[bad], v[bad], acc[bad] = np.nan, np.nan, 0.0
        sd = pool.sensordata[:, -1]
        con = np.stack([sd[:, [a, a + 1]] for a in lay.contact.values()], axis=1)  # [B, 18, 2]
        out = (t, q, v, acc, sd[:, lay.tau], con, sd[:, lay.foot_pos].reshape(b, -1, 3),
               sd[:, lay.geom_pos].reshape(b, -1, 3), sd[:, lay.geom_zaxis].reshape(b, -1, 3))
        return tuple(np.asarray(x, np.float32).reshape(*lead, *x.shape[1:]) for x in out)

