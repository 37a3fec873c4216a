"""GAE against hand-computed values (terminal and time-out steps) and a naive reference."""

import numpy as np
import pytest

from parkour.ppo.losses import gae

GAMMA, LAM = 0.9, 0.5  # gamma * lambda = 0.45


def _batch():
    # Two envs (columns), T = 4 steps (rows).
    # env 0: terminated at t=1, timed out at t=2, still running at t=3.
    # env 1: no episode end; only the last reward is non-zero.
    rewards = np.array([[1.0, 0.0], [0.0, 0.0], [2.0, 0.0], [1.0, 1.0]], np.float32)
    values = np.array([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]], np.float32)
    # V(final_obs_t): t=0 -> V(obs_1) = 2 (not done); t=1 -> 10 (terminated, must be ignored);
    # t=2 -> 5 = V of the truncated state (NOT V(obs_3) = 4, which is the new episode);
    # t=3 -> 6 (bootstrap of the rollout end).
    next_values = np.array([[2.0, 0.0], [10.0, 0.0], [5.0, 0.0], [6.0, 1.0]], np.float32)
    dones = np.array([[0, 0], [1, 0], [1, 0], [0, 0]], np.float32)
    truncs = np.array([[0, 0], [0, 0], [1, 0], [0, 0]], np.float32)
    return rewards, values, next_values, dones, truncs


def test_gae_hand_computed():
    adv, ret = gae(*_batch(), GAMMA, LAM)
    # env 0, delta_t = r_t + 0.9 (1 - term_t) V_{t+1} - V_t:
    #   d3 = 1 + 0.9*6 - 4 = 2.4
    #   d2 = 2 + 0.9*5 - 3 = 3.5          (time-out: bootstraps on V(final_obs) = 5)
    #   d1 = 0 + 0     - 2 = -2.0         (termination: no bootstrap)
    #   d0 = 1 + 0.9*2 - 1 = 1.8
    # A_t = d_t + 0.45 (1 - done_t) A_{t+1}:
    #   A3 = 2.4; A2 = 3.5 (done cuts); A1 = -2.0 (done cuts); A0 = 1.8 + 0.45*(-2) = 0.9
    # returns = A + V = [1.9, 0.0, 6.5, 6.4]
    # env 1: d3 = 1 + 0.9*1 - 0 = 1.9, others 0; A2 = 0.45*1.9 = 0.855,
    #   A1 = 0.45*0.855 = 0.38475, A0 = 0.45*0.38475 = 0.1731375; returns = A (V = 0)
    expected_adv = np.array(
        [[0.9, 0.1731375], [-2.0, 0.38475], [3.5, 0.855], [2.4, 1.9]], np.float32
    )
    expected_ret = np.array([[1.9, 0.1731375], [0.0, 0.38475], [6.5, 0.855], [6.4, 1.9]])
    np.testing.assert_allclose(np.asarray(adv), expected_adv, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(ret), expected_ret, rtol=1e-6, atol=1e-6)


def test_timeout_differs_from_termination():
    rewards, values, next_values, dones, truncs = _batch()
    truncs = truncs.copy()
    truncs[2, 0] = 0.0  # make the time-out at t=2 a termination
    adv, _ = gae(rewards, values, next_values, dones, truncs, GAMMA, LAM)
    # d2 = 2 - 3 = -1 and A2 = -1 (done still cuts); the rest of env 0 is unchanged
    np.testing.assert_allclose(np.asarray(adv)[:, 0], [0.9, -2.0, -1.0, 2.4], rtol=1e-6)


def _naive_gae(r, v, nv, d, tr, gamma, lam):
    t_len, b = r.shape
    adv = np.zeros((t_len, b))
    for j in range(b):
        running = 0.0
        for t in reversed(range(t_len)):
            terminated = d[t, j] and not tr[t, j]
            nxt = 0.0 if terminated else nv[t, j]
            delta = r[t, j] + gamma * nxt - v[t, j]
            running = delta + (0.0 if d[t, j] else gamma * lam * running)
            adv[t, j] = running
    return adv


@pytest.mark.parametrize("seed", [0, 1])
def test_gae_matches_naive_loop(seed):
    rng = np.random.default_rng(seed)
    t_len, b = 12, 5
    r = rng.normal(size=(t_len, b)).astype(np.float32)
    v = rng.normal(size=(t_len, b)).astype(np.float32)
    nv = rng.normal(size=(t_len, b)).astype(np.float32)
    d = (rng.random((t_len, b)) < 0.25).astype(np.float32)
    tr = d * (rng.random((t_len, b)) < 0.5)
    adv, ret = gae(r, v, nv, d, tr, 0.99, 0.8)
    ref = _naive_gae(r, v, nv, d, tr, 0.99, 0.8)
    np.testing.assert_allclose(np.asarray(adv), ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ret), ref + v, rtol=1e-5, atol=1e-5)
