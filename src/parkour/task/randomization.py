"""Domain randomization (DR) for the Go2 box-climbing task, following Table V of the paper.

Every randomized quantity is scaled by a curriculum level ``s = dr_scale`` in ``[0, 1]``.
Table V uses two kinds of randomization (caption):

1. *Predefined Range* ``[lo, hi]``: start in the middle of the range at curriculum level 0 and
   use the full range at level 1::

       x ~ U(mid - s * (hi - lo) / 2, mid + s * (hi - lo) / 2),   mid = (lo + hi) / 2

2. *Factor* ``f``: multiply the nominal value of the parameter by a random factor::

       x = nominal * U(1 - s * f, 1 + s * f)

Single Table V values whose nominal is zero (XY gravity, initial angles and velocities, initial
joint offset) are symmetric ranges ``[-v, v]`` (see :meth:`Range.symmetric`).

All sampling functions are pure, take a ``jax.random`` key, and can be ``vmap``-ed over keys and
over ``s`` (one curriculum level per environment). The configuration objects are frozen, hashable
dataclasses, so they can be passed as static arguments to ``jax.jit``.

Joint order everywhere: FL, FR, RL, RR legs x (hip, thigh, calf) -> 12 joints. Foot order: FL,
FR, RL, RR. The formulas, units and targets of every parameter are listed in
``docs/randomization.md``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from parkour.task.dr_config import DRConfig, Factor, Range, check_real

if TYPE_CHECKING:
    from parkour.robot.go2 import Go2Ids

Array = jax.Array
ArrayLike = jax.typing.ArrayLike

NUM_JOINTS = 12
"""Number of actuated joints of the Go2 (4 legs x hip, thigh, calf)."""
NUM_FEET = 4
"""Number of feet (FL, FR, RL, RR)."""

_DTYPE = jnp.float32


# --------------------------------------------------------------------------------------------
# Value types
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


def _go2_q_nom() -> tuple[float, ...]:
    """The Go2 nominal standing pose q_nom [12] (``parkour.robot.go2.Q_NOM``)."""
    from parkour.robot.go2 import Q_NOM

    return tuple(float(q) for q in Q_NOM)


def _float_tuple(owner: str, name: str, value: object, length: int) -> tuple[float, ...]:
    """Coerce a sequence to a tuple of ``length`` finite floats."""
    if not isinstance(value, Iterable):
        raise TypeError(f"{owner}.{name} must be a sequence of {length} numbers")
    items = tuple(value)
    if len(items) != length:
        raise ValueError(f"{owner}.{name} must have {length} entries, got {len(items)}")
    return tuple(check_real(owner, f"{name}[{i}]", v) for i, v in enumerate(items))


@dataclass(frozen=True)
class NominalParams:
    """Nominal (un-randomized) model values that the Table V factors multiply."""

    foot_friction: tuple[float, float, float] = (0.8, 0.02, 0.01)
    """Foot geom friction (tangential, torsional, rolling)."""
    solref: tuple[float, float] = (0.02, 1.0)
    """Contact solref (timeconst in s, dampratio)."""
    impratio: float = 1.0
    """MuJoCo ``opt.impratio``."""
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    """Gravity vector in m/s^2 (world frame)."""
    lidar_radius: float = 0.03
    """Radius of the lidar sphere geom in m."""
    trunk_mass: float = 6.921
    """Nominal trunk body mass in kg (``trunk_mass_delta`` is added to it)."""
    q_nom: tuple[float, ...] = _go2_q_nom()
    """Nominal joint positions [12] in rad, order FL, FR, RL, RR x (hip, thigh, calf)."""
    dt: float = 0.02
    """Control period in s."""

    def __post_init__(self) -> None:
        own = "NominalParams"
        object.__setattr__(
            self, "foot_friction", _float_tuple(own, "foot_friction", self.foot_friction, 3)
        )
        object.__setattr__(self, "solref", _float_tuple(own, "solref", self.solref, 2))
        object.__setattr__(self, "gravity", _float_tuple(own, "gravity", self.gravity, 3))
        object.__setattr__(self, "q_nom", _float_tuple(own, "q_nom", self.q_nom, NUM_JOINTS))
        for name in ("impratio", "lidar_radius", "trunk_mass", "dt"):
            value = check_real(own, name, getattr(self, name))
            if value <= 0:
                raise ValueError(f"{own}.{name} must be > 0, got {value}")
            object.__setattr__(self, name, value)
        if self.foot_friction[0] <= 0 or min(self.foot_friction) < 0:
            raise ValueError(
                f"{own}.foot_friction must be >= 0 with tangential > 0, got {self.foot_friction}"
            )
        if min(self.solref) <= 0:
            raise ValueError(f"{own}.solref entries must be > 0, got {self.solref}")


def nominal_from_model(model: Any, ids: Go2Ids, dt: float) -> NominalParams:
    """The :class:`NominalParams` of a compiled Go2 model (``mujoco.MjModel``) and its
    ``parkour.robot.go2.Go2Ids``: the values the Table V factors multiply, as the model holds
    them (the MJX env and the plain-MuJoCo robot both start from these)."""
    foot = ids.foot_geoms[0]
    mu, solref, g = model.geom_friction[foot], model.geom_solref[foot], model.opt.gravity
    return NominalParams(
        foot_friction=(float(mu[0]), float(mu[1]), float(mu[2])),
        solref=(float(solref[0]), float(solref[1])),
        impratio=float(model.opt.impratio),
        gravity=(float(g[0]), float(g[1]), float(g[2])),
        lidar_radius=float(model.geom_size[ids.lidar_geom, 0]),
        trunk_mass=float(model.body_mass[ids.base_body]),
        q_nom=_go2_q_nom(),
        dt=dt,
    )


def check_compatible(cfg: DRConfig, nominal: NominalParams) -> None:
    """Raise ``ValueError`` where a config and nominal values together give invalid samples."""
    if nominal.trunk_mass + cfg.trunk_mass_delta.lo <= 0:
        raise ValueError(
            f"trunk mass can become <= 0: nominal {nominal.trunk_mass} kg + "
            f"trunk_mass_delta.lo {cfg.trunk_mass_delta.lo} kg"
        )
    if cfg.min_impratio > nominal.impratio:
        raise ValueError(
            f"DRConfig.min_impratio {cfg.min_impratio} > nominal impratio {nominal.impratio}: "
            "level 0 would not give the nominal value"
        )


# --------------------------------------------------------------------------------------------
# Curriculum scale and primitives
# --------------------------------------------------------------------------------------------


def _concrete(x: ArrayLike) -> np.ndarray | None:
    """``x`` as a float64 numpy array when it is concrete, ``None`` inside jit/vmap tracing."""
    try:
        return np.asarray(x, dtype=np.float64)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _check_unit(name: str, x: ArrayLike) -> Array:
    """Check ``x`` in [0, 1] when concrete (raise); clip it when traced. Returns float32."""
    value = _concrete(x)
    if value is None:
        return jnp.clip(jnp.asarray(x, _DTYPE), 0.0, 1.0)
    if not np.all(np.isfinite(value)) or np.any(value < 0.0) or np.any(value > 1.0):
        raise ValueError(f"{name} must be in [0, 1], got {value}")
    return jnp.asarray(value, _DTYPE)


def as_scale(s: ArrayLike) -> Array:
    """Validate a curriculum level ``s`` in [0, 1] (raises if concrete; clipped if traced)."""
    return _check_unit("curriculum scale s", s)


def _effective_scale(cfg: DRConfig, s: ArrayLike) -> Array:
    """The curriculum level actually used: ``s``, or 0 when DR is disabled."""
    s = as_scale(s)
    return s if cfg.enabled else jnp.zeros_like(s)


def _uniform_between(
    key: Array, lower: ArrayLike, upper: ArrayLike, shape: tuple[int, ...]
) -> Array:
    """``U(lower, upper)`` of ``shape``; exactly ``lower`` when ``lower == upper``."""
    lower = jnp.asarray(lower, _DTYPE)
    upper = jnp.asarray(upper, _DTYPE)
    u = jax.random.uniform(key, shape, dtype=_DTYPE)  # [shape] in [0, 1)
    x = lower + (upper - lower) * u
    return jnp.clip(x, lower, upper)  # guard against rounding past the ends


def scaled_range(key: Array, r: Range, s: ArrayLike, shape: tuple[int, ...] = ()) -> Array:
    """Predefined-range sample of ``shape`` at curriculum level ``s``.

    Table V caption: "Starting in the middle of the range at curriculum level 0 and using the
    full range at curriculum 1.0":  x ~ U(mid - s (hi - lo) / 2, mid + s (hi - lo) / 2).
    """
    s = as_scale(s)
    mid = jnp.asarray(r.mid, _DTYPE)
    half = jnp.asarray(r.half_width, _DTYPE)
    return _uniform_between(key, mid - s * half, mid + s * half, shape)


def _factor(key: Array, f: Factor | float, s: ArrayLike, shape: tuple[int, ...]) -> Array:
    """Random multiplier ``U(1 - s f, 1 + s f)`` of ``shape``."""
    f = f if isinstance(f, Factor) else Factor(f)
    s = as_scale(s)
    width = s * jnp.asarray(f.f, _DTYPE)
    return _uniform_between(key, 1.0 - width, 1.0 + width, shape)


def scaled_factor(
    key: Array,
    nominal: ArrayLike,
    f: Factor | float,
    s: ArrayLike,
    shape: tuple[int, ...] | None = None,
) -> Array:
    """Factor sample ``nominal * U(1 - s f, 1 + s f)`` of ``shape`` (default: nominal's shape).

    Table V caption: "randomized using the initial value of the parameter and multiplied by the
    factor [1.0 - c*f, 1.0 + c*f]" with c the curriculum level ``s``.
    """
    nominal = jnp.asarray(nominal, _DTYPE)
    shape = nominal.shape if shape is None else shape
    return nominal * _factor(key, f, s, shape)


# --------------------------------------------------------------------------------------------
# Per-episode model / control sample
# --------------------------------------------------------------------------------------------


class DRSample(struct.PyTreeNode):
    """One environment's randomized parameters (absolute values unless named delta/factor)."""

    motor_strength: Array
    """[12] multiplier on the PD torque."""
    kp_factor: Array
    """[12] multiplier on the P gain."""
    kd_factor: Array
    """[12] multiplier on the D gain."""
    asymmetry: Array
    """[12] a: positive torques times a, negative torques times (2 - a)."""
    joint_offset: Array
    """[12] rad, joint position offset."""
    trunk_mass_delta: Array
    """[] kg added to the nominal trunk mass."""
    com_offset: Array
    """[3] m, trunk COM displacement (x, y, z)."""
    foot_radius: Array
    """[4] m, foot sphere radius (FL, FR, RL, RR)."""
    joint_damping: Array
    """[12] dof damping."""
    joint_armature: Array
    """[12] dof armature."""
    joint_stiffness: Array
    """[12] joint stiffness."""
    joint_frictionloss: Array
    """[12] dof frictionloss."""
    foot_friction: Array
    """[3] foot friction (tangential, torsional, rolling), absolute."""
    solref: Array
    """[2] contact solref (timeconst s, dampratio), absolute."""
    impratio: Array
    """[] MuJoCo impratio, absolute."""
    gravity: Array
    """[3] m/s^2 gravity vector, absolute."""
    trunk_radius: Array
    """[] m, trunk capsule radius."""
    trunk_half_length: Array
    """[] m, trunk capsule half-length."""
    lidar_radius: Array
    """[] m, lidar sphere radius."""
    delay_prob: Array
    """[] per-control-step probability of applying the previous action."""
    push_scale: Array
    """[] curriculum level used for pushes (``s``; 0 when DR or pushes are off)."""


_DR_STREAMS = (
    "motor_strength",
    "kp_factor",
    "kd_factor",
    "asymmetry",
    "joint_offset",
    "trunk_mass_delta",
    "com_offset",
    "foot_radius",
    "joint_damping",
    "joint_armature",
    "joint_stiffness",
    "joint_frictionloss",
    "friction_tangential",
    "friction_torsional",
    "friction_rolling",
    "solref_timeconst",
    "solref_dampratio",
    "impratio",
    "gravity_xy",
    "gravity_z",
    "trunk_radius",
    "trunk_half_length",
    "lidar_radius",
)


def _foot_friction(
    keys: dict[str, Array], cfg: DRConfig, nominal: NominalParams, s: Array
) -> Array:
    """[3] nominal friction times (tangential clamped >= min factor, torsional, rolling)."""
    tangential = jnp.maximum(
        _factor(keys["friction_tangential"], cfg.friction_tangential, s, ()),
        cfg.min_tangential_friction_factor,
    )
    torsional = _factor(keys["friction_torsional"], cfg.friction_torsional, s, ())
    rolling = _factor(keys["friction_rolling"], cfg.friction_rolling, s, ())
    return jnp.asarray(nominal.foot_friction, _DTYPE) * jnp.stack([tangential, torsional, rolling])


def _gravity(keys: dict[str, Array], cfg: DRConfig, nominal: NominalParams, s: Array) -> Array:
    """[3] gravity: nominal xy + range offset per axis, nominal z times a factor."""
    g_xy = jnp.asarray(nominal.gravity[:2], _DTYPE) + scaled_range(
        keys["gravity_xy"], cfg.gravity_xy, s, (2,)
    )
    g_z = scaled_factor(keys["gravity_z"], nominal.gravity[2], cfg.gravity_z, s, ())
    return jnp.concatenate([g_xy, g_z[None]])


def sample_dr(key: Array, cfg: DRConfig, nominal: NominalParams, s: ArrayLike) -> DRSample:
    """Sample one environment's randomized parameters at curriculum level ``s`` (pure).

    ``vmap`` over ``key`` and ``s`` for a batch.
    """
    check_compatible(cfg, nominal)
    s = _effective_scale(cfg, s)  # []
    keys = dict(zip(_DR_STREAMS, jax.random.split(key, len(_DR_STREAMS)), strict=True))

    def rng(name: str, shape: tuple[int, ...] = ()) -> Array:
        return scaled_range(keys[name], getattr(cfg, name), s, shape)

    j = (NUM_JOINTS,)
    solref = jnp.asarray(nominal.solref, _DTYPE) * jnp.stack(
        [
            _factor(keys["solref_timeconst"], cfg.solref_timeconst, s, ()),
            _factor(keys["solref_dampratio"], cfg.solref_dampratio, s, ()),
        ]
    )
    impratio = jnp.maximum(
        scaled_factor(keys["impratio"], nominal.impratio, cfg.impratio, s, ()), cfg.min_impratio
    )
    delay_prob = s * (cfg.delay_probability if cfg.action_delay_steps >= 1 else 0.0)
    push_scale = s if cfg.push_enabled else jnp.zeros_like(s)
    return DRSample(
        motor_strength=(rng("motor_strength", j) if cfg.motor_strength_per_joint
                        else jnp.broadcast_to(rng("motor_strength"), j)),  # [12]
        kp_factor=rng("kp_factor", j),
        kd_factor=rng("kd_factor", j),
        asymmetry=rng("asymmetry", j),
        joint_offset=rng("joint_offset", j),
        trunk_mass_delta=rng("trunk_mass_delta"),
        com_offset=rng("com_offset", (3,)),
        foot_radius=rng("foot_radius", (NUM_FEET,)),
        joint_damping=rng("joint_damping", j),
        joint_armature=rng("joint_armature", j),
        joint_stiffness=rng("joint_stiffness", j),
        joint_frictionloss=rng("joint_frictionloss", j),
        foot_friction=_foot_friction(keys, cfg, nominal, s),
        solref=solref,
        impratio=impratio,
        gravity=_gravity(keys, cfg, nominal, s),
        trunk_radius=rng("trunk_radius"),
        trunk_half_length=rng("trunk_half_length"),
        lidar_radius=scaled_factor(
            keys["lidar_radius"], nominal.lidar_radius, cfg.lidar_radius, s, ()
        ),
        delay_prob=jnp.asarray(delay_prob, _DTYPE),
        push_scale=push_scale,
    )


# --------------------------------------------------------------------------------------------
# Initial robot state
# --------------------------------------------------------------------------------------------


class InitSample(struct.PyTreeNode):
    """Randomized initial robot state of one environment."""

    joint_pos: Array
    """[12] rad, q_nom * U(1 - 0.5 s, 1 + 0.5 s) + U(-0.01 s, 0.01 s)."""
    joint_vel: Array
    """[12] rad/s."""
    lin_vel: Array
    """[3] m/s, base linear velocity (free-joint qvel[0:3])."""
    ang_vel: Array
    """[3] rad/s, base angular velocity (free-joint qvel[3:6])."""
    roll: Array
    """[] rad."""
    pitch: Array
    """[] rad."""
    yaw: Array
    """[] rad."""


def sample_initial_state(
    key: Array, cfg: DRConfig, nominal: NominalParams, s: ArrayLike
) -> InitSample:
    """Sample one environment's initial robot state at curriculum level ``s`` (pure)."""
    s = _effective_scale(cfg, s)  # []
    k_qn, k_qo, k_qd, k_v, k_w, k_r, k_p, k_y = jax.random.split(key, 8)
    j = (NUM_JOINTS,)
    q_nom = jnp.asarray(nominal.q_nom, _DTYPE)  # [12]
    joint_pos = scaled_factor(k_qn, q_nom, cfg.init_joint_pos_noise, s, j) + scaled_range(
        k_qo, cfg.init_joint_pos_offset, s, j
    )
    return InitSample(
        joint_pos=joint_pos,
        joint_vel=scaled_range(k_qd, cfg.init_joint_vel, s, j),
        lin_vel=scaled_range(k_v, cfg.init_lin_vel, s, (3,)),
        ang_vel=scaled_range(k_w, cfg.init_ang_vel, s, (3,)),
        roll=scaled_range(k_r, cfg.init_roll, s),
        pitch=scaled_range(k_p, cfg.init_pitch, s),
        yaw=scaled_range(k_y, cfg.init_yaw, s),
    )


# --------------------------------------------------------------------------------------------
# Action delay
# --------------------------------------------------------------------------------------------


def delay_action(key: Array, action: Array, prev_action: Array, delay_prob: ArrayLike) -> Array:
    """Return ``prev_action`` with probability ``delay_prob``, else ``action`` (whole vector).

    Pass the *policy output* of the previous step as ``prev_action`` (not the previously applied
    action) so the delay never exceeds one step. Shapes: action, prev_action [A] -> [A].
    """
    p = _check_unit("delay_prob", delay_prob)
    delayed = jax.random.bernoulli(key, p)  # []
    return jnp.where(delayed, prev_action, action)


# --------------------------------------------------------------------------------------------
# Pushes
# --------------------------------------------------------------------------------------------


def sample_push(key: Array, cfg: DRConfig, s: ArrayLike) -> tuple[Array, Array]:
    """Draw a push: velocity ``v`` [3] in m/s and ``additive`` [] bool.

    ``v`` ~ U(mid - s half, mid + s half) per axis (``push_vel_x/y/z``; midpoint 0 by default),
    using ``k_vel, k_mode = jax.random.split(key)``: ``v`` from ``uniform(k_vel, (3,))``,
    ``additive = bernoulli(k_mode, push_add_probability)``.
    """
    s = as_scale(s)
    k_vel, k_mode = jax.random.split(key)
    ranges = (cfg.push_vel_x, cfg.push_vel_y, cfg.push_vel_z)
    mid = jnp.asarray([r.mid for r in ranges], _DTYPE)  # [3]
    half = jnp.asarray([r.half_width for r in ranges], _DTYPE)  # [3]
    v = _uniform_between(k_vel, mid - s * half, mid + s * half, (3,))
    additive = jax.random.bernoulli(k_mode, cfg.push_add_probability)
    return v, additive


def apply_push(base_linvel: Array, v: Array, additive: Array, multiplier: float) -> Array:
    """``base_linvel + multiplier * v`` if ``additive`` else ``v``. Shapes [3] -> [3]."""
    return jnp.where(additive, base_linvel + multiplier * v, v)


def push_velocity(key: Array, base_linvel: Array, cfg: DRConfig, s: ArrayLike) -> Array:
    """New base linear velocity [3] after a push (always pushes; see :func:`maybe_push`).

    With probability ``push_add_probability`` the new velocity is ``current + 1.5 v``, else
    ``v``. When DR or pushes are disabled in ``cfg`` the velocity is returned unchanged.
    """
    if not (cfg.enabled and cfg.push_enabled):
        return jnp.asarray(base_linvel)
    v, additive = sample_push(key, cfg, s)
    return apply_push(jnp.asarray(base_linvel, _DTYPE), v, additive, cfg.push_add_multiplier)


def push_probability(cfg: DRConfig, dt: float) -> float:
    """Per-control-step push probability ``dt / push_interval_s`` (dt in s, 0 < dt <= interval)."""
    dt = check_real("push_probability", "dt", dt)
    if not 0.0 < dt <= cfg.push_interval_s:
        raise ValueError(f"dt must be in (0, push_interval_s={cfg.push_interval_s}], got {dt}")
    return dt / cfg.push_interval_s


def maybe_push(
    key: Array, base_linvel: ArrayLike, cfg: DRConfig, s: ArrayLike, dt: float
) -> tuple[Array, Array]:
    """Push with probability ``dt / push_interval_s`` this control step.

    Returns ``(new_linvel [3], pushed [] bool)``. No push ever happens at ``s == 0`` or when DR
    or pushes are disabled (the velocity is returned unchanged), so level 0 is unperturbed.
    """
    p = push_probability(cfg, dt)
    s = as_scale(s)
    base_linvel = jnp.asarray(base_linvel, _DTYPE)
    if not (cfg.enabled and cfg.push_enabled):
        return base_linvel, jnp.zeros((), bool)
    k_when, k_push = jax.random.split(key)
    pushed = jax.random.bernoulli(k_when, p) & (s > 0)  # []
    new = push_velocity(k_push, base_linvel, cfg, s)
    return jnp.where(pushed, new, base_linvel), pushed
