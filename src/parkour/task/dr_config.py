"""Domain-randomization config (Table V): the value types :class:`Range` and :class:`Factor`
and :class:`DRConfig`, every Table V row with its default. JAX-free: the sampling is
:mod:`parkour.task.randomization`, writing a sample into the physics :mod:`parkour.task.dr_apply`.

Table V uses two kinds of randomization (caption), both scaled by the DR level ``s`` in [0, 1]:

1. *Predefined Range* ``[lo, hi]``: ``x ~ U(mid - s (hi - lo) / 2, mid + s (hi - lo) / 2)``.
2. *Factor* ``f``: ``x = nominal * U(1 - s f, 1 + s f)``.

Single Table V values whose nominal is zero (XY gravity, initial angles and velocities, initial
joint offset) are symmetric ranges ``[-v, v]`` (:meth:`Range.symmetric`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from numbers import Real


def check_real(owner: str, name: str, value: object) -> float:
    """Return ``value`` as a float; raise if it is not a finite real number (bools rejected)."""
    if isinstance(value, bool) or not isinstance(value, Real):
        raise TypeError(f"{owner}.{name} must be a real number, got {type(value).__name__}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{owner}.{name} must be finite, got {out}")
    return out


@dataclass(frozen=True)
class Range:
    """Predefined range ``[lo, hi]`` reached at curriculum level 1; the midpoint at level 0."""

    lo: float
    """Lower end of the range at curriculum level 1."""
    hi: float
    """Upper end of the range at curriculum level 1 (``hi >= lo``)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", check_real("Range", "lo", self.lo))
        object.__setattr__(self, "hi", check_real("Range", "hi", self.hi))
        if self.lo > self.hi:
            raise ValueError(f"Range: lo={self.lo} > hi={self.hi}")

    @classmethod
    def symmetric(cls, v: float) -> Range:
        """The range ``[-v, v]`` (a single Table V value whose nominal is zero)."""
        v = check_real("Range.symmetric", "v", v)
        if v < 0:
            raise ValueError(f"Range.symmetric: v must be >= 0, got {v}")
        return cls(-v, v)

    @property
    def mid(self) -> float:
        """Midpoint ``(lo + hi) / 2``: the value at curriculum level 0."""
        return 0.5 * (self.lo + self.hi)

    @property
    def half_width(self) -> float:
        """Half the width ``(hi - lo) / 2``."""
        return 0.5 * (self.hi - self.lo)

    def bounds(self, s: float) -> tuple[float, float]:
        """Sampling interval at curriculum level ``s``: ``mid -+ s * (hi - lo) / 2``."""
        return self.mid - s * self.half_width, self.mid + s * self.half_width


@dataclass(frozen=True)
class Factor:
    """Multiplicative factor ``f``: ``nominal * U(1 - s f, 1 + s f)``."""

    f: float
    """Half-width of the random multiplier around 1 at curriculum level 1 (``f >= 0``)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "f", check_real("Factor", "f", self.f))
        if self.f < 0:
            raise ValueError(f"Factor: f must be >= 0, got {self.f}")

    def bounds(self, s: float) -> tuple[float, float]:
        """Interval of the multiplier at curriculum level ``s``: ``(1 - s f, 1 + s f)``."""
        return 1.0 - s * self.f, 1.0 + s * self.f


_TYPE_OF_ANNOTATION: dict[str, type | tuple[type, ...]] = {
    "Range": Range,
    "Factor": Factor,
    "bool": bool,
    "int": int,
    "float": Real,
}


@dataclass(frozen=True)
class DRConfig:
    """Every Table V entry with its default; override any field, ``enabled=False`` turns DR off.

    With ``enabled=False`` every sample is the midpoint of its range or the nominal value, the
    delay probability is 0 and no pushes happen, whatever the curriculum level.
    """

    enabled: bool = True
    """Master switch. ``False``: behave as curriculum level 0 (midpoints/nominals), no pushes."""

    # --- Action delay --------------------------------------------------------------------
    action_delay_steps: int = 1
    """Table V "Action Delay Steps": max delay in control steps (0 = no delay; at most 1)."""
    delay_probability: float = 0.05
    """Table V "Delay Probability": per-step delay probability at level 1 (``p = 0.05 s``)."""

    # --- Control -------------------------------------------------------------------------
    motor_strength: Range = Range(0.5, 1.5)
    """Table V "Motor strength": multiplier on the PD torque (range; per joint or per robot,
    :attr:`motor_strength_per_joint`)."""
    motor_strength_per_joint: bool = True
    """True: 12 independent multipliers (legged_gym / Extreme Parkour's shape); False: one per
    robot shared by its 12 motors (Table V does not say which; docs/choices.md)."""
    kp_factor: Range = Range(0.8, 1.2)
    """Table V "p_gain_factor": per-joint multiplier on the P gain (range, [12])."""
    kd_factor: Range = Range(0.8, 1.2)
    """Table V "d_gain_factor": per-joint multiplier on the D gain (range, [12])."""
    asymmetry: Range = Range(0.98, 1.02)
    """Table V "asymmetric_factor" a: torque>0 scaled by a, torque<0 by 2 - a ([12])."""
    joint_offset: Range = Range(-0.02, 0.02)
    """Table V "position_offset": per-joint encoder/joint offset in rad (range, [12])."""

    # --- Model ---------------------------------------------------------------------------
    trunk_mass_delta: Range = Range(-2.0, 2.0)
    """Table V "Trunk Mass": kg added to the nominal trunk mass (range, scalar)."""
    com_offset: Range = Range(-0.01, 0.01)
    """Table V "COM Displacement": trunk COM shift in m, per axis (range, [3])."""
    foot_radius: Range = Range(0.018, 0.026)
    """Table V "Foot size": foot sphere radius in m, per foot (range, [4])."""
    joint_damping: Range = Range(0.0, 0.1)
    """Table V "Joint Damping": absolute dof damping in N m s/rad (range, [12])."""
    joint_armature: Range = Range(0.005, 0.015)
    """Table V "Joint Armature": absolute dof armature in kg m^2 (range, [12])."""
    joint_stiffness: Range = Range(0.0, 0.0)
    """Table V "Joint Stiffness": absolute joint stiffness in N m/rad (range, [12]). Table V
    gives 0 - 0 and the model has no joint springs, so only 0 - 0 is accepted (sampled, so the
    draws of the other rows stay where they are; no model row carries it)."""
    joint_frictionloss: Range = Range(0.0, 0.4)
    """Table V "Joint Friction": absolute dof frictionloss in N m (range, [12])."""
    friction_tangential: Factor = Factor(1.0)
    """Table V "Friction Tangential Factor": factor on the nominal sliding friction."""
    friction_torsional: Factor = Factor(1.0)
    """Table V "Friction Torsional Factor": factor on the nominal torsional friction."""
    friction_rolling: Factor = Factor(1.0)
    """Table V "Friction Rolling Factor": factor on the nominal rolling friction."""
    min_tangential_friction_factor: float = 0.05
    """Lower clamp of the tangential friction factor, so sliding friction never reaches 0."""
    solref_timeconst: Factor = Factor(0.5)
    """Table V "Stiffness" (contact stiffness): factor on solref[0] timeconst (larger=softer)."""
    solref_dampratio: Factor = Factor(0.6)
    """Table V "Damping Factor" (contact damping): factor on solref[1] dampratio."""
    impratio: Factor = Factor(1.0)
    """Table V "Improvement ratio": factor on the nominal impratio."""
    min_impratio: float = 0.1
    """Lower clamp of the sampled impratio (absolute value)."""
    gravity_xy: Range = Range(-0.5, 0.5)
    """Table V "XY Gravity" 0.5: m/s^2 added to nominal gravity x and y, each (range)."""
    gravity_z: Factor = Factor(0.1)
    """Table V "Z Gravity Factor": factor on the nominal gravity z (-9.81 m/s^2)."""
    trunk_radius: Range = Range(0.05, 0.1)
    """Table V "Trunk Geom size": trunk collision capsule radius in m (range)."""
    trunk_half_length: Range = Range(0.05, 0.15)
    """Table V "Trunk Geom Length": trunk collision capsule half-length in m (range)."""
    lidar_radius: Factor = Factor(0.5)
    """Table V "Lidar Geometry Size": factor on the nominal lidar sphere radius."""

    # --- Perturbation --------------------------------------------------------------------
    push_enabled: bool = True
    """Switch for random pushes alone (``False``: ``maybe_push`` never pushes)."""
    push_vel_x: Range = Range(-0.7, 0.7)
    """Table V "Push velocity in X": push velocity in m/s (range)."""
    push_vel_y: Range = Range(-0.7, 0.7)
    """Table V "Push velocity in Y": push velocity in m/s (range)."""
    push_vel_z: Range = Range(-0.7, 0.7)
    """Table V "Push velocity in Z": push velocity in m/s (range)."""
    push_add_probability: float = 0.5
    """Table V "Addition Probability": P(push is added to the velocity) vs replacing it."""
    push_add_multiplier: float = 1.5
    """Table V "Additive Multiplier": an added push is scaled by this."""
    push_interval_s: float = 4.0
    """Mean time between pushes in s; per-step push probability is ``dt / push_interval_s``."""

    # --- Initial robot state -------------------------------------------------------------
    init_joint_pos_noise: Factor = Factor(0.5)
    """Table V "Joint Position Noise": per-joint factor on q_nom ([12])."""
    init_joint_pos_offset: Range = Range(-0.01, 0.01)
    """Table V "Joint Position Offset" 0.01: rad added to each initial joint position."""
    init_joint_vel: Range = Range(-0.5, 0.5)
    """Table V "Joint Velocity Scale" 0.5: initial joint velocity in rad/s ([12])."""
    init_lin_vel: Range = Range(-0.5, 0.5)
    """Table V "Linear Velocity Scale" 0.5: initial base linear velocity in m/s ([3])."""
    init_ang_vel: Range = Range(-0.5, 0.5)
    """Table V "Angular Velocity Scale" 0.5: initial base angular velocity in rad/s ([3])."""
    init_roll: Range = Range(-0.15, 0.15)
    """Table V "Roll Angle Noise": initial base roll in rad."""
    init_pitch: Range = Range(-0.15, 0.15)
    """Table V "Pitch Angle Noise": initial base pitch in rad."""
    init_yaw: Range = Range(-3.14, 3.14)
    """Table V "Yaw Angle Noise": initial base yaw in rad."""

    def __post_init__(self) -> None:
        for fld in fields(self):
            expected = _TYPE_OF_ANNOTATION[str(fld.type)]
            value = getattr(self, fld.name)
            ok = isinstance(value, expected)
            if expected is Real or expected is int:
                ok = ok and not isinstance(value, bool)
            if not ok:
                raise TypeError(
                    f"DRConfig.{fld.name} must be {fld.type}, got {type(value).__name__}"
                )
            if expected is Real and not math.isfinite(float(value)):
                raise ValueError(f"DRConfig.{fld.name} must be finite, got {value}")

        if self.action_delay_steps not in (0, 1):
            raise ValueError(
                f"DRConfig.action_delay_steps must be 0 or 1 (max one step), got "
                f"{self.action_delay_steps}"
            )
        for name in ("delay_probability", "push_add_probability"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"DRConfig.{name} must be in [0, 1], got {p}")
        # Lower bounds of physical quantities that must stay >= 0 (or > 0).
        for name in (
            "motor_strength",
            "kp_factor",
            "kd_factor",
            "asymmetry",
            "joint_damping",
            "joint_armature",
            "joint_stiffness",
            "joint_frictionloss",
            "trunk_half_length",
        ):
            if getattr(self, name).lo < 0:
                raise ValueError(f"DRConfig.{name}.lo must be >= 0, got {getattr(self, name)}")
        for name in ("foot_radius", "trunk_radius"):
            if getattr(self, name).lo <= 0:
                raise ValueError(f"DRConfig.{name}.lo must be > 0, got {getattr(self, name)}")
        if self.joint_stiffness != Range(0.0, 0.0):
            raise ValueError(f"DRConfig.joint_stiffness must be Range(0, 0) (Table V; the model "
                             f"has no joint springs to randomize), got {self.joint_stiffness}")
        if self.asymmetry.hi > 2.0:
            raise ValueError(
                f"DRConfig.asymmetry.hi must be <= 2 (2 - a >= 0), got {self.asymmetry}"
            )
        # Factors on quantities that must stay strictly positive.
        for name in ("solref_timeconst", "solref_dampratio", "lidar_radius"):
            if getattr(self, name).f >= 1.0:
                value = getattr(self, name)
                raise ValueError(
                    f"DRConfig.{name}.f must be < 1 so the value stays > 0, got {value}"
                )
        if not 0.0 < self.min_tangential_friction_factor <= 1.0:
            raise ValueError(
                "DRConfig.min_tangential_friction_factor must be in (0, 1], got "
                f"{self.min_tangential_friction_factor}"
            )
        if self.min_impratio <= 0:
            raise ValueError(f"DRConfig.min_impratio must be > 0, got {self.min_impratio}")
        if self.push_interval_s <= 0:
            raise ValueError(f"DRConfig.push_interval_s must be > 0, got {self.push_interval_s}")
        if self.push_add_multiplier < 0:
            raise ValueError(
                f"DRConfig.push_add_multiplier must be >= 0, got {self.push_add_multiplier}"
            )

