"""CAVI against NumPyro SVI on the very same model (DESIGN §4 "SVI cross-check", STYLE §6.4-6.5).

1. At CAVI's fitted parameters the Monte Carlo ELBO of the mean-field guide equals CAVI's closed
   form F within 3 standard errors (SE from several keys), and a perturbed parameter set does not.
2. SVI started at CAVI's fixed point does not improve the ELBO beyond its noise (paired estimates:
   the same keys give the same particles), while SVI started at an unconverged CAVI state does.
3. On a tiny conjugate sub-problem (S = 1, fixed structure) SVI from scratch reaches CAVI's
   posterior means of identifiable quantities: the data covariance Lambda Sigma Lambda^T + Psi,
   the mean, and E[noise precision].
4. A non-conjugate prior (LogNormal on the ARD precisions) runs in SVI; CAVI raises
   NotImplementedError. A prior whose support depends on its parameters (a TruncatedNormal) runs
   with both guides.

Everything runs in float64 at N <= 100 and a few hundred steps; larger versions are ``slow``.
"""

import warnings
from typing import NamedTuple

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import numpyro.distributions as dist  # noqa: E402
import pytest  # noqa: E402

from gcmfa.inference import cavi_driver, guide_params, guides, initialise, svi  # noqa: E402
from gcmfa.inference.posterior import posterior_means  # noqa: E402
from gcmfa.models.priors import LogNormalPrior, default_prior  # noqa: E402
from gcmfa.models.synthetic import random_params, sample_gcmfa  # noqa: E402
from gcmfa.models.types import GCMFAConfig  # noqa: E402

F64 = jnp.float64


def _problem(num_components, latent_dim, obs_dim, num_data, seed=0, noise_std=0.1):
    config = GCMFAConfig(num_components, latent_dim, obs_dim)
    params = random_params(jax.random.PRNGKey(seed), config, noise_std=noise_std, dtype=F64)
    x, _, _ = sample_gcmfa(jax.random.PRNGKey(seed + 1), params, num_data)
    prior = default_prior(x, latent_dim, dtype=F64)
    return x, config, prior


def _fit_cavi(x, config, prior, max_iter, tol=1e-9):
    init = initialise.initialise(
        np.asarray(x),
        capacity=config.num_components,
        latent_dim=config.latent_dim,
        num_components=config.num_components,
        method="pca",
    )
    with warnings.catch_warnings():
        # a capped number of sweeps is intended here (the early state is deliberately unconverged)
        warnings.simplefilter("ignore", cavi_driver.ConvergenceWarning)
        return cavi_driver.fit_cavi(
            x,
            config,
            prior,
            (init.resp, init.latent_mean),
            max_iter=max_iter,
            tol=tol,
            dtype=F64,
            progress=False,
        )


@pytest.fixture(scope="module")
def two_components():
    """S = 2 well-separated components, d = 2, D = 5, N = 100, CAVI run to (near) convergence."""
    x, config, prior = _problem(2, 2, 5, 100)
    state, trace = _fit_cavi(x, config, prior, max_iter=300)
    early, early_trace = _fit_cavi(x, config, prior, max_iter=2)
    return x, config, prior, state, trace, early, early_trace


def test_mc_elbo_at_cavi_equals_bound(two_components):
    x, config, prior, state, trace, _, _ = two_components
    f = float(trace[-1])
    params = guide_params.guide_params_from_cavi(state)
    cfg = guide_params.compact_config(state)
    assert cfg == config
    mean, se, values = svi.mc_elbo(
        jax.random.PRNGKey(10), params, x, cfg, prior, num_particles=100, num_keys=5
    )
    print(f"F={f:.4f} MC={mean:.4f} SE={se:.4f} z={(mean - f) / se:.2f}")
    assert np.all(np.isfinite(values))
    assert se < 1.0  # the check has teeth: 3 SE is a few nats at most out of |F| ~ 230
    assert abs(mean - f) < 3 * se

    # negative control: move the latent means of q(g_n); the same estimator sees the change
    moved = dict(params, q_latent_loc=params["q_latent_loc"] + 0.3)
    mean_moved, se_moved, _ = svi.mc_elbo(
        jax.random.PRNGKey(10), moved, x, cfg, prior, num_particles=100, num_keys=5
    )
    assert f - mean_moved > 3 * np.hypot(se, se_moved)


def test_svi_from_cavi_does_not_improve(two_components):
    x, config, prior, state, trace, early, early_trace = two_components
    key = jax.random.PRNGKey(11)
    start = guide_params.guide_params_from_cavi(state)
    _, _, v0 = svi.mc_elbo(key, start, x, config, prior, num_particles=100, num_keys=5)
    params, elbo_trace, times = svi.fit_svi(
        jax.random.PRNGKey(3), x, config, prior, num_steps=150, lr=1e-3, init=state
    )
    assert elbo_trace.shape == times.shape == (150,)
    assert np.all(np.diff(times) >= 0)
    _, _, v1 = svi.mc_elbo(key, params, x, config, prior, num_particles=100, num_keys=5)
    diff = v1 - v0  # paired: same keys, same particles
    diff_se = diff.std(ddof=1) / np.sqrt(diff.size)
    print(f"SVI from CAVI: change {diff.mean():.4f} +- {diff_se:.4f}")
    assert diff.mean() < 3 * diff_se + 1e-6 * abs(trace[-1])

    # control: from an unconverged CAVI state (2 sweeps) the same SVI run does improve
    e0 = guide_params.guide_params_from_cavi(early)
    _, _, w0 = svi.mc_elbo(key, e0, x, config, prior, num_particles=100, num_keys=5)
    eparams, _, _ = svi.fit_svi(
        jax.random.PRNGKey(3), x, config, prior, num_steps=150, lr=1e-3, init=early
    )
    _, _, w1 = svi.mc_elbo(key, eparams, x, config, prior, num_particles=100, num_keys=5)
    ediff = w1 - w0
    assert trace[-1] - early_trace[-1] > 1.0  # the early state is really below the optimum
    assert ediff.mean() > 3 * ediff.std(ddof=1) / np.sqrt(ediff.size)


def _identifiable(posterior):
    pm = posterior_means(posterior)
    return pm.component_covariances()[0], pm.means[0], 1.0 / pm.noise_variances


def _s1_agreement(num_data, num_steps):
    x, config, prior = _problem(1, 2, 4, num_data, seed=3, noise_std=0.3)
    state, _ = _fit_cavi(x, config, prior, max_iter=300)

    def lr(step):  # Adam step size decaying 0.03 -> 0.001 over the run (less Adam noise at the end)
        return 0.03 * (1.0 / 30.0) ** (step / num_steps)

    params, _, _ = svi.fit_svi(
        jax.random.PRNGKey(4),
        x,
        config,
        prior,
        num_steps=num_steps,
        lr=lr,
        num_particles=2,
        chunk_size=500,
    )
    cov_c, mean_c, prec_c = _identifiable(state.posterior)
    cov_s, mean_s, prec_s = _identifiable(guide_params.svi_params_to_posterior(params))
    scale = np.sqrt(np.trace(np.asarray(cov_c)) / cov_c.shape[0])
    cov_err = float(np.linalg.norm(cov_s - cov_c) / np.linalg.norm(cov_c))
    mean_err = float(np.max(np.abs(mean_s - mean_c)) / scale)
    prec_err = float(np.max(np.abs(np.log(prec_s / prec_c))))
    print(
        f"S=1: rel cov err {cov_err:.3f}, mean err {mean_err:.3f} sd, log prec err {prec_err:.3f}"
    )
    return cov_err, mean_err, prec_err


def test_s1_svi_from_scratch_matches_cavi():
    # Tolerances: the data covariance Lambda Sigma Lambda^T + Psi within 3 % (relative Frobenius),
    # the mean within 0.02 data sd, E[noise precision] per dimension within a factor exp(0.4):
    # the split of variance between loadings and noise is weakly determined at N = 100 and is the
    # slowest direction for SVI. (5000 steps cost seconds; the compilation dominates.)
    cov_err, mean_err, prec_err = _s1_agreement(num_data=100, num_steps=5000)
    assert cov_err < 0.03
    assert mean_err < 0.02
    assert prec_err < 0.4


@pytest.mark.slow
def test_s1_svi_from_scratch_matches_cavi_long():
    cov_err, mean_err, prec_err = _s1_agreement(num_data=400, num_steps=20000)
    assert cov_err < 0.02
    assert mean_err < 0.01
    assert prec_err < 0.2


def test_nonconjugate_prior_svi_runs_and_cavi_refuses():
    x, config, prior = _problem(1, 2, 4, 40, seed=5)
    prior = prior._replace(
        ard=LogNormalPrior(loc=jnp.asarray(0.0, F64), scale=jnp.asarray(1.0, F64))
    )
    assert "ard_precision" not in guides.analytic_kl_sites(prior, config)
    params, elbo_trace, _ = svi.fit_svi(
        jax.random.PRNGKey(6), x, config, prior, num_steps=60, lr=0.02
    )
    assert np.all(np.isfinite(elbo_trace))
    assert np.mean(elbo_trace[-10:]) > np.mean(elbo_trace[:10])
    assert np.all(np.isfinite(np.asarray(params["q_ard_shape"])))
    init = initialise.initialise(
        np.asarray(x), capacity=1, latent_dim=2, num_components=1, method="pca"
    )
    with pytest.raises(NotImplementedError, match="LogNormalPrior"):
        cavi_driver.fit_cavi(x, config, prior, (init.resp, init.latent_mean), dtype=F64, progress=False)


class _TruncatedNormalPrior(NamedTuple):
    """A prior whose support depends on a parameter (its lower bound)."""

    loc: jax.Array
    scale: jax.Array
    low: jax.Array
    conjugate = False

    def distribution(self, shape):
        loc, scale, low = (jnp.broadcast_to(a, shape) for a in self)
        return dist.TruncatedNormal(loc, scale, low=low).to_event(len(shape))


@pytest.mark.parametrize("guide", ["meanfield", "autonormal"])
def test_prior_with_parameter_dependent_support_fits_with_either_guide(guide):
    # Regression checks: an AutoNormal whose prototype trace was built under jit held tracers, and
    # the support of this prior (greater_than(low)) made its runner fail.
    x, config, prior = _problem(1, 2, 4, 30, seed=7)
    one = jnp.asarray(1.0, F64)
    prior = prior._replace(ard=_TruncatedNormalPrior(one, one, 0.01 * one))
    params, elbo_trace, _ = svi.fit_svi(
        jax.random.PRNGKey(8), x, config, prior, guide=guide, num_steps=20, lr=0.02
    )
    assert np.all(np.isfinite(elbo_trace))
    value, _, _ = svi.mc_elbo(
        jax.random.PRNGKey(9), params, x, config, prior, guide=guide, num_particles=4, num_keys=2
    )
    assert np.isfinite(value)
    # the same structure on fewer data points (the local factors cut to them) is a new guide: an
    # AutoNormal's prototype fixes its plate size, and reusing it failed with "invalid shape"
    fewer = {k: v[:20] if v.shape[:1] == (30,) else v for k, v in params.items()}
    value20, _, _ = svi.mc_elbo(
        jax.random.PRNGKey(9),
        fewer,
        x[:20],
        config,
        prior,
        guide=guide,
        num_particles=4,
        num_keys=2,
    )
    assert np.isfinite(value20) and value20 != value


def test_guide_params_round_trip(two_components):
    _, _, _, state, _, _, _ = two_components
    params = guide_params.guide_params_from_cavi(state)
    post = guide_params.svi_params_to_posterior(params)
    np.testing.assert_allclose(post.loadings.cov, state.posterior.loadings.cov, atol=1e-9)
    np.testing.assert_allclose(post.loadings.mean, state.posterior.loadings.mean)
    np.testing.assert_allclose(post.centres.cov, state.posterior.centres.cov, atol=1e-9)
    local = guide_params.svi_params_to_local(params)
    np.testing.assert_allclose(local.latent_cov, state.local.latent_cov, atol=1e-9)
    np.testing.assert_allclose(local.resp, state.local.resp, atol=1e-12)
