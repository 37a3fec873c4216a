"""Game-inspired per-environment curriculum (paper section III.G).

One coefficient ``beta`` in [0, 1] per environment scales, at the same time,

* the domain-randomisation (DR) sampling range (variants ``dr`` and ``dr_rp``),
* the reward penalties (variants ``rp`` and ``dr_rp``),
* the terrain difficulty, always: ``h_max = min_height + beta * max_height_range``
  (0.02 m at beta = 0 up to 0.45 m at beta = 1).

Each environment holds an integer *level* ``i`` in ``0 .. num_levels``; ``beta = beta_i`` is looked
up in a monotone table (:func:`level_values`). After every finished episode the level moves by at
most one step::

    I (promote): w = W  OR  (d > f * D  AND  NOT t)        (eq. 4)
    S (demote):  w < W  AND  d < f * D                     (eq. 5)

with ``w`` the waypoints reached, ``W = 3`` the number of waypoints, ``d`` the progress along the
waypoint path, ``D`` the path length, ``f = 0.9`` and ``t`` the truncation (time-out) flag. The
update is applied only when the episode's target speed ``v_t > 0`` and the environment was placed
on a box of the current maximum height. All environments start at level 0 (beta = 0).

Every function here is pure and works elementwise on arrays, so it can be ``jit``-ed and
``vmap``-ed; the :class:`CurriculumConfig` is a hashable frozen dataclass meant to be closed over
or passed as a static argument.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from parkour import checks

Spacing = Literal["linear", "power", "log"]
SPACINGS: tuple[str, ...] = ("linear", "power", "log")
VARIANTS: tuple[str, ...] = ("none", "dr", "rp", "dr_rp")


# --------------------------------------------------------------------------------------------
# Variants
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Config and level table
# --------------------------------------------------------------------------------------------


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
    num_waypoints: int = 3
    """Number of waypoints ``W`` on the path; ``w >= W`` means all were reached (eq. 4's
    ``w = 3``; eq. 5's ``w < 3`` is its complement)."""
    min_height: float = 0.02
    """Maximum box height at beta = 0, in metres."""
    max_height_range: float = 0.43
    """Added box height at beta = 1, in metres (``h_max(1) = min_height + max_height_range``)."""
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
        if self.num_waypoints < 1:
            raise ValueError(f"num_waypoints must be >= 1, got {self.num_waypoints}")
        get_variant(self.variant)

    @property
    def top_level(self) -> int:
        """Highest level index (beta = 1)."""
        return self.num_levels

    @property
    def variant_spec(self) -> VariantSpec:
        """The :class:`VariantSpec` of :attr:`variant`."""
        return get_variant(self.variant)


def _level_table(cfg: CurriculumConfig) -> np.ndarray:
    """Level table in float64 on the host (``cfg`` is static, so this is a trace-time constant)."""
    n = cfg.num_levels
    x = np.arange(n + 1, dtype=np.float64) / n  # x_i = i / N
    if cfg.spacing == "linear":
        beta = x  # beta_i = i / N
    elif cfg.spacing == "power":
        beta = x**cfg.spacing_param  # beta_i = (i / N)^p
    else:
        k = cfg.spacing_param
        beta = np.log1p(k * x) / np.log1p(k)  # beta_i = log(1 + k i / N) / log(1 + k)
    beta[0], beta[-1] = 0.0, 1.0  # pin the endpoints against rounding
    return beta


def level_values(cfg: CurriculumConfig) -> jax.Array:
    """Beta of every level, float32 ``[num_levels + 1]``, strictly increasing from 0.0 to 1.0.

    Computed in float64 on the host and rounded once to float32, so e.g. level 20 of 200 is
    exactly ``float32(0.1)`` (XLA's on-device float32 division is not correctly rounded).
    """
    return jnp.asarray(_level_table(cfg), jnp.float32)


def beta_of(level: ArrayLike, cfg: CurriculumConfig) -> jax.Array:
    """Beta for integer ``level`` (any shape); levels outside ``0 .. top_level`` are clipped."""
    idx = jnp.clip(jnp.asarray(level, jnp.int32), 0, cfg.top_level)
    return level_values(cfg)[idx]


def max_box_height(beta: ArrayLike, cfg: CurriculumConfig) -> jax.Array:
    """Terrain's maximum box height in metres: ``h_max = min_height + beta * max_height_range``."""
    return jnp.float32(cfg.min_height) + jnp.asarray(beta, jnp.float32) * jnp.float32(
        cfg.max_height_range
    )


def dr_scale(beta: ArrayLike, variant: str | VariantSpec) -> jax.Array:
    """Scale of the DR sampling range: ``beta`` if the variant scales DR, else 1."""
    b = jnp.asarray(beta, jnp.float32)
    return b if get_variant(variant).scales_dr else jnp.ones_like(b)


def penalty_scale(beta: ArrayLike, variant: str | VariantSpec) -> jax.Array:
    """Multiplier of the reward penalties: ``beta`` if the variant scales them, else 1."""
    b = jnp.asarray(beta, jnp.float32)
    return b if get_variant(variant).scales_rp else jnp.ones_like(b)


def scaled_range(low: ArrayLike, high: ArrayLike, scale: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """Active DR range: centred on the nominal midpoint, width ``scale * (high - low)``.

    ``scale = 0`` gives the degenerate range at the midpoint, ``scale = 1`` the full range.
    """
    lo = jnp.asarray(low, jnp.float32)
    hi = jnp.asarray(high, jnp.float32)
    s = jnp.asarray(scale, jnp.float32)
    mid = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo) * s
    return mid - half, mid + half


# --------------------------------------------------------------------------------------------
# Update rule
# --------------------------------------------------------------------------------------------


def promotion_demotion(
    waypoints_reached: ArrayLike,
    progress: ArrayLike,
    path_length: ArrayLike,
    truncated: ArrayLike,
    v_target: ArrayLike,
    at_max_height: ArrayLike,
    cfg: CurriculumConfig,
) -> tuple[jax.Array, jax.Array]:
    """Gated eq. 4 / eq. 5 outcomes ``(promote, demote)`` as booleans (never both true)."""
    w = jnp.asarray(waypoints_reached, jnp.int32)
    d = jnp.asarray(progress, jnp.float32)
    threshold = jnp.float32(cfg.success_fraction) * jnp.asarray(path_length, jnp.float32)
    t = jnp.asarray(truncated, jnp.bool_)
    all_waypoints = w >= cfg.num_waypoints
    # Gate: updates only for episodes with v_t > 0 placed on a box of the current max height.
    gate = (jnp.asarray(v_target, jnp.float32) > 0.0) & jnp.asarray(at_max_height, jnp.bool_)
    # Eq. 4  I: w = 3 OR (d > 0.9 D AND NOT t)
    promote = all_waypoints | ((d > threshold) & ~t)
    # Eq. 5  S: w < 3 AND d < 0.9 D
    demote = ~all_waypoints & (d < threshold)
    return gate & promote, gate & demote


def update_level(
    level: ArrayLike,
    waypoints_reached: ArrayLike,
    progress: ArrayLike,
    path_length: ArrayLike,
    truncated: ArrayLike,
    v_target: ArrayLike,
    at_max_height: ArrayLike,
    cfg: CurriculumConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Level after one finished episode: ``(new_level, promoted, demoted)``.

    Moves one level up if eq. 4 holds, one down if eq. 5 holds, clipped to ``0 .. top_level``;
    nothing changes when the gate (``v_target > 0`` and ``at_max_height``) is closed.
    ``promoted`` / ``demoted`` report the gated rule outcome, also when clipping keeps the level
    (e.g. a demotion at level 0); ``new_level - level`` is the actual change.
    Elementwise: all arguments broadcast against each other.
    """
    promoted, demoted = promotion_demotion(
        waypoints_reached, progress, path_length, truncated, v_target, at_max_height, cfg
    )
    lvl = jnp.asarray(level, jnp.int32)
    delta = promoted.astype(jnp.int32) - demoted.astype(jnp.int32)
    new_level = jnp.clip(lvl + delta, 0, cfg.top_level)
    return new_level, promoted, demoted


def update_on_done(
    level: ArrayLike,
    done: ArrayLike,
    waypoints_reached: ArrayLike,
    progress: ArrayLike,
    path_length: ArrayLike,
    truncated: ArrayLike,
    v_target: ArrayLike,
    at_max_height: ArrayLike,
    cfg: CurriculumConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """:func:`update_level` applied only where ``done``; other envs keep their level.

    The episode statistics must be those of the episode that just ended (before any reset).
    """
    new_level, promoted, demoted = update_level(
        level, waypoints_reached, progress, path_length, truncated, v_target, at_max_height, cfg
    )
    done_b = jnp.asarray(done, jnp.bool_)
    lvl = jnp.broadcast_to(jnp.asarray(level, jnp.int32), new_level.shape)
    return jnp.where(done_b, new_level, lvl), promoted & done_b, demoted & done_b


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------


def beta_histogram(beta: ArrayLike, num_bins: int = 10) -> jax.Array:
    """Counts of ``beta`` in ``num_bins`` equal bins over [0, 1], int32 ``[num_bins]``.

    Bin ``j`` is ``[j/B, (j+1)/B)``; the last bin is closed, so beta = 1 lands in it.
    """
    b = jnp.ravel(jnp.asarray(beta, jnp.float32))
    # Edges j / B rounded once from float64, consistent with :func:`level_values`.
    inner_edges = jnp.asarray(np.arange(1, num_bins) / num_bins, jnp.float32)
    idx = jnp.sum(b[:, None] >= inner_edges[None, :], axis=1)  # number of inner edges <= beta
    return jnp.zeros((num_bins,), jnp.int32).at[idx].add(1)


def curriculum_metrics(
    levels: ArrayLike,
    promoted: ArrayLike,
    demoted: ArrayLike,
    cfg: CurriculumConfig,
    num_bins: int = 10,
) -> dict[str, jax.Array]:
    """Logging metrics of a batch of levels and of this update's promotion/demotion flags.

    Keys: ``curriculum/beta_mean``, ``curriculum/beta_min``, ``curriculum/beta_max`` (float32),
    ``curriculum/promotions``, ``curriculum/demotions`` (int32 counts), ``curriculum/level_hist``
    (int32 ``[num_bins]``, histogram of beta over [0, 1], see :func:`beta_histogram`) and
    ``curriculum/max_box_height_mean`` (metres). Jit-compatible.
    """
    beta = beta_of(jnp.ravel(jnp.asarray(levels)), cfg)
    return {
        "curriculum/beta_mean": jnp.mean(beta),
        "curriculum/beta_min": jnp.min(beta),
        "curriculum/beta_max": jnp.max(beta),
        "curriculum/promotions": jnp.sum(jnp.asarray(promoted, jnp.int32)),
        "curriculum/demotions": jnp.sum(jnp.asarray(demoted, jnp.int32)),
        "curriculum/level_hist": beta_histogram(beta, num_bins),
        "curriculum/max_box_height_mean": jnp.mean(max_box_height(beta, cfg)),
    }
