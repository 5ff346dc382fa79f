"""Stochastic variational inference (NumPyro SVI) on the very model of :mod:`gcmfa.models.gcmfa`.

Two guides (:mod:`gcmfa.inference.guides`: ``"meanfield"``, CAVI's own family with q(s_n)
enumerated in the guide, whose objective is the paper's F; ``"autonormal"``, with s enumerated in
the model, a collapsed bound), both fitted with ``TraceEnum_ELBO(max_plate_nesting=1)``
(``Trace_ELBO`` when S = 1, see :func:`elbo_loss`).

Analytic KL divergences where NumPyro has them and one Gamma sampler for all Gamma-family draws
(:mod:`gcmfa.inference.guides`) keep the variance and the compilation time down; compiled SVI
runners and ELBO estimators are cached per structure.

The meanfield guide's parameters live in a ``param_map`` (constrained space, NumPyro's
convention): :mod:`gcmfa.inference.guide_params` makes one from data or a CAVI posterior and
converts back, so both inference paths produce the same type.

References:
  Li, Tian, Sclaroff, Yang. 3D human motion tracking with a coordinated mixture of factor
  analyzers. IJCV 87(1), 2010, Sect. 5.
  Beal. Variational algorithms for approximate Bayesian inference. PhD thesis, UCL, 2003, ch. 4.
  Obermeyer et al. Tensor variable elimination for plated factor graphs. ICML 2019 (TraceEnum).
"""

from __future__ import annotations

import contextlib
import time
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
from jax import Array
from numpyro import handlers
from numpyro.infer import SVI, Trace_ELBO, TraceEnum_ELBO
from tqdm.auto import tqdm

from gcmfa.inference.cavi_driver import init_state
from gcmfa.inference.guide_params import (
    autonormal_init_values,
    guide_params_from_cavi,
    init_guide_params,
)
from gcmfa.inference.guides import check_guide, make_guide, svi_model
from gcmfa.inference.initialise import initialise
from gcmfa.models.priors import GCMFAPrior
from gcmfa.models.types import GCMFAConfig

__all__ = ["cavi_start", "elbo_loss", "fit_svi", "mc_elbo"]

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
    fn = _elbo_fn(config, prior, check_guide(guide), num_particles, data)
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
    check_guide(guide)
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
# a common start for CAVI and SVI
# --------------------------------------------------------------------------------------------


def cavi_start(x, config: GCMFAConfig, prior: GCMFAPrior, *, init: str = "pca", seed: int = 0):
    """CAVI's starting state for a fixed structure (the same start for both methods).

    :func:`gcmfa.inference.initialise.initialise` (LLE or PCA coordinates, k-means
    responsibilities) followed by :func:`gcmfa.inference.cavi_driver.init_state` (two M-steps). Pass it as
    ``init`` to :func:`fit_svi` or to :func:`gcmfa.inference.cavi_driver.fit_cavi`.
    """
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
