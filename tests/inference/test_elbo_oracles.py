"""The bound F against independent numerical oracles (float64).

1. F equals a Monte Carlo ELBO built from NumPyro's log density of the model
   (:func:`gcmfa.models.gcmfa.gcmfa_model`) and draws from q, within 5 standard errors; so every
   constant and every KL of F is that of the model (both noise treatments).
2. Masking is exact: F of a capacity-K, d posterior with inactive components and dimensions equals
   F of the compact posterior sliced down to the active ones.
3. At fixed (point) global parameters, the q(s)q(g) part of F equals Gauss-Hermite quadrature over
   g_n of the scipy log joint (exact for this quadratic integrand), to 1e-9.
4. The per-component shares F_s add up to the local part of F.
"""

import functools

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from _cavi_testutils import compact, make_problem, sample_q  # noqa: E402
from numpyro.infer.util import log_density  # noqa: E402
from scipy import stats  # noqa: E402

from gcmfa.inference import elbo as E  # noqa: E402
from gcmfa.inference import expectations  # noqa: E402
from gcmfa.inference.posterior import QDirichlet, QGamma, QGaussian, QRowGaussian  # noqa: E402
from gcmfa.models.gcmfa import gcmfa_model  # noqa: E402
from gcmfa.models.types import GCMFAConfig  # noqa: E402

NUM_SAMPLES = 8000
CHUNK = 500
TERMS = E.elbo_terms  # jitted


@functools.cache
def _problem(noise_prior):
    """S = 2 of K = 3 components, d = 2 of 3 dimensions, N = 40, after 3 CAVI sweeps."""
    return make_problem(3, 2, 2, noise_prior=noise_prior, sweeps=3)


@pytest.fixture(scope="module", params=[True, False], ids=["gamma-noise", "ml2-noise"])
def problem(request):
    return _problem(request.param)


def test_masked_bound_equals_compact_bound(problem):
    x, prior, state = problem
    post, loc = compact(state.posterior, state.local)
    full = TERMS(state.posterior, state.local, x, prior)
    small = TERMS(post, loc, x, prior)
    for name, a, b in zip(full._fields, full, small, strict=True):
        np.testing.assert_allclose(float(a), float(b), rtol=1e-12, atol=1e-10, err_msg=name)


@pytest.mark.parametrize(
    "noise_prior", [True, pytest.param(False, marks=pytest.mark.slow)], ids=["gamma", "ml2"]
)
def test_bound_equals_monte_carlo_elbo_of_the_numpyro_model(noise_prior):
    """(The ML-II variant is slow-marked: it costs one more large compile; its noise handling is
    also covered by the masking and quadrature tests.)"""
    x, prior, state = _problem(noise_prior)
    post, loc = compact(state.posterior, state.local)
    f = float(TERMS(post, loc, x, prior).total())
    config = GCMFAConfig(2, 2, x.shape[1])

    def one(key):
        draw, log_q = sample_q(key, post, loc)
        log_p, _ = log_density(gcmfa_model, (x, config, prior), {}, draw)
        return log_p - log_q

    # chunks of CHUNK draws: one vmapped call over all draws hung XLA:CPU here (a futex deadlock
    # seen twice with >= 8000 draws); chunks reuse one compiled function
    batch = jax.jit(jax.vmap(one))
    keys = jax.random.split(jax.random.PRNGKey(0), NUM_SAMPLES).reshape(-1, CHUNK, 2)
    vals = np.concatenate([np.asarray(batch(k)) for k in keys])
    se = vals.std(ddof=1) / np.sqrt(NUM_SAMPLES)
    assert se < 0.5, se  # precise enough to catch a missing O(1) term
    assert abs(vals.mean() - f) < 5 * se, (vals.mean(), f, se)


def _point_posterior(state):
    """Collapse the global factors to (nearly) point masses at their means."""
    p = state.posterior
    big = 1e12

    def point_gamma(q):
        mean = q.shape / q.rate
        return QGamma(jnp.full_like(mean, big), big / mean)

    alpha = p.weights.concentration / jnp.sum(jnp.where(p.active, p.weights.concentration, 0))
    return p._replace(
        weights=QDirichlet(alpha * big),
        ard_precision=point_gamma(p.ard_precision),
        loadings=QRowGaussian(p.loadings.mean, jnp.zeros_like(p.loadings.cov)),
        centres=QGaussian(p.centres.mean, jnp.zeros_like(p.centres.cov)),
        latent_precision=point_gamma(p.latent_precision),
        noise_precision=point_gamma(p.noise_precision)
        if isinstance(p.noise_precision, QGamma)
        else p.noise_precision,
    )


def test_local_part_matches_quadrature_at_fixed_parameters(problem):
    x, prior, state = problem
    post = _point_posterior(state)
    local = state.local
    loglik, latent_ll = jax.jit(expectations.expected_log_terms)(post, local, x)
    log_w = jnp.log(post.weights.concentration / jnp.sum(post.weights.concentration[:2]))
    r = np.asarray(local.resp)
    d_act = 2
    ent = E.gaussian_entropy(E.masked_logdet(local.latent_cov, post.active_dims), d_act)
    ours = (
        np.sum(r[:, :2] * (loglik + latent_ll + log_w)[:, :2])
        - np.sum(r[:, :2] * np.log(r[:, :2]))
        + np.sum(ent)
    )

    # oracle: scipy log joint, Gauss-Hermite over g_n ~ q(g_n), exact sum over s
    cp, cl = compact(post, local)
    pi = np.asarray(cp.weights.concentration / cp.weights.concentration.sum())
    lam, mu = np.asarray(cp.loadings.mean[..., :-1]), np.asarray(cp.loadings.mean[..., -1])
    kappa = np.asarray(cp.centres.mean)
    sd_g = 1 / np.sqrt(np.asarray(cp.latent_precision.shape / cp.latent_precision.rate))
    noise = cp.noise_precision
    psi = np.asarray(noise.shape / noise.rate if isinstance(noise, QGamma) else noise.value)
    t, w = np.polynomial.hermite.hermgauss(8)
    tt = np.stack(np.meshgrid(t, t, indexing="ij"), -1).reshape(-1, 2)
    ww = np.outer(w, w).reshape(-1) / np.pi
    total = 0.0
    xn = np.asarray(x)
    for n in range(xn.shape[0]):
        m, c = np.asarray(cl.latent_mean[n]), np.asarray(cl.latent_cov[n])
        g = m + np.sqrt(2.0) * tt @ np.linalg.cholesky(c).T  # (Q, 2)
        for s in range(2):
            lg = stats.norm.logpdf(g, kappa[s], sd_g[s]).sum(-1)
            loc = mu[s] + (g - kappa[s]) @ lam[s].T
            lx = stats.norm.logpdf(xn[n], loc, 1 / np.sqrt(psi)).sum(-1)
            rs = float(cl.resp[n, s])
            total += rs * (np.log(pi[s]) + ww @ (lg + lx) - np.log(rs))
        total += stats.multivariate_normal(m, c).entropy()
    np.testing.assert_allclose(ours, total, rtol=1e-9)


def test_component_shares_add_up_to_the_local_bound(problem):
    x, prior, state = problem
    shares = np.asarray(E.component_shares(state.posterior, state.local, x, prior))
    terms = TERMS(state.posterior, state.local, x, prior)
    local = (
        terms.expected_loglik
        + terms.latent_loglik
        + terms.assignment_loglik
        + terms.assignment_entropy
        + terms.latent_entropy
    )
    mass = np.asarray(state.local.resp.sum(0))
    assert np.isinf(shares[2]) and shares[2] > 0  # the inactive component is never chosen
    np.testing.assert_allclose(np.sum(mass[:2] * shares[:2]), float(local), rtol=1e-12)
