"""Reward and termination semantics switches: the step-total clip, the fall reference, forced
DR / RP scales, and the reward breakdown's arithmetic (hand-computed values)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from parkour.evaluation.reward_breakdown import summarize
from parkour.physics import terrain as tr
from parkour.task import config as tc
from parkour.task import rewards as rw
from parkour.task import terminations as term
from parkour.task.config import EnvConfig
from parkour.task.env import BoxClimbEnv
from tests.task.test_env import _inputs


def test_clip_zeroes_a_negative_total_and_keeps_a_positive_one() -> None:
    # tracking: v = 0.5 m/s along h_t, v_t 0.6 -> 0.5 * 0.02 = 0.01; torque 12 x 10^2 = 1200
    # -> -2e-4 * 0.02 * 1200 = -0.0048 at scale 1; base height (0.17 - 0.27)^2 = 0.01
    # -> -30 * 0.02 * 0.01 = -0.006. Raw total at scale 1: 0.01 - 0.0048 - 0.006 = -0.0008.
    x = _inputs(lin_vel_world=jnp.array([0.5, 0.0, 0.0]), torque=jnp.full(12, 10.0),
                base_height=jnp.asarray(0.17))
    # (the tracking term x dt here, so that penalties and tracking are of one size)
    off = tc.RewardConfig(clip_negative=False, tracking_times_dt=True)
    on = tc.RewardConfig(tracking_times_dt=True)
    assert on.clip_negative  # the default
    raw, terms = rw.compute_rewards(x, off, jnp.asarray(1.0))
    assert float(raw) == pytest.approx(-0.0008, abs=1e-7)
    clipped, terms_on = rw.compute_rewards(x, on, jnp.asarray(1.0))
    assert float(clipped) == 0.0
    # the terms are the unclipped parts either way
    assert {k: float(v) for k, v in terms.items()} == {k: float(v) for k, v in terms_on.items()}
    # at scale 0.5 the total is 0.01 - 0.0024 - 0.003 = +0.0046: the clip changes nothing
    half, _ = rw.compute_rewards(x, on, jnp.asarray(0.5))
    assert float(half) == pytest.approx(0.0046, abs=1e-7)
    assert float(rw.clip_total(jnp.asarray(-3.0), on)) == 0.0
    assert float(rw.clip_total(jnp.asarray(-3.0), off)) == -3.0


def _straddling(env: BoxClimbEnv, height: float, z: float):
    """A trunk 5 cm past the near face of a box, facing +x along it (yaw 0)."""
    box = tr.make_box(jnp.asarray(height), jnp.asarray(1.4), jnp.asarray(0.8),
                      jnp.asarray(tr.ORIENT_LENGTH))  # half x = 0.7 along the path
    qpos = jnp.zeros(19).at[0].set(-0.7 + 0.05).at[2].set(z).at[3].set(1.0)
    rot = jnp.eye(3)
    size = jnp.asarray(env.sim.mj_model.geom_size, jnp.float32)
    return qpos, rot, size, box


def _fall_ref(env: BoxClimbEnv, qpos, rot, size, box) -> float:
    """The env's fall-rule reference for this trunk pose (``terminations.fall_reference``)."""
    r, half = size[env.ids.trunk_geom, 0], size[env.ids.trunk_geom, 1]
    return float(term.fall_reference(qpos[:2], rot[:2, 0], r, half, box,
                                     env.cfg.fall_reference))


@pytest.mark.parametrize("reference, expect", [("terrain", 0.45), ("footprint", 0.0),
                                               ("floor", 0.0)])
def test_fall_reference_at_the_box_edge(reference, expect) -> None:
    env = BoxClimbEnv(EnvConfig(fall_reference=reference))
    qpos, rot, size, box = _straddling(env, 0.45, 0.55)
    # trunk capsule: radius 0.075, half-length 0.1 -> ends at x = -0.65 +- 0.175: the rear end
    # (-0.825) lies before the near face (-0.7), the front end (-0.475) over the box.
    ref = _fall_ref(env, qpos, rot, size, box)
    assert ref == pytest.approx(expect)
    # trunk 0.55 m high: 0.10 m over the box top (< 0.12 m: 'terrain' calls it a fall), 0.55 m
    # over the floor under its rear end ('footprint': no fall)
    assert (0.55 - ref < env.cfg.fall_height) == (reference == "terrain")


def test_footprint_reference_is_the_box_top_when_the_trunk_is_on_it() -> None:
    env = BoxClimbEnv(EnvConfig(fall_reference="footprint"))
    qpos, rot, size, box = _straddling(env, 0.3, 0.4)
    qpos = qpos.at[0].set(0.0)  # centred on the box: both ends over its top
    assert _fall_ref(env, qpos, rot, size, box) == pytest.approx(0.3)
    # yawed by 90 degrees the capsule lies across the 0.8 m side: still on top
    rot90 = jnp.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert _fall_ref(env, qpos, rot90, size, box) == pytest.approx(0.3)


@pytest.mark.parametrize("case, expect", [
    # tilt, z, floor, box, finite, success, step: fell, box_fail, terminated, timeout, done
    ((0.5, 0.30, False, False, True, False, 10), (0, 0, 0, 0, 0)),  # walking
    ((1.2, 0.30, False, False, True, False, 10), (1, 0, 1, 0, 1)),  # tilted past 1 rad
    ((0.1, 0.11, False, False, True, False, 10), (1, 0, 1, 0, 1)),  # trunk 0.11 m < 0.12 m
    ((0.1, 0.30, True, False, True, False, 10), (1, 0, 1, 0, 1)),  # trunk on the floor
    ((0.1, 0.30, False, True, True, False, 10), (0, 0, 0, 0, 0)),  # box contact: penalty only
    ((0.1, 0.30, False, False, False, False, 10), (0, 0, 1, 0, 1)),  # non-finite physics
    ((0.1, 0.30, False, False, True, False, 20), (0, 0, 0, 1, 1)),  # time-out: truncation
    ((0.1, 0.30, False, False, True, True, 20), (0, 0, 0, 0, 1)),  # success at the limit
    ((1.2, 0.30, False, False, True, False, 20), (1, 0, 1, 0, 1)),  # a fall is not a time-out
    # the documented boundaries (tilt > 1 rad, trunk < 0.12 m): 2 mrad / 1 mm either side
    ((0.998, 0.30, False, False, True, False, 10), (0, 0, 0, 0, 0)),
    ((1.002, 0.30, False, False, True, False, 10), (1, 0, 1, 0, 1)),
    ((0.1, 0.121, False, False, True, False, 10), (0, 0, 0, 0, 0)),
    ((0.1, 0.119, False, False, True, False, 10), (1, 0, 1, 0, 1)),
])
def test_episode_ends_by_hand(case, expect) -> None:
    tilt, z, floor, box, finite, success, step = case
    g = jnp.array([jnp.sin(tilt), 0.0, -jnp.cos(tilt)])  # projected gravity tilted by `tilt`
    b = lambda v: jnp.asarray(v)
    e = term.episode_ends(g, b(z), b(0.0), b(floor), b(box), b(finite), b(success), b(step),
                          b(20), EnvConfig())
    got = tuple(int(bool(x)) for x in (e.fell, e.box_fail, e.terminated, e.timeout, e.done))
    assert got == expect
    if box:  # with terminate_on_box_contact the same contact ends the episode
        e = term.episode_ends(g, b(z), b(0.0), b(floor), b(box), b(finite), b(success),
                              b(step), b(20), EnvConfig(terminate_on_box_contact=True))
        assert bool(e.box_fail) and bool(e.terminated) and bool(e.done)


def test_config_rejects_bad_semantics_values() -> None:
    with pytest.raises(ValueError, match="fall_reference"):
        EnvConfig(fall_reference="ceiling")
    for name in ("dr_scale", "penalty_scale"):
        for bad in (-0.1, 1.5, float("nan")):
            with pytest.raises(ValueError, match=name):
                EnvConfig(**{name: bad})


def test_forced_scales_override_the_variant() -> None:
    """dr_rp at level 0 has DR and RP scale 0; forcing them gives the forced values, and a
    forced DR scale 0 under 'none' gives the nominal robot."""
    keys = jax.random.split(jax.random.PRNGKey(3), 8)
    env = BoxClimbEnv(EnvConfig(dr_scale=1.0, penalty_scale=0.5))  # default variant dr_rp
    s = jax.vmap(env.reset)(keys)
    np.testing.assert_array_equal(np.asarray(s.episode.dr_scale), 1.0)
    np.testing.assert_array_equal(np.asarray(s.episode.penalty_scale), 0.5)
    assert np.ptp(np.asarray(s.pd.motor_strength)) > 0.2  # Table V: 0.5-1.5 at scale 1
    cur = dataclasses.replace(EnvConfig().curriculum, variant="none")
    nominal = BoxClimbEnv(EnvConfig(curriculum=cur, dr_scale=0.0))
    s0 = jax.vmap(nominal.reset)(keys)
    np.testing.assert_array_equal(np.asarray(s0.episode.dr_scale), 0.0)
    np.testing.assert_array_equal(np.asarray(s0.episode.penalty_scale), 1.0)  # 'none': full RP
    np.testing.assert_allclose(np.asarray(s0.pd.motor_strength), 1.0)


def test_breakdown_summary_scales_penalties_and_counts_the_clip() -> None:
    """Two env-steps: terms at penalty scale 1 sum to tracking 0.02, torque -0.01 and
    action rate -0.03 (totals 0.02 and -0.04 over the two steps)."""
    zeros = {f"term/{k}": 0.0 for k in tc.term_names()}
    sums = dict(zeros, **{"term/tracking": 0.02, "term/torque": -0.01, "term/action_rate": -0.03})
    sums.update({"episode/done": 1.0, "episode/fall": 1.0, "episode/box_contact": 0.0,
                 "episode/timeout": 0.0, "episode/success": 0.0, "episode/waypoints": 0.0})
    # per-scale totals the rollout would sum (raw and clipped), hand-set for s = 0 and 1
    sums["raw"] = np.array([0.02, 0.02 - 0.04])
    sums["clipped"] = np.array([0.02, 0.015])
    sums["clip_steps"] = np.array([0.0, 1.0])
    rows = summarize(sums, (0.0, 1.0), env_steps=2, dt=0.02)
    assert rows[0]["terms"]["torque"] == 0.0 and rows[0]["terms"]["tracking"] == 0.01
    assert rows[1]["terms"]["torque"] == pytest.approx(-0.005)
    assert rows[1]["terms"]["action_rate"] == pytest.approx(-0.015)
    # shares: |0.01| + |-0.005| + |-0.015| = 0.03
    assert rows[1]["shares"]["tracking"] == pytest.approx(1 / 3)
    assert rows[1]["shares"]["action_rate"] == pytest.approx(-0.5)
    assert rows[1]["raw_total"] == pytest.approx(-0.01) and rows[1]["clipped_steps"] == 0.5
    assert rows[1]["mean_episode_s"] == pytest.approx(0.04) and rows[1]["fall_per_episode"] == 1


def test_tracking_term_without_dt_and_every_penalty_still_with_it() -> None:
    """tracking_times_dt off (the default): the eq. 3 term counts per step, the Table III rows
    stay x dt; on, the tracking term is x dt too."""
    x = _inputs(lin_vel_world=jnp.array([1.0, 0.0, 0.0]), torque=jnp.full(12, 10.0),
                goal_reached=jnp.asarray(1.0))
    assert not tc.RewardConfig().tracking_times_dt
    with_dt, terms_dt = rw.compute_rewards(x, tc.RewardConfig(tracking_times_dt=True),
                                           jnp.asarray(1.0))
    no_dt, terms = rw.compute_rewards(x, tc.RewardConfig(), jnp.asarray(1.0))
    assert float(terms_dt["tracking"]) == pytest.approx(0.6 * 0.02)  # min(1.0, v_t 0.6) x dt
    assert float(terms["tracking"]) == pytest.approx(0.6)
    assert float(terms["torque"]) == pytest.approx(-2e-4 * 0.02 * 1200.0, rel=1e-5)
    assert float(terms["goal_reached"]) == pytest.approx(60 * 0.02)
    # totals: 0.6 + 1.2 - 0.0048 vs 0.012 + 1.2 - 0.0048
    assert float(no_dt) == pytest.approx(1.7952, rel=1e-5)
    assert float(with_dt) == pytest.approx(1.2072, rel=1e-5)
