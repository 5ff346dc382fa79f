"""The one ArviZ adapter: a fitted variational posterior (CAVI or SVI) as ``az.InferenceData``.

ArviZ has no converter for variational fits (arviz#2453), so draws are taken from q here and put
in a one-chain ``InferenceData`` with :func:`arviz.from_dict`. Written against **ArviZ 0.23.x**
(pinned ``<1``: 1.x changes ``from_dict`` 's first argument and ``summary`` 's interval; keep every
ArviZ call of the project in this module so a move to 1.x touches one file).

Groups:

- ``posterior``: ``num_draws`` draws of the global sites of :mod:`gcmfa.models.gcmfa`
  (``weights``, ``ard_precision``, ``loadings``, ``means``, ``centres``, ``latent_precision``,
  ``noise_precision``) with dims ``component``, ``latent_dim``, ``obs_dim``; coordinates are the
  capacity indices of CAVI's *active* components and dimensions (0..S-1 for SVI).
- ``sample_stats``: ``elbo`` (and ``elbo_seconds`` when times are given) over the optimisation
  ``iteration`` (one chain, one draw): the CAVI bound F per sweep or the SVI ELBO estimate per step.
- ``constant_data``: the model-selection history as arrays over ``selection_step``
  (``history_elbo``, ``history_accepted``, ``history_num_components``, ``history_latent_dim``);
  the full records are also in ``posterior.attrs["selection_history"]`` as JSON.

Use :func:`summary` for ``az.summary(kind="stats")``: with one chain the default ``kind="all"``
yields NaN r-hat (notes §6).
"""

from __future__ import annotations

import dataclasses
import json
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from numpyro.distributions import constraints
from numpyro.distributions.transforms import biject_to

from gcmfa.inference.guide_params import svi_params_to_posterior
from gcmfa.inference.posterior import CAVIState, Posterior, QPoint

GLOBAL_DIMS = {
    "weights": ["component"],
    "ard_precision": ["component", "latent_dim"],
    "loadings": ["component", "obs_dim", "latent_dim"],
    "means": ["component", "obs_dim"],
    "centres": ["component", "latent_dim"],
    "latent_precision": ["component", "latent_dim"],
    "noise_precision": ["obs_dim"],
}

_SUPPORT = {
    "weights": constraints.simplex,
    "ard_precision": constraints.positive,
    "latent_precision": constraints.positive,
    "noise_precision": constraints.positive,
    "loadings": constraints.real,
    "means": constraints.real,
    "centres": constraints.real,
}


def sample_posterior(key: Array, posterior: Posterior, num_draws: int) -> dict[str, np.ndarray]:
    """Draw the global sites from a :class:`~gcmfa.inference.posterior.Posterior`, compact.

    Only active components and dimensions are drawn. A point-estimated noise precision
    (:class:`~gcmfa.inference.posterior.QPoint`) is repeated in every draw.

    Returns:
      site name -> (num_draws, *site shape) with S = active components, d = active dimensions.
    """
    act = np.asarray(posterior.active, dtype=bool)
    dims = np.asarray(posterior.active_dims, dtype=bool)
    row_idx = np.concatenate([np.flatnonzero(dims), [dims.shape[0]]])
    alpha = jnp.asarray(np.asarray(posterior.weights.concentration)[act])
    a_ard = jnp.asarray(np.asarray(posterior.ard_precision.shape)[act][:, dims])
    b_ard = jnp.asarray(np.asarray(posterior.ard_precision.rate)[act][:, dims])
    w_mean = jnp.asarray(np.asarray(posterior.loadings.mean)[act][:, :, row_idx])
    w_cov = np.asarray(posterior.loadings.cov)[act][:, :, row_idx][:, :, :, row_idx]
    c_mean = jnp.asarray(np.asarray(posterior.centres.mean)[act][:, dims])
    c_cov = np.asarray(posterior.centres.cov)[act][:, dims][:, :, dims]
    a_lat = jnp.asarray(np.asarray(posterior.latent_precision.shape)[act][:, dims])
    b_lat = jnp.asarray(np.asarray(posterior.latent_precision.rate)[act][:, dims])
    noise = posterior.noise_precision
    point_noise = isinstance(noise, QPoint)
    if point_noise:
        a_noise = b_noise = jnp.ones_like(jnp.asarray(noise.value))
    else:  # per-component noise: the active components' factors
        a_noise, b_noise = np.asarray(noise.shape), np.asarray(noise.rate)
        if a_noise.ndim == 2:
            a_noise, b_noise = a_noise[act], b_noise[act]
        a_noise, b_noise = jnp.asarray(a_noise), jnp.asarray(b_noise)
    w_chol = jnp.asarray(_chol(w_cov), w_mean.dtype)
    c_chol = jnp.asarray(_chol(c_cov), c_mean.dtype)
    draws = _draw(
        key,
        num_draws,
        alpha,
        a_ard,
        b_ard,
        w_mean,
        w_chol,
        c_mean,
        c_chol,
        a_lat,
        b_lat,
        a_noise,
        b_noise,
    )
    if point_noise:
        value = jnp.asarray(noise.value)
        draws["noise_precision"] = jnp.broadcast_to(value, (num_draws,) + value.shape)
    return {k: np.asarray(v) for k, v in draws.items()}


@partial(jax.jit, static_argnums=1)
def _draw(
    key, n, alpha, a_ard, b_ard, w_mean, w_chol, c_mean, c_chol, a_lat, b_lat, a_noise, b_noise
):
    """All draws in one jitted call, with one Gamma sampler for every Gamma and the Dirichlet."""
    k_gamma, k_rows, k_centres = jax.random.split(key, 3)
    shapes = [alpha, a_ard, a_lat, a_noise]
    flat = jnp.concatenate([jnp.reshape(a, (-1,)) for a in shapes])
    g = jax.random.gamma(k_gamma, flat, (n, flat.size), flat.dtype)
    parts, start = [], 0
    for a in shapes:
        parts.append(jnp.reshape(g[:, start : start + a.size], (n,) + a.shape))
        start += a.size

    def gauss(k, mean, chol):
        eps = jax.random.normal(k, (n,) + mean.shape, mean.dtype)
        return mean + jnp.einsum("...ij,n...j->n...i", chol, eps)

    rows = gauss(k_rows, w_mean, w_chol)
    return {
        "weights": parts[0] / parts[0].sum(-1, keepdims=True),
        "ard_precision": parts[1] / b_ard,
        "loadings": rows[..., :-1],
        "means": rows[..., -1],
        "centres": gauss(k_centres, c_mean, c_chol),
        "latent_precision": parts[2] / b_lat,
        "noise_precision": parts[3] / b_noise,
    }


def _chol(cov: np.ndarray) -> np.ndarray:
    cov = np.asarray(cov, dtype=np.float64)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    jitter = 1e-12 * np.maximum(np.trace(cov, axis1=-2, axis2=-1), 1e-300)[..., None, None]
    return np.linalg.cholesky(cov + jitter * np.eye(cov.shape[-1]))


def sample_autonormal(
    key: Array, params: dict[str, Array], num_draws: int
) -> dict[str, np.ndarray]:
    """Draw the global sites from fitted AutoNormal parameters (``{site}_auto_loc/_auto_scale``).

    The autoguide is a diagonal Normal in unconstrained space; draws are mapped through the
    bijection to each site's support (simplex for the weights, positive for the precisions).
    """
    draws = {}
    for i, (name, support) in enumerate(_SUPPORT.items()):
        loc_key = f"{name}_auto_loc"
        if loc_key not in params:
            continue
        loc = jnp.asarray(params[loc_key])
        scale = jnp.asarray(params[f"{name}_auto_scale"])
        eps = jax.random.normal(jax.random.fold_in(key, i), (num_draws,) + loc.shape, loc.dtype)
        draws[name] = np.asarray(biject_to(support)(loc + scale * eps))
    return draws


def _jsonable(value: Any) -> Any:
    if hasattr(value, "to_json"):
        return value.to_json()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value).tolist()
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def _history_arrays(records: list[dict]) -> dict[str, np.ndarray]:
    def col(name, default, dtype):
        return np.asarray(
            [default if r.get(name) is None else r.get(name) for r in records], dtype=dtype
        )

    return {
        "history_elbo": col("elbo_after", np.nan, float),
        "history_accepted": col("accepted", False, bool),
        "history_num_components": col("num_components", -1, int),
        "history_latent_dim": col("latent_dim", -1, int),
    }


def to_inference_data(
    fitted: Any,
    *,
    num_draws: int = 500,
    key: Array | None = None,
    elbo_trace: Any = None,
    elbo_seconds: Any = None,
    history: Any = None,
    method: str | None = None,
):
    """Convert a fitted variational posterior to ``az.InferenceData`` (ArviZ 0.23).

    Args:
      fitted: a CAVI :class:`~gcmfa.inference.posterior.Posterior` or
        :class:`~gcmfa.inference.posterior.CAVIState`, a meanfield SVI ``param_map``
        (:func:`gcmfa.inference.svi.fit_svi`), or an AutoNormal SVI ``param_map``.
      num_draws: draws from q (one chain).
      key: PRNG key for the draws (default ``PRNGKey(0)``).
      elbo_trace: (T,) the bound per iteration (CAVI F per sweep, SVI ELBO per step).
      elbo_seconds: (T,) wall-clock seconds per iteration, stored alongside.
      history: the model-selection history: a list of records (objects with ``to_json``,
        dataclasses or dicts with ``elbo_after``, ``accepted``, ``num_components``,
        ``latent_dim``), stored as JSON in ``posterior.attrs`` and as arrays in
        ``constant_data``.
      method: a label stored in the attributes (e.g. ``"cavi"``, ``"svi-meanfield"``).

    Returns:
      ``arviz.InferenceData`` with the groups listed in the module docstring.
    """
    import arviz as az

    key = jax.random.PRNGKey(0) if key is None else key
    comp_coord = dim_coord = None
    if isinstance(fitted, CAVIState):
        fitted = fitted.posterior
    if isinstance(fitted, Posterior):
        draws = sample_posterior(key, fitted, num_draws)
        comp_coord = np.flatnonzero(np.asarray(fitted.active, dtype=bool))
        dim_coord = np.flatnonzero(np.asarray(fitted.active_dims, dtype=bool))
        method = method or "cavi"
    elif isinstance(fitted, dict) and any(k.endswith("_auto_loc") for k in fitted):
        draws = sample_autonormal(key, fitted, num_draws)
        method = method or "svi-autonormal"
    elif isinstance(fitted, dict) and "q_rows_loc" in fitted:
        draws = sample_posterior(key, svi_params_to_posterior(fitted), num_draws)
        method = method or "svi-meanfield"
    else:
        raise TypeError(f"cannot convert a {type(fitted).__name__} to InferenceData")

    num_components = draws["weights"].shape[-1]
    latent_dim = draws["ard_precision"].shape[-1]
    obs_dim = draws["loadings"].shape[-2]
    coords = {
        "component": comp_coord if comp_coord is not None else np.arange(num_components),
        "latent_dim": dim_coord if dim_coord is not None else np.arange(latent_dim),
        "obs_dim": np.arange(obs_dim),
    }
    posterior = {k: v[None] for k, v in draws.items()}
    dims = {k: GLOBAL_DIMS[k] for k in posterior}
    # the noise structure: (D,) shared, () isotropic, (S, D) per component
    dims["noise_precision"] = {1: ["obs_dim"], 0: [], 2: ["component", "obs_dim"]}[
        draws["noise_precision"].ndim - 1
    ]
    attrs = {"method": method, "num_draws": int(num_draws), "inference": "variational"}

    kwargs: dict[str, Any] = {}
    if elbo_trace is not None:
        trace = np.asarray(elbo_trace, dtype=float)
        stats = {"elbo": trace[None, None]}
        dims["elbo"] = ["iteration"]
        if elbo_seconds is not None:
            stats["elbo_seconds"] = np.asarray(elbo_seconds, dtype=float)[None, None]
            dims["elbo_seconds"] = ["iteration"]
        coords["iteration"] = np.arange(trace.shape[0])
        kwargs["sample_stats"] = stats
    if history is not None:
        records = _jsonable(list(history))
        attrs["selection_history"] = json.dumps(records)
        arrays = _history_arrays(records)
        kwargs["constant_data"] = arrays
        for name in arrays:
            dims[name] = ["selection_step"]
        coords["selection_step"] = np.arange(len(records))

    idata = az.from_dict(posterior=posterior, coords=coords, dims=dims, **kwargs)
    idata.posterior.attrs.update(attrs)
    return idata


def summary(idata, var_names: list[str] | None = None, **kwargs):
    """``az.summary(kind="stats")`` (mean, sd, hdi_3%, hdi_97% in ArviZ 0.23) of the posterior."""
    import arviz as az

    kwargs.setdefault("kind", "stats")
    return az.summary(idata, var_names=var_names, **kwargs)


def selection_history(idata) -> list[dict]:
    """The model-selection records stored by :func:`to_inference_data` (empty if none)."""
    raw = idata.posterior.attrs.get("selection_history")
    return json.loads(raw) if raw else []
