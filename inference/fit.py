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

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.inference.alignment import post_coordinate
from gcmfa.inference.backends import GCMFABackend, VBMFABackend, active_dimensions
from gcmfa.inference.fit_options import (
    NOISE_CHOICES,
    FitMethod,
    FitOptions,
    FitOutput,
    Progress,
    SVIOptions,
)
from gcmfa.inference.guide_params import svi_params_to_posterior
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
from gcmfa.models.priors import (
    GCMFAPrior,
    default_prior,
    noise_structure,
    with_noise_structure,
)
from gcmfa.models.types import GCMFAConfig, GCMFAParams

__all__ = [
    "FIT_METHODS",
    "NOISE_CHOICES",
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
    "fit_with_noise_choice",
    "register_fit_method",
]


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


def _structure(options: FitOptions) -> str | None:
    """The noise structure to fit: ``options.noise``, or ``None`` (the prior's own) for auto."""
    return None if options.noise == "auto" else options.noise


def fit_with_noise_choice(fit_once, x, options: FitOptions, *, progress=None) -> FitOutput:
    """``options.noise == "auto"``: choose between the shared diagonal $\\Psi$ and $\\sigma^2 I$ by F.

    ``fit_once(x, options, progress=...)`` fits one noise structure. With ``"auto"`` it first
    fits the prior's own structure; if that is the shared diagonal $\\Psi$ and the fit calls
    more than :data:`gcmfa.inference.noise_share.NOISE_WARNING_SHARE` of some coordinate's
    variance noise, it fits $\\sigma^2 I$ too and keeps the fit with the higher bound. Both bounds
    are lower bounds on the evidence of the same data under the same priors but for the noise
    (the isotropic precision's prior is the diagonal one's mean shape and rate,
    :func:`gcmfa.models.priors.with_noise_structure`), so F compares them. Why the trigger: a
    diagonal $\\Psi$ may absorb a coordinate the latent space should carry (the S-curve's
    axis-aligned height) and the search then never leaves that optimum; where no coordinate is
    absorbed the second fit would cost a whole search for bounds within the noise prior's few
    nats. The summary's ``noise_choice`` says what was compared, the bounds and the choice.
    """
    def record(out: FitOutput, choice: dict) -> FitOutput:
        # the --json summary and the model file's header say the same
        out.summary["noise_choice"] = out.fitted.meta["summary"]["noise_choice"] = choice
        return out

    if options.noise != "auto":
        out = fit_once(x, options, progress=progress)
        return record(out, {"chosen": out.summary["noise"], "rule": "given"})
    first = fit_once(x, options, progress=progress)
    flagged = list(first.summary.get("noise_warning") or [])
    own = first.summary["noise"]
    ml2 = options.prior is not None and options.prior.noise_precision is None
    if not flagged or own != "diagonal" or ml2:
        why = ("no coordinate mostly noise" if not flagged else
               "the prior's noise is not a shared diagonal Gamma factor")  # fmt: skip
        return record(first, {"chosen": own, "elbo": {own: first.summary["elbo"]},
                              "flagged": flagged, "rule": f"{why}: the prior's structure, "
                              "no comparison"})  # fmt: skip
    second = fit_once(x, dataclasses.replace(options, noise="isotropic"), progress=progress)
    best = second if second.summary["elbo"] > first.summary["elbo"] else first
    return record(best, {
        "chosen": best.summary["noise"],
        "elbo": {"diagonal": first.summary["elbo"], "isotropic": second.summary["elbo"]},
        "flagged": flagged,
        "rule": "the diagonal fit called these coordinates mostly noise: the higher F of the "
        "diagonal and the isotropic fit",
    })  # fmt: skip


def fit_vbgcmfa(x, options: FitOptions = FitOptions(), *, progress: Progress | None = None):
    """Fit the VBGCMFA with model selection (or a fixed structure) and package the result.

    The noise structure is ``options.noise`` (:func:`fit_with_noise_choice` for ``"auto"``).

    With ``options.components`` and ``latent_dim`` given the structure is fixed (capacity = S,
    d_max = d, k-means initial responsibilities in the latent initialisation, no pruning);
    otherwise S starts at 1 in a capacity of ``max_components`` and d is read by ARD from
    ``max_latent_dim``, by the search ``options.search`` (default
    :data:`gcmfa.inference.selection.VBGCMFA_SEARCH`).

    Returns:
      :class:`FitOutput` whose ``fitted`` holds the compact point parameters (posterior means of
      the active components and dimensions) and the full posterior.
    """
    return fit_with_noise_choice(_fit_vbgcmfa, x, options, progress=progress)


def _fit_vbgcmfa(x, options: FitOptions, *, progress: Progress | None = None) -> FitOutput:
    t0 = time.perf_counter()
    x = np.asarray(x)
    k_cap, d_cap = options.capacity
    search = _search(options, VBGCMFA_SEARCH)
    backend = GCMFABackend(x, GCMFAConfig(k_cap, d_cap, x.shape[1]), options.prior,
                           dtype=options.dtype, max_iter=options.max_iter, tol=options.tol,
                           noise=_structure(options))  # fmt: skip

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
        seconds=time.perf_counter() - t0, selection=result, noise=backend.noise,
        **noise_report(x, params),
    )  # fmt: skip
    meta = _header(
        summary, options, backend.prior, init=options.init, noise=backend.noise,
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
      ``selection.extra["alignment"]`` the LLC solution. The noise (Beal's ML-II point estimate)
      is ``"diagonal"`` or ``"isotropic"``, chosen by :func:`fit_with_noise_choice` for ``"auto"``
      on the VBMFA bound.
    """
    if options.noise == "component":
        raise ValueError(
            "post-coordination shares one Psi (diagonal or isotropic) across components"
        )
    return fit_with_noise_choice(_fit_post_coordination, x, options, progress=progress)


def _fit_post_coordination(x, options: FitOptions, *, progress=None) -> FitOutput:
    t0 = time.perf_counter()
    x = np.asarray(x)
    k_cap, d_cap = options.capacity
    search = _search(options, BEAL_SEARCH)  # the VBMFA backend masks no dimension (mask_dims)
    backend = VBMFABackend(x, GCMFAConfig(k_cap, d_cap, x.shape[1]), options.prior,
                           dtype=options.dtype, max_iter=options.max_iter, tol=options.tol,
                           noise=_structure(options))  # fmt: skip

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
        seconds=time.perf_counter() - t0, selection=result, noise=backend.noise,
        **noise_report(x, params),
    )  # fmt: skip
    meta = _header(
        summary, options, backend.prior,
        elbo_kind="VBMFA bound (Beal 2003), not comparable with the VBGCMFA bound",
        restarts={"count": int(options.restarts), "elbo": restart_elbos}, noise=backend.noise,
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
    if _structure(options) is not None:
        prior = with_noise_structure(prior, options.noise)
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
        noise=noise_structure(prior.noise_precision),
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
                              "Beal's VBMFA, then the Teh-Roweis alignment (paper Sect. 5.3)",
                              ("auto", "diagonal", "isotropic")))  # fmt: skip
register_fit_method(FitMethod("svi", fit_svi_method, None, False,
                              "NumPyro SVI of the meanfield guide on a fixed S and d"))  # fmt: skip
