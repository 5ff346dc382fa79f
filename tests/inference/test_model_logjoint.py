"""NumPyro's log density of the GCMFA model equals a hand-written (scipy) log joint at a point.

This pins the densities the bound F must use (Gamma with rate, loading rows with precision rho,
diagonal Gaussians), so that F (tests/inference/test_elbo_oracles.py) is the ELBO of *this* model.
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from numpyro.infer.util import log_density  # noqa: E402
from scipy import stats  # noqa: E402

from gcmfa.models.gcmfa import gcmfa_model  # noqa: E402
from gcmfa.models.priors import default_prior  # noqa: E402
from gcmfa.models.types import GCMFAConfig  # noqa: E402


def _point(rng, config, num_data):
    s_, d_, obs = config.num_components, config.latent_dim, config.obs_dim
    return {
        "weights": rng.dirichlet(np.ones(s_) * 2.0),
        "ard_precision": rng.gamma(2.0, 1.0, size=(s_, d_)),
        "loadings": rng.normal(size=(s_, obs, d_)),
        "means": rng.normal(size=(s_, obs)),
        "centres": rng.normal(size=(s_, d_)),
        "latent_precision": rng.gamma(3.0, 1.0, size=(s_, d_)),
        "noise_precision": rng.gamma(3.0, 2.0, size=obs),
        "assignment": rng.integers(0, s_, size=num_data),
        "latent": rng.normal(size=(num_data, d_)),
    }


def _hand_log_joint(p, x, prior, with_noise_prior):
    """The model's log joint written out with scipy.stats (paper Sect. 4-5, Table 3)."""
    u = np.broadcast_to(np.asarray(prior.weights.concentration), p["weights"].shape)
    lp = stats.dirichlet.logpdf(p["weights"], u)
    gam = stats.gamma.logpdf
    lp += gam(p["ard_precision"], float(prior.ard.shape), scale=1 / float(prior.ard.rate)).sum()
    rho = p["ard_precision"][:, None, :]
    lp += stats.norm.logpdf(p["loadings"], 0.0, 1.0 / np.sqrt(rho)).sum()
    lp += stats.norm.logpdf(
        p["means"], np.asarray(prior.means.mean), 1.0 / np.sqrt(np.asarray(prior.means.precision))
    ).sum()
    lp += stats.norm.logpdf(
        p["centres"], float(prior.centres.mean), 1.0 / np.sqrt(float(prior.centres.precision))
    ).sum()
    lt = prior.latent_precision
    lp += gam(p["latent_precision"], float(lt.shape), scale=1 / float(lt.rate)).sum()
    if with_noise_prior:
        nz = prior.noise_precision
        lp += gam(p["noise_precision"], np.asarray(nz.shape), scale=1 / np.asarray(nz.rate)).sum()
    s = p["assignment"]
    lp += np.log(p["weights"][s]).sum()
    kappa = p["centres"][s]
    lp += stats.norm.logpdf(p["latent"], kappa, 1 / np.sqrt(p["latent_precision"][s])).sum()
    loc = p["means"][s] + np.einsum("nij,nj->ni", p["loadings"][s], p["latent"] - kappa)
    lp += stats.norm.logpdf(x, loc, 1 / np.sqrt(p["noise_precision"])).sum()
    return lp


@pytest.mark.parametrize(
    "shape,with_noise_prior", [((1, 1, 3), True), ((3, 2, 4), False), ((3, 2, 4), True)]
)
def test_numpyro_log_density_equals_hand_log_joint(shape, with_noise_prior):
    rng = np.random.default_rng(sum(shape) + with_noise_prior)
    config = GCMFAConfig(*shape)
    num_data = 7
    x = rng.normal(size=(num_data, config.obs_dim))
    prior = default_prior(x, config.latent_dim, dtype=jnp.float64)
    if not with_noise_prior:
        prior = prior._replace(noise_precision=None)
    point = _point(rng, config, num_data)
    ours, _ = log_density(gcmfa_model, (jnp.asarray(x), config, prior), {}, point)
    ref = _hand_log_joint(point, x, prior, with_noise_prior)
    np.testing.assert_allclose(float(ours), ref, rtol=1e-11)
