"""KL and entropy helpers of gcmfa.inference.elbo against NumPyro's kl_divergence and scipy."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import numpyro.distributions as dist  # noqa: E402
import pytest  # noqa: E402
from numpyro.distributions.kl import kl_divergence  # noqa: E402
from scipy import stats  # noqa: E402

from gcmfa.inference import elbo as E  # noqa: E402

RNG = np.random.default_rng(0)


def _spd(p, rng):
    a = rng.normal(size=(p, p))
    return a @ a.T + 0.5 * np.eye(p)


def test_kl_gamma_matches_numpyro():
    a, b, a0, b0 = (RNG.uniform(0.3, 20.0, size=50) for _ in range(4))
    ours = E.kl_gamma(a, b, a0, b0)
    ref = kl_divergence(dist.Gamma(a, b), dist.Gamma(a0, b0))
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-12)
    assert np.all(np.asarray(ours) >= 0)
    np.testing.assert_allclose(E.kl_gamma(a, b, a, b), 0.0, atol=1e-12)


@pytest.mark.parametrize("mask", [None, np.array([True, False, True, True, False])])
def test_kl_dirichlet_matches_numpyro_on_the_active_simplex(mask):
    alpha, alpha0 = RNG.uniform(0.2, 30.0, size=5), RNG.uniform(0.2, 5.0, size=5)
    ours = E.kl_dirichlet(jnp.asarray(alpha), jnp.asarray(alpha0), None if mask is None else mask)
    sel = slice(None) if mask is None else mask
    ref = kl_divergence(dist.Dirichlet(alpha[sel]), dist.Dirichlet(alpha0[sel]))
    np.testing.assert_allclose(ours, ref, rtol=1e-10)


def test_masked_logdet_and_entropy_match_scipy():
    cov = np.stack([_spd(4, RNG) for _ in range(3)])
    mask = np.array([True, False, True, True])
    sub = cov[:, mask][:, :, mask]
    np.testing.assert_allclose(E.masked_logdet(cov, mask), np.linalg.slogdet(sub)[1], rtol=1e-12)
    ent = E.gaussian_entropy(E.masked_logdet(cov, mask), 3.0)
    ref = [stats.multivariate_normal(np.zeros(3), c).entropy() for c in sub]
    np.testing.assert_allclose(ent, ref, rtol=1e-12)


def test_kl_gaussian_diag_prior_matches_numpyro():
    mask = np.array([True, True, False, True])
    mean = RNG.normal(size=(2, 4))
    cov = np.stack([_spd(4, RNG) for _ in range(2)])
    m0, prec = RNG.normal(size=4), RNG.uniform(0.1, 3.0, size=4)
    ours = E.kl_gaussian_diag_prior(mean, cov, m0, prec, mask)
    q = dist.MultivariateNormal(mean[:, mask], cov[:, mask][:, :, mask])
    p = dist.MultivariateNormal(m0[mask], np.diag(1.0 / prec[mask]))
    np.testing.assert_allclose(ours, kl_divergence(q, p), rtol=1e-10)
