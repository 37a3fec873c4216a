"""Configs of the physical world: the simulator (:class:`SimConfig`) and the box terrain
(:class:`TerrainConfig`). Plain frozen dataclasses, JAX- and MuJoCo-free, so a run's config can
be read, validated and printed without loading either (``parkour.physics.mjx`` and
``parkour.physics.terrain``
hold the code they configure)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from parkour.common import checks

Backend = Literal["auto", "jax", "warp", "mujoco"]


TerrainBackend = Literal["box", "hfield"]


@dataclass(frozen=True)
class SimConfig:
    """Physics and low-level control settings."""

    backend: Backend = "auto"
    """Physics: 'auto' (default: 'mujoco' where JAX runs on the CPU, 'jax' where it has a GPU;
    resolved when the env is built, and a run's config.json records the result), MJX's 'jax'
    implementation (runs anywhere, the whole step one XLA program), MJX's 'warp' (needs
    mujoco-warp, GPU), or 'mujoco': MuJoCo C stepping every env on a thread pool
    (``parkour.physics.mujoco_c``; box terrain), called from inside the jitted step."""
    threads: int = 0
    """Threads of the 'mujoco' backend's pool (0 = the cores this process may use)."""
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
        if self.backend not in ("auto", "jax", "warp", "mujoco"):
            raise ValueError(
                f"backend must be 'auto', 'jax', 'warp' or 'mujoco', got {self.backend!r}")
        if self.backend == "mujoco" and self.terrain != "box":
            raise ValueError("backend 'mujoco' supports terrain 'box' only (per-env heightfields "
                             "are not written into its per-env models); use backend 'jax'")
        checks.int_between(self, "threads", 0, 4096)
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



@dataclass(frozen=True)
class TerrainConfig:
    """Box terrain and height-map settings."""

    min_height: float = 0.02
    """Box height at beta = 0 (m)."""
    height_range: float = 0.43
    """Box height added at beta = 1 (m): h_max = min_height + beta * height_range."""
    max_height_prob: float = 0.7
    """Probability that a reset uses the env's current maximum height (else uniform below it)."""
    long_side: tuple[float, float] = (1.2, 1.6)
    """Range of the box's long side (m)."""
    short_side: tuple[float, float] = (0.6, 1.0)
    """Range of the box's short side (m)."""
    length_prob: float = 0.5
    """Probability of the 'length' orientation (long side along the walking direction)."""
    arena_half: float = 3.0
    """Half extent of the square arena (m): 6 m x 6 m."""
    map_size: int = 28
    """Height-map points per side: 28 x 28 = 784."""
    map_spacing: float = 0.06
    """Distance between neighbouring height-map points (m)."""
    map_relative_to_trunk: bool = True
    """Height-map values are terrain height minus trunk height (else absolute terrain height)."""
    hfield_resolution: float = 0.025
    """Cell size of the optional heightfield rendering (m)."""

    def __post_init__(self) -> None:
        checks.require_finite(self)
        checks.positive(self, "arena_half", "hfield_resolution")
        checks.int_between(self, "map_size", 1, 4096)
        if not 0.0 <= self.max_height_prob <= 1.0:
            raise ValueError(f"max_height_prob must lie in [0, 1], got {self.max_height_prob}")
        if not 0.0 <= self.length_prob <= 1.0:
            raise ValueError(f"length_prob must lie in [0, 1], got {self.length_prob}")
        if self.min_height <= 0 or self.height_range < 0:
            raise ValueError("min_height must be > 0 and height_range >= 0")
        for name in ("long_side", "short_side"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name} must satisfy 0 < lo <= hi, got {(lo, hi)}")
        if max(self.long_side[1], self.short_side[1]) / 2 >= self.arena_half:
            raise ValueError("the box must fit inside the arena")
        if self.map_size < 1 or self.map_spacing <= 0:
            raise ValueError("map_size must be >= 1 and map_spacing > 0")

    @property
    def max_height(self) -> float:
        return self.min_height + self.height_range

    @property
    def max_half_extent(self) -> float:
        """Largest half side of any box: the compiled geom size."""
        return max(self.long_side[1], self.short_side[1]) / 2

    @property
    def num_map_points(self) -> int:
        return self.map_size * self.map_size

