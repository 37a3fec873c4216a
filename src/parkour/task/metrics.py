"""The env's per-step metrics (one env, pure): their names, declared once, and the dict of one
step. The trainer averages every metric over envs and rollout steps and logs it under its name;
for the event flags (0/1 per step) it also logs ``<name>_count``, the events of the iteration.

    reward/<term>          the term's value this step (0 on a non-finite step)
    curriculum/beta        beta of the env's level after this step (eq. 4 / 5)
    episode/<end>          1 on the step an episode ends that way (success: all waypoints and
                           no termination), episode/waypoints the waypoints reached then
    env/...                per-step events and the episode's DR / penalty scales
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from parkour.task.config import term_names

HEIGHT_BINS_CM: tuple[int, ...] = (2, 5, 10, 15, 25, 45)
"""Edges (cm) of the box-height bins of the per-height episode counts (the last bin is closed
at the top, 0.45 m)."""

HEIGHT_BIN_NAMES: tuple[str, ...] = tuple(
    f"{lo}-{hi}cm" for lo, hi in zip(HEIGHT_BINS_CM[:-1], HEIGHT_BINS_CM[1:], strict=True))

DIAGNOSTIC_METRICS: tuple[str, ...] = (
    "curriculum/gated", "curriculum/promoted_touched", "curriculum/demoted_fall",
    "curriculum/demoted_timeout", "curriculum/demoted_box", "episode/touched",
    *(f"by_height/{b}/{k}" for b in HEIGHT_BIN_NAMES for k in ("done", "success", "fall")),
)
"""Event flags of a finished episode that show where the curriculum stalls (all 0/1 on the
step an episode ends): ``curriculum/gated`` the episode could move the level (v_t > 0, at the
env's max height; eq. 4 / 5 apply), ``promoted_touched`` promoted although the trunk / lidar
touched the box (a failure in evaluation), ``demoted_fall`` / ``_timeout`` / ``_box`` demoted
and ended by a fall / a time-out (w < 3) / a box-contact termination, ``episode/touched`` the
trunk / lidar touched the box during the episode, ``by_height/<bin>/<end>`` the episode's box
height bin (:data:`HEIGHT_BINS_CM`) and how it ended."""

EVENT_METRICS: tuple[str, ...] = (
    "curriculum/promoted", "curriculum/demoted", "episode/done", "episode/success",
    "episode/fall", "episode/box_contact", "episode/timeout", "env/nan_resets",
    *DIAGNOSTIC_METRICS,
)
"""The metrics that are 0/1 event flags per step (the trainer's ``count_metrics`` hook)."""

STEP_METRICS: tuple[str, ...] = (
    *(f"reward/{k}" for k in term_names()),
    "curriculum/beta", "curriculum/promoted", "curriculum/demoted", "episode/done",
    "episode/success", "episode/fall", "episode/box_contact", "episode/timeout",
    "episode/waypoints", "env/nan_resets", "env/leg_contact", "env/box_contact",
    "env/reward_clipped", "env/dr_scale", "env/penalty_scale",
)
"""The metrics of :func:`step_metrics`, in its order."""

ALL_METRICS: tuple[str, ...] = (*STEP_METRICS, *DIAGNOSTIC_METRICS)
"""Every metric of a step: :func:`step_metrics` | :func:`episode_diagnostics`."""


def zero_metrics() -> dict[str, jax.Array]:
    """{name: 0.0} for every metric (a freshly reset env's)."""
    return {n: jnp.zeros((), jnp.float32) for n in ALL_METRICS}


def step_metrics(
    terms: dict[str, jax.Array], beta: jax.Array, promoted: jax.Array, demoted: jax.Array,
    done: jax.Array, success: jax.Array, fell: jax.Array, box_fail: jax.Array,
    timeout: jax.Array, waypoints: jax.Array, finite: jax.Array, leg_hit: jax.Array,
    box_hit: jax.Array, clipped: jax.Array | bool, dr_scale: jax.Array,
    penalty_scale: jax.Array,
) -> dict[str, jax.Array]:
    """The metrics [] of one step. Flags are booleans []: ``done`` / ``timeout`` this step's
    end, ``success`` all waypoints reached without a termination, ``fell`` / ``box_fail`` the
    end rules, ``finite`` the step's physics and terms finite; ``waypoints`` the reached count."""
    f = lambda x: jnp.asarray(x, jnp.float32)
    out = {f"reward/{k}": v for k, v in terms.items()}
    out.update({
        "curriculum/beta": beta,
        "curriculum/promoted": f(promoted),
        "curriculum/demoted": f(demoted),
        "episode/done": f(done),
        "episode/success": f(success & done),
        "episode/fall": f(fell & done),
        "episode/box_contact": f(box_fail & done),
        "episode/timeout": f(timeout),
        "episode/waypoints": f(waypoints) * f(done),
        "env/nan_resets": f(~finite),
        "env/leg_contact": f(leg_hit & finite),
        "env/box_contact": f(box_hit & finite),
        "env/reward_clipped": f(clipped & finite),
        "env/dr_scale": dr_scale,
        "env/penalty_scale": penalty_scale,
    })
    assert tuple(out) == STEP_METRICS, tuple(out)  # at trace time: one list of names
    return out


def height_bin(height: jax.Array) -> jax.Array:
    """Index [...] int32 of box heights (m) in :data:`HEIGHT_BINS_CM` (clipped to the bins):
    the number of inner edges at or below the height."""
    inner = jnp.asarray(np.asarray(HEIGHT_BINS_CM[1:-1]) / 100.0, jnp.float32)  # [B - 1]
    h = jnp.asarray(height, jnp.float32)[..., None]
    return jnp.sum(h >= inner, axis=-1).astype(jnp.int32)


def episode_diagnostics(
    done: jax.Array, success: jax.Array, fell: jax.Array, box_fail: jax.Array,
    timeout: jax.Array, promoted: jax.Array, demoted: jax.Array, touched: jax.Array,
    height: jax.Array, gated: jax.Array,
) -> dict[str, jax.Array]:
    """The :data:`DIAGNOSTIC_METRICS` [] of one step (booleans in; ``promoted`` / ``demoted``
    are the gated eq. 4 / 5 outcomes, so a demotion already means w < 3; ``touched`` the
    episode's box-contact flag so far)."""
    f = lambda x: jnp.asarray(x, jnp.float32)
    out = {
        "curriculum/gated": f(done & gated),
        "curriculum/promoted_touched": f(promoted & touched),
        "curriculum/demoted_fall": f(demoted & fell),
        "curriculum/demoted_timeout": f(demoted & timeout),
        "curriculum/demoted_box": f(demoted & box_fail),
        "episode/touched": f(done & touched),
    }
    here = height_bin(height)
    for i, b in enumerate(HEIGHT_BIN_NAMES):
        in_bin = done & (here == i)
        out[f"by_height/{b}/done"] = f(in_bin)
        out[f"by_height/{b}/success"] = f(in_bin & success)
        out[f"by_height/{b}/fall"] = f(in_bin & fell)
    assert tuple(out) == DIAGNOSTIC_METRICS, tuple(out)
    return out
