"""Synthetic data from known GCMFA parameters (used by tests, notebooks and benchmarks)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from gcmfa.models.types import GCMFAConfig, GCMFAParams


def sample_gcmfa(key: Array, params: GCMFAParams, num_data: int) -> tuple[Array, Array, Array]:
    """Draw ``num_data`` points from the GCMFA with point parameters ``params`` (paper Eqs. 4-5).

    Returns:
      x: (N, D) observations, g: (N, d) global latent coordinates, s: (N,) component indices.
    """
    k_s, k_g, k_x = jax.random.split(key, 3)
    s = jax.random.categorical(k_s, jnp.log(params.weights), shape=(num_data,))
    kappa = params.centres[s]
    g = kappa + jnp.sqrt(params.latent_variances[s]) * jax.random.normal(
        k_g, kappa.shape, params.centres.dtype
    )
    loc = params.means[s] + jnp.einsum("nij,nj->ni", params.loadings[s], g - kappa)
    x = loc + jnp.sqrt(params.noise_variances) * jax.random.normal(k_x, loc.shape, loc.dtype)
    return x, g, s


def random_params(
    key: Array,
    config: GCMFAConfig,
    *,
    separation: float = 6.0,
    noise_std: float = 0.1,
    latent_std: float = 1.0,
    dtype=jnp.float32,
) -> GCMFAParams:
    """Well-separated random GCMFA parameters for recovery tests.

    Component means are drawn N(0, separation^2 I) in data space, loadings have orthonormal-ish
    columns of norm ~1, latent centres are spread on a line in latent space so the components
    tile one global coordinate system, and all weights are equal.

    Args:
      key: PRNG key.
      config: S, d, D of the model.
      separation: standard deviation of the component means relative to a unit loading scale.
      noise_std: standard deviation of the shared diagonal noise.
      latent_std: standard deviation of each component's latent Gaussian.
    """
    num_components, latent_dim, obs_dim = config.num_components, config.latent_dim, config.obs_dim
    k_mu, k_lam = jax.random.split(key)
    means = separation * jax.random.normal(k_mu, (num_components, obs_dim), dtype)
    raw = jax.random.normal(k_lam, (num_components, obs_dim, latent_dim), dtype)
    loadings, _ = jnp.linalg.qr(raw)  # orthonormal columns, (S, D, d)
    centres = jnp.zeros((num_components, latent_dim), dtype)
    centres = centres.at[:, 0].set(3.0 * latent_std * jnp.arange(num_components, dtype=dtype))
    return GCMFAParams(
        weights=jnp.full((num_components,), 1.0 / num_components, dtype),
        means=means,
        loadings=loadings,
        centres=centres,
        latent_variances=jnp.full((num_components, latent_dim), latent_std**2, dtype),
        noise_variances=jnp.full((obs_dim,), noise_std**2, dtype),
    )


def random_gcmfa(
    key: Array,
    config: GCMFAConfig,
    *,
    component_dims,
    weights,
    separation: float,
    noise_std: float,
    dtype=jnp.float32,
) -> GCMFAParams:
    """Random GCMFA parameters with a known dimension per component (the selection panel's truth).

    Component s uses the first ``component_dims[s]`` of the d latent columns (the others are
    zero, as ARD would leave them); its columns are orthonormal in data space with norms drawn
    from U(0.7, 1.5), so a component is a flat ellipsoidal strip of unit-scale extent. The means
    are N(0, separation^2 / (2 D) I), so that the expected distance between two means is
    ``separation`` (in units of the latent standard deviation, 1): 2 overlaps, 10 is far apart.
    The noise is diagonal, its per-coordinate variances ``noise_std^2`` times U(0.5, 1.5).

    Args:
      key: PRNG key.
      config: S, d (the largest component dimension), D.
      component_dims: (S,) ints in [1, d].
      weights: (S,) mixture weights (normalised here).
      separation: expected distance between two component means.
      noise_std: typical noise standard deviation.
    """
    s_, d, dd = config.num_components, config.latent_dim, config.obs_dim
    dims = jnp.asarray(component_dims)
    k_mu, k_lam, k_norm, k_psi = jax.random.split(key, 4)
    means = separation / jnp.sqrt(2.0 * dd) * jax.random.normal(k_mu, (s_, dd), dtype)
    q, _ = jnp.linalg.qr(jax.random.normal(k_lam, (s_, dd, d), dtype))
    norms = jax.random.uniform(k_norm, (s_, d), dtype, 0.7, 1.5)
    used = jnp.arange(d)[None, :] < dims[:, None]  # (S, d)
    loadings = q * jnp.where(used, norms, 0.0)[:, None, :]
    centres = jnp.zeros((s_, d), dtype).at[:, 0].set(3.0 * jnp.arange(s_, dtype=dtype))
    w = jnp.asarray(weights, dtype)
    psi = noise_std**2 * jax.random.uniform(k_psi, (dd,), dtype, 0.5, 1.5)
    return GCMFAParams(
        weights=w / jnp.sum(w),
        means=means,
        loadings=loadings,
        centres=centres,
        latent_variances=jnp.ones((s_, d), dtype),
        noise_variances=psi,
    )
