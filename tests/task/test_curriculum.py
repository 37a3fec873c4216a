"""Tests of the per-environment curriculum (paper section III.G, eqs. 4 and 5)."""

from __future__ import annotations

import itertools
import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from parkour.physics import config as pc
from parkour.physics import terrain as tr
from parkour.task import config as tc
from parkour.task import curriculum as cur
from parkour.task.config import CurriculumConfig


# --- a batch of envs' curriculum state (test helper around cur.update_on_done) ----------------
@struct.dataclass
class CurriculumState:
    """Curriculum state of a batch of environments (a JAX pytree)."""

    level: jax.Array  # int32 [num_envs], in 0 .. top_level

    def beta(self, cfg: CurriculumConfig) -> jax.Array:
        return cur.beta_of(self.level, cfg)


def init_state(num_envs: int) -> CurriculumState:
    return CurriculumState(level=jnp.zeros((num_envs,), jnp.int32))


def update_state(state, done, waypoints_reached, progress, path_length, truncated, v_target,
                 at_max_height, cfg):
    level, promoted, demoted = cur.update_on_done(state.level, done, waypoints_reached, progress,
                                                  path_length, truncated, v_target,
                                                  at_max_height, cfg)
    return state.replace(level=level), promoted, demoted

CFG = CurriculumConfig()
TOP = 200  # independent of the code: the paper's step of 1/200 means levels 0..200
PATH_LENGTH = 10.0
# 0.9 * 10 is 9.0 exactly in float64 and (after rounding) in float32, so d = 9.0 is the
# boundary case d == 0.9 D for both the Python reference and the float32 implementation.
D_VALUES = {"below": 4.0, "equal": 9.0, "above": 9.5}


def reference_update(
    level: int, w: int, d: float, big_d: float, t: bool, v_t: float, at_max: bool
) -> tuple[int, bool, bool]:
    """Plain-Python statement of the paper's rule, written independently of the module."""
    if not (v_t > 0 and at_max):
        return level, False, False
    if w == 3 or (d > 0.9 * big_d and not t):
        return min(level + 1, TOP), True, False
    if w < 3 and d < 0.9 * big_d:
        return max(level - 1, 0), False, True
    return level, False, False


CASES = list(
    itertools.product(
        range(4),  # waypoints reached
        D_VALUES,  # progress relative to 0.9 D
        (False, True),  # truncated
        (0.0, 0.5),  # target speed
        (True, False),  # placed at the current max height (False: random height)
    )
)

_update_jit = jax.jit(cur.update_level, static_argnames="cfg")


@pytest.mark.parametrize(("w", "d_case", "truncated", "v_t", "at_max"), CASES)
def test_truth_table_scalar(w: int, d_case: str, truncated: bool, v_t: float, at_max: bool) -> None:
    d = D_VALUES[d_case]
    level = 100
    expected = reference_update(level, w, d, PATH_LENGTH, truncated, v_t, at_max)
    new_level, promoted, demoted = _update_jit(
        level, w, d, PATH_LENGTH, truncated, v_t, at_max, cfg=CFG
    )
    assert (int(new_level), bool(promoted), bool(demoted)) == expected
    assert new_level.dtype == jnp.int32
    assert not (bool(promoted) and bool(demoted))


def test_truth_table_named_cases() -> None:
    """Spot checks of the rule as the brief states it, independent of the reference above."""
    f = partial(
        _update_jit, 100, path_length=PATH_LENGTH, v_target=1.0, at_max_height=True, cfg=CFG
    )
    # w = 3: promotion whatever d and t are.
    assert int(f(3, 0.0, truncated=True)[0]) == 101
    # w < 3, d < 0.9 D: demotion even if truncated.
    assert int(f(1, 4.0, truncated=True)[0]) == 99
    # w < 3, d > 0.9 D, truncated: no change; not truncated: promotion.
    assert int(f(2, 9.5, truncated=True)[0]) == 100
    assert int(f(2, 9.5, truncated=False)[0]) == 101
    # d == 0.9 D exactly: neither (strict inequalities).
    for t in (False, True):
        lvl, p, s = f(0, 9.0, truncated=t)
        assert (int(lvl), bool(p), bool(s)) == (100, False, False)


def test_truth_table_vmapped_batch() -> None:
    rng = np.random.default_rng(0)
    levels = rng.integers(0, TOP + 1, size=len(CASES))
    levels[:8] = 0  # include the clipped ends
    levels[8:16] = TOP
    w = np.array([c[0] for c in CASES], np.int32)
    d = np.array([D_VALUES[c[1]] for c in CASES], np.float32)
    big_d = np.full(len(CASES), PATH_LENGTH, np.float32)
    t = np.array([c[2] for c in CASES])
    v = np.array([c[3] for c in CASES], np.float32)
    at_max = np.array([c[4] for c in CASES])
    expected = [
        reference_update(int(lv), *case_args)
        for lv, case_args in zip(
            levels,
            [(c[0], D_VALUES[c[1]], PATH_LENGTH, c[2], c[3], c[4]) for c in CASES],
            strict=True,
        )
    ]
    fn = jax.jit(jax.vmap(partial(cur.update_level, cfg=CFG)))
    new_level, promoted, demoted = fn(levels.astype(np.int32), w, d, big_d, t, v, at_max)
    assert new_level.shape == (len(CASES),)
    np.testing.assert_array_equal(np.asarray(new_level), [e[0] for e in expected])
    np.testing.assert_array_equal(np.asarray(promoted), [e[1] for e in expected])
    np.testing.assert_array_equal(np.asarray(demoted), [e[2] for e in expected])
    # Elementwise broadcasting without vmap gives the same answer.
    direct = cur.update_level(levels, w, d, big_d, t, v, at_max, CFG)
    for a, b in zip(direct, (new_level, promoted, demoted), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_clipping_at_bottom_and_top() -> None:
    up = _update_jit(TOP, 3, 10.0, PATH_LENGTH, False, 1.0, True, cfg=CFG)
    assert (int(up[0]), bool(up[1]), bool(up[2])) == (TOP, True, False)
    down = _update_jit(0, 0, 0.0, PATH_LENGTH, False, 1.0, True, cfg=CFG)
    assert (int(down[0]), bool(down[1]), bool(down[2])) == (0, False, True)
    # One level per update, from either neighbour of the ends.
    assert int(_update_jit(TOP - 1, 3, 0.0, PATH_LENGTH, False, 1.0, True, cfg=CFG)[0]) == TOP
    assert int(_update_jit(1, 0, 0.0, PATH_LENGTH, False, 1.0, True, cfg=CFG)[0]) == 0
    # A small config clips at its own top.
    small = CurriculumConfig(num_levels=5)
    assert int(_update_jit(5, 3, 0.0, PATH_LENGTH, False, 1.0, True, cfg=small)[0]) == 5
    assert float(cur.beta_of(7, small)) == 1.0
    assert float(cur.beta_of(-3, small)) == 0.0


def test_update_on_done_masks_unfinished_envs() -> None:
    level = jnp.array([5, 5, 5, 5], jnp.int32)
    done = jnp.array([True, False, True, False])
    w = jnp.array([3, 3, 0, 0])
    d = jnp.array([0.0, 0.0, 1.0, 1.0])
    new_level, promoted, demoted = cur.update_on_done(
        level, done, w, d, PATH_LENGTH, False, 1.0, True, CFG
    )
    np.testing.assert_array_equal(np.asarray(new_level), [6, 5, 4, 5])
    np.testing.assert_array_equal(np.asarray(promoted), [True, False, False, False])
    np.testing.assert_array_equal(np.asarray(demoted), [False, False, True, False])


def test_state_init_and_update() -> None:
    state = init_state(6)
    assert state.level.shape == (6,)
    assert state.level.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(state.level), np.zeros(6))
    np.testing.assert_array_equal(np.asarray(state.beta(CFG)), np.zeros(6))
    step = jax.jit(update_state, static_argnames="cfg")
    done = jnp.array([True, True, False, True, True, True])
    w = jnp.array([3, 3, 3, 3, 0, 3])
    v = jnp.array([1.0, 1.0, 1.0, 0.0, 1.0, 1.0])
    at_max = jnp.array([True, True, True, True, True, False])
    state, promoted, demoted = step(state, done, w, 0.0, PATH_LENGTH, False, v, at_max, cfg=CFG)
    assert isinstance(state, CurriculumState)
    np.testing.assert_array_equal(np.asarray(state.level), [1, 1, 0, 0, 0, 0])
    assert int(promoted.sum()) == 2
    assert int(demoted.sum()) == 1  # env 4: a demotion at level 0, clipped
    assert len(jax.tree.leaves(state)) == 1


# --------------------------------------------------------------------------------------------
# Level spacing
# --------------------------------------------------------------------------------------------


def test_default_levels_linear_step_1_over_200() -> None:
    values = np.asarray(cur.level_values(CFG))
    assert values.shape == (201,)
    assert values[0] == 0.0
    assert values[-1] == 1.0
    assert np.all(np.diff(values) > 0)
    np.testing.assert_allclose(np.diff(values), 1.0 / 200.0, atol=1e-6)
    # Exactly the float32 roundings of i / 200 (so level 20 is float32(0.1), level 140 is 0.7).
    np.testing.assert_array_equal(values, (np.arange(201) / 200.0).astype(np.float32))
    assert float(cur.beta_of(1, CFG)) == pytest.approx(0.005)
    assert float(cur.beta_of(100, CFG)) == 0.5
    assert CFG.top_level == 200


@pytest.mark.parametrize("n", [1, 10, 50])
def test_level_count_follows_num_levels(n: int) -> None:
    values = np.asarray(cur.level_values(CurriculumConfig(num_levels=n)))
    assert values.shape == (n + 1,)
    np.testing.assert_allclose(np.diff(values), 1.0 / n, atol=1e-6)


@pytest.mark.parametrize(
    ("spacing", "param", "formula"),
    [
        ("power", 2.0, lambda x: x**2),
        ("power", 0.5, lambda x: np.sqrt(x)),
        ("log", 10.0, lambda x: np.log(1 + 10 * x) / np.log(11.0)),
        ("log", 1.0, lambda x: np.log(1 + x) / np.log(2.0)),
    ],
)
def test_nonlinear_spacing(spacing: str, param: float, formula) -> None:
    cfg = CurriculumConfig(spacing=spacing, spacing_param=param)
    values = np.asarray(cur.level_values(cfg))
    x = np.arange(201) / 200.0
    assert values.shape == (201,)
    assert values[0] == 0.0 and values[-1] == 1.0
    assert np.all(np.diff(values) > 0)
    np.testing.assert_allclose(values, formula(x), atol=1e-6)
    assert np.max(np.abs(values - x)) > 0.05  # genuinely differs from linear
    # The update still moves one level index, whatever the beta spacing.
    new_level = cur.update_level(10, 3, 0.0, PATH_LENGTH, False, 1.0, True, cfg)[0]
    assert int(new_level) == 11
    assert float(cur.beta_of(new_level, cfg)) == pytest.approx(formula(11 / 200), abs=1e-6)


def test_invalid_config_rejected() -> None:
    with pytest.raises(ValueError, match="spacing"):
        CurriculumConfig(spacing="cubic")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        CurriculumConfig(num_levels=0)
    with pytest.raises(ValueError):
        CurriculumConfig(spacing="power", spacing_param=0.0)
    with pytest.raises(ValueError, match="dr_rp"):
        CurriculumConfig(variant="full")


# --------------------------------------------------------------------------------------------
# Terrain height, variants, DR range
# --------------------------------------------------------------------------------------------


def test_max_box_height() -> None:
    terrain = pc.TerrainConfig()
    h = np.asarray(tr.max_box_height(jnp.array([0.0, 0.5, 1.0]), terrain))
    np.testing.assert_allclose(h, [0.02, 0.235, 0.45], atol=1e-7)
    assert float(tr.max_box_height(cur.beta_of(TOP, CFG), terrain)) == pytest.approx(0.45)


EXPECTED_SCALES = {
    # variant: (dr at beta 0, 0.5, 1), (penalty at beta 0, 0.5, 1)
    "none": ((1.0, 1.0, 1.0), (1.0, 1.0, 1.0)),
    "dr": ((0.0, 0.5, 1.0), (1.0, 1.0, 1.0)),
    "rp": ((1.0, 1.0, 1.0), (0.0, 0.5, 1.0)),
    "dr_rp": ((0.0, 0.5, 1.0), (0.0, 0.5, 1.0)),
}


@pytest.mark.parametrize("variant", sorted(EXPECTED_SCALES))
def test_variant_scales(variant: str) -> None:
    assert variant in tc.VARIANTS
    betas = jnp.array([0.0, 0.5, 1.0])
    want_dr, want_rp = EXPECTED_SCALES[variant]
    np.testing.assert_array_equal(np.asarray(cur.dr_scale(betas, variant)), want_dr)
    np.testing.assert_array_equal(np.asarray(cur.penalty_scale(betas, variant)), want_rp)
    spec = tc.get_variant(variant)
    assert spec.name == variant
    assert (spec.scales_dr, spec.scales_rp) == (want_dr[0] == 0.0, want_rp[0] == 0.0)
    # Scalars and specs work too, and inside jit.
    jit_dr = jax.jit(cur.dr_scale, static_argnums=1)
    jit_rp = jax.jit(cur.penalty_scale, static_argnums=1)
    assert float(jit_dr(0.25, spec)) == (0.25 if want_dr[0] == 0.0 else 1.0)
    assert float(jit_rp(0.25, spec)) == (0.25 if want_rp[0] == 0.0 else 1.0)


def test_variants_tuple() -> None:
    assert tc.VARIANTS == ("none", "dr", "rp", "dr_rp")


def test_unknown_variant_lists_valid_names() -> None:
    with pytest.raises(ValueError) as err:
        tc.get_variant("dr+rp")
    msg = str(err.value)
    assert "dr+rp" in msg
    for name in ("none", "dr", "rp", "dr_rp"):
        assert repr(name) in msg


def test_scaled_range() -> None:
    lo, hi = cur.scaled_range(0.0, 2.0, jnp.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(np.asarray(lo), [1.0, 0.5, 0.0])
    np.testing.assert_allclose(np.asarray(hi), [1.0, 1.5, 2.0])


# --------------------------------------------------------------------------------------------
# Integration: many episodes in a batch of simulated envs
# --------------------------------------------------------------------------------------------


def test_simulated_batch_over_many_episodes() -> None:
    num_episodes = 300
    groups = {
        "success": slice(0, 4),  # w = 3 every episode, at max height, v_t > 0
        "fail": slice(4, 8),  # succeed for 50 episodes, then w < 3 and d small
        "random_height": slice(8, 12),  # start at 100, mixed outcomes, random-height box
        "zero_speed": slice(12, 16),  # start at 100, mixed outcomes, v_t = 0
        "mixed": slice(16, 32),  # random outcomes and random done mask
    }
    n = 32
    rng = np.random.default_rng(1)
    shape = (num_episodes, n)
    done = np.ones(shape, bool)
    w = np.full(shape, 3, np.int32)
    d = np.full(shape, 9.8, np.float32)
    t = np.zeros(shape, bool)
    v = np.full(shape, 0.8, np.float32)
    at_max = np.ones(shape, bool)

    w[50:, groups["fail"]] = rng.integers(0, 3, size=(num_episodes - 50, 4))
    d[50:, groups["fail"]] = 1.5
    t[50:, groups["fail"]] = rng.random((num_episodes - 50, 4)) < 0.5
    gated = slice(8, 16)  # random_height and zero_speed: odd episodes fail, even ones succeed
    w[1::2, gated] = 0
    d[1::2, gated] = 1.5
    at_max[:, groups["random_height"]] = False
    v[:, groups["zero_speed"]] = 0.0
    init = init_state(n)
    init = init.replace(level=init.level.at[gated].set(100))

    m = groups["mixed"]
    done[:, m] = rng.random((num_episodes, 16)) < 0.7
    w[:, m] = rng.integers(0, 4, size=(num_episodes, 16))
    d[:, m] = rng.choice([2.0, 9.0, 9.5], size=(num_episodes, 16))
    t[:, m] = rng.random((num_episodes, 16)) < 0.5
    v[:, m] = rng.choice([0.0, 0.5], size=(num_episodes, 16), p=[0.2, 0.8])
    at_max[:, m] = rng.random((num_episodes, 16)) < 0.8

    def body(state, xs):
        dn, wi, di, ti, vi, ai = xs
        state, promoted, demoted = update_state(state, dn, wi, di, PATH_LENGTH, ti, vi, ai, CFG)
        return state, (state.level, promoted, demoted)

    final, (history, promoted, demoted) = jax.jit(lambda s, xs: jax.lax.scan(body, s, xs))(
        init, (done, w, d, t, v, at_max)
    )
    history = np.asarray(history)

    # Successful envs climb one level per episode and saturate at the top.
    np.testing.assert_array_equal(
        history[:, groups["success"]].T, [np.minimum(np.arange(1, 301), TOP)] * 4
    )
    # Failing envs climb to 50, then fall back one per episode down to 0 and stay there.
    fail_expected = np.concatenate([np.arange(1, 51), np.maximum(49 - np.arange(250), 0)])
    np.testing.assert_array_equal(history[:, groups["fail"]].T, [fail_expected] * 4)
    # Random-height and zero-speed episodes never move the level.
    assert np.all(history[:, gated] == 100)
    assert not np.any(np.asarray(promoted)[:, gated]) and not np.any(np.asarray(demoted)[:, gated])

    # Mixed envs match the plain-Python reference episode by episode.
    ref = np.zeros(n, int)
    for k in range(num_episodes):
        for e in range(m.start, m.stop):
            if done[k, e]:
                ref[e], _, _ = reference_update(
                    int(ref[e]),
                    int(w[k, e]),
                    float(d[k, e]),
                    PATH_LENGTH,
                    bool(t[k, e]),
                    float(v[k, e]),
                    bool(at_max[k, e]),
                )
        np.testing.assert_array_equal(history[k, m], ref[m])
    assert history[:, m].max() > 3  # the mixed envs did move
    assert np.all((history >= 0) & (history <= TOP))
    np.testing.assert_array_equal(np.asarray(final.level), history[-1])


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------


def test_metrics_small_batch() -> None:
    levels = jnp.array([0, 20, 100, 200, 199], jnp.int32)  # beta 0, .1, .5, 1, .995
    promoted = jnp.array([True, False, True, False, False])
    demoted = jnp.array([False, True, False, False, False])
    metrics = jax.jit(cur.curriculum_metrics, static_argnames="cfg")(
        levels, promoted, demoted, cfg=CFG
    )
    mean = (0.0 + 0.1 + 0.5 + 1.0 + 0.995) / 5
    assert float(metrics["curriculum/beta_mean"]) == pytest.approx(mean, abs=1e-6)
    assert float(metrics["curriculum/beta_min"]) == 0.0
    assert float(metrics["curriculum/beta_max"]) == 1.0
    assert int(metrics["curriculum/promotions"]) == 2
    assert int(metrics["curriculum/demotions"]) == 1
    np.testing.assert_array_equal(
        np.asarray(metrics["curriculum/level_hist"]), [1, 1, 0, 0, 0, 1, 0, 0, 0, 2]
    )
    assert "curriculum/max_box_height_mean" not in metrics  # the terrain owns box heights


def test_metrics_histogram_bin_edges() -> None:
    # Levels exactly on every edge k/10: one per bin, and beta = 1 joins the last bin.
    levels = jnp.arange(0, 201, 20, dtype=jnp.int32)
    metrics = cur.curriculum_metrics(levels, jnp.zeros(11, bool), jnp.zeros(11, bool), CFG)
    np.testing.assert_array_equal(np.asarray(metrics["curriculum/level_hist"]), [1] * 9 + [2])
    assert int(np.asarray(metrics["curriculum/level_hist"]).sum()) == 11
    # Just below an edge stays in the lower bin.
    hist = np.asarray(cur.beta_histogram(cur.beta_of(jnp.array([19, 39, 199]), CFG)))
    np.testing.assert_array_equal(hist, [1, 1, 0, 0, 0, 0, 0, 0, 0, 1])
    assert not math.isnan(float(metrics["curriculum/beta_mean"]))


def test_episode_diagnostics_by_hand() -> None:
    """The curriculum diagnostics of four finished episodes and one running one: demotion
    causes, a promoted episode that touched the box, the gate, and the height bins (edges 2,
    5, 10, 15, 25, 45 cm; a box exactly at an edge belongs to the bin above it)."""
    from parkour.task import metrics as mt

    b = lambda *v: jnp.asarray(v, bool)
    out = mt.episode_diagnostics(
        done=b(1, 1, 1, 1, 0), success=b(0, 1, 0, 0, 0), fell=b(1, 0, 0, 0, 0),
        box_fail=b(0, 0, 0, 1, 0), timeout=b(0, 0, 1, 0, 0), promoted=b(0, 1, 0, 0, 0),
        demoted=b(1, 0, 1, 1, 0), touched=b(0, 1, 0, 1, 1),
        height=jnp.asarray([0.03, 0.10, 0.1499, 0.45, 0.2]), gated=b(1, 1, 1, 0, 1))
    o = {k: np.asarray(v).tolist() for k, v in out.items()}
    assert o["curriculum/gated"] == [1, 1, 1, 0, 0]  # env 4 is still running
    assert o["curriculum/demoted_fall"] == [1, 0, 0, 0, 0]
    assert o["curriculum/demoted_timeout"] == [0, 0, 1, 0, 0]
    assert o["curriculum/demoted_box"] == [0, 0, 0, 1, 0]
    assert o["curriculum/promoted_touched"] == [0, 1, 0, 0, 0]
    assert o["episode/touched"] == [0, 1, 0, 1, 0]
    assert o["by_height/2-5cm/done"] == [1, 0, 0, 0, 0]
    assert o["by_height/10-15cm/done"] == [0, 1, 1, 0, 0]
    assert o["by_height/10-15cm/success"] == [0, 1, 0, 0, 0]
    assert o["by_height/25-45cm/done"] == [0, 0, 0, 1, 0]
    assert o["by_height/15-25cm/done"] == [0, 0, 0, 0, 0]


def test_touched_episodes_do_not_promote_when_switched_off() -> None:
    """``promote_touched=False``: I AND NOT c. A touched episode that would promote (all
    waypoints, or d > 0.9 D without time-out) keeps its level; one that would demote still
    demotes; untouched episodes and the default config follow eq. 4 / 5 as written."""
    gated = CurriculumConfig(promote_touched=False)
    # (w, d, t, touched) -> expected (level change) with the switch off; level 10, gate open
    cases = [((3, 9.5, False, True), 0), ((3, 9.5, False, False), +1),
             ((2, 9.5, False, True), 0), ((2, 9.5, False, False), +1),
             ((1, 4.0, False, True), -1), ((1, 4.0, True, True), -1),
             ((2, 9.0, True, True), 0)]
    for (w, d, t, c), change in cases:
        new, promoted, demoted = cur.update_level(10, w, d, PATH_LENGTH, t, 1.0, True, gated,
                                                  touched=c)
        assert int(new) == 10 + change, (w, d, t, c)
        assert bool(promoted) == (change > 0) and bool(demoted) == (change < 0)
        # the paper's rule ignores the touch
        ref = reference_update(10, w, d, PATH_LENGTH, t, 1.0, True)[0]
        assert int(cur.update_level(10, w, d, PATH_LENGTH, t, 1.0, True, CFG, touched=c)[0]) == ref
