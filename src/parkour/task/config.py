"""Configs of the task: commands, observation noise (Table IV), rewards (Table III), the
curriculum and its variants, and :class:`EnvConfig`, the whole task. Plain frozen dataclasses
(hashable, usable as ``jit`` static arguments), JAX- and MuJoCo-free, so
``parkour.training.config``,
the CLI and every reader of a run's ``config.json`` import them without loading either. The
code they configure: :mod:`parkour.task.commands`, :mod:`parkour.task.observations`,
:mod:`parkour.task.rewards`, :mod:`parkour.task.curriculum`, :mod:`parkour.task.env`."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Literal, get_args

from parkour.common import checks
from parkour.physics.config import SimConfig, TerrainConfig
from parkour.task.dr_config import DRConfig

# --------------------------------------------------------------------------------------------
# Commands and observation noise
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CommandConfig:
    """Waypoint placement and target-speed sampling."""

    start_gap: float = 1.2
    """Distance (m) from the box's near face to the robot's start along -x."""
    start_lateral: float = 0.2
    """Half range (m) of the start's lateral (y) jitter."""
    beyond_box: float = 0.6
    """Waypoint 2 lies this far (m) past the box's far face."""
    final_gap: float = 1.0
    """Waypoint 3 lies this far (m) past waypoint 2."""
    waypoint_lateral: float = 0.1
    """Half range (m) of the waypoints' lateral (y) jitter."""
    reach_radius: float = 0.25
    """A waypoint counts as reached within this xy distance (m)."""
    v_min: float = 0.4
    """Lower bound of the target speed v_t (m/s)."""
    v_max: float = 1.0
    """Upper bound of the target speed v_t (m/s)."""
    stand_prob: float = 0.05
    """Probability of v_t = 0 (stand still) for an episode."""

    def __post_init__(self) -> None:
        checks.require_finite(self)
        checks.non_negative(self, "start_gap", "start_lateral", "beyond_box", "final_gap",
                            "waypoint_lateral")
        if not 0 <= self.v_min <= self.v_max:
            raise ValueError(f"need 0 <= v_min <= v_max, got {self.v_min}, {self.v_max}")
        if not 0 <= self.stand_prob <= 1:
            raise ValueError(f"stand_prob must lie in [0, 1], got {self.stand_prob}")
        if self.reach_radius <= 0:
            raise ValueError("reach_radius must be > 0")



@dataclass(frozen=True)
class NoiseConfig:
    """Table IV observation noise (uniform half ranges unless stated), plus the two noises the
    paper names without numbers (XY offset, outliers)."""

    enabled: bool = True
    """Master switch for all observation noise."""
    joint_pos: float = 0.01
    """Uniform joint position noise (rad), every step."""
    joint_vel: float = 0.5
    """Uniform joint velocity noise (rad/s) added before the qd / qd_max normalization."""
    ang_vel: float = 0.2
    """Uniform trunk angular velocity noise (rad/s), every step."""
    gravity: float = 0.05
    """Uniform projected-gravity noise, per component, every step."""
    map_z_offset: float = 0.005
    """Uniform height-map z offset (m), drawn once per episode, added to every point."""
    map_tilt_roll: float = 0.005
    """Uniform height-map roll tilt (rad), every step."""
    map_tilt_pitch: float = 0.005
    """Uniform height-map pitch tilt (rad), every step."""
    map_z_std: float = 0.005
    """Gaussian height-map z noise std (m), every point, every step."""
    map_xy_offset: float = 0.02
    """Uniform height-map XY offset (m) of the whole grid, drawn once per episode."""
    outlier_prob: float = 0.01
    """Probability, per point and step, that a height-map value is an outlier."""
    outlier_range: float = 0.2
    """An outlier adds a uniform value in [-outlier_range, outlier_range] (m)."""

    def __post_init__(self) -> None:
        checks.require_finite(self)
        checks.non_negative(self, "joint_pos", "joint_vel", "ang_vel", "gravity", "map_z_offset",
                            "map_tilt_roll", "map_tilt_pitch", "map_z_std", "map_xy_offset",
                            "outlier_range")
        checks.unit_interval(self, "outlier_prob")



# --------------------------------------------------------------------------------------------
# Rewards
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RewardConfig:
    """Coefficients (Table III), the targets some terms need, which terms are x dt, and the
    step-total clip."""

    tracking_times_dt: bool = False
    """Multiply the eq. 3 tracking term by dt too, like every Table III row (legged_gym /
    Extreme Parkour and Playground multiply every term by dt). Off (the default): only the Table
    III rows (the penalties and the reached-goal reward) are x dt, as the paper's Table III
    caption says ("All penalties are multiplied by the simulation time step dt"), and the
    tracking term counts min(<v, h_t>, v_t) per step. Measured (docs/results.md, "Learning
    semantics study", dr_rp, same seed and budget): per step (`ptdt`) 2.01 waypoints and 57 %
    successes per episode at 0.5M env steps against 0.97 and 13 % with the term x dt (`new`),
    whose ~0.01 per step a walking gait's penalties cancel."""

    clip_negative: bool = True
    """Clip the step total at 0: r = max(sum of the x dt terms, 0). The convention of both code
    lineages Table III's coefficients come from (legged_gym / Extreme Parkour
    ``only_positive_rewards``, on by default there; MuJoCo Playground's locomotion tasks
    ``clip(sum * dt, 0, 1e4)``). Without it, at penalty scale 1 a walking gait earns a negative
    step reward and ending the episode early can be the best policy; measured, it is what lets
    both variants learn to walk (docs/results.md)."""
    tracking: float = 1.0
    """Coefficient of the eq. 3 tracking term min(<v, h_t>, v_t)."""
    vertical_velocity: float = 2.0
    ang_vel_xy: float = 0.05
    orientation: float = 10.0
    joint_limits: float = 100.0
    joint_velocity: float = 5.0
    joint_acceleration: float = 2.5e-7
    torque: float = 2e-4
    action_rate: float = 0.1
    air_time: float = 1.0
    base_height: float = 30.0
    symmetry_air: float = 1.0
    feet_clearance: float = 3.0
    below_ground: float = 100.0
    yaw_rate: float = 0.4
    heading: float = 0.8
    goal_reached: float = 60.0
    lidar_contact: float = 10.0
    # --- targets -------------------------------------------------------------------------
    soft_joint_limit: float = 0.95
    """Fraction of the joint range inside which the joint-limit penalty is zero."""
    max_air_time: float = 0.5
    """Air time (s) above which a foot is penalized."""
    base_height_target: float = 0.27
    """Trunk height above the terrain under it (m) that the base-height term asks for."""
    clearance_target: float = 0.08
    """Swing-foot clearance (m) above the terrain under it."""
    below_ground_margin: float = 0.005
    """Penetration (m) tolerated by the below-ground term (soft contacts sink a few mm)."""

    def __post_init__(self) -> None:
        checks.require_finite(self)
        checks.non_negative(self, *(t.coef for t in REWARD_TERMS), "max_air_time",
                            "clearance_target", "below_ground_margin")
        checks.positive(self, "base_height_target")
        checks.require(self, "soft_joint_limit", 0.0 < self.soft_joint_limit <= 1.0,
                       "lie in (0, 1]")


RewardKind = Literal["tracking", "penalty", "goal"]
"""How a term's coefficient c_k applies to its raw value raw_k (eq. 3, the Table III caption):

    tracking   + w_k * raw_k           w_k = c_k  (c_k * dt with RewardConfig.tracking_times_dt)
    penalty    - w_k * s * raw_k       w_k = c_k * dt, s the curriculum's RP penalty scale
    goal       + w_k * raw_k           w_k = c_k * dt  (never x s)"""

REWARD_KINDS: tuple[str, ...] = get_args(RewardKind)


@dataclass(frozen=True)
class RewardTerm:
    """One row of the reward table: a term of the step reward."""

    name: str
    """The term: its raw function ``parkour.task.rewards.<name>`` and its metric
    ``reward/<name>``."""
    coef: str
    """The :class:`RewardConfig` field holding its coefficient c_k."""
    kind: RewardKind
    """Whether dt and the RP penalty scale apply (:data:`RewardKind`)."""
    source: str
    """Where the paper states it: eq. 3, or the row of Table III."""


REWARD_TERMS: tuple[RewardTerm, ...] = (
    # RewardTerm(name, coefficient field, kind, paper)
    RewardTerm("tracking", "tracking", "tracking", "eq. 3"),
    RewardTerm("vertical_velocity", "vertical_velocity", "penalty", "Vertical Velocity Penalty"),
    RewardTerm("ang_vel_xy", "ang_vel_xy", "penalty", "Pitch/Roll Angular Velocity Penalty"),
    RewardTerm("orientation", "orientation", "penalty", "Pitch/Roll Angular Position Penalty"),
    RewardTerm("joint_limits", "joint_limits", "penalty", "Joint Position Limit Penalty"),
    RewardTerm("joint_velocity", "joint_velocity", "penalty", "Joint Velocity Penalty"),
    RewardTerm("joint_acceleration", "joint_acceleration", "penalty", "Joint Acceleration Penalty"),
    RewardTerm("torque", "torque", "penalty", "Joint Torque Penalty"),
    RewardTerm("action_rate", "action_rate", "penalty", "Action Rate Penalty"),
    RewardTerm("air_time", "air_time", "penalty", "Air Time Penalty"),
    RewardTerm("base_height", "base_height", "penalty", "Base Height Penalty"),
    RewardTerm("symmetry_air", "symmetry_air", "penalty", "Symmetry Air Penalty"),
    RewardTerm("feet_clearance", "feet_clearance", "penalty", "Feet Clearance Penalty"),
    RewardTerm("below_ground", "below_ground", "penalty", "Geometry Below Ground Penalty"),
    RewardTerm("yaw_rate", "yaw_rate", "penalty", "Yaw Angular Velocity Penalty"),
    RewardTerm("heading", "heading", "penalty", "Front Heading Penalty"),
    RewardTerm("lidar_contact", "lidar_contact", "penalty", "Lidar Contact Penalty"),
    RewardTerm("goal_reached", "goal_reached", "goal", "Reached Goal Reward"),
)
"""The reward terms, in the order they are summed and logged: the one place a term is declared
(its raw function in :mod:`parkour.task.rewards`, checked against this table at import)."""


def term_names(*kinds: RewardKind) -> tuple[str, ...]:
    """Names of the :data:`REWARD_TERMS` of the given kinds (all without any), in table order."""
    return tuple(t.name for t in REWARD_TERMS if not kinds or t.kind in kinds)


def check_reward_table(table: tuple[RewardTerm, ...]) -> None:
    """Every name once, every kind known, every coefficient a :class:`RewardConfig` field; one
    ValueError naming the offending row."""
    known = {f.name for f in fields(RewardConfig)}
    names = [t.name for t in table]
    for t in table:
        if names.count(t.name) != 1:
            raise ValueError(f"reward term {t.name!r} is declared {names.count(t.name)} times")
        if t.kind not in REWARD_KINDS:
            raise ValueError(f"reward term {t.name!r} has kind {t.kind!r}, not one of "
                             f"{', '.join(REWARD_KINDS)}")
        if t.coef not in known:
            raise ValueError(f"reward term {t.name!r} names coefficient {t.coef!r}, which is no "
                             f"RewardConfig field")


check_reward_table(REWARD_TERMS)


# --------------------------------------------------------------------------------------------
# Curriculum and variants
# --------------------------------------------------------------------------------------------

Spacing = Literal["linear", "power", "log"]


SPACINGS: tuple[str, ...] = ("linear", "power", "log")


VARIANTS: tuple[str, ...] = ("none", "dr", "rp", "dr_rp")


@dataclass(frozen=True)
class VariantSpec:
    """Which quantities an experiment variant scales by beta (terrain always follows beta)."""

    name: str
    """Variant name, one of :data:`VARIANTS`."""
    scales_dr: bool
    """True: DR range scale = beta. False: DR always uses its full range (scale 1)."""
    scales_rp: bool
    """True: reward-penalty scale = beta. False: penalties always at full weight (scale 1)."""


_VARIANT_SPECS: dict[str, VariantSpec] = {
    "none": VariantSpec("none", scales_dr=False, scales_rp=False),
    "dr": VariantSpec("dr", scales_dr=True, scales_rp=False),
    "rp": VariantSpec("rp", scales_dr=False, scales_rp=True),
    "dr_rp": VariantSpec("dr_rp", scales_dr=True, scales_rp=True),
}


def get_variant(name: str | VariantSpec) -> VariantSpec:
    """Return the :class:`VariantSpec` for ``name``; a spec is passed through unchanged.

    Raises:
        ValueError: for an unknown name; the message lists the valid names.
    """
    if isinstance(name, VariantSpec):
        return name
    try:
        return _VARIANT_SPECS[name]
    except (KeyError, TypeError):
        valid = ", ".join(repr(v) for v in VARIANTS)
        raise ValueError(f"unknown curriculum variant {name!r}; valid variants: {valid}") from None


@dataclass(frozen=True)
class CurriculumConfig:
    """Static curriculum settings (hashable, so usable as a ``jit`` static argument)."""

    num_levels: int = 200
    """Number of *steps* between beta = 0 and beta = 1. Level indices run ``0 .. num_levels``, so
    there are ``num_levels + 1`` distinct beta values; with linear spacing the update step is
    ``1 / num_levels`` (1/200 by default, as in the paper)."""
    spacing: Spacing = "linear"
    """How beta values are placed over the levels: ``"linear"`` (``beta_i = i/N``), ``"power"``
    (``beta_i = (i/N)**p``) or ``"log"`` (``beta_i = log(1 + k i/N) / log(1 + k)``)."""
    spacing_param: float = 2.0
    """Shape parameter of the nonlinear spacing: exponent ``p > 0`` for ``"power"`` (``p > 1``:
    fine steps at low beta), curvature ``k > 0`` for ``"log"`` (fine steps at high beta).
    Ignored for ``"linear"``."""
    success_fraction: float = 0.9
    """Fraction ``f`` of the path length ``D`` in eqs. 4/5 (``d > f D`` / ``d < f D``)."""
    promote_touched: bool = True
    """Eq. 4 as written (True, every preset): an episode whose trunk or lidar touched the box
    promotes like any other, although the protocol counts the touch as a failure. False: a
    touched episode never promotes (eq. 5 may still demote it), the curriculum's analogue of
    gating promotion on no contact (Robot Parkour Learning's "soft dynamics" stage gates on
    low penetration); the episode goes on, unlike ``EnvConfig.terminate_on_box_contact``."""
    variant: str = "dr_rp"
    """Experiment variant, one of :data:`VARIANTS` (see :func:`get_variant`)."""

    def __post_init__(self) -> None:
        checks.require_finite(self)
        checks.int_between(self, "num_levels", 1, 1_000_000)
        if not isinstance(self.num_levels, int) or self.num_levels < 1:
            raise ValueError(f"num_levels must be an int >= 1, got {self.num_levels!r}")
        if self.spacing not in SPACINGS:
            raise ValueError(f"unknown spacing {self.spacing!r}; valid spacings: {SPACINGS}")
        if self.spacing != "linear" and not self.spacing_param > 0:
            raise ValueError(f"spacing_param must be > 0 for {self.spacing!r} spacing")
        if not 0.0 < self.success_fraction <= 1.0:
            raise ValueError(f"success_fraction must be in (0, 1], got {self.success_fraction}")
        get_variant(self.variant)

    @property
    def top_level(self) -> int:
        """Highest level index (beta = 1)."""
        return self.num_levels

    @property
    def variant_spec(self) -> VariantSpec:
        """The :class:`VariantSpec` of :attr:`variant`."""
        return get_variant(self.variant)



# --------------------------------------------------------------------------------------------
# The whole task
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EnvConfig:
    """The whole task: physics, terrain, commands, noise, DR, rewards, curriculum, episodes."""

    sim: SimConfig = field(default_factory=SimConfig)
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    commands: CommandConfig = field(default_factory=CommandConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    dr: DRConfig = field(default_factory=DRConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    episode_length_s: float = 14.0
    """Time-out (s); reaching it is a truncation."""
    terminate_on_box_contact: bool = False
    """End the episode when the trunk or lidar touches the box; off (default), the contact is
    only penalized by the Table III lidar-contact term, as a penalty in the paper's table implies
    (a terminal contact would be penalized once). Evaluation always counts a contact as failure
    (``parkour.evaluation.protocol.eval_env_config`` switches this on)."""
    fall_tilt: float = 1.0
    """Fall when the tilt exceeds this angle (rad)."""
    fall_height: float = 0.12
    """Fall when the trunk is lower than this above the fall rule's reference height (m)."""
    fall_reference: Literal["terrain", "footprint", "floor"] = "footprint"
    """Reference of the fall height: 'terrain' = the terrain under the trunk centre (jumps by
    the box height when the centre passes the box edge), 'footprint' = the lowest terrain under
    the trunk capsule (centre and both ends: the floor while the trunk straddles the edge),
    'floor' = the floor (z = 0; a fall onto the box top is then caught by the tilt rule only).
    The base-height reward and the observations always use the terrain under the centre."""
    start_height: float = 0.32
    """Initial trunk height above the floor (m)."""
    max_trunk_speed: float = 20.0
    """A trunk speed |v| above this (m/s) is non-physical (the Go2 runs at ~4 m/s; a 10x
    Table V push adds ~12 m/s): the step is handled as non-finite physics (state kept, episode
    ended and reset, counted in ``env/nan_resets``), so a finite blow-up never reaches the
    observation normalizer or the gradient."""
    max_joint_speed: float = 200.0
    """Likewise for any joint speed |qd_j| (rad/s): ~7x the Go2's 30.1 rad/s hip / thigh limit
    (20.07 rad/s calf)."""
    fixed_level: int | None = None
    """Pin every env to this curriculum level (evaluation); None = the curriculum decides."""
    dr_scale: float | None = None
    """Force the DR scale of every episode (``parkour eval --dr-scale``); None = the variant's
    scale at the env's level (curriculum.dr_scale)."""
    penalty_scale: float | None = None
    """Force the RP (penalty) scale of every episode (``parkour rewards``); None = the
    variant's scale at the env's level (curriculum.penalty_scale)."""
    reset_fraction: float = 1 / 16
    """Batched step (``step_batch``): the new episodes are drawn only for up to this share of
    the envs, those that are done; when more are done in one step all are drawn. The result is
    the same either way (1.0 draws a new episode for every env every step, like ``vmap(step)``)."""

    def __post_init__(self) -> None:
        checks.require_finite(self)
        checks.positive(self, "episode_length_s", "fall_tilt", "start_height", "max_trunk_speed",
                        "max_joint_speed")
        if not 0.0 < self.reset_fraction <= 1.0:
            raise ValueError(f"reset_fraction must lie in (0, 1], got {self.reset_fraction}")
        if not 1 <= self.episode_steps <= checks.INT32_MAX:
            raise ValueError(f"episode_length_s / sim.ctrl_dt must give 1 .. 2^31 - 1 steps, got "
                             f"{self.episode_length_s} / {self.sim.ctrl_dt}")
        if self.fall_reference not in ("terrain", "footprint", "floor"):
            raise ValueError(f"fall_reference must be 'terrain', 'footprint' or 'floor', got "
                             f"{self.fall_reference!r}")
        get_variant(self.curriculum.variant)  # unknown names fail here, listing valid ones
        for name in ("dr_scale", "penalty_scale"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1] (or be None), got {value}")
        if self.fixed_level is not None and not 0 <= self.fixed_level <= self.curriculum.top_level:
            raise ValueError(
                f"fixed_level must lie in [0, {self.curriculum.top_level}], got {self.fixed_level}"
            )

    @property
    def episode_steps(self) -> int:
        return int(round(self.episode_length_s / self.sim.ctrl_dt))

