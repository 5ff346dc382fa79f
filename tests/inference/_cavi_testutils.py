"""Shared helpers of the CAVI / bound tests (not a test module).

All problems use one capacity (K = 3 components, d = 3 latent dimensions, D = 5, N = 40) so the
jitted updates compile once per test session; the structures (S, d) differ through the masks.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist

from gcmfa.inference import cavi, cavi_driver
from gcmfa.inference.posterior import (
    LocalPosterior,
    Posterior,
    QDirichlet,
    QGamma,
    QGaussian,
    QPoint,
    QRowGaussian,
)
from gcmfa.models.priors import default_prior
from gcmfa.models.types import GCMFAConfig

CAPACITY = GCMFAConfig(num_components=3, latent_dim=3, obs_dim=5)
NUM_DATA = 40


def sample_data(rng, num_active, num_dims, obs_dim, num_data, noise_std=0.3, separation=3.0):
    """NumPy draw from a GCMFA with random parameters (no JAX: no per-shape eager compiles)."""
    means = separation * rng.normal(size=(num_active, obs_dim))
    loadings = np.linalg.qr(rng.normal(size=(num_active, obs_dim, num_dims)))[0]
    s = rng.integers(0, num_active, size=num_data)
    z = rng.normal(size=(num_data, num_dims))
    x = means[s] + np.einsum("nij,nj->ni", loadings[s], z)
    return x + noise_std * rng.normal(size=x.shape)


def make_problem(
    seed: int,
    num_active: int,
    num_dims: int,
    *,
    noise_prior: bool = True,
    num_data: int = NUM_DATA,
    config: GCMFAConfig = CAPACITY,
    sweeps: int = 0,
):
    """Data from a known GCMFA with ``num_active`` components and ``num_dims`` latent dimensions,
    the default prior, and a CAVI state at capacity ``config`` with those masks (float64).

    The initial local factors are random (responsibilities from a Dirichlet, latent means from
    N(0, I)), so the state is far from a fixed point and every update moves F.
    """
    rng = np.random.default_rng(seed)
    x = jnp.asarray(sample_data(rng, num_active, num_dims, config.obs_dim, num_data))
    prior = default_prior(x, config.latent_dim, dtype=jnp.float64)
    if not noise_prior:
        prior = prior._replace(noise_precision=None)
    active = np.arange(config.num_components) < num_active
    active_dims = np.arange(config.latent_dim) < num_dims
    resp = np.zeros((num_data, config.num_components))
    resp[:, active] = rng.dirichlet(np.ones(num_active), size=num_data)
    latent_mean = rng.normal(size=(num_data, config.latent_dim)) * active_dims
    state = cavi_driver.init_state(
        x,
        config,
        prior,
        resp,
        latent_mean,
        active=active,
        active_dims=active_dims,
        dtype=jnp.float64,
    )
    for _ in range(sweeps):
        state, _ = cavi.cavi_step(state, x, prior, config)
    return x, prior, state


def compact(posterior: Posterior, local: LocalPosterior) -> tuple[Posterior, LocalPosterior]:
    """Slice a masked posterior down to its active components and dimensions (all active)."""
    a = np.asarray(posterior.active)
    dm = np.asarray(posterior.active_dims)
    am = np.concatenate([dm, [True]])

    def gamma(q):
        return QGamma(q.shape[a][:, dm], q.rate[a][:, dm])

    noise = posterior.noise_precision
    post = Posterior(
        weights=QDirichlet(posterior.weights.concentration[a]),
        ard_precision=gamma(posterior.ard_precision),
        loadings=QRowGaussian(
            posterior.loadings.mean[a][:, :, am], posterior.loadings.cov[a][:, :, am][:, :, :, am]
        ),
        centres=QGaussian(
            posterior.centres.mean[a][:, dm], posterior.centres.cov[a][:, dm][:, :, dm]
        ),
        latent_precision=gamma(posterior.latent_precision),
        noise_precision=noise,
        active=jnp.ones(int(a.sum()), bool),
        active_dims=jnp.ones(int(dm.sum()), bool),
    )
    loc = LocalPosterior(
        local.resp[:, a], local.latent_mean[:, dm], local.latent_cov[:, dm][:, :, dm]
    )
    return post, loc


def q_distributions(posterior: Posterior, local: LocalPosterior) -> dict:
    """NumPyro distributions of every factor of a compact (all-active) posterior."""
    out = {
        "weights": dist.Dirichlet(posterior.weights.concentration),
        "ard_precision": dist.Gamma(
            posterior.ard_precision.shape, posterior.ard_precision.rate
        ).to_event(2),
        "rows": dist.MultivariateNormal(posterior.loadings.mean, posterior.loadings.cov).to_event(
            2
        ),
        "centres": dist.MultivariateNormal(posterior.centres.mean, posterior.centres.cov).to_event(
            1
        ),
        "latent_precision": dist.Gamma(
            posterior.latent_precision.shape, posterior.latent_precision.rate
        ).to_event(2),
        "assignment": dist.Categorical(probs=local.resp).to_event(1),
        "latent": dist.MultivariateNormal(local.latent_mean, local.latent_cov).to_event(1),
    }
    if not isinstance(posterior.noise_precision, QPoint):
        out["noise_precision"] = dist.Gamma(
            posterior.noise_precision.shape, posterior.noise_precision.rate
        ).to_event(1)
    return out


def sample_q(key, posterior: Posterior, local: LocalPosterior):
    """One joint draw from q (compact posterior): (model site values, log q of the draw)."""
    qs = q_distributions(posterior, local)
    keys = jax.random.split(key, len(qs))
    draw = {name: d.sample(k) for (name, d), k in zip(qs.items(), keys, strict=True)}
    log_q = sum(qs[name].log_prob(v) for name, v in draw.items())
    rows = draw.pop("rows")
    draw["loadings"] = rows[..., :-1]
    draw["means"] = rows[..., -1]
    if isinstance(posterior.noise_precision, QPoint):
        draw["noise_precision"] = posterior.noise_precision.value
    return draw, log_q
