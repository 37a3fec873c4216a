"""Game-inspired per-environment curriculum (paper section III.G).

One coefficient ``beta`` in [0, 1] per environment scales, at the same time,

* the domain-randomisation (DR) sampling range (variants ``dr`` and ``dr_rp``),
* the reward penalties (variants ``rp`` and ``dr_rp``),
* the terrain difficulty, always: ``h_max = min_height + beta * height_range``
  (0.02 m at beta = 0 up to 0.45 m at beta = 1; :func:`parkour.physics.terrain.max_box_height`,
  whose
  :class:`~parkour.physics.config.TerrainConfig` owns the bounds).

Each environment holds an integer *level* ``i`` in ``0 .. num_levels``; ``beta = beta_i`` is looked
up in a monotone table (:func:`level_values`). After every finished episode the level moves by at
most one step::

    I (promote): w = W  OR  (d > f * D  AND  NOT t)        (eq. 4)
    S (demote):  w < W  AND  d < f * D                     (eq. 5)

(``CurriculumConfig.promote_touched`` False: I AND NOT c, c = the trunk / lidar touched the box
during the episode) with ``w`` the waypoints reached, ``W = 3`` the number of waypoints
(``spec.NUM_WAYPOINTS``),
``d`` the progress along the waypoint path, ``D`` the path length, ``f = 0.9`` and ``t`` the
truncation (time-out) flag. The update is applied only when the episode's target speed
``v_t > 0`` and the environment was placed on a box of the current maximum height. All
environments start at level 0 (beta = 0).

Every function here is pure and works elementwise on arrays, so it can be ``jit``-ed and
``vmap``-ed; the :class:`CurriculumConfig` is a hashable frozen dataclass meant to be closed over
or passed as a static argument.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from parkour.common import spec
from parkour.task.config import CurriculumConfig, VariantSpec, get_variant

# --------------------------------------------------------------------------------------------
# Variants
# --------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------
# Config and level table
# --------------------------------------------------------------------------------------------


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


def curriculum_gate(v_target: ArrayLike, at_max_height: ArrayLike) -> jax.Array:
    """Whether a finished episode may move the level: ``v_t > 0`` and the env was placed on a
    box of its current maximum height."""
    return (jnp.asarray(v_target, jnp.float32) > 0.0) & jnp.asarray(at_max_height, jnp.bool_)


def promotion_demotion(
    waypoints_reached: ArrayLike,
    progress: ArrayLike,
    path_length: ArrayLike,
    truncated: ArrayLike,
    v_target: ArrayLike,
    at_max_height: ArrayLike,
    cfg: CurriculumConfig,
    touched: ArrayLike = False,
) -> tuple[jax.Array, jax.Array]:
    """Gated eq. 4 / eq. 5 outcomes ``(promote, demote)`` as booleans (never both true);
    ``touched`` (the trunk / lidar touched the box) blocks the promotion unless
    ``cfg.promote_touched``."""
    w = jnp.asarray(waypoints_reached, jnp.int32)
    d = jnp.asarray(progress, jnp.float32)
    threshold = jnp.float32(cfg.success_fraction) * jnp.asarray(path_length, jnp.float32)
    t = jnp.asarray(truncated, jnp.bool_)
    all_waypoints = w >= spec.NUM_WAYPOINTS
    # Gate: updates only for episodes with v_t > 0 placed on a box of the current max height.
    gate = curriculum_gate(v_target, at_max_height)
    # Eq. 4  I: w = 3 OR (d > 0.9 D AND NOT t)
    promote = all_waypoints | ((d > threshold) & ~t)
    if not cfg.promote_touched:  # I AND NOT c
        promote = promote & ~jnp.asarray(touched, jnp.bool_)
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
    touched: ArrayLike = False,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Level after one finished episode: ``(new_level, promoted, demoted)``.

    Moves one level up if eq. 4 holds, one down if eq. 5 holds, clipped to ``0 .. top_level``;
    nothing changes when the gate (``v_target > 0`` and ``at_max_height``) is closed.
    ``promoted`` / ``demoted`` report the gated rule outcome, also when clipping keeps the level
    (e.g. a demotion at level 0); ``new_level - level`` is the actual change.
    Elementwise: all arguments broadcast against each other.
    """
    promoted, demoted = promotion_demotion(
        waypoints_reached, progress, path_length, truncated, v_target, at_max_height, cfg,
        touched,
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
    touched: ArrayLike = False,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """:func:`update_level` applied only where ``done``; other envs keep their level.

    The episode statistics must be those of the episode that just ended (before any reset).
    """
    new_level, promoted, demoted = update_level(
        level, waypoints_reached, progress, path_length, truncated, v_target, at_max_height, cfg,
        touched,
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
    (int32 ``[num_bins]``, histogram of beta over [0, 1], see :func:`beta_histogram`).
    Jit-compatible.
    """
    beta = beta_of(jnp.ravel(jnp.asarray(levels)), cfg)
    return {
        "curriculum/beta_mean": jnp.mean(beta),
        "curriculum/beta_min": jnp.min(beta),
        "curriculum/beta_max": jnp.max(beta),
        "curriculum/promotions": jnp.sum(jnp.asarray(promoted, jnp.int32)),
        "curriculum/demotions": jnp.sum(jnp.asarray(demoted, jnp.int32)),
        "curriculum/level_hist": beta_histogram(beta, num_bins),
    }
