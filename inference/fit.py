"""Fit a model to data: one options type, one output type, and one registry of fit methods.

Every method is one function with the same signature, ``fit(x (N, D), options: FitOptions, *,
progress=None) -> FitOutput``, registered in :data:`FIT_METHODS` (which ``gcmfa fit --method``
reads):

- ``"vbgcmfa"`` (:func:`fit_vbgcmfa`): the paper's VBGCMFA by CAVI, S chosen by splits, merges and
  deaths and d by ARD (:func:`gcmfa.inference.selection.select_structure`), or a fixed S and d;
- ``"post-coordination"`` (:func:`fit_post_coordination`): the paper's comparator (Sect. 5.3),
  Beal's VBMFA with its births and deaths, then the Teh-Roweis alignment;
- ``"svi"`` (:func:`fit_svi_method`): NumPyro SVI of the meanfield guide on a fixed structure.

:func:`register_fit_method` adds one. A :class:`FitOutput` carries the model as saved
(:class:`gcmfa.inference.io.FittedModel`: point parameters, posterior, JSON header, history), the
``--json`` summary (:func:`fit_summary`) and the search record.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.inference.alignment import post_coordinate
from gcmfa.inference.backends import GCMFABackend, VBMFABackend, active_dimensions
from gcmfa.inference.cavi import NOISE_MODELS
from gcmfa.inference.guide_params import svi_params_to_posterior
from gcmfa.inference.initialise import METHODS as INIT_METHODS
from gcmfa.inference.initialise import initialise, kmeans_responsibilities
from gcmfa.inference.io import FittedModel
from gcmfa.inference.noise_share import noise_report
from gcmfa.inference.posterior import posterior_means
from gcmfa.inference.selection import (
    BEAL_SEARCH,
    VBGCMFA_SEARCH,
    Record,
    SearchConfig,
    SelectionResult,
    select_structure,
)
from gcmfa.inference.svi import cavi_start, fit_svi
from gcmfa.models.priors import GCMFAPrior, default_prior
from gcmfa.models.types import GCMFAConfig, GCMFAParams

__all__ = [
    "FIT_METHODS",
    "FitMethod",
    "FitOptions",
    "FitOutput",
    "SVIOptions",
    "best_of_restarts",
    "describe_prior",
    "fit",
    "fit_post_coordination",
    "fit_summary",
    "fit_svi_method",
    "fit_vbgcmfa",
    "register_fit_method",
]


@dataclasses.dataclass(frozen=True)
class SVIOptions:
    """Settings of the ``svi`` method: Adam steps, step size and the guide (only ``"meanfield"``,
    CAVI's family, can be saved as a model)."""

    num_steps: int = 2000
    lr: float = 0.01
    guide: str = "meanfield"


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """What every fit method takes (the ``gcmfa fit`` flags).

    Attributes:
      max_components, max_latent_dim: the capacity K and d_max of model selection.
      components, latent_dim: a fixed S and d (both or neither; no model selection).
      init: the latent initialisation, one of :data:`gcmfa.inference.initialise.METHODS`
        (default Isomap: on the development half of the selection panel the paper's LLE left the
        S-curves at 9.6x the noise floor (median) and collapsed separated clusters; Isomap 1.2x;
        ``docs/decisions.md``, "Model search").
      seed: seed of the initialisation's k-means / embedding and of the split draws.
      restarts: repeat with seeds ``seed, seed + 1, ...`` and keep the highest F.
      prior: the prior objects (:class:`gcmfa.models.priors.GCMFAPrior`); ``None``: the
        documented data-scaled defaults (:func:`gcmfa.models.priors.default_prior`).
      dtype: working float dtype (``None``: float64 under ``jax_enable_x64``, else float32).
      max_iter, tol: sweeps per re-convergence and the relative change of F that stops them.
      noise: ``"diagonal"`` (the paper's shared diagonal $\\Psi$) or ``"isotropic"``.
      n_neighbors, eigen_solver: the LLE / Isomap neighbourhood and LLE's eigen-solver.
      search: the model search (:class:`gcmfa.inference.selection.SearchConfig`); ``None``: the
        method's own (:data:`FIT_METHODS`).
      svi: the ``svi`` method's settings.
    """

    max_components: int = 20
    max_latent_dim: int = 5
    components: int | None = None
    latent_dim: int | None = None
    init: str = "isomap"
    seed: int = 0
    restarts: int = 1
    prior: GCMFAPrior | None = dataclasses.field(default=None, compare=False)
    dtype: Any = None
    max_iter: int = 500
    tol: float = 1e-6
    noise: str = "diagonal"
    n_neighbors: int = 12
    eigen_solver: str = "auto"
    search: SearchConfig | None = None
    svi: SVIOptions = SVIOptions()

    def __post_init__(self):
        if (self.components is None) != (self.latent_dim is None):
            raise ValueError("components and latent_dim: give both (a fixed structure) or neither")
        for name in ("max_components", "max_latent_dim", "components", "latent_dim", "restarts",
                     "max_iter"):  # fmt: skip
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value}")
        if self.init not in INIT_METHODS:
            raise ValueError(f"init must be one of {INIT_METHODS}, got {self.init!r}")
        if self.noise not in NOISE_MODELS:
            raise ValueError(f"noise must be one of {NOISE_MODELS}, got {self.noise!r}")
        if not self.tol > 0:
            raise ValueError(f"tol must be positive, got {self.tol}")

    @property
    def fixed(self) -> bool:
        """A fixed structure (S and d given): no model selection."""
        return self.components is not None

    @property
    def capacity(self) -> tuple[int, int]:
        """(K, d_max): the fixed S and d, or the capacity of model selection."""
        if self.fixed:
            return int(self.components), int(self.latent_dim)
        return int(self.max_components), int(self.max_latent_dim)


class FitOutput(NamedTuple):
    """A fitted model ready to save, its JSON summary and the search record (``None`` for SVI)."""

    fitted: FittedModel
    summary: dict
    selection: SelectionResult | None


Progress = Callable[[Record], None]


class FitMethod(NamedTuple):
    """An entry of :data:`FIT_METHODS`.

    :param fit: ``fit(x, options, *, progress=None) -> FitOutput``.
    :param search: the method's default model search, or ``None`` if it fits a fixed structure
      only (then ``options.components`` and ``options.latent_dim`` are required).
    :param restarts: whether ``options.restarts > 1`` is supported.
    """

    name: str
    fit: Callable[..., FitOutput]
    search: SearchConfig | None
    restarts: bool
    description: str


# ----------------------------------------------------------------------------- shared parts


def describe_prior(prior: GCMFAPrior) -> dict:
    """A JSON description of the prior objects (family and hyperparameters)."""
    out = {}
    for name in prior._fields:
        value = getattr(prior, name)
        if value is None:
            out[name] = None
            continue
        out[name] = {"family": type(value).__name__}
        for f in value._fields:
            arr = np.asarray(getattr(value, f))
            out[name][f] = arr.tolist() if arr.size <= 64 else f"array{arr.shape}"
    return out


def fit_summary(
    method: str,
    *,
    num_components: int,
    latent_dim: int,
    elbo: float,
    elbo_trace,
    iterations: int,
    seconds: float,
    selection: SelectionResult | None = None,
    **extra,
) -> dict:
    """The ``--json`` summary of a fit (keys fixed by the CLI contract), for every method."""
    sel = selection
    return {
        "method": method,
        "num_components": int(num_components),
        "latent_dim": int(latent_dim),
        "elbo": float(elbo),
        "elbo_trace": [float(f) for f in elbo_trace],
        "iterations": int(iterations),
        "seconds": float(seconds),
        "splits_tried": int(sel.splits_tried) if sel else 0,
        "splits_accepted": int(sel.splits_accepted) if sel else 0,
        "merges_tried": int(sel.merges_tried) if sel else 0,
        "merges_accepted": int(sel.merges_accepted) if sel else 0,
        **extra,
    }


def _header(summary: dict, options: FitOptions, prior: GCMFAPrior, **extra) -> dict:
    """The model file's JSON header: what every method records, then its own keys."""
    return {
        "method": summary["method"],
        "elbo": summary["elbo"],
        "seed": int(options.seed),
        "prior": describe_prior(prior),
        **extra,
        "summary": {k: v for k, v in summary.items() if k != "elbo_trace"},
    }


def best_of_restarts(run, seed: int, restarts: int) -> tuple[SelectionResult, list[float]]:
    """Random restarts: ``run(seed + r)`` for ``r < restarts``; the result with the highest F, and
    the F of every restart (in order). Why restarts: the split search is greedy and random
    (``docs/decisions.md``, "Model search")."""
    if restarts < 1:
        raise ValueError("restarts must be >= 1")
    best, elbos = None, []
    for r in range(restarts):
        res = run(seed + r)
        elbos.append(float(res.elbo))
        if best is None or res.elbo > best.elbo:
            best = res
    return best, elbos


def _search(options: FitOptions, default: SearchConfig) -> SearchConfig:
    search = options.search if options.search is not None else default
    return search.fixed() if options.fixed else search


def _numpy_params(params: GCMFAParams) -> GCMFAParams:
    return type(params)(*(np.asarray(a) for a in params))


# ----------------------------------------------------------------------------- the methods


def fit_vbgcmfa(x, options: FitOptions = FitOptions(), *, progress: Progress | None = None):
    """Fit the VBGCMFA with model selection (or a fixed structure) and package the result.

    With ``options.components`` and ``latent_dim`` given the structure is fixed (capacity = S,
    d_max = d, k-means initial responsibilities in the latent initialisation, no pruning);
    otherwise S starts at 1 in a capacity of ``max_components`` and d is read by ARD from
    ``max_latent_dim``, by the search ``options.search`` (default
    :data:`gcmfa.inference.selection.VBGCMFA_SEARCH`).

    Returns:
      :class:`FitOutput` whose ``fitted`` holds the compact point parameters (posterior means of
      the active components and dimensions) and the full posterior.
    """
    t0 = time.perf_counter()
    x = np.asarray(x)
    k_cap, d_cap = options.capacity
    search = _search(options, VBGCMFA_SEARCH)
    backend = GCMFABackend(x, GCMFAConfig(k_cap, d_cap, x.shape[1]), options.prior,
                           dtype=options.dtype, max_iter=options.max_iter, tol=options.tol,
                           noise=options.noise)  # fmt: skip

    def run(seed_r: int) -> SelectionResult:
        start = initialise(x, capacity=k_cap, latent_dim=d_cap,
                           num_components=k_cap if options.fixed else 1, method=options.init,
                           seed=seed_r, n_neighbors=options.n_neighbors,
                           eigen_solver=options.eigen_solver)  # fmt: skip
        return select_structure(backend, start.resp, start.latent_mean, search,
                                key=jax.random.PRNGKey(seed_r), progress=progress)  # fmt: skip

    result, restart_elbos = best_of_restarts(run, options.seed, options.restarts)
    post = result.fit.state.posterior
    params = _numpy_params(posterior_means(post))
    summary = fit_summary(
        "vbgcmfa", num_components=result.num_components, latent_dim=params.latent_dim,
        elbo=result.elbo, elbo_trace=result.elbo_trace, iterations=result.iterations,
        seconds=time.perf_counter() - t0, selection=result, **noise_report(x, params),
    )  # fmt: skip
    meta = _header(
        summary, options, backend.prior, init=options.init, noise=options.noise,
        restarts={"count": int(options.restarts), "elbo": restart_elbos},
        capacity={"max_components": k_cap, "max_latent_dim": d_cap},
        ard_rule={
            "rule": "keep dim j iff sum_s (N_s/N) ||E[Lambda_s[:, j]]||^2 E[Sigma_s,jj] "
            "> threshold * mean_i E[Psi_ii]",
            "threshold": search.ard_threshold,
            "dim_variance": result.dim_variance.tolist(),
            "noise_level": result.noise_level,
            "dim_rho": result.extra["dim_rho"],
            "component_dims": result.extra["component_dims"],
        },
    )  # fmt: skip
    history = [r.to_json() for r in result.history]
    return FitOutput(FittedModel(params, post, meta, history), summary, result)


def fit_post_coordination(x, options: FitOptions = FitOptions(), *, progress=None):
    """The post-coordination comparator (paper Sect. 5.3): VBMFA with Beal's births and deaths
    (default search :data:`gcmfa.inference.selection.BEAL_SEARCH`), then the Teh-Roweis alignment.

    S is chosen by :func:`gcmfa.inference.selection.select_structure` with the VBMFA backend; the
    global d by the same ARD rule on the mass-weighted, per-component sorted column variances
    $\\|E[\\Lambda_{s,:j}]\\|^2$ (local $z \\sim N(0, I)$) against the mean noise variance
    (:func:`gcmfa.inference.alignment.post_coordinate`). ``options.init`` is not used (VBMFA has
    no global coordinates; fixed-S starts are k-means in data space). ``restarts`` keeps the VBMFA
    fit with the highest bound over seeds ``seed, seed + 1, ...``.

    Returns:
      :class:`FitOutput`; ``fitted.params`` has full (S, d, d) latent covariances and
      ``selection.extra["alignment"]`` the LLC solution.
    """
    t0 = time.perf_counter()
    x = np.asarray(x)
    k_cap, d_cap = options.capacity
    search = _search(options, BEAL_SEARCH)  # the VBMFA backend masks no dimension (mask_dims)
    backend = VBMFABackend(x, GCMFAConfig(k_cap, d_cap, x.shape[1]), options.prior,
                           dtype=options.dtype, max_iter=options.max_iter, tol=options.tol,
                           noise=options.noise)  # fmt: skip

    def run(seed_r: int) -> SelectionResult:
        resp0 = kmeans_responsibilities(x, k_cap if options.fixed else 1, k_cap, seed=seed_r)
        return select_structure(backend, resp0, None, search, key=jax.random.PRNGKey(seed_r),
                                progress=progress)  # fmt: skip

    result, restart_elbos = best_of_restarts(run, options.seed, options.restarts)
    if options.fixed:
        d = d_cap
    else:
        kept = active_dimensions(result.dim_variance, result.noise_level, search.ard_threshold)
        d = max(int(np.sum(kept)), 1)
    params, alignment = post_coordinate(result.fit.state, x, d, result.noise_level,
                                        ard_threshold=search.ard_threshold,
                                        n_neighbors=options.n_neighbors)  # fmt: skip
    summary = fit_summary(
        "post-coordination", num_components=result.num_components, latent_dim=d,
        elbo=result.elbo, elbo_trace=result.elbo_trace, iterations=result.iterations,
        seconds=time.perf_counter() - t0, selection=result, **noise_report(x, params),
    )  # fmt: skip
    meta = _header(
        summary, options, backend.prior,
        elbo_kind="VBMFA bound (Beal 2003), not comparable with the VBGCMFA bound",
        restarts={"count": int(options.restarts), "elbo": restart_elbos}, noise=options.noise,
        capacity={"max_components": k_cap, "max_latent_dim": d_cap},
        alignment={"n_neighbors": options.n_neighbors,
                   "eigenvalues": alignment.eigenvalues.tolist()},
        ard_rule={
            "rule": "keep d = #{j: sum_s (N_s/N) sorted_j ||E[Lambda_s[:, j]]||^2 "
            "> threshold * mean_i Psi_ii}",
            "threshold": search.ard_threshold,
            "dim_variance": result.dim_variance.tolist(),
            "noise_level": result.noise_level,
        },
    )  # fmt: skip
    result.extra["alignment"] = alignment
    history = [r.to_json() for r in result.history]
    return FitOutput(FittedModel(params, None, meta, history), summary, result)


def fit_svi_method(x, options: FitOptions, *, progress=None):
    """The ``svi`` method: meanfield SVI (:func:`gcmfa.inference.svi.fit_svi`) on a fixed
    structure, from CAVI's starting state (:func:`gcmfa.inference.svi.cavi_start`).

    SVI does no model selection, so ``options.components`` and ``latent_dim`` are required. The
    summary's ``elbo`` is the mean of the single-particle ELBO estimates over the last 10 % of the
    steps (``elbo_se`` their standard error). ``progress`` (any truthy value) shows a tqdm bar.
    """
    if not options.fixed:
        raise ValueError("SVI does no model selection: give components and latent_dim")
    if options.restarts != 1:
        raise ValueError("SVI runs once per fit: restarts must be 1")
    svi = options.svi
    if svi.guide != "meanfield":
        raise ValueError("only the meanfield guide can be saved as a model")
    dtype = options.dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
    x = jnp.asarray(np.asarray(x), dtype)
    config = GCMFAConfig(int(options.components), int(options.latent_dim), x.shape[1])
    prior = options.prior or default_prior(x, config.latent_dim, dtype=dtype)
    prior = jax.tree.map(lambda v: jnp.asarray(v, dtype), prior)  # one dtype in the SVI runner
    t0 = time.perf_counter()
    start = cavi_start(x, config, prior, init=options.init, seed=options.seed)
    params, trace, times = fit_svi(jax.random.PRNGKey(options.seed), x, config, prior, svi.guide,
                                   svi.num_steps, svi.lr, init=start,
                                   progress=bool(progress))  # fmt: skip
    seconds = time.perf_counter() - t0
    tail = trace[-max(1, svi.num_steps // 10) :]
    post = svi_params_to_posterior(params)
    summary = fit_summary(
        "svi", num_components=config.num_components, latent_dim=config.latent_dim,
        elbo=float(np.mean(tail)), elbo_trace=trace[:: max(1, svi.num_steps // 200)],
        iterations=svi.num_steps, seconds=seconds, guide=svi.guide,
        elbo_se=float(np.std(tail) / np.sqrt(tail.size)), svi_seconds=float(times[-1]),
    )  # fmt: skip
    meta = _header(summary, options, prior, guide=svi.guide, num_steps=svi.num_steps, lr=svi.lr)
    record = Record(step=0, proposal="fixed", parent=None, child=None, elbo_before=None,
                    elbo_after=summary["elbo"], accepted=True,
                    num_components=config.num_components, latent_dim=config.latent_dim,
                    iterations=svi.num_steps, seconds=seconds)  # fmt: skip
    fitted = FittedModel(_numpy_params(posterior_means(post)), post, meta, [record.to_json()])
    return FitOutput(fitted, summary, None)


# ----------------------------------------------------------------------------- the registry

FIT_METHODS: dict[str, FitMethod] = {}
"""Fit methods by name: what ``gcmfa fit --method`` offers."""


def register_fit_method(method: FitMethod) -> None:
    """Add (or replace) a fit method of :data:`FIT_METHODS`."""
    FIT_METHODS[method.name] = method


def fit(x, method: str = "vbgcmfa", options: FitOptions = FitOptions(), *, progress=None):
    """Fit ``x`` (N, D) with the registered ``method`` (:data:`FIT_METHODS`)."""
    if method not in FIT_METHODS:
        raise ValueError(f"unknown fit method {method!r} (one of {', '.join(FIT_METHODS)})")
    return FIT_METHODS[method].fit(x, options, progress=progress)


register_fit_method(FitMethod("vbgcmfa", fit_vbgcmfa, VBGCMFA_SEARCH, True,
                              "the VBGCMFA by CAVI, S and d chosen by the bound"))  # fmt: skip
register_fit_method(FitMethod("post-coordination", fit_post_coordination, BEAL_SEARCH, True,
                              "Beal's VBMFA, then the Teh-Roweis alignment (paper Sect. 5.3)"))  # fmt: skip
register_fit_method(FitMethod("svi", fit_svi_method, None, False,
                              "NumPyro SVI of the meanfield guide on a fixed S and d"))  # fmt: skip
