"""f_g->x (Eq. 7) and f_x->g (Eq. 6) against direct NumPy computations."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import multivariate_normal

from gcmfa.inference.mappings import (
    component_posterior,
    data_to_latent,
    latent_responsibilities,
    latent_to_data,
    log_density,
    reconstruct,
    with_measurement_noise,
)
from gcmfa.models.synthetic import random_params, sample_gcmfa
from gcmfa.models.types import GCMFAConfig, GCMFAParams

jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="module")
def model():
    params = random_params(jax.random.PRNGKey(3), GCMFAConfig(3, 2, 5), dtype=jnp.float64)
    x, g, s = sample_gcmfa(jax.random.PRNGKey(4), params, 200)
    return params, np.asarray(x), np.asarray(g), np.asarray(s)


def _np(params):
    return GCMFAParams(*(np.asarray(a) for a in params))


def test_latent_to_data_matches_numpy(model):
    params, _, g, _ = model
    p = _np(params)
    out = np.asarray(latent_to_data(params, jnp.asarray(g[:7])))
    for n in range(7):
        logw = np.array(
            [
                np.log(p.weights[s])
                + multivariate_normal.logpdf(g[n], p.centres[s], np.diag(p.latent_variances[s]))
                for s in range(3)
            ]
        )
        w = np.exp(logw - logw.max())
        w /= w.sum()
        local = p.means + np.einsum("sik,sk->si", p.loadings, g[n] - p.centres)
        np.testing.assert_allclose(out[n], w @ local, rtol=1e-10, atol=1e-10)


def test_exact_posterior_matches_bayes(model):
    params, x, _, _ = model
    p = _np(params)
    post = data_to_latent(params, jnp.asarray(x[:5]), method="exact")
    for n in range(5):
        logw, means, covs = [], [], []
        for s in range(3):
            lam, sig, psi = (
                p.loadings[s],
                np.diag(p.latent_variances[s]),
                np.diag(p.noise_variances),
            )
            c = lam @ sig @ lam.T + psi
            logw.append(np.log(p.weights[s]) + multivariate_normal.logpdf(x[n], p.means[s], c))
            gain = sig @ lam.T @ np.linalg.inv(c)
            means.append(p.centres[s] + gain @ (x[n] - p.means[s]))
            covs.append(sig - gain @ lam @ sig)
        w = np.exp(np.array(logw) - max(logw))
        w /= w.sum()
        mean = sum(w[s] * means[s] for s in range(3))
        cov = sum(w[s] * (covs[s] + np.outer(means[s] - mean, means[s] - mean)) for s in range(3))
        np.testing.assert_allclose(np.asarray(post.resp[n]), w, atol=1e-9)
        np.testing.assert_allclose(np.asarray(post.mean[n]), mean, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(np.asarray(post.cov[n]), cov, rtol=1e-7, atol=1e-9)


def test_log_density_is_the_dense_gaussian_mixture(model):
    """log p(x) by Woodbury equals scipy's dense D x D mixture (full latent covariances too)."""
    params, x, _, _ = model
    p = _np(params)
    rng = np.random.default_rng(0)
    a = rng.standard_normal((3, 2, 2))
    full = np.einsum("sij,skj->sik", a, a) + 0.5 * np.eye(2)
    for lat in (p.latent_variances, full):
        q = p._replace(latent_variances=lat)
        sig = [np.diag(v) if v.ndim == 1 else v for v in lat]
        logw = np.stack([
            np.log(q.weights[s]) + multivariate_normal.logpdf(
                x[:9], q.means[s], q.loadings[s] @ sig[s] @ q.loadings[s].T + np.diag(q.noise_variances))
            for s in range(3)
        ], axis=1)  # fmt: skip
        expected = np.logaddexp.reduce(logw, axis=1)
        jq = GCMFAParams(*(jnp.asarray(v) for v in q))
        np.testing.assert_allclose(np.asarray(log_density(jq, jnp.asarray(x[:9]))), expected,
                                   rtol=1e-10)  # fmt: skip
        resp = np.exp(logw - expected[:, None])
        np.testing.assert_allclose(np.asarray(component_posterior(jq, jnp.asarray(x[:9]))), resp,
                                   atol=1e-10)  # fmt: skip


def test_measurement_noise_is_the_density_of_the_noisy_points(model):
    """log p(x + eps) with eps ~ N(0, sd^2 I) is the dense mixture with sd^2 added to every
    component covariance; the fitted parameters are left as they were."""
    params, x, _, _ = model
    p = _np(params)
    sd = np.array([0.3, 0.1, 0.0, 0.2, 0.05])
    logw = np.stack([
        np.log(p.weights[s]) + multivariate_normal.logpdf(
            x[:9], p.means[s], p.loadings[s] @ np.diag(p.latent_variances[s]) @ p.loadings[s].T
            + np.diag(p.noise_variances + sd**2))
        for s in range(3)
    ], axis=1)  # fmt: skip
    noisy = with_measurement_noise(params, jnp.asarray(sd))
    np.testing.assert_allclose(np.asarray(log_density(noisy, jnp.asarray(x[:9]))),
                               np.logaddexp.reduce(logw, axis=1), rtol=1e-10)  # fmt: skip
    np.testing.assert_array_equal(np.asarray(params.noise_variances), p.noise_variances)
    same = with_measurement_noise(params, 0.0)
    np.testing.assert_array_equal(np.asarray(same.noise_variances), p.noise_variances)


def test_variational_fixed_point_and_agreement(model):
    params, x, g, s = model
    var = data_to_latent(params, jnp.asarray(x))
    ex = data_to_latent(params, jnp.asarray(x), method="exact")
    # separated components: both give the true component and nearly the same latent mean
    assert np.mean(np.asarray(var.resp).argmax(-1) == s) == 1.0
    np.testing.assert_allclose(np.asarray(var.mean), np.asarray(ex.mean), atol=1e-3)
    # the q(g) of a fixed point is N(., (sum_s q_s V_s)^-1): covariances are SPD
    assert np.all(np.linalg.eigvalsh(np.asarray(var.cov)) > 0)
    # the latent error is of the order of the posterior spread
    assert np.sqrt(np.mean((np.asarray(var.mean) - g) ** 2)) < 0.2


def test_batch_shapes_and_vmap(model):
    params, x, _, _ = model
    xb = jnp.asarray(x[:12]).reshape(3, 4, 5)
    post = data_to_latent(params, xb)
    assert post.resp.shape == (3, 4, 3) and post.mean.shape == (3, 4, 2)
    assert post.cov.shape == (3, 4, 2, 2)
    flat = data_to_latent(params, jnp.asarray(x[:12]))
    np.testing.assert_allclose(np.asarray(post.mean).reshape(12, 2), np.asarray(flat.mean))
    one = jax.vmap(lambda v: latent_to_data(params, v))(flat.mean)
    np.testing.assert_allclose(
        np.asarray(one), np.asarray(latent_to_data(params, flat.mean)), atol=1e-12
    )
    assert reconstruct(params, xb).shape == (3, 4, 5)


def test_full_latent_covariance_equals_diagonal(model):
    params, x, g, _ = model
    full = params._replace(latent_variances=jax.vmap(jnp.diag)(params.latent_variances))
    for method in ("variational", "exact"):
        a = data_to_latent(params, jnp.asarray(x[:20]), method=method)
        b = data_to_latent(full, jnp.asarray(x[:20]), method=method)
        np.testing.assert_allclose(np.asarray(a.mean), np.asarray(b.mean), atol=1e-10)
    np.testing.assert_allclose(
        np.asarray(latent_responsibilities(params, jnp.asarray(g))),
        np.asarray(latent_responsibilities(full, jnp.asarray(g))),
        atol=1e-12,
    )


def test_single_component_is_affine():
    p = random_params(jax.random.PRNGKey(0), GCMFAConfig(1, 2, 4), dtype=jnp.float64)
    g = jax.random.normal(jax.random.PRNGKey(1), (10, 2), jnp.float64)
    expected = p.means[0] + (g - p.centres[0]) @ p.loadings[0].T
    np.testing.assert_allclose(np.asarray(latent_to_data(p, g)), np.asarray(expected), atol=1e-12)


def test_unknown_method_rejected(model):
    with pytest.raises(ValueError):
        data_to_latent(model[0], jnp.asarray(model[1][:2]), method="bogus")
