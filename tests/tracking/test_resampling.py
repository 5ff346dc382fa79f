"""Resamplers are unbiased; log-weights are normalised in log space; the survival-rate bisection."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcmfa.tracking.filters import resampling

jax.config.update("jax_enable_x64", True)


@pytest.mark.parametrize("name", ["systematic", "stratified", "multinomial"])
def test_resampler_is_unbiased(name):
    """E[(1/M) sum_j f(x_{idx_j})] = sum_i w_i f(x_i), averaged over many keys."""
    resample = resampling.get_resampler(name)
    rng = np.random.default_rng(0)
    n, m, reps = 20, 50, 4000
    w = rng.gamma(0.5, size=n)
    w = jnp.asarray(w / w.sum())
    f = jnp.asarray(np.sin(np.arange(n)) + 0.1 * np.arange(n))
    keys = jax.random.split(jax.random.PRNGKey(1), reps)
    idx = jax.vmap(lambda k: resample(k, w, m))(keys)
    assert idx.shape == (reps, m) and idx.dtype == jnp.int32
    assert int(idx.min()) >= 0 and int(idx.max()) < n
    estimates = f[idx].mean(axis=1)
    exact = float(jnp.sum(w * f))
    se = float(estimates.std()) / np.sqrt(reps)
    assert abs(float(estimates.mean()) - exact) < 5 * se + 1e-9
    # the counts too: E[count_i] = M w_i for every i
    counts = jax.vmap(lambda i: jnp.bincount(i, length=n))(idx).mean(axis=0)
    np.testing.assert_allclose(np.asarray(counts), m * np.asarray(w), atol=0.05 * m / n + 0.05)


def test_systematic_has_low_variance():
    """Systematic counts are floor or ceil of M w_i (a property multinomial lacks)."""
    w = jnp.asarray([0.1, 0.25, 0.05, 0.6])
    for k in range(20):
        idx = resampling.systematic(jax.random.PRNGKey(k), w, 40)
        counts = np.bincount(np.asarray(idx), minlength=4)
        assert np.all(np.abs(counts - 40 * np.asarray(w)) < 1.0 + 1e-9)


def test_log_weights_normalised_in_log_space():
    lw = jnp.asarray([-1e4, -1e4 - 1.0, -1e4 - 2.0, -jnp.inf])
    out = resampling.normalize_log_weights(lw)
    w = np.exp(np.asarray(out.log_weights))
    assert np.all(np.isfinite(out.log_weights[:3]))
    np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-12)
    expected = np.exp([0.0, -1.0, -2.0]) / np.exp([0.0, -1.0, -2.0]).sum()
    np.testing.assert_allclose(w[:3], expected, rtol=1e-10)
    assert w[3] == 0.0
    np.testing.assert_allclose(float(out.log_total), -1e4 + np.log(np.exp([0, -1, -2]).sum()))
    # a naive exp would give 0/0 here; ESS must still be finite and in [1, N]
    ess = float(resampling.effective_sample_size(lw))
    assert 1.0 <= ess <= 3.0
    # all-invalid weights fall back to uniform instead of NaN
    bad = resampling.normalize_log_weights(jnp.asarray([jnp.nan, -jnp.inf]))
    np.testing.assert_allclose(np.exp(np.asarray(bad.log_weights)), [0.5, 0.5])


@pytest.mark.parametrize("alpha", [0.2, 0.5, 0.8])
def test_annealing_exponent_hits_survival_rate(alpha):
    ll = jnp.asarray(np.random.default_rng(3).normal(size=500) * 300.0 - 1e4)
    beta = resampling.annealing_exponent(ll, alpha)
    ess = resampling.effective_sample_size(beta * ll)
    np.testing.assert_allclose(float(ess) / 500, alpha, rtol=1e-6)
    np.testing.assert_allclose(
        float(jnp.exp(resampling.log_survival_rate(ll, beta))), alpha, rtol=1e-6
    )
