"""Table IV height-map noise and the target-speed draw as distributions: each test draws
N samples from the project's own sampling function and compares them with the law the paper
(or the documented choice) states, by a Kolmogorov-Smirnov or binomial test at a stated level.

Power, stated per test: the sample sizes are chosen so that a 5 % error in a half range
(U(-1.05 a, 1.05 a) instead of U(-a, a): KS distance 0.024) or a 20 % error in a probability is
detected with probability > 0.999, while the right law passes with probability 0.999."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from parkour.physics.terrain import ORIENT_WIDTH, make_box
from parkour.task import commands as cmd
from parkour.task import config as tc
from parkour.task import observations as ob

N = 20_000
ALPHA = 1e-3  # the right law fails a test with this probability
# KS critical distance at ALPHA for N samples: 1.95 / sqrt(N) = 0.0138 < 0.024 (a 5 % range error)
KS_CRIT = stats.kstwo.ppf(1 - ALPHA, N)


def _uniform_ks(x: np.ndarray, a: float) -> float:
    """KS distance of the samples ``x`` from U(-a, a)."""
    return float(stats.kstest(np.ravel(x), stats.uniform(-a, 2 * a).cdf).statistic)


def _keys(seed: int, n: int = N) -> jax.Array:
    return jax.random.split(jax.random.PRNGKey(seed), n)


def test_ks_level_detects_a_five_percent_range_error() -> None:
    """The test's own power, on numbers: the critical distance lies below the KS distance of a
    5 % wider range, and a 5 % wider sample fails where the right one passes."""
    assert KS_CRIT < 0.05 / 2.1  # sup |F_{1.05a} - F_a| = 1 - (2.05 / 2.1) = 0.0238
    rng = np.random.default_rng(0)
    assert _uniform_ks(rng.uniform(-1.0, 1.0, N), 1.0) < KS_CRIT
    assert _uniform_ks(rng.uniform(-1.05, 1.05, N), 1.0) > KS_CRIT


def test_episode_map_offsets_are_uniform_in_their_table_iv_ranges() -> None:
    """xy offset U(-0.02, 0.02) per axis, z offset U(-0.005, 0.005) m, drawn per episode,
    independent of each other."""
    cfg = tc.NoiseConfig()
    e = jax.vmap(lambda k: ob.sample_episode_noise(k, cfg))(_keys(1))
    xy, z = np.asarray(e.map_xy_offset), np.asarray(e.map_z_offset)
    assert xy.shape == (N, 2) and z.shape == (N,)
    for axis in range(2):
        assert _uniform_ks(xy[:, axis], 0.02) < KS_CRIT, axis
    assert _uniform_ks(z, 0.005) < KS_CRIT
    # independence: |r| of independent samples exceeds 4 / sqrt(N) with p ~ 6e-5
    for u, v in ((xy[:, 0], xy[:, 1]), (xy[:, 0], z)):
        assert abs(np.corrcoef(u, v)[0, 1]) < 4 / np.sqrt(N)
    off = jax.vmap(lambda k: ob.sample_episode_noise(k, tc.NoiseConfig(enabled=False)))(_keys(1))
    assert not np.asarray(off.map_xy_offset).any() and not np.asarray(off.map_z_offset).any()


def _map_only(cfg: tc.NoiseConfig, n: int, seed: int, offsets: jax.Array) -> np.ndarray:
    """noisy_height_map of a flat zero map at ``offsets`` [M, 2], no episode offset: [n, M]."""
    zero = ob.EpisodeNoise(jnp.zeros(2), jnp.zeros(()))
    clean = jnp.zeros(offsets.shape[0])
    return np.asarray(jax.vmap(lambda k: ob.noisy_height_map(k, clean, offsets, zero, cfg))(
        _keys(seed, n)))


def test_map_tilt_is_uniform_roll_and_pitch_of_table_iv() -> None:
    """z = tan(pitch) x - tan(roll) y at a point 1 m ahead and one 1 m to the left: pitch and
    roll each U(-0.005, 0.005) rad, drawn every step, independent."""
    cfg = tc.NoiseConfig(map_z_std=0.0, outlier_prob=0.0)
    z = _map_only(cfg, N, 2, jnp.array([[1.0, 0.0], [0.0, 1.0]]))
    pitch, roll = np.arctan(z[:, 0]), -np.arctan(z[:, 1])
    assert _uniform_ks(pitch, 0.005) < KS_CRIT
    assert _uniform_ks(roll, 0.005) < KS_CRIT
    assert abs(np.corrcoef(pitch, roll)[0, 1]) < 4 / np.sqrt(N)


def test_map_outliers_have_their_rate_and_range() -> None:
    """1 % of the points per step are outliers (binomial, 4 sigma: a 20 % rate error is 8.9
    sigma off), each adding U(-0.2, 0.2) m; every other point is exactly the clean value."""
    cfg = tc.NoiseConfig(map_z_std=0.0, map_tilt_roll=0.0, map_tilt_pitch=0.0)
    z = _map_only(cfg, 250, 3, jnp.zeros((784, 2))).ravel()  # 196,000 points
    hits = z != 0.0
    n, p = z.size, cfg.outlier_prob
    sigma = np.sqrt(n * p * (1 - p))
    assert abs(hits.sum() - n * p) < 4 * sigma
    assert 0.2 * n * p > 8 * sigma  # the stated power
    assert _uniform_ks(z[hits], 0.2) < stats.kstwo.ppf(1 - ALPHA, int(hits.sum()))


def test_target_speed_is_uniform_with_a_stand_still_share() -> None:
    """v_t = 0 with probability 0.05 (binomial, 4 sigma: a 20 % error is 6.5 sigma off), else
    U(0.4, 1.0) m/s."""
    box = make_box(jnp.asarray(0.2), jnp.asarray(1.4), jnp.asarray(0.8), jnp.asarray(ORIENT_WIDTH))
    cfg = tc.CommandConfig()
    v = np.asarray(jax.vmap(lambda k: cmd.sample_commands(k, box, cfg).v_target)(_keys(4)))
    still = v == 0.0
    sigma = np.sqrt(N * cfg.stand_prob * (1 - cfg.stand_prob))
    assert abs(still.sum() - N * cfg.stand_prob) < 4 * sigma
    assert 0.2 * N * cfg.stand_prob > 6 * sigma
    moving = v[~still]
    ks = stats.kstest(moving, stats.uniform(0.4, 0.6).cdf).statistic
    assert ks < stats.kstwo.ppf(1 - ALPHA, moving.size)
    assert moving.min() >= 0.4 and moving.max() <= 1.0


@pytest.mark.parametrize("prob", [0.0, 1.0])
def test_stand_still_share_at_its_ends(prob: float) -> None:
    box = make_box(jnp.asarray(0.2), jnp.asarray(1.4), jnp.asarray(0.8), jnp.asarray(ORIENT_WIDTH))
    cfg = tc.CommandConfig(stand_prob=prob)
    v = np.asarray(jax.vmap(lambda k: cmd.sample_commands(k, box, cfg).v_target)(_keys(5, 2000)))
    assert ((v == 0.0).mean()) == prob
