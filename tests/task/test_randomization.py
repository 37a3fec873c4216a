"""Statistical and exactness tests of parkour.task.randomization (Table V domain randomization).

Expected values are written out from Table V / the nominal model (not read back from the module),
and sample statistics are compared with those of a uniform distribution on the expected interval.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from parkour.task.randomization import (
    NUM_JOINTS,
    DRConfig,
    DRSample,
    Factor,
    InitSample,
    NominalParams,
    Range,
    apply_push,
    as_scale,
    check_compatible,
    delay_action,
    maybe_push,
    push_probability,
    push_velocity,
    sample_dr,
    sample_initial_state,
    sample_push,
    scaled_factor,
    scaled_range,
)


def _batch_scale(keys, s):
    """[N] curriculum levels for N keys (a scalar ``s`` is broadcast)."""
    return jnp.broadcast_to(as_scale(s), (keys.shape[0],))


def sample_dr_batch(keys, cfg, nominal, s):
    """``sample_dr`` vmapped over ``keys`` [N] and ``s`` ([] or [N]) (the env's per-env use)."""
    return jax.vmap(lambda k, si: sample_dr(k, cfg, nominal, si))(keys, _batch_scale(keys, s))


def sample_initial_state_batch(keys, cfg, nominal, s):
    """``sample_initial_state`` vmapped over ``keys`` [N] and ``s`` ([] or [N])."""
    fn = lambda k, si: sample_initial_state(k, cfg, nominal, si)
    return jax.vmap(fn)(keys, _batch_scale(keys, s))

N = 20_000
CFG = DRConfig()
# A fixed test pose (hip 0, thigh 0.9, calf -1.8 on every leg), independent of the Go2 default.
NOM = NominalParams(q_nom=(0.0, 0.9, -1.8) * 4)
F32 = np.float32


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------


def _keys(seed: int, n: int = N) -> jax.Array:
    return jax.random.split(jax.random.key(seed), n)


_dr_batch = jax.jit(lambda keys, s: sample_dr_batch(keys, CFG, NOM, s))
_init_batch = jax.jit(lambda keys, s: sample_initial_state_batch(keys, CFG, NOM, s))


@pytest.fixture(scope="module")
def dr_half() -> DRSample:
    return jax.device_get(_dr_batch(_keys(1), jnp.full((N,), 0.5)))


@pytest.fixture(scope="module")
def dr_full() -> DRSample:
    return jax.device_get(_dr_batch(_keys(2), jnp.full((N,), 1.0)))


def assert_uniform(x: np.ndarray, lo: float, hi: float) -> None:
    """x (any shape, all i.i.d.) looks like U(lo, hi): support, coverage, mean and variance."""
    x = np.asarray(x, np.float64).ravel()
    n = x.size
    w = hi - lo
    eps = 1e-6 * max(1.0, abs(lo), abs(hi))  # float32 rounding of the interval ends
    assert x.min() >= lo - eps, (x.min(), lo)
    assert x.max() <= hi + eps, (x.max(), hi)
    # P(no sample within t*w of an end) = (1 - t)^n ~ exp(-n t): with t = 20/n this is e^-20.
    edge = 20.0 * w / n + eps
    assert x.min() <= lo + edge, (x.min(), lo, edge)
    assert x.max() >= hi - edge, (x.max(), hi, edge)
    # Mean: sd = w / sqrt(12 n). Variance: sd of the sample variance of U is ~0.0745 w^2/sqrt(n).
    assert abs(x.mean() - 0.5 * (lo + hi)) <= 6.0 * w / math.sqrt(12.0 * n) + eps
    assert abs(x.var() - w * w / 12.0) <= 6.0 * 0.0745 * w * w / math.sqrt(n) + eps


def assert_rate(flags: np.ndarray, p: float, sigmas: float = 5.0) -> None:
    """Empirical frequency of boolean flags matches probability p (binomial sd)."""
    flags = np.asarray(flags).ravel()
    n = flags.size
    sd = math.sqrt(p * (1.0 - p) / n)
    assert abs(flags.mean() - p) <= sigmas * sd + 1e-12, (flags.mean(), p, sd)


# Table V ranges: field -> (lo, hi), written out independently of DRConfig.
TABLE_RANGES = {
    "motor_strength": (0.5, 1.5),
    "kp_factor": (0.8, 1.2),
    "kd_factor": (0.8, 1.2),
    "asymmetry": (0.98, 1.02),
    "joint_offset": (-0.02, 0.02),
    "trunk_mass_delta": (-2.0, 2.0),
    "com_offset": (-0.01, 0.01),
    "foot_radius": (0.018, 0.026),
    "joint_damping": (0.0, 0.1),
    "joint_armature": (0.005, 0.015),
    "joint_frictionloss": (0.0, 0.4),
    "trunk_radius": (0.05, 0.1),
    "trunk_half_length": (0.05, 0.15),
}
EXPECTED_SHAPE = {
    "motor_strength": (12,),
    "kp_factor": (12,),
    "kd_factor": (12,),
    "asymmetry": (12,),
    "joint_offset": (12,),
    "trunk_mass_delta": (),
    "com_offset": (3,),
    "foot_radius": (4,),
    "joint_damping": (12,),
    "joint_armature": (12,),
    "joint_stiffness": (12,),
    "joint_frictionloss": (12,),
    "foot_friction": (3,),
    "solref": (2,),
    "impratio": (),
    "gravity": (3,),
    "trunk_radius": (),
    "trunk_half_length": (),
    "lidar_radius": (),
    "delay_prob": (),
    "push_scale": (),
}

# Value at curriculum 0: range midpoints and nominal values (Table V + nominal model).
LEVEL0 = {
    "motor_strength": 1.0,
    "kp_factor": 1.0,
    "kd_factor": 1.0,
    "asymmetry": 1.0,
    "joint_offset": 0.0,
    "trunk_mass_delta": 0.0,
    "com_offset": 0.0,
    "foot_radius": 0.022,
    "joint_damping": 0.05,
    "joint_armature": 0.01,
    "joint_stiffness": 0.0,
    "joint_frictionloss": 0.2,
    "foot_friction": [0.8, 0.02, 0.01],
    "solref": [0.02, 1.0],
    "impratio": 1.0,
    "gravity": [0.0, 0.0, -9.81],
    "trunk_radius": 0.075,
    "trunk_half_length": 0.1,
    "lidar_radius": 0.03,
    "delay_prob": 0.0,
    "push_scale": 0.0,
}


def _assert_level0(sample: DRSample, batch: int) -> None:
    for name, value in LEVEL0.items():
        got = np.asarray(getattr(sample, name))
        want = np.broadcast_to(F32(value), (batch, *EXPECTED_SHAPE[name]))
        np.testing.assert_array_equal(got, want, err_msg=name)


# ------------------------------------------------------------------------------------------
# primitives
# ------------------------------------------------------------------------------------------


def test_scaled_range_primitive() -> None:
    r = Range(-3.0, 7.0)  # mid 2, width 10
    np.testing.assert_array_equal(scaled_range(jax.random.key(0), r, 0.0, (1000,)), F32(2.0))
    assert_uniform(scaled_range(jax.random.key(1), r, 0.3, (N,)), 2.0 - 1.5, 2.0 + 1.5)
    assert_uniform(scaled_range(jax.random.key(2), r, 1.0, (N,)), -3.0, 7.0)


def test_scaled_factor_primitive() -> None:
    nominal = jnp.array([2.0, -4.0])
    x = np.asarray(scaled_factor(jax.random.key(0), nominal, Factor(0.25), 0.0, (1000, 2)))
    np.testing.assert_array_equal(x, np.broadcast_to(F32([2.0, -4.0]), (1000, 2)))
    x = np.asarray(scaled_factor(jax.random.key(1), nominal, 0.25, 0.8, (N, 2)))
    assert_uniform(x[:, 0], 2.0 * 0.8, 2.0 * 1.2)
    assert_uniform(x[:, 1], -4.0 * 1.2, -4.0 * 0.8)
    assert scaled_factor(jax.random.key(2), nominal, Factor(0.1), 1.0).shape == (2,)


def test_range_and_factor_bounds() -> None:
    assert Range(0.5, 1.5).bounds(0.5) == (0.75, 1.25)
    assert Range.symmetric(0.7) == Range(-0.7, 0.7)
    assert Factor(0.6).bounds(0.5) == pytest.approx((0.7, 1.3))


# ------------------------------------------------------------------------------------------
# curriculum level 0 and disabled DR
# ------------------------------------------------------------------------------------------


def test_level0_is_exactly_midpoint_and_nominal() -> None:
    sample = _dr_batch(_keys(0, 500), jnp.zeros(500))
    for name, shape in EXPECTED_SHAPE.items():
        assert getattr(sample, name).shape == (500, *shape), name
    _assert_level0(sample, 500)


def test_disabled_is_level0_at_full_scale() -> None:
    cfg = DRConfig(enabled=False)
    sample = sample_dr_batch(_keys(3, 200), cfg, NOM, 1.0)
    _assert_level0(sample, 200)
    init = sample_initial_state_batch(_keys(4, 200), cfg, NOM, 1.0)
    q_nom = F32([0.0, 0.9, -1.8] * 4)
    np.testing.assert_array_equal(init.joint_pos, np.broadcast_to(q_nom, (200, 12)))
    for name in ("joint_vel", "lin_vel", "ang_vel", "roll", "pitch", "yaw"):
        np.testing.assert_array_equal(getattr(init, name), 0.0, err_msg=name)
    v = jnp.array([0.3, -0.2, 0.1])
    for i in range(20):
        new, pushed = maybe_push(jax.random.key(i), v, cfg, 1.0, 4.0)  # p = 1
        np.testing.assert_array_equal(new, v)
        assert not bool(pushed)
        np.testing.assert_array_equal(push_velocity(jax.random.key(i), v, cfg, 1.0), v)


def test_level0_pushes_and_delay_are_zero() -> None:
    v = jnp.array([0.4, -0.3, 0.2])
    keys = _keys(5, 2000)
    new, pushed = jax.vmap(lambda k: maybe_push(k, v, CFG, 0.0, 4.0))(keys)  # p_time = 1
    assert not bool(pushed.any())
    np.testing.assert_array_equal(new, np.broadcast_to(np.asarray(v), (2000, 3)))
    push_v, additive = jax.vmap(lambda k: sample_push(k, CFG, 0.0))(keys)
    np.testing.assert_array_equal(push_v, 0.0)
    # push_velocity is the raw formula: additive keeps the velocity, replace sets it to v = 0.
    out = jax.vmap(lambda k: push_velocity(k, v, CFG, 0.0))(keys)
    want = np.where(np.asarray(additive)[:, None], np.asarray(v)[None], 0.0)
    np.testing.assert_array_equal(out, want)
    a, prev = jnp.ones(12), jnp.zeros(12)
    applied = jax.vmap(lambda k: delay_action(k, a, prev, 0.0))(keys)
    np.testing.assert_array_equal(applied, 1.0)


# ------------------------------------------------------------------------------------------
# ranges and factors at s = 0.5 and s = 1
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(TABLE_RANGES))
def test_half_scale_ranges(dr_half: DRSample, name: str) -> None:
    lo, hi = TABLE_RANGES[name]
    mid, quarter = 0.5 * (lo + hi), 0.25 * (hi - lo)
    assert_uniform(getattr(dr_half, name), mid - quarter, mid + quarter)


@pytest.mark.parametrize("name", sorted(TABLE_RANGES))
def test_full_scale_ranges(dr_full: DRSample, name: str) -> None:
    lo, hi = TABLE_RANGES[name]
    assert_uniform(getattr(dr_full, name), lo, hi)


@pytest.mark.parametrize("s", [0.5, 1.0])
def test_factor_parameters(dr_half: DRSample, dr_full: DRSample, s: float) -> None:
    d = dr_half if s == 0.5 else dr_full
    # lidar radius 0.03 m, factor 0.5
    assert_uniform(d.lidar_radius, 0.03 * (1 - 0.5 * s), 0.03 * (1 + 0.5 * s))
    # gravity z -9.81, factor 0.1; gravity xy +-0.5 m/s^2 (nominal 0)
    assert_uniform(d.gravity[:, 2], -9.81 * (1 + 0.1 * s), -9.81 * (1 - 0.1 * s))
    assert_uniform(d.gravity[:, :2], -0.5 * s, 0.5 * s)
    # contact solref: timeconst 0.02 * U(1 -+ 0.5 s), dampratio 1.0 * U(1 -+ 0.6 s)
    assert_uniform(d.solref[:, 0], 0.02 * (1 - 0.5 * s), 0.02 * (1 + 0.5 * s))
    assert_uniform(d.solref[:, 1], 1 - 0.6 * s, 1 + 0.6 * s)
    # torsional / rolling friction: nominal * U(1 -+ s)
    assert_uniform(d.foot_friction[:, 1], 0.02 * (1 - s), 0.02 * (1 + s))
    assert_uniform(d.foot_friction[:, 2], 0.01 * (1 - s), 0.01 * (1 + s))


def test_tangential_friction_clamp(dr_half: DRSample, dr_full: DRSample) -> None:
    # s = 0.5: factor in U(0.5, 1.5), clamp at 0.05 inactive.
    assert_uniform(dr_half.foot_friction[:, 0], 0.4, 1.2)
    # s = 1: factor in U(0, 2) clamped to >= 0.05 -> P(clamped) = 0.05 / 2.
    mu = np.asarray(dr_full.foot_friction[:, 0])
    floor = F32(0.8) * F32(0.05)
    assert mu.min() == pytest.approx(floor, rel=1e-6)
    clamped = np.isclose(mu, floor, rtol=1e-6, atol=0)
    assert_rate(clamped, 0.025)
    assert_uniform(mu[~clamped], 0.8 * 0.05, 1.6)
    assert mu.max() <= 1.6 + 1e-6


def test_impratio_clamp(dr_half: DRSample, dr_full: DRSample) -> None:
    assert_uniform(dr_half.impratio, 0.5, 1.5)
    imp = np.asarray(dr_full.impratio)
    clamped = imp == F32(0.1)
    assert_rate(clamped, 0.1 / 2.0)
    assert imp.min() == F32(0.1)
    assert_uniform(imp[~clamped], 0.1, 2.0)


def test_independent_per_joint_and_per_parameter(dr_full: DRSample) -> None:
    corr = np.corrcoef(np.asarray(dr_full.motor_strength).T)  # [12, 12]
    off_diag = corr[~np.eye(NUM_JOINTS, dtype=bool)]
    assert np.abs(off_diag).max() < 0.04  # sd of a null correlation is 1/sqrt(N) ~ 0.007
    pairs = [("kp_factor", "kd_factor"), ("joint_damping", "joint_armature")]
    for a, b in pairs:
        c = np.corrcoef(
            np.asarray(getattr(dr_full, a))[:, 0], np.asarray(getattr(dr_full, b))[:, 0]
        )
        assert abs(c[0, 1]) < 0.04, (a, b)
    feet = np.corrcoef(np.asarray(dr_full.foot_radius).T)
    assert np.abs(feet[~np.eye(4, dtype=bool)]).max() < 0.04


# ------------------------------------------------------------------------------------------
# per-environment curriculum levels
# ------------------------------------------------------------------------------------------


def test_per_env_scale_in_one_vmapped_call() -> None:
    levels = np.array([0.0, 0.2, 0.5, 1.0], np.float32)
    per = 10_000
    s = np.repeat(levels, per)
    d = jax.device_get(_dr_batch(_keys(6, s.size), jnp.asarray(s)))
    for i, lvl in enumerate(levels):
        rows = slice(i * per, (i + 1) * per)
        lvl = float(lvl)
        if lvl == 0.0:
            np.testing.assert_array_equal(d.motor_strength[rows], 1.0)
            np.testing.assert_array_equal(d.trunk_mass_delta[rows], 0.0)
            np.testing.assert_array_equal(d.lidar_radius[rows], F32(0.03))
        else:
            assert_uniform(d.motor_strength[rows], 1.0 - 0.5 * lvl, 1.0 + 0.5 * lvl)
            assert_uniform(d.trunk_mass_delta[rows], -2.0 * lvl, 2.0 * lvl)
            assert_uniform(d.lidar_radius[rows], 0.03 * (1 - 0.5 * lvl), 0.03 * (1 + 0.5 * lvl))
        np.testing.assert_allclose(d.delay_prob[rows], 0.05 * lvl, rtol=1e-6)
        np.testing.assert_array_equal(d.push_scale[rows], F32(lvl))


# ------------------------------------------------------------------------------------------
# action delay
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("s", [0.5, 1.0])
def test_delay_frequency(s: float) -> None:
    n = 100_000
    p = sample_dr(jax.random.key(7), CFG, NOM, s).delay_prob
    assert float(p) == pytest.approx(0.05 * s, rel=1e-6)
    a, prev = jnp.arange(1.0, 13.0), -jnp.arange(1.0, 13.0)
    out = np.asarray(jax.vmap(lambda k: delay_action(k, a, prev, p))(_keys(8, n)))
    delayed = out[:, 0] < 0
    # the whole vector is delayed together: each row is exactly a or exactly prev
    np.testing.assert_array_equal(
        out[delayed], np.broadcast_to(-np.arange(1.0, 13.0), out[delayed].shape)
    )
    np.testing.assert_array_equal(
        out[~delayed], np.broadcast_to(np.arange(1.0, 13.0), out[~delayed].shape)
    )
    assert_rate(delayed, 0.05 * s)


def test_delay_extremes() -> None:
    a, prev = jnp.full(12, 0.7), jnp.full(12, -0.3)
    for i in range(50):
        np.testing.assert_array_equal(delay_action(jax.random.key(i), a, prev, 1.0), prev)
        np.testing.assert_array_equal(delay_action(jax.random.key(i), a, prev, 0.0), a)


def test_no_delay_when_delay_steps_zero() -> None:
    cfg = DRConfig(action_delay_steps=0)
    assert float(sample_dr(jax.random.key(0), cfg, NOM, 1.0).delay_prob) == 0.0


# ------------------------------------------------------------------------------------------
# pushes
# ------------------------------------------------------------------------------------------


def test_push_velocity_range_and_mode_rate() -> None:
    keys = _keys(9)
    for s in (0.5, 1.0):
        v, additive = jax.vmap(lambda k, s=s: sample_push(k, CFG, s))(keys)
        for axis in range(3):
            assert_uniform(np.asarray(v)[:, axis], -0.7 * s, 0.7 * s)
        assert_rate(np.asarray(additive), 0.5)


def test_push_additive_and_replace_exact() -> None:
    s = 0.8
    cur = np.array([0.5, -0.25, 0.125], np.float32)
    seen = {True: 0, False: 0}
    for i in range(16):
        key = jax.random.key(100 + i)
        # independent computation of the same draws (documented key use of sample_push)
        k_vel, k_mode = jax.random.split(key)
        u = np.asarray(jax.random.uniform(k_vel, (3,)), np.float64)
        v_ref = -0.7 * s + 1.4 * s * u  # U(-0.7 s, 0.7 s)
        add_ref = bool(np.asarray(jax.random.uniform(k_mode)) < 0.5)
        v, additive = sample_push(key, CFG, s)
        assert bool(additive) == add_ref
        np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-6)
        new = np.asarray(push_velocity(key, jnp.asarray(cur), CFG, s))
        v32 = np.asarray(v, np.float32)
        want = cur + F32(1.5) * v32 if add_ref else v32
        np.testing.assert_array_equal(new, want)
        np.testing.assert_array_equal(apply_push(jnp.asarray(cur), v, additive, 1.5), want)
        seen[add_ref] += 1
    assert seen[True] > 0 and seen[False] > 0


def test_push_frequency() -> None:
    n, dt = 200_000, 0.02
    assert push_probability(CFG, dt) == pytest.approx(0.02 / 4.0)
    cur = jnp.array([0.3, 0.0, -0.1])
    keys = _keys(10, n)
    new, pushed = jax.jit(jax.vmap(lambda k: maybe_push(k, cur, CFG, 1.0, dt)))(keys)
    new, pushed = np.asarray(new), np.asarray(pushed)
    assert_rate(pushed, 0.005)
    np.testing.assert_array_equal(
        new[~pushed], np.broadcast_to(np.asarray(cur), new[~pushed].shape)
    )
    # pushed rows are exactly push_velocity with the second half of the key split
    idx = np.flatnonzero(pushed)[:20]
    for i in idx:
        k_push = jax.random.split(keys[i])[1]
        # jit (fused) vs eager arithmetic may differ in the last float32 bit
        np.testing.assert_allclose(new[i], push_velocity(k_push, cur, CFG, 1.0), atol=1e-6)


def test_push_interval_config() -> None:
    cfg = DRConfig(push_interval_s=1.0)
    _, pushed = jax.vmap(lambda k: maybe_push(k, jnp.zeros(3), cfg, 0.5, 0.02))(_keys(11, 50_000))
    assert_rate(np.asarray(pushed), 0.02)
    _, pushed = jax.vmap(
        lambda k: maybe_push(k, jnp.zeros(3), DRConfig(push_enabled=False), 1.0, 4.0)
    )(_keys(12, 100))
    assert not bool(pushed.any())


# ------------------------------------------------------------------------------------------
# initial state
# ------------------------------------------------------------------------------------------


def test_initial_state_level0() -> None:
    init = sample_initial_state(jax.random.key(0), CFG, NOM, 0.0)
    assert isinstance(init, InitSample)
    np.testing.assert_array_equal(init.joint_pos, F32([0.0, 0.9, -1.8] * 4))
    for name in ("joint_vel", "lin_vel", "ang_vel", "roll", "pitch", "yaw"):
        np.testing.assert_array_equal(getattr(init, name), 0.0, err_msg=name)


@pytest.mark.parametrize("s", [0.5, 1.0])
def test_initial_state_ranges(s: float) -> None:
    init = jax.device_get(_init_batch(_keys(13), jnp.full((N,), s)))
    assert init.joint_pos.shape == (N, 12) and init.lin_vel.shape == (N, 3)
    assert init.yaw.shape == (N,)
    assert_uniform(init.yaw, -3.14 * s, 3.14 * s)
    assert_uniform(init.roll, -0.15 * s, 0.15 * s)
    assert_uniform(init.pitch, -0.15 * s, 0.15 * s)
    assert_uniform(init.joint_vel, -0.5 * s, 0.5 * s)
    assert_uniform(init.lin_vel, -0.5 * s, 0.5 * s)
    assert_uniform(init.ang_vel, -0.5 * s, 0.5 * s)
    q = np.asarray(init.joint_pos, np.float64)
    # hips: q_nom = 0, so only the offset U(-0.01 s, 0.01 s)
    assert_uniform(q[:, 0::3], -0.01 * s, 0.01 * s)
    # thighs: 0.9 * U(1 -+ 0.5 s) + U(-+ 0.01 s): sum of two independent uniforms
    for col, q0 in ((1, 0.9), (2, -1.8)):
        x = q[:, col::3].ravel()
        a, b = abs(q0) * 0.5 * s, 0.01 * s  # half-widths of the two uniform terms
        assert x.min() >= q0 - a - b - 1e-6 and x.max() <= q0 + a + b + 1e-6
        assert abs(x.mean() - q0) < 6 * math.sqrt((a * a + b * b) / 3 / x.size)
        assert x.var() == pytest.approx((a * a + b * b) / 3.0, rel=0.04)


# ------------------------------------------------------------------------------------------
# jit, overrides, validation
# ------------------------------------------------------------------------------------------


def test_jit_static_config_matches_eager_and_overrides() -> None:
    cfg = dataclasses.replace(CFG, motor_strength=Range(0.9, 1.1), trunk_mass_delta=Range(0, 1))
    jitted = jax.jit(sample_dr, static_argnums=(1, 2))
    a = jitted(jax.random.key(3), cfg, NOM, 0.7)
    b = sample_dr(jax.random.key(3), cfg, NOM, 0.7)
    for name in EXPECTED_SHAPE:
        # same draws; XLA fusion under jit may change the last float32 bit
        np.testing.assert_allclose(
            getattr(a, name), getattr(b, name), rtol=1e-6, atol=1e-7, err_msg=name
        )
    d = sample_dr_batch(_keys(14), cfg, NOM, 1.0)
    assert_uniform(d.motor_strength, 0.9, 1.1)
    assert_uniform(d.trunk_mass_delta, 0.0, 1.0)
    level0 = sample_dr(jax.random.key(0), cfg, NOM, 0.0)
    assert float(level0.trunk_mass_delta) == 0.5


def test_value_type_validation() -> None:
    with pytest.raises(ValueError, match="lo=1.0 > hi=0.0"):
        Range(1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        Range(float("nan"), 1.0)
    with pytest.raises(TypeError):
        Range("0", 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=">= 0"):
        Factor(-0.1)
    with pytest.raises(ValueError):
        Range.symmetric(-1.0)


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [
        ({"delay_probability": 1.5}, ValueError),
        ({"push_add_probability": -0.1}, ValueError),
        ({"action_delay_steps": 2}, ValueError),
        ({"push_interval_s": 0.0}, ValueError),
        ({"foot_radius": Range(0.0, 0.02)}, ValueError),
        ({"joint_damping": Range(-0.1, 0.1)}, ValueError),
        ({"asymmetry": Range(0.5, 2.5)}, ValueError),
        ({"solref_timeconst": Factor(1.0)}, ValueError),
        ({"min_tangential_friction_factor": 0.0}, ValueError),
        ({"min_impratio": 0.0}, ValueError),
        ({"joint_stiffness": Range(0.0, 5.0)}, ValueError),  # Table V: 0-0 (no joint springs)
        ({"motor_strength": Factor(0.5)}, TypeError),
        ({"lidar_radius": Range(0.0, 1.0)}, TypeError),
        ({"delay_probability": True}, TypeError),
        ({"enabled": 1}, TypeError),
    ],
)
def test_config_validation(kwargs: dict, error: type[Exception]) -> None:
    with pytest.raises(error):
        DRConfig(**kwargs)


def test_nominal_validation_and_compatibility() -> None:
    with pytest.raises(ValueError, match="12 entries"):
        NominalParams(q_nom=(0.0,) * 11)
    with pytest.raises(ValueError):
        NominalParams(solref=(0.0, 1.0))
    with pytest.raises(ValueError):
        NominalParams(dt=-0.02)
    assert NominalParams(q_nom=list(NOM.q_nom)) == NOM  # sequences are coerced to tuples
    with pytest.raises(ValueError, match="trunk mass"):
        check_compatible(DRConfig(trunk_mass_delta=Range(-7.0, 0.0)), NOM)
    with pytest.raises(ValueError, match="trunk mass"):
        sample_dr(jax.random.key(0), DRConfig(trunk_mass_delta=Range(-7.0, 0.0)), NOM, 0.5)


@pytest.mark.parametrize("s", [-0.1, 1.5, float("nan")])
def test_scale_validation(s: float) -> None:
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        sample_dr(jax.random.key(0), CFG, NOM, s)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        sample_initial_state(jax.random.key(0), CFG, NOM, s)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        scaled_range(jax.random.key(0), Range(0, 1), s)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        maybe_push(jax.random.key(0), jnp.zeros(3), CFG, s, 0.02)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        sample_dr_batch(_keys(0, 4), CFG, NOM, jnp.array([0.0, 0.5, s, 1.0]))


def test_probability_and_dt_validation() -> None:
    with pytest.raises(ValueError):
        delay_action(jax.random.key(0), jnp.zeros(12), jnp.zeros(12), 1.2)
    with pytest.raises(ValueError, match="dt"):
        maybe_push(jax.random.key(0), jnp.zeros(3), CFG, 0.5, 0.0)
    with pytest.raises(ValueError, match="dt"):
        maybe_push(jax.random.key(0), jnp.zeros(3), CFG, 0.5, 5.0)


def test_motor_strength_per_robot_is_one_multiplier_for_all_motors():
    per_robot = dataclasses.replace(CFG, motor_strength_per_joint=False)
    keys = _keys(21, 400)
    ms = np.asarray(sample_dr_batch(keys, per_robot, NOM, 1.0).motor_strength)  # [400, 12]
    assert ms.shape == (400, 12)
    np.testing.assert_array_equal(ms, np.repeat(ms[:, :1], 12, axis=1))  # one value per robot
    assert 0.5 <= ms.min() and ms.max() <= 1.5 and ms[:, 0].std() > 0.25  # U(0.5, 1.5): 0.289
    # the draw is the scalar range sample of the same stream: at s = 0 the midpoint 1.0
    np.testing.assert_array_equal(
        np.asarray(sample_dr_batch(keys[:3], per_robot, NOM, 0.0).motor_strength), 1.0)
    per_joint = np.asarray(sample_dr_batch(keys, CFG, NOM, 1.0).motor_strength)
    assert np.all(per_joint.std(axis=1) > 0)  # the default: 12 independent multipliers
