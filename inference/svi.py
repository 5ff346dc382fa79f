"""Stochastic variational inference (NumPyro SVI) on the very model of :mod:`gcmfa.models.gcmfa`.

Two guides, both fitted with ``TraceEnum_ELBO(max_plate_nesting=1)`` (``Trace_ELBO`` when S = 1,
see :func:`elbo_loss`):

``"meanfield"``
    A hand-written guide of the **same mean-field family as CAVI** (DESIGN §4, notes §3.3):
    $q(\\pi)\\,\\prod_s q(\\rho_s)\\,q(\\Sigma_s^{-1})\\,q(\\kappa_s)\\prod_i q([\\Lambda_s]_{i\\cdot}, \\mu_{s,i})
    \\;q(\\Psi^{-1})\\prod_n q(s_n)\\,q(g_n)$ with Dirichlet, Gamma, Gamma, full-covariance Gaussian,
    joint Gaussian per loading row and mean (Beal's augmented loading), Gamma, Categorical and
    full-covariance Gaussian factors. $q(s_n)$ is enumerated **in the guide**
    (``infer={"enumerate": "parallel"}``), so the sum over $s_n$ is exact and the objective is the
    paper's factorised bound $F$: at CAVI's parameters its Monte Carlo estimate equals
    :func:`gcmfa.inference.elbo` 's closed form up to Monte Carlo noise from the continuous factors.
    The joint row factor is sampled as $q(\\Lambda_{si\\cdot})\\,q(\\mu_{si} \\mid \\Lambda_{si\\cdot})$,
    both Gaussian, read off one Cholesky factor of the joint covariance (order $[\\Lambda_{si\\cdot},
    \\mu_{si}]$), which is exactly the joint density.

``"autonormal"``
    What a user tries first: ``AutoNormal`` (a diagonal Normal in unconstrained space) on every
    continuous site, with the discrete ``"assignment"`` site **enumerated in the model**
    (``config_enumerate``) and hidden from the autoguide (``handlers.block``, notes §8.2). This
    gives a **collapsed** bound, $E_q[\\log \\sum_s p(s)p(g\\mid s)p(x \\mid g, s)] + H[q]$: a
    different objective from $F$ (notes §8.3), tighter in $s$ but looser in every continuous factor
    (diagonal covariances, no mean-loading coupling). Its value is not comparable to $F$ term by
    term; compare the fitted moments instead.

Analytic KL divergences are used (``config_kl``) for the global sites whose prior does not depend
on other latent variables and for which NumPyro has the KL (the Dirichlet on $\\pi$, the Gammas on
$\\rho$, $\\Sigma^{-1}$ and $\\Psi^{-1}$): that lowers the variance and leaves the expected value,
the ELBO of the guide, unchanged. A prior without a registered KL (e.g.
:class:`gcmfa.models.priors.LogNormalPrior`) falls back to the Monte Carlo term.

All Gamma-family draws of the meanfield guide (and the Dirichlet, as normalised Gammas) come from
one ``jax.random.gamma`` call: its implicit-reparameterisation gradient dominates the compilation
time otherwise. Compiled SVI runners and ELBO estimators are cached per structure.

The meanfield guide's parameters live in a ``param_map`` (constrained space, NumPyro's
convention); :func:`guide_params_from_cavi` fills one from a CAVI posterior and
:func:`svi_params_to_posterior` converts back, so both inference paths produce the same type.

References:
  Li, Tian, Sclaroff, Yang. 3D human motion tracking with a coordinated mixture of factor
  analyzers. IJCV 87(1), 2010, Sect. 5.
  Beal. Variational algorithms for approximate Bayesian inference. PhD thesis, UCL, 2003, ch. 4.
  Obermeyer et al. Tensor variable elimination for plated factor graphs. ICML 2019 (TraceEnum).
"""

from __future__ import annotations

import contextlib
import functools
import time
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jax import Array
from numpyro import handlers
from numpyro.contrib.funsor import config_enumerate
from numpyro.distributions import constraints
from numpyro.infer import SVI, Trace_ELBO, TraceEnum_ELBO
from numpyro.infer.autoguide import AutoNormal
from numpyro.infer.initialization import init_to_median, init_to_value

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
from gcmfa.models.gcmfa import gcmfa_model
from gcmfa.models.priors import GCMFAPrior
from gcmfa.models.types import GCMFAConfig

GUIDES = ("meanfield", "autonormal")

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
    "q_noise_shape": "(D,)  (absent when the noise precision is a point estimate)",
    "q_noise_rate": "(D,)",
    "q_assignment_probs": "(N, S)",
    "q_latent_loc": "(N, d)",
    "q_latent_scale_tril": "(N, d, d)",
}

_ANALYTIC_KL_SITES = ("weights", "ard_precision", "latent_precision", "noise_precision")


def _check_guide(guide: str) -> str:
    if guide not in GUIDES:
        raise ValueError(f"guide must be one of {GUIDES}, got {guide!r}")
    return guide


# --------------------------------------------------------------------------------------------
# (a) the mean-field guide
# --------------------------------------------------------------------------------------------


def _joint_gamma(key: Array | None, shapes: list[Array]) -> list[Array]:
    """Unit-rate Gamma draws for several shape arrays with one (reparameterised) sampler call."""
    if key is None:  # unseeded (e.g. shape inference): any positive value will do
        return [jnp.ones_like(a) for a in shapes]
    flat = jnp.concatenate([jnp.reshape(a, (-1,)) for a in shapes])
    g = jax.random.gamma(key, flat, dtype=flat.dtype)
    out, start = [], 0
    for a in shapes:
        out.append(jnp.reshape(g[start : start + a.size], a.shape))
        start += a.size
    return out


class _PresampledGamma(dist.Gamma):
    """``Gamma(concentration, rate)`` whose ``sample`` returns a value drawn beforehand.

    Used to draw all the guide's Gamma-family sites in one sampler call; ``value`` must be a
    reparameterised draw from this Gamma. Being a ``Gamma``, it keeps Gamma's log density and KLs.
    """

    pytree_data_fields = ("value",)

    def __init__(self, concentration, rate, value, *, validate_args=None):
        self.value = value
        super().__init__(concentration, rate, validate_args=validate_args)

    def sample(self, key, sample_shape=()):
        return jnp.broadcast_to(self.value, sample_shape + self.batch_shape + self.event_shape)


class _PresampledDirichlet(dist.Dirichlet):
    """``Dirichlet(concentration)`` whose ``sample`` returns a value drawn beforehand."""

    pytree_data_fields = ("value",)

    def __init__(self, concentration, value, *, validate_args=None):
        self.value = value
        super().__init__(concentration, validate_args=validate_args)

    def sample(self, key, sample_shape=()):
        return jnp.broadcast_to(self.value, sample_shape + self.batch_shape + self.event_shape)


def meanfield_guide(
    data: Array | None,
    config: GCMFAConfig,
    prior: GCMFAPrior,
    num_data: int | None = None,
) -> None:
    """The mean-field guide of CAVI's family, for :func:`gcmfa.models.gcmfa.gcmfa_model`.

    Takes the model's arguments. Its parameters must be supplied (``init_params`` /
    ``param_map``, e.g. from :func:`init_guide_params` or :func:`guide_params_from_cavi`); the
    ``numpyro.param`` defaults below only fix shapes.
    """
    num_components, latent_dim, obs_dim = config.num_components, config.latent_dim, config.obs_dim
    if data is not None:
        num_data = data.shape[0]
    dtype = data.dtype if data is not None else jnp.result_type(float)
    S, d, D, N = num_components, latent_dim, obs_dim, num_data
    pos = constraints.positive
    chol = constraints.lower_cholesky

    def ones(*shape):
        return jnp.ones(shape, dtype)

    def eye(n, *batch):
        return jnp.broadcast_to(jnp.eye(n, dtype=dtype), batch + (n, n))

    kl_sites = analytic_kl_sites(prior, config)

    def infer(name):
        # replay copies the guide's infer dict onto the model site, so the flag lives here
        return {"kl": "analytic"} if name in kl_sites else {}

    # All Gamma-family parameters first, so that one jax.random.gamma call draws every Gamma and the
    # Dirichlet (normalised Gammas): one implicit-reparameterisation sampler to compile, not five.
    conc = numpyro.param("q_weights_concentration", ones(S), constraint=pos)
    a = numpyro.param("q_ard_shape", ones(S, d), constraint=pos)
    b = numpyro.param("q_ard_rate", ones(S, d), constraint=pos)
    la = numpyro.param("q_latent_precision_shape", ones(S, d), constraint=pos)
    lb = numpyro.param("q_latent_precision_rate", ones(S, d), constraint=pos)
    shapes = [conc, a, la]
    if prior.noise_precision is not None:
        na = numpyro.param("q_noise_shape", ones(D), constraint=pos)
        nb = numpyro.param("q_noise_rate", ones(D), constraint=pos)
        shapes.append(na)
    draws = _joint_gamma(numpyro.prng_key(), shapes)

    numpyro.sample(
        "weights",
        _PresampledDirichlet(conc, draws[0] / draws[0].sum(-1, keepdims=True)),
        infer=infer("weights"),
    )
    with numpyro.plate("components", S, dim=-1):
        numpyro.sample(
            "ard_precision",
            _PresampledGamma(a, b, draws[1] / b).to_event(1),
            infer=infer("ard_precision"),
        )

        rows_loc = numpyro.param("q_rows_loc", jnp.zeros((S, D, d + 1), dtype))
        rows_tril = numpyro.param("q_rows_scale_tril", eye(d + 1, S, D), constraint=chol)
        # q(Lambda_si, mu_si) = q(Lambda_si) q(mu_si | Lambda_si), read off the joint Cholesky factor
        # L = [[L_ll, 0], [l_ml, l_mm]]: Lambda = a + L_ll e1, mu = b + l_ml.e1 + l_mm e2.
        l_ll = rows_tril[..., :d, :d]
        loadings = numpyro.sample(
            "loadings", dist.MultivariateNormal(rows_loc[..., :d], scale_tril=l_ll).to_event(1)
        )
        l_inv = jax.scipy.linalg.solve_triangular(l_ll, eye(d, S, D), lower=True)
        e1 = jnp.einsum("...ikl,...il->...ik", l_inv, loadings - rows_loc[..., :d])
        cond_loc = rows_loc[..., d] + jnp.einsum("...ik,...ik->...i", rows_tril[..., d, :d], e1)
        numpyro.sample("means", dist.Normal(cond_loc, rows_tril[..., d, d]).to_event(1))

        c_loc = numpyro.param("q_centres_loc", jnp.zeros((S, d), dtype))
        c_tril = numpyro.param("q_centres_scale_tril", eye(d, S), constraint=chol)
        numpyro.sample("centres", dist.MultivariateNormal(c_loc, scale_tril=c_tril))

        numpyro.sample(
            "latent_precision",
            _PresampledGamma(la, lb, draws[2] / lb).to_event(1),
            infer=infer("latent_precision"),
        )
    if prior.noise_precision is not None:
        numpyro.sample(
            "noise_precision",
            _PresampledGamma(na, nb, draws[3] / nb).to_event(1),
            infer=infer("noise_precision"),
        )

    with numpyro.plate("data", N, dim=-1):
        probs = numpyro.param("q_assignment_probs", ones(N, S) / S, constraint=constraints.simplex)
        numpyro.sample("assignment", dist.Categorical(probs), infer={"enumerate": "parallel"})
        m = numpyro.param("q_latent_loc", jnp.zeros((N, d), dtype))
        c = numpyro.param("q_latent_scale_tril", eye(d, N), constraint=chol)
        numpyro.sample("latent", dist.MultivariateNormal(m, scale_tril=c))


def _has_kl(q: dist.Distribution, p: dist.Distribution) -> bool:
    try:
        dist.kl_divergence(q, p)
    except NotImplementedError:
        return False
    return True


def analytic_kl_sites(prior: GCMFAPrior, config: GCMFAConfig) -> tuple[str, ...]:
    """The global sites whose KL is computed in closed form for this prior (see module docs)."""
    S, d, D = config.num_components, config.latent_dim, config.obs_dim

    def gamma(*shape):
        return dist.Gamma(jnp.ones(shape), jnp.ones(shape)).to_event(1)

    pairs = {
        "weights": (dist.Dirichlet(jnp.ones(S)), prior.weights.distribution(S)),
        "ard_precision": (gamma(S, d), prior.ard.distribution((d,)).expand((S,))),
        "latent_precision": (
            gamma(S, d),
            prior.latent_precision.distribution((d,)).expand((S,)),
        ),
    }
    if prior.noise_precision is not None:
        pairs["noise_precision"] = (gamma(D), prior.noise_precision.distribution((D,)))
    return tuple(name for name in _ANALYTIC_KL_SITES if name in pairs and _has_kl(*pairs[name]))


def svi_model(prior: GCMFAPrior, config: GCMFAConfig, guide: str = "meanfield"):
    """The model as SVI sees it for ``guide``: analytic KLs marked, or ``assignment`` enumerated.

    Returns a callable with :func:`gcmfa_model` 's signature.
    """
    if _check_guide(guide) == "meanfield" or config.num_components == 1:
        return gcmfa_model
    return config_enumerate(gcmfa_model)


def make_guide(guide: str = "meanfield", init_values: dict[str, Array] | None = None):
    """The guide callable: :func:`meanfield_guide`, or an ``AutoNormal`` on the blocked model.

    Args:
      guide: ``"meanfield"`` or ``"autonormal"``.
      init_values: for ``"autonormal"``, constrained site values to centre the initial guide on
        (e.g. CAVI's posterior means, :func:`autonormal_init_values`); default: the prior median.
    """
    if _check_guide(guide) == "meanfield":
        return meanfield_guide
    init_loc_fn = init_to_value(values=init_values) if init_values else init_to_median
    return AutoNormal(handlers.block(gcmfa_model, hide=["assignment"]), init_loc_fn=init_loc_fn)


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
    if prior.noise_precision is not None:
        params["q_noise_shape"] = jnp.full((D,), 1.0 + N / 2, dtype)
        params["q_noise_rate"] = ((1.0 + N / 2) * noise_var).astype(dtype)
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


# --------------------------------------------------------------------------------------------
# the ELBO of a guide
# --------------------------------------------------------------------------------------------


def elbo_loss(num_particles: int = 1, config: GCMFAConfig | None = None):
    """The loss for both guides: ``TraceEnum_ELBO`` with one plate level (``"data"`` or
    ``"components"``); enumeration dims go at -2 and left.

    With S = 1 the assignment is deterministic (nothing to enumerate) and NumPyro 0.22's funsor
    bookkeeping fails on a size-1 plate ("Invalid shape: expected (), actual (1,)"), so the plain
    ``Trace_ELBO`` is used: the same objective (log q(s) = log p(s) = 0), Monte Carlo on every
    continuous site.
    """
    if config is not None and config.num_components == 1:
        return Trace_ELBO(num_particles=num_particles)
    return TraceEnum_ELBO(num_particles=num_particles, max_plate_nesting=1)


def _prior_key(prior: GCMFAPrior):
    """Hashable description of the prior's *structure* (families and shapes, not values)."""
    leaves, treedef = jax.tree.flatten(prior)
    return treedef, tuple((jnp.shape(v), jnp.result_type(v)) for v in leaves)


_ELBO_CACHE: dict = {}


def _elbo_fn(config: GCMFAConfig, prior: GCMFAPrior, guide: str, num_particles: int, data):
    """A jitted ``(key, params, data, prior) -> ELBO estimate``, cached per structure and data
    shape: an AutoNormal builds its prototype (plate sizes included) on its first trace, so a
    guide must not be reused for another number of data points."""
    cache_key = (config, _prior_key(prior), guide, num_particles, data.shape, str(data.dtype))
    if cache_key not in _ELBO_CACHE:
        model = svi_model(prior, config, guide)
        g = make_guide(guide)
        loss = elbo_loss(num_particles, config)

        @jax.jit
        def fn(key, params, data, prior):
            if guide == "autonormal":
                _prime_autoguide(g, data, config, prior)
            return -loss.loss(key, params, model, g, data, config, prior)

        _ELBO_CACHE[cache_key] = fn
    return _ELBO_CACHE[cache_key]


def mc_elbo(
    key: Array,
    params: dict[str, Array],
    data: Array,
    config: GCMFAConfig,
    prior: GCMFAPrior,
    *,
    guide: str = "meanfield",
    num_particles: int = 100,
    num_keys: int = 5,
) -> tuple[float, float, np.ndarray]:
    """Monte Carlo ELBO of ``guide`` at ``params`` with its standard error.

    Each of ``num_keys`` independent keys (``jax.random.split(key, num_keys)``) gives a
    ``num_particles``-particle estimate; the SE is their standard deviation over
    sqrt(num_keys). The same ``key`` gives the same particles for any ``params`` of the same
    shapes (common random numbers), so differences between two parameter sets are much less
    noisy than either estimate.

    Returns:
      (mean, standard error, the per-key estimates (num_keys,)).
    """
    data = jnp.asarray(data)
    fn = _elbo_fn(config, prior, _check_guide(guide), num_particles, data)
    with _quiet_single_component():
        values = np.asarray(
            [float(fn(k, params, data, prior)) for k in jax.random.split(key, num_keys)]
        )
    se = float(values.std(ddof=1) / np.sqrt(num_keys)) if num_keys > 1 else float("nan")
    return float(values.mean()), se, values


@contextlib.contextmanager
def _quiet_single_component():
    """Silence NumPyro's two warnings about the S = 1 assignment site, which is harmless: with one
    component it is a one-category (deterministic, log p = 0) site that ``Trace_ELBO`` sees in the
    model (it warns on tracing) and that the AutoNormal does not have (hidden from it, as at
    S > 1 where the model enumerates it)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Currently, SVI with Trace_ELBO")
        warnings.filterwarnings("ignore", message="Found vars in model but not guide")
        yield


def _prime_autoguide(guide, data, config, prior) -> None:
    """Let an AutoNormal build its prototype trace (it does so on its first call)."""
    if getattr(guide, "prototype_trace", None) is None:
        with handlers.block(), handlers.seed(rng_seed=0):
            guide(data, config, prior)


# --------------------------------------------------------------------------------------------
# the driver
# --------------------------------------------------------------------------------------------

_RUNNER_CACHE: dict = {}


def _runner(svi: SVI, config: GCMFAConfig, cache_key, length: int, state, data, prior):
    """A compiled ``(state, num_valid, data, prior) -> (state, elbos (length,))``: ``length`` SVI
    steps of which the first ``num_valid`` count (later ones are computed and discarded, so a
    shorter last chunk needs no second compilation)."""
    key = cache_key + (length,)
    if key not in _RUNNER_CACHE:

        def run(st, num_valid, data, prior):
            def body(st, i):
                new, loss = svi.update(st, data, config, prior)
                keep = i < num_valid
                st = jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, st)
                return st, jnp.where(keep, -loss, jnp.nan)

            return jax.lax.scan(body, st, jnp.arange(length))

        _RUNNER_CACHE[key] = jax.jit(run).lower(state, length, data, prior).compile()
    return _RUNNER_CACHE[key]


def fit_svi(
    key: Array,
    data: Array,
    config: GCMFAConfig,
    prior: GCMFAPrior,
    guide: str = "meanfield",
    num_steps: int = 1000,
    lr: float | Any = 0.01,
    init: Any = None,
    *,
    num_particles: int = 1,
    chunk_size: int = 50,
    progress: bool = False,
) -> tuple[dict[str, Array], np.ndarray, np.ndarray]:
    """Fit ``guide`` to ``data`` by SVI (Adam) on the ELBO of :func:`elbo_loss`.

    Args:
      key: PRNG key.
      data: (N, D) observations; their dtype is the working dtype.
      config: S, d, D (fixed structure: SVI does no model selection). For a CAVI ``init`` use
        :func:`compact_config` of it.
      prior: the prior objects; any prior with a ``distribution`` method, conjugate or not.
      guide: ``"meanfield"`` (CAVI's family, bound F) or ``"autonormal"`` (collapsed bound).
      num_steps: number of Adam steps.
      lr: Adam step size, or a schedule ``step -> size`` (e.g. ``optax.exponential_decay``).
      init: starting point. ``None``: :func:`init_guide_params` (meanfield) or the prior median
        (autonormal). A CAVI state (anything :func:`guide_params_from_cavi` accepts): its
        parameters (meanfield) or its posterior means (autonormal). A ``dict``: a ``param_map``
        for the guide (constrained space).
      num_particles: particles per gradient step.
      chunk_size: steps per jitted ``lax.scan`` chunk; wall-clock times are taken between chunks.
      progress: show a tqdm bar on stderr.

    Returns:
      ``(params, elbo_trace, times)``: the constrained ``param_map``; the per-step ELBO estimates
      (num_steps,) (``-loss`` with ``num_particles`` particles, so noisy: use :func:`mc_elbo` for
      a precise value); and the wall-clock seconds (num_steps,) at the end of each step, measured
      at chunk ends and interpolated linearly inside a chunk. Compilation is done before the clock
      starts and is not included (compiled runners are cached per structure).
    """
    _check_guide(guide)
    data = jnp.asarray(data)
    init_params = None
    init_values = None
    if isinstance(init, dict):
        init_params = init
    elif init is not None:
        if guide == "meanfield":
            init_params = guide_params_from_cavi(init)
        else:
            init_values = autonormal_init_values(init)
    k_init, k_run = jax.random.split(key)
    if guide == "meanfield" and init_params is None:
        init_params = init_guide_params(k_init, data, config, prior)

    model = svi_model(prior, config, guide)
    g = make_guide(guide, init_values)
    svi = SVI(model, g, numpyro.optim.Adam(lr), elbo_loss(num_particles, config))

    # SVI.init traces the model and guide; eagerly that is hundreds of op-by-op compilations
    # (measured on 2 CPU cores: 21 s for the meanfield guide, 2 s jitted, the same state).
    # Not for AutoNormal: it keeps the prototype trace it builds here, and a traced one holds
    # tracers that break the runner for a prior whose support depends on its parameters
    # (e.g. a TruncatedNormal's lower bound; test_svi_agreement checks it).
    def init(k, d, p, ip):
        return svi.init(k, d, config, p, init_params=ip)

    if guide == "meanfield":
        init = jax.jit(init)
    with _quiet_single_component():
        state = init(k_run, data, prior, init_params)
    # the compiled runner depends on the structure and, for autonormal, on nothing else either
    # (the initial values enter through the state), so it is cached
    cache_key = (
        guide,
        float(lr) if isinstance(lr, (int, float)) else id(lr),
        num_particles,
        config,
        data.shape,
        str(data.dtype),
        _prior_key(prior),
        id(svi) if guide == "autonormal" else None,
    )
    chunk_size = max(1, min(chunk_size, num_steps))
    with _quiet_single_component():
        run_chunk = _runner(svi, config, cache_key, chunk_size, state, data, prior)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=num_steps, desc=f"svi[{guide}]", leave=False)
    elbos, ends = [], []
    t0 = time.perf_counter()
    done = 0
    while done < num_steps:
        n = min(chunk_size, num_steps - done)
        state, e = run_chunk(state, n, data, prior)
        e.block_until_ready()
        elbos.append(np.asarray(e)[:n])
        ends.append((time.perf_counter() - t0, n))
        done += n
        if bar is not None:
            bar.update(n)
    if bar is not None:
        bar.close()
    times, prev = [], 0.0
    for t_end, n in ends:
        times.append(prev + (t_end - prev) * np.arange(1, n + 1) / n)
        prev = t_end
    params = jax.jit(svi.get_params)(state)  # the constraining transforms, compiled once
    return params, np.concatenate(elbos), np.concatenate(times)


# --------------------------------------------------------------------------------------------
# CAVI <-> SVI conversion
# --------------------------------------------------------------------------------------------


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
    else:
        params["q_noise_shape"] = arr(noise.shape)
        params["q_noise_rate"] = arr(noise.rate)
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
    if not isinstance(posterior.noise_precision, QPoint):
        values["noise_precision"] = 1.0 / pm.noise_variances
    if local is not None:
        values["latent"] = np.asarray(local.latent_mean)[:, dims]
    return {k: jnp.asarray(v, dtype) for k, v in values.items()}


# --------------------------------------------------------------------------------------------
# `gcmfa fit --method svi`
# --------------------------------------------------------------------------------------------


def cavi_start(x, config: GCMFAConfig, prior: GCMFAPrior, *, init: str = "pca", seed: int = 0):
    """CAVI's starting state for a fixed structure (the same start for both methods).

    :func:`gcmfa.inference.initialise.initialise` (LLE or PCA coordinates, k-means
    responsibilities) followed by :func:`gcmfa.inference.cavi.init_state` (two M-steps). Pass it as
    ``init`` to :func:`fit_svi` or to :func:`gcmfa.inference.cavi.fit_cavi`.
    """
    from gcmfa.inference.cavi import init_state
    from gcmfa.inference.initialise import initialise

    x = jnp.asarray(x)
    start = initialise(
        np.asarray(x),
        capacity=config.num_components,
        latent_dim=config.latent_dim,
        num_components=config.num_components,
        method=init,
        seed=seed,
    )
    return init_state(x, config, prior, start.resp, start.latent_mean, dtype=x.dtype)


def fit_svi_method(x, options: dict):
    """The ``svi`` method of ``gcmfa fit``: meanfield SVI on a fixed structure.

    ``options`` as in :func:`gcmfa.commands.fit.register_method`, plus optional ``guide``,
    ``num_steps`` (default 2000), ``lr`` (default 0.01). SVI does no model selection, so
    ``components`` and ``latent_dim`` must be given. The summary's ``elbo`` is the mean of the
    single-particle ELBO estimates over the last 10 % of the steps (``elbo_se`` their SE).
    """
    from gcmfa.errors import InputError
    from gcmfa.inference.io import FittedModel
    from gcmfa.inference.selection import FitOutput, describe_prior
    from gcmfa.models.priors import default_prior

    if options.get("components") is None or options.get("latent_dim") is None:
        raise InputError(
            "--method svi: SVI does no model selection; give --components and --latent-dim"
        )
    if int(options.get("restarts", 1)) != 1:
        raise InputError("--method svi: --restarts is not supported (one SVI run per fit)")
    guide = options.get("guide", "meanfield")
    if guide != "meanfield":
        raise InputError("--method svi: only the meanfield guide can be saved as a model")
    dtype = options.get("dtype") or jnp.float32
    x = jnp.asarray(np.asarray(x), dtype)
    config = GCMFAConfig(int(options["components"]), int(options["latent_dim"]), x.shape[1])
    prior = options.get("prior") or default_prior(x, config.latent_dim, dtype=dtype)
    seed = int(options.get("seed", 0))
    num_steps = int(options.get("num_steps", 2000))
    lr = float(options.get("lr", 0.01))
    t0 = time.perf_counter()
    start = cavi_start(x, config, prior, init=options.get("init", "pca"), seed=seed)
    params, trace, times = fit_svi(
        jax.random.PRNGKey(seed),
        x,
        config,
        prior,
        guide,
        num_steps,
        lr,
        init=start,
        progress=bool(options.get("progress")),
    )
    seconds = time.perf_counter() - t0
    tail = trace[-max(1, num_steps // 10) :]
    post = svi_params_to_posterior(params)
    point = posterior_means(post)
    point = type(point)(*(np.asarray(a) for a in point))
    summary = {
        "method": "svi",
        "guide": guide,
        "num_components": config.num_components,
        "latent_dim": config.latent_dim,
        "elbo": float(np.mean(tail)),
        "elbo_se": float(np.std(tail) / np.sqrt(tail.size)),
        "elbo_trace": [float(v) for v in trace[:: max(1, num_steps // 200)]],
        "iterations": num_steps,
        "seconds": seconds,
        "svi_seconds": float(times[-1]),
        "splits_tried": 0,
        "splits_accepted": 0,
    }
    meta = {
        "method": "svi",
        "guide": guide,
        "elbo": summary["elbo"],
        "num_steps": num_steps,
        "lr": lr,
        "seed": seed,
        "prior": describe_prior(prior),
        "summary": {k: v for k, v in summary.items() if k != "elbo_trace"},
    }
    history = [
        {
            "step": 0,
            "proposal": "fixed",
            "elbo_after": summary["elbo"],
            "accepted": True,
            "num_components": config.num_components,
            "latent_dim": config.latent_dim,
            "iterations": num_steps,
            "seconds": seconds,
        }
    ]
    fitted = FittedModel(params=point, posterior=post, meta=meta, history=history)
    return FitOutput(fitted, summary, None)


def register_fit_method(register) -> None:
    """Hook called by ``gcmfa fit``: registers ``--method svi``."""
    register("svi", fit_svi_method)
