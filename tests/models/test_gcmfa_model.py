"""The NumPyro model, its priors and the synthetic sampler."""

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
from numpyro import handlers
from numpyro.infer.util import log_density

from gcmfa.models.gcmfa import GLOBAL_SITES, SITES, gcmfa_model
from gcmfa.models.priors import (
    DirichletPrior,
    GammaPrior,
    LogNormalPrior,
    check_conjugate,
    default_prior,
)
from gcmfa.models.synthetic import random_params, sample_gcmfa
from gcmfa.models.types import GCMFAConfig, GCMFAParams

CONFIG = GCMFAConfig(num_components=3, latent_dim=2, obs_dim=5)


def _trace(data, config, prior, seed=0, num_data=None):
    model = handlers.seed(gcmfa_model, jax.random.PRNGKey(seed))
    return handlers.trace(model).get_trace(data, config, prior, num_data)


def test_site_names_and_shapes():
    tr = _trace(None, CONFIG, default_prior(None, 2, dtype=jnp.float64), num_data=7)
    assert tuple(name for name in tr if tr[name]["type"] == "sample") == SITES
    shapes = {k: tr[k]["value"].shape for k in SITES}
    assert shapes == {
        "weights": (3,),
        "ard_precision": (3, 2),
        "loadings": (3, 5, 2),
        "means": (3, 5),
        "centres": (3, 2),
        "latent_precision": (3, 2),
        "noise_precision": (5,),
        "assignment": (7,),
        "latent": (7, 2),
        "obs": (7, 5),
    }


def test_log_density_is_sum_of_site_log_probs():
    """log_density factorises over sites exactly as the generative story says."""
    tr = _trace(None, CONFIG, default_prior(None, 2, dtype=jnp.float64), num_data=4)
    data = tr["obs"]["value"]
    values = {k: tr[k]["value"] for k in SITES if k != "obs"}
    logp, _ = log_density(
        gcmfa_model, (data, CONFIG, default_prior(None, 2, dtype=jnp.float64)), {}, values
    )
    v = values
    s = v["assignment"]
    by_hand = (
        dist.Dirichlet(jnp.ones(3)).log_prob(v["weights"])
        + dist.Gamma(1.0, 1.0).log_prob(v["ard_precision"]).sum()
        + dist.Normal(0.0, 1.0 / jnp.sqrt(v["ard_precision"])[:, None, :])
        .log_prob(v["loadings"])
        .sum()
        + dist.Normal(0.0, 1.0).log_prob(v["means"]).sum()
        + dist.Normal(0.0, 1.0).log_prob(v["centres"]).sum()
        + dist.Gamma(1.0, 0.01).log_prob(v["latent_precision"]).sum()
        + dist.Gamma(1.0, 1e-3).log_prob(v["noise_precision"]).sum()
        + jnp.log(v["weights"][s]).sum()
        + dist.Normal(v["centres"][s], 1.0 / jnp.sqrt(v["latent_precision"][s]))
        .log_prob(v["latent"])
        .sum()
    )
    loc = v["means"][s] + jnp.einsum("nij,nj->ni", v["loadings"][s], v["latent"] - v["centres"][s])
    by_hand += dist.Normal(loc, 1.0 / jnp.sqrt(v["noise_precision"])).log_prob(data).sum()
    np.testing.assert_allclose(logp, by_hand, rtol=1e-10)


def test_prior_swap_changes_only_its_site():
    prior = default_prior(None, 2, dtype=jnp.float64)
    tr = _trace(None, CONFIG, prior, num_data=3)
    values = {k: tr[k]["value"] for k in GLOBAL_SITES}
    swapped = prior._replace(ard=GammaPrior(shape=jnp.asarray(3.0), rate=jnp.asarray(2.0)))
    t1 = handlers.trace(handlers.substitute(handlers.seed(gcmfa_model, 1), values)).get_trace(
        None, CONFIG, prior, 3
    )
    t2 = handlers.trace(handlers.substitute(handlers.seed(gcmfa_model, 1), values)).get_trace(
        None, CONFIG, swapped, 3
    )
    for name in GLOBAL_SITES:
        lp1 = t1[name]["fn"].log_prob(t1[name]["value"]).sum()
        lp2 = t2[name]["fn"].log_prob(t2[name]["value"]).sum()
        if name == "ard_precision":
            assert not np.isclose(lp1, lp2)
            expected = dist.Gamma(3.0, 2.0).log_prob(values["ard_precision"]).sum()
            np.testing.assert_allclose(lp2, expected, rtol=1e-10)
        else:
            np.testing.assert_allclose(lp1, lp2, rtol=1e-12)


def test_non_conjugate_prior_runs_in_model_and_is_refused_by_cavi_check():
    prior = default_prior(None, 2, dtype=jnp.float64)._replace(
        ard=LogNormalPrior(jnp.asarray(0.0), jnp.asarray(1.0))
    )
    tr = _trace(None, CONFIG, prior, num_data=3)
    assert jnp.all(tr["ard_precision"]["value"] > 0)
    with pytest.raises(NotImplementedError, match="ard"):
        check_conjugate(prior)
    check_conjugate(default_prior(None, 2, dtype=jnp.float64))  # the defaults are all conjugate
    check_conjugate(default_prior(None, 2, dtype=jnp.float64)._replace(noise_precision=None))


def test_point_estimate_noise_is_a_param():
    prior = default_prior(None, 2, dtype=jnp.float64)._replace(noise_precision=None)
    tr = _trace(None, CONFIG, prior, num_data=3)
    assert tr["noise_precision"]["type"] == "param"


def test_default_prior_is_data_scaled():
    x = np.random.default_rng(0).normal(3.0, 2.0, size=(500, 4))
    prior = default_prior(x, 2, dtype=jnp.float64)
    np.testing.assert_allclose(prior.means.mean, x.mean(0))
    np.testing.assert_allclose(prior.means.precision, 1.0 / x.var(0))
    assert isinstance(prior.weights, DirichletPrior)


def test_sampler_matches_component_covariances():
    """Empirical per-component covariance of sample_gcmfa equals Lambda Sigma Lambda^T + Psi."""
    config = GCMFAConfig(num_components=2, latent_dim=2, obs_dim=4)
    params = random_params(jax.random.PRNGKey(3), config, dtype=jnp.float64)
    params = params._replace(latent_variances=jnp.array([[1.0, 0.25], [0.5, 2.0]]))
    x, g, s = sample_gcmfa(jax.random.PRNGKey(4), params, 40_000)
    x, s = np.asarray(x), np.asarray(s)
    expected = np.asarray(params.component_covariances())
    for k in range(2):
        xk = x[s == k]
        assert abs(len(xk) / len(x) - 0.5) < 0.02
        np.testing.assert_allclose(xk.mean(0), params.means[k], atol=0.05)
        np.testing.assert_allclose(np.cov(xk.T), expected[k], atol=0.06)
    assert isinstance(params, GCMFAParams) and params.config() == config


def test_config_validation():
    with pytest.raises(ValueError, match="latent_dim"):
        GCMFAConfig(num_components=2, latent_dim=0, obs_dim=3)
