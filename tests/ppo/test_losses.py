"""PPO loss terms, the tanh-normal distribution and advantage normalization against
hand-computed or independently computed values."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from parkour.ppo import distribution as dist
from parkour.ppo.losses import normalize_advantages, ppo_loss_terms

# ratios rho = [1.5, 0.5, 1.1, 0.9], advantages [1, 1, -1, -2], clip 0.2
RATIOS = np.array([1.5, 0.5, 1.1, 0.9], np.float32)
ADV = np.array([1.0, 1.0, -1.0, -2.0], np.float32)
V_NEW = np.array([1.0, 2.0, 3.0, 4.0], np.float32)
RETURNS = np.ones(4, np.float32)
ENTROPY = np.array([1.0, 2.0, 3.0, 4.0], np.float32)


def _terms(logp_new):
    return ppo_loss_terms(
        logp_new,
        jnp.zeros(4),
        ADV,
        V_NEW,
        RETURNS,
        ENTROPY,
        clip_eps=0.2,
        vf_coef=0.5,
        entropy_cost=0.01,
    )


def test_loss_terms_hand_computed():
    total, m = _terms(jnp.log(RATIOS))
    # clipped ratios [1.2, 0.8, 1.1, 0.9]
    # rho*A      = [1.5, 0.5, -1.1, -1.8];  clip(rho)*A = [1.2, 0.8, -1.1, -1.8]
    # min        = [1.2, 0.5, -1.1, -1.8]   sum = -1.2, mean = -0.3 -> policy loss 0.3
    # value: (V - R)^2 = [0, 1, 4, 9], mean 3.5 -> 0.5 * 0.5 * 3.5 = 0.875
    # entropy mean 2.5 -> bonus -0.01 * 2.5 = -0.025;  total = 0.3 + 0.875 - 0.025 = 1.15
    # approx_kl = mean((rho - 1) - log rho)
    #   = mean([0.5 - 0.4054651, -0.5 + 0.6931472, 0.1 - 0.0953102, -0.1 + 0.1053605])
    #   = mean([0.0945349, 0.1931472, 0.0046898, 0.0053605]) = 0.0744331
    # clip_frac: |rho - 1| > 0.2 for 1.5 and 0.5 -> 0.5
    np.testing.assert_allclose(float(m["losses/policy"]), 0.3, rtol=1e-5)
    np.testing.assert_allclose(float(m["losses/value"]), 0.875, rtol=1e-6)
    np.testing.assert_allclose(float(m["losses/entropy"]), 2.5, rtol=1e-6)
    np.testing.assert_allclose(float(total), 1.15, rtol=1e-5)
    np.testing.assert_allclose(float(m["losses/total"]), 1.15, rtol=1e-5)
    np.testing.assert_allclose(float(m["losses/approx_kl"]), 0.0744331, rtol=1e-4)
    np.testing.assert_allclose(float(m["losses/clip_frac"]), 0.5)


def test_policy_gradient_zero_where_clipped():
    grad = jax.grad(lambda lp: _terms(lp)[0])(jnp.log(RATIOS))
    # d(-mean(min(...)))/d logp_i = -A_i rho_i / 4 where the unclipped term is the min, else 0:
    #   i=0: clipped (rho 1.5 > 1.2, A > 0) -> 0
    #   i=1: rho*A = 0.5 < 0.8 -> -1 * 0.5 / 4 = -0.125
    #   i=2: in range -> -(-1) * 1.1 / 4 = 0.275
    #   i=3: in range -> -(-2) * 0.9 / 4 = 0.45
    np.testing.assert_allclose(np.asarray(grad), [0.0, -0.125, 0.275, 0.45], rtol=1e-5, atol=1e-7)


def test_normalize_advantages():
    out = normalize_advantages(jnp.array([1.0, 2.0, 3.0, 6.0]))
    # mean 3, population var (4 + 1 + 0 + 9) / 4 = 3.5, std 1.8708287
    np.testing.assert_allclose(np.asarray(out), np.array([-2, -1, 0, 3]) / 1.8708287, rtol=1e-5)


def test_split_params_softplus_scale():
    mu, sigma = dist.split_params(jnp.array([0.3, -0.2, 0.0, 2.0]), min_scale=1e-3)
    # sigma = softplus(x) + 0.001: softplus(0) = ln 2 = 0.6931472, softplus(2) = 2.1269280
    np.testing.assert_allclose(np.asarray(mu), [0.3, -0.2], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(sigma), [0.6941472, 2.1279280], rtol=1e-6)


def test_log_prob_hand_computed():
    mu, sigma = jnp.zeros(1), jnp.ones(1)
    # u = 0: log N(0; 0, 1) = -0.5 ln(2 pi) = -0.9189385; tanh'(0) = 1 -> -0.9189385
    np.testing.assert_allclose(float(dist.log_prob(mu, sigma, jnp.zeros(1))), -0.9189385, 1e-6)
    # u = 1: log N = -0.5 - 0.9189385 = -1.4189385; 1 - tanh(1)^2 = 0.4199743, ln = -0.8675618
    #   log pi = -1.4189385 + 0.8675618 = -0.5513767
    np.testing.assert_allclose(float(dist.log_prob(mu, sigma, jnp.ones(1))), -0.5513767, 1e-6)
    # two dims sum: mu = [0, 1], sigma = [1, 2], u = [0, 1]:
    #   dim 0: -0.9189385;  dim 1: z = 0, log N = -ln 2 - 0.9189385 = -1.6120857, +0.8675618
    #   total = -0.9189385 - 1.6120857 + 0.8675618 = -1.6634624
    lp = dist.log_prob(jnp.array([0.0, 1.0]), jnp.array([1.0, 2.0]), jnp.array([0.0, 1.0]))
    np.testing.assert_allclose(float(lp), -1.6634624, rtol=1e-6)
    # stable far in the tail (naive log(1 - tanh(u)^2) would be log 0)
    assert np.isfinite(float(dist.log_prob(mu, sigma, jnp.full(1, 30.0))))


def _squashed_density_grid(mu, sigma, n=200_001):
    a = np.linspace(-1 + 1e-7, 1 - 1e-7, n)
    u = np.arctanh(a)
    pdf = np.exp(-0.5 * ((u - mu) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi)) / (1 - a**2)
    return a, pdf


def test_log_prob_is_a_density_over_actions():
    mu, sigma = 0.4, 0.7
    a, _ = _squashed_density_grid(mu, sigma)
    lp = dist.log_prob(
        jnp.full((a.size, 1), mu), jnp.full((a.size, 1), sigma), jnp.asarray(np.arctanh(a))[:, None]
    )
    np.testing.assert_allclose(np.trapezoid(np.exp(np.asarray(lp, np.float64)), a), 1.0, 1e-3)


def test_entropy_estimate():
    # eps = 0, mu = 0, sigma = 1: H = 0.5 + 0.5 ln(2 pi) + ln 1 + ln(1 - tanh(0)^2) = 1.4189385
    h = dist.entropy(jnp.zeros(1), jnp.ones(1), jnp.zeros(1))
    np.testing.assert_allclose(float(h), 1.4189385, rtol=1e-6)
    # Monte-Carlo mean of the one-sample estimate vs numerical -int p log p of tanh(N(0.4, 0.7))
    mu, sigma = 0.4, 0.7
    a, pdf = _squashed_density_grid(mu, sigma)
    numeric = -np.trapezoid(pdf * np.log(np.maximum(pdf, 1e-300)), a)
    eps = jax.random.normal(jax.random.PRNGKey(0), (200_000, 1))
    mc = dist.entropy(jnp.full((200_000, 1), mu), jnp.full((200_000, 1), sigma), eps)
    np.testing.assert_allclose(float(jnp.mean(mc)), numeric, atol=5e-3)


def test_bounded_squash_hand_computed():
    # a = c tanh(u / c), c = 4: u = 2 -> 4 tanh(0.5) = 4 * 0.46211716 = 1.84846863
    np.testing.assert_allclose(float(dist.squash(jnp.asarray(2.0), 4.0)), 1.84846863, 1e-6)
    # slope 1 at the origin: a small raw sample passes through unchanged
    np.testing.assert_allclose(float(dist.squash(jnp.asarray(1e-3), 4.0)), 1e-3, 1e-6)
    # u = 2, mu = 0, sigma = 1, c = 4: log N = -2 - 0.9189385 = -2.9189385;
    #   da/du = 1 - tanh(0.5)^2 = 0.78644773, ln = -0.24022901 -> log pi = -2.6787095
    lp = dist.log_prob(jnp.zeros(1), jnp.ones(1), jnp.full(1, 2.0), 4.0)
    np.testing.assert_allclose(float(lp), -2.6787095, rtol=1e-6)
    # the bound never exceeds c, however large the raw sample
    assert float(dist.squash(jnp.asarray(1e4), 4.0)) <= 4.0


def test_bounded_log_prob_is_a_density_over_the_bounded_actions():
    c, mu, sigma = 4.0, 1.5, 2.0
    a = np.linspace(-c + 1e-6, c - 1e-6, 400_001)
    u = c * np.arctanh(a / c)
    lp = dist.log_prob(jnp.full((a.size, 1), mu), jnp.full((a.size, 1), sigma),
                       jnp.asarray(u, jnp.float32)[:, None], c)
    np.testing.assert_allclose(np.trapezoid(np.exp(np.asarray(lp, np.float64)), a), 1.0, 2e-3)
    # the entropy estimate's Monte-Carlo mean equals -int p log p over (-c, c)
    pdf = (np.exp(-0.5 * ((u - mu) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))
           / (1 - (a / c) ** 2))
    numeric = -np.trapezoid(pdf * np.log(np.maximum(pdf, 1e-300)), a)
    eps = jax.random.normal(jax.random.PRNGKey(1), (200_000, 1))
    mc = dist.entropy(jnp.full((200_000, 1), mu), jnp.full((200_000, 1), sigma), eps, c)
    np.testing.assert_allclose(float(jnp.mean(mc)), numeric, atol=5e-3)


def test_bound_one_is_the_plain_tanh_bitwise():
    u = jax.random.normal(jax.random.PRNGKey(2), (1000, 12)) * 3.0
    mu, sigma = u * 0.5, jnp.full_like(u, 0.7)
    assert np.array_equal(np.asarray(dist.squash(u)), np.asarray(jnp.tanh(u)))
    assert np.array_equal(np.asarray(dist.mode(mu)), np.asarray(jnp.tanh(mu)))
    z = (u - mu) / sigma
    old = jnp.sum(-0.5 * z**2 - jnp.log(sigma) - 0.5 * math.log(2 * math.pi)
                  - 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)
    assert np.array_equal(np.asarray(dist.log_prob(mu, sigma, u)), np.asarray(old))


def _decoupled(lp_new, lp_behav, weight_max, lp_prox=None, adv=ADV):
    n = lp_new.shape[0]
    return ppo_loss_terms(lp_new, jnp.zeros(n) if lp_prox is None else lp_prox, adv, V_NEW[:n],
                          RETURNS[:n], ENTROPY[:n], clip_eps=0.2, vf_coef=0.5,
                          entropy_cost=0.01, logp_behav=lp_behav, weight_max=weight_max)[1]


def test_the_decoupled_objective_weights_each_clipped_term_and_carries_no_weight_gradient():
    """L_policy = -mean(w * min(rho A, clip(rho) A)), w = min(pi_prox / pi_behav, c), a
    constant; here pi_prox = 1 (log 0) and log pi_behav = -log w."""
    w = jnp.array([2.0, 0.5, 1.0, 3.0])
    loss = lambda lp, lb: _decoupled(lp, lb, 10.0)["losses/policy"]
    # min terms [1.2, 0.5, -1.1, -1.8] (test above) times w = [2.4, 0.25, -1.1, -5.4]
    # sum -3.85, mean -0.9625 -> policy loss 0.9625
    np.testing.assert_allclose(float(loss(jnp.log(RATIOS), -jnp.log(w))), 0.9625, rtol=1e-5)
    # approx KL weighted too: mean(w * k3) with k3 = [0.0945349, 0.1931472, 0.0046898, 0.0053605]
    #   = (0.1890698 + 0.0965736 + 0.0046898 + 0.0160815) / 4 = 0.0766037
    np.testing.assert_allclose(float(_decoupled(jnp.log(RATIOS), -jnp.log(w), 10.0)[
        "losses/approx_kl"]), 0.0766037, rtol=1e-5)
    # the rho-gradient scales by w (i=1: -0.125 * 0.5; i=2: 0.275 * 1; i=3: 0.45 * 3; i=0: 0)
    g = jax.grad(loss)(jnp.log(RATIOS), -jnp.log(w))
    np.testing.assert_allclose(np.asarray(g), [0.0, -0.0625, 0.275, 1.35], rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(
        np.asarray(jax.grad(loss, argnums=1)(jnp.log(RATIOS), -jnp.log(w))), np.zeros(4))
    # truncated at c = 2.5: w = [2, 0.5, 1, 2.5]: [2.4, 0.25, -1.1, -4.5], mean -0.7375
    np.testing.assert_allclose(float(_decoupled(jnp.log(RATIOS), -jnp.log(w), 2.5)[
        "losses/policy"]), 0.7375, rtol=1e-5)


def test_the_decoupled_objective_survives_an_action_rare_under_pi_prox():
    """log pi_prox = -200 on pi_behav's sample: rho = e^200 overflows float32 and w = e^-200
    underflows to 0, but w rho = pi_new / pi_behav = 1: A = +1 takes the clipped branch
    (w clip(rho) A = 0), A = -1 the unclipped one (-1): policy loss 0.5, gradient [0, 0.5]."""
    lp_new, lp_behav, lp_prox = jnp.zeros(2), jnp.zeros(2), jnp.full(2, -200.0)
    adv = jnp.array([1.0, -1.0])
    m = _decoupled(lp_new, lp_behav, 2.0, lp_prox, adv)
    assert all(np.isfinite(float(v)) for v in m.values())
    np.testing.assert_allclose(float(m["losses/policy"]), 0.5, rtol=1e-6)
    g = jax.grad(lambda lp: _decoupled(lp, lp_behav, 2.0, lp_prox, adv)["losses/policy"])(lp_new)
    np.testing.assert_allclose(np.asarray(g), [0.0, 0.5], atol=1e-7)
