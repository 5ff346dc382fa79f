"""Parameters of the meanfield SVI guide (``param_map``s, constrained space): a data-driven start,
and the conversions CAVI -> guide and guide -> CAVI types, so both inference paths produce the same
posterior type (:class:`gcmfa.inference.posterior.Posterior`).

:func:`guide_params_from_cavi` fills a ``param_map`` from a CAVI posterior (active components and
dimensions only: the guide is for :func:`compact_config` of the state),
:func:`svi_params_to_posterior` / :func:`svi_params_to_local` convert back, and
:func:`autonormal_init_values` centres an ``AutoNormal`` on CAVI's posterior means.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from gcmfa.inference.posterior import (
    CAVIState,
    LocalPosterior,
    Posterior,
    QDirichlet,
    QGamma,
    QGaussian,
    QPoint,
    QRowGaussian,
    expected_precision,
    posterior_means,
)
from gcmfa.models.priors import GCMFAPrior, noise_shape
from gcmfa.models.types import GCMFAConfig

__all__ = [
    "PARAM_SHAPES",
    "autonormal_init_values",
    "compact_config",
    "guide_params_from_cavi",
    "init_guide_params",
    "svi_params_to_local",
    "svi_params_to_posterior",
]

# Names of the meanfield guide's parameters (constrained space), with their shapes.
PARAM_SHAPES = {
    "q_weights_concentration": "(S,)",
    "q_ard_shape": "(S, d)",
    "q_ard_rate": "(S, d)",
    "q_rows_loc": "(S, D, d+1): [E Lambda_si, E mu_si]",
    "q_rows_scale_tril": "(S, D, d+1, d+1): Cholesky of Cov[Lambda_si, mu_si]",
    "q_centres_loc": "(S, d)",
    "q_centres_scale_tril": "(S, d, d)",
    "q_latent_precision_shape": "(S, d)",
    "q_latent_precision_rate": "(S, d)",
    "q_noise_shape": "(D,), () isotropic or (S, D) per component (absent for a point estimate)",
    "q_noise_rate": "(D,), () or (S, D)",
    "q_assignment_probs": "(N, S)",
    "q_latent_loc": "(N, d)",
    "q_latent_scale_tril": "(N, d, d)",
}


@functools.partial(jax.jit, static_argnames="config")  # eagerly: ~100 op-by-op compilations
def init_guide_params(
    key: Array, data: Array, config: GCMFAConfig, prior: GCMFAPrior
) -> dict[str, Array]:
    """A data-driven starting point for the meanfield guide (constrained ``param_map``).

    Latent means are the data's principal-component scores rescaled to unit variance (the PCA
    initialisation of the paper's appendix); responsibilities are soft nearest-centre assignments
    to S data points drawn at random; each component starts with the global PCA loadings, its centre
    as mean, and broad-but-proper Gamma factors at the prior means. Use a CAVI initialisation
    (:func:`guide_params_from_cavi`) when comparing the two methods from the same start.
    """
    x = jnp.asarray(data)
    dtype = x.dtype
    num_data, obs_dim = x.shape
    S, d, D, N = config.num_components, config.latent_dim, obs_dim, num_data
    xc = x - x.mean(0)
    _, sv, vt = jnp.linalg.svd(xc, full_matrices=False)
    k = min(d, vt.shape[0])
    scores = xc @ vt[:k].T
    scores = scores / jnp.maximum(scores.std(0), 1e-12)
    latent = jnp.zeros((N, d), dtype).at[:, :k].set(scores)
    load = jnp.zeros((D, d), dtype).at[:, :k].set(vt[:k].T * (sv[:k] / jnp.sqrt(N)))
    idx = jax.random.choice(key, N, (S,), replace=False)
    centres_x = x[idx]
    sq = jnp.sum((x[:, None, :] - centres_x[None]) ** 2, -1)
    scale = jnp.maximum(jnp.median(sq), 1e-12)
    probs = jax.nn.softmax(-4.0 * sq / scale, axis=-1)
    probs = _floor_simplex(probs)
    noise_var = jnp.maximum(xc.var(0) * 0.1, 1e-6)
    rows_loc = jnp.concatenate(
        [jnp.broadcast_to(load, (S, D, d)), centres_x[..., None]], axis=-1
    ).astype(dtype)
    eye = jnp.eye
    params = {
        "q_weights_concentration": jnp.full((S,), N / S, dtype),
        "q_ard_shape": jnp.full((S, d), 1.0 + D / 2, dtype),
        "q_ard_rate": jnp.full((S, d), 1.0 + D / 2, dtype),
        "q_rows_loc": rows_loc,
        "q_rows_scale_tril": jnp.broadcast_to(0.01 * eye(d + 1, dtype=dtype), (S, D, d + 1, d + 1)),
        "q_centres_loc": jnp.asarray(probs.T @ latent / probs.sum(0)[:, None], dtype),
        "q_centres_scale_tril": jnp.broadcast_to(0.1 * eye(d, dtype=dtype), (S, d, d)),
        "q_latent_precision_shape": jnp.full((S, d), 1.0 + N / (2 * S), dtype),
        "q_latent_precision_rate": jnp.full((S, d), 1.0 + N / (2 * S), dtype),
        "q_assignment_probs": probs,
        "q_latent_loc": latent,
        "q_latent_scale_tril": jnp.broadcast_to(0.1 * eye(d, dtype=dtype), (N, d, d)),
    }
    if prior.noise_precision is not None:  # E[psi] = 1 / noise_var in the structure's shape
        nshape = noise_shape(prior.noise_precision, S, D)
        nvar = jnp.mean(noise_var) if nshape == () else jnp.broadcast_to(noise_var, nshape)
        params["q_noise_shape"] = jnp.full(nshape, 1.0 + N / 2, dtype)
        params["q_noise_rate"] = ((1.0 + N / 2) * nvar).astype(dtype)
    else:
        params["noise_precision"] = (1.0 / noise_var).astype(dtype)
    return params


def _floor_simplex(probs: Array) -> Array:
    """Keep responsibilities strictly inside the simplex: an exact zero makes 0 * log 0 a NaN in the
    enumerated entropy and -inf under the stick-breaking bijection. The floor (sqrt of the smallest
    normal number) changes the bound by far less than its Monte Carlo noise."""
    floor = jnp.sqrt(jnp.finfo(probs.dtype).tiny)
    probs = jnp.maximum(probs, floor)
    return probs / probs.sum(-1, keepdims=True)


# ----------------------------------------------------------------------------- CAVI <-> SVI


def _split_state(state) -> tuple[Posterior, LocalPosterior | None]:
    if isinstance(state, CAVIState):
        return state.posterior, state.local
    if isinstance(state, Posterior):
        return state, None
    if isinstance(state, tuple) and len(state) == 2 and isinstance(state[0], Posterior):
        return state[0], state[1]
    raise TypeError(
        "expected a CAVIState, a (Posterior, LocalPosterior) pair or a Posterior, "
        f"got {type(state).__name__}"
    )


def compact_config(state, obs_dim: int | None = None) -> GCMFAConfig:
    """The compact structure of a CAVI state: S = active components, d = active dimensions.

    CAVI's bound equals the bound of the NumPyro model with this config
    (:mod:`gcmfa.inference.posterior`), so it is the config to run SVI with.
    """
    posterior, _ = _split_state(state)
    num_active = int(np.asarray(posterior.active).sum())
    num_dims = int(np.asarray(posterior.active_dims).sum())
    obs = int(posterior.loadings.mean.shape[-2]) if obs_dim is None else obs_dim
    return GCMFAConfig(num_active, num_dims, obs)


def _chol(cov: np.ndarray) -> np.ndarray:
    cov = np.asarray(cov, dtype=np.float64)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    jitter = 1e-12 * np.maximum(np.trace(cov, axis1=-2, axis2=-1), 1e-300)[..., None, None]
    return np.linalg.cholesky(cov + jitter * np.eye(cov.shape[-1]))


def guide_params_from_cavi(state, *, data=None, prior=None) -> dict[str, Array]:
    """The meanfield guide's ``param_map`` (constrained) equal to a CAVI posterior.

    Only the active components and latent dimensions are kept, so the guide is for
    :func:`compact_config` ``(state)``; inactive ones contribute exactly 0 to CAVI's bound.

    Args:
      state: a :class:`~gcmfa.inference.posterior.CAVIState`, or a ``(Posterior,
        LocalPosterior)`` pair (the local factors are required).
      data: unused; accepted so the signature matches the other initialisers.
      prior: unused (the noise factor's type, Gamma or point, comes from the posterior).

    Returns:
      ``param_map`` with the keys of :data:`PARAM_SHAPES` (or the model parameter
      ``"noise_precision"`` instead of ``q_noise_*`` for an ML-II point estimate).
    """
    del data, prior
    posterior, local = _split_state(state)
    if local is None:
        raise TypeError("guide_params_from_cavi needs the local factors (a CAVIState)")
    dtype = jnp.asarray(posterior.loadings.mean).dtype
    act = np.asarray(posterior.active, dtype=bool)
    dims = np.asarray(posterior.active_dims, dtype=bool)
    row_idx = np.concatenate([np.flatnonzero(dims), [dims.shape[0]]])  # active loadings + mean

    def arr(v):
        return jnp.asarray(np.asarray(v), dtype)

    rows = posterior.loadings
    rows_mean = np.asarray(rows.mean)[act][:, :, row_idx]
    rows_cov = np.asarray(rows.cov)[act][:, :, row_idx][:, :, :, row_idx]
    centres = posterior.centres
    lat = local
    resp = np.asarray(lat.resp)[:, act]
    params = {
        "q_weights_concentration": arr(np.asarray(posterior.weights.concentration)[act]),
        "q_ard_shape": arr(np.asarray(posterior.ard_precision.shape)[act][:, dims]),
        "q_ard_rate": arr(np.asarray(posterior.ard_precision.rate)[act][:, dims]),
        "q_rows_loc": arr(rows_mean),
        "q_rows_scale_tril": arr(_chol(rows_cov)),
        "q_centres_loc": arr(np.asarray(centres.mean)[act][:, dims]),
        "q_centres_scale_tril": arr(_chol(np.asarray(centres.cov)[act][:, dims][:, :, dims])),
        "q_latent_precision_shape": arr(np.asarray(posterior.latent_precision.shape)[act][:, dims]),
        "q_latent_precision_rate": arr(np.asarray(posterior.latent_precision.rate)[act][:, dims]),
        "q_assignment_probs": _floor_simplex(arr(resp / resp.sum(-1, keepdims=True))),
        "q_latent_loc": arr(np.asarray(lat.latent_mean)[:, dims]),
        "q_latent_scale_tril": arr(_chol(np.asarray(lat.latent_cov)[:, dims][:, :, dims])),
    }
    noise = posterior.noise_precision
    if isinstance(noise, QPoint):
        params["noise_precision"] = arr(noise.value)
    else:  # per-component noise keeps the active components' factors
        shape, rate = np.asarray(noise.shape), np.asarray(noise.rate)
        params["q_noise_shape"] = arr(shape[act] if shape.ndim == 2 else shape)
        params["q_noise_rate"] = arr(rate[act] if rate.ndim == 2 else rate)
    return params


def _cov(tril: Array) -> Array:
    return tril @ jnp.swapaxes(tril, -1, -2)


def svi_params_to_posterior(params: dict[str, Array]) -> Posterior:
    """The :class:`~gcmfa.inference.posterior.Posterior` of a meanfield ``param_map``.

    All components and dimensions are active. The inverse of :func:`guide_params_from_cavi` on
    the active part.
    """
    conc = jnp.asarray(params["q_weights_concentration"])
    num_components = conc.shape[0]
    latent_dim = params["q_ard_shape"].shape[-1]
    if "q_noise_shape" in params:
        noise = QGamma(params["q_noise_shape"], params["q_noise_rate"])
    else:
        noise = QPoint(params["noise_precision"])
    return Posterior(
        weights=QDirichlet(conc),
        ard_precision=QGamma(params["q_ard_shape"], params["q_ard_rate"]),
        loadings=QRowGaussian(params["q_rows_loc"], _cov(params["q_rows_scale_tril"])),
        centres=QGaussian(params["q_centres_loc"], _cov(params["q_centres_scale_tril"])),
        latent_precision=QGamma(
            params["q_latent_precision_shape"], params["q_latent_precision_rate"]
        ),
        noise_precision=noise,
        active=jnp.ones((num_components,), bool),
        active_dims=jnp.ones((latent_dim,), bool),
    )


def svi_params_to_local(params: dict[str, Array]) -> LocalPosterior:
    """The :class:`~gcmfa.inference.posterior.LocalPosterior` of a meanfield ``param_map``."""
    return LocalPosterior(
        resp=params["q_assignment_probs"],
        latent_mean=params["q_latent_loc"],
        latent_cov=_cov(params["q_latent_scale_tril"]),
    )


def autonormal_init_values(state) -> dict[str, Array]:
    """Constrained site values (posterior means) of a CAVI fit, to centre an AutoNormal on.

    Compact (active components and dimensions). Keys: the model's continuous site names.
    """
    posterior, local = _split_state(state)
    act = np.asarray(posterior.active, dtype=bool)
    dims = np.asarray(posterior.active_dims, dtype=bool)
    dtype = jnp.asarray(posterior.loadings.mean).dtype
    pm = posterior_means(posterior)
    values = {
        "weights": pm.weights,
        "ard_precision": np.asarray(expected_precision(posterior.ard_precision))[act][:, dims],
        "loadings": pm.loadings,
        "means": pm.means,
        "centres": pm.centres,
        "latent_precision": 1.0 / pm.latent_variances,
    }
    noise = posterior.noise_precision
    if not isinstance(noise, QPoint):
        iso = np.ndim(noise.shape) == 0  # the site is one precision
        values["noise_precision"] = 1.0 / (pm.noise_variances[0] if iso else pm.noise_variances)
    if local is not None:
        values["latent"] = np.asarray(local.latent_mean)[:, dims]
    return {k: jnp.asarray(v, dtype) for k, v in values.items()}
