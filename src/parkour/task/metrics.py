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

from parkour.task.config import TERMS

EVENT_METRICS: tuple[str, ...] = (
    "curriculum/promoted", "curriculum/demoted", "episode/done", "episode/success",
    "episode/fall", "episode/box_contact", "episode/timeout", "env/nan_resets",
)
"""The metrics that are 0/1 event flags per step (the trainer's ``count_metrics`` hook)."""

STEP_METRICS: tuple[str, ...] = (
    *(f"reward/{k}" for k in TERMS),
    "curriculum/beta", "curriculum/promoted", "curriculum/demoted", "episode/done",
    "episode/success", "episode/fall", "episode/box_contact", "episode/timeout",
    "episode/waypoints", "env/nan_resets", "env/leg_contact", "env/box_contact",
    "env/reward_clipped", "env/dr_scale", "env/penalty_scale",
)
"""Every metric of a step, in the order of :func:`step_metrics`."""


def zero_metrics() -> dict[str, jax.Array]:
    """{name: 0.0} for every metric (a freshly reset env's)."""
    return {n: jnp.zeros((), jnp.float32) for n in STEP_METRICS}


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
