"""Resampling and log-weight utilities shared by the particle trackers.

The resamplers have blackjax's signature ``(key, weights, num_samples) -> idx``
(``blackjax.smc.resampling``), so swapping one for another is a one-word change. Weights are
normalised in log space (``logsumexp``), so log-weights of -1e4 (chamfer costs of a few hundred
pixels over a temperature of a few tenths) underflow nothing.

References:
  Kitagawa (1996), Monte Carlo filter and smoother for non-Gaussian nonlinear state space models.
  Douc, Cappe & Moulines (2005), Comparison of resampling schemes for particle filtering.
  Deutscher, Blake & Reid (2000), Articulated body motion capture by annealed particle filtering
  (the survival rate alpha).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.scipy.special import logsumexp

ResampleFn = Callable[[Array, Array, int], Array]


def _sorted_uniform_search(weights: Array, uniforms: Array) -> Array:
    """Indices i with cumsum(w)[i-1] <= u < cumsum(w)[i] for sorted uniforms in [0, 1)."""
    cdf = jnp.cumsum(weights)
    cdf = cdf / cdf[-1]  # guards against a total that rounds to 1 - eps
    idx = jnp.searchsorted(cdf, uniforms, side="right")
    return jnp.clip(idx, 0, weights.shape[0] - 1)


def systematic(key: Array, weights: Array, num_samples: int) -> Array:
    """Systematic resampling: one uniform, ``num_samples`` evenly spaced points on the CDF.

    Args:
      key: PRNG key.
      weights: (N,) non-negative, normalised weights.
      num_samples: M, the number of indices drawn.

    Returns:
      (M,) int32 ancestor indices in [0, N).
    """
    u = jax.random.uniform(key, (), dtype=weights.dtype)
    grid = (jnp.arange(num_samples, dtype=weights.dtype) + u) / num_samples
    return _sorted_uniform_search(weights, grid).astype(jnp.int32)


def stratified(key: Array, weights: Array, num_samples: int) -> Array:
    """Stratified resampling: one uniform in each of ``num_samples`` equal strata of [0, 1).

    Args/Returns: as :func:`systematic`.
    """
    u = jax.random.uniform(key, (num_samples,), dtype=weights.dtype)
    grid = (jnp.arange(num_samples, dtype=weights.dtype) + u) / num_samples
    return _sorted_uniform_search(weights, grid).astype(jnp.int32)


def multinomial(key: Array, weights: Array, num_samples: int) -> Array:
    """Multinomial resampling: ``num_samples`` i.i.d. draws from Cat(weights).

    Args/Returns: as :func:`systematic`.
    """
    u = jax.random.uniform(key, (num_samples,), dtype=weights.dtype)
    return _sorted_uniform_search(weights, jnp.sort(u)).astype(jnp.int32)


RESAMPLERS: dict[str, ResampleFn] = {
    "systematic": systematic,
    "stratified": stratified,
    "multinomial": multinomial,
}


def get_resampler(name: str) -> ResampleFn:
    """Look a resampler up by name (``systematic``, ``stratified``, ``multinomial``)."""
    try:
        return RESAMPLERS[name]
    except KeyError:
        raise ValueError(
            f"unknown resampler {name!r}; choose one of {sorted(RESAMPLERS)}"
        ) from None


class NormalizedWeights(NamedTuple):
    """Log-weights normalised in log space.

    Attributes:
      log_weights: (N,) with logsumexp 0; -inf stays -inf.
      log_total: () logsumexp of the input (the log-evidence increment times N for equal priors).
    """

    log_weights: Array
    log_total: Array


def normalize_log_weights(log_weights: Array) -> NormalizedWeights:
    """Normalise log-weights with ``logsumexp`` (never ``exp`` then divide).

    Non-finite entries (NaN, -inf) get weight zero. If every entry is non-finite the result is
    uniform, so that a tracker never propagates NaNs.

    Args:
      log_weights: (N,) unnormalised log-weights.

    Returns:
      :class:`NormalizedWeights`.
    """
    lw = jnp.where(jnp.isfinite(log_weights), log_weights, -jnp.inf)
    total = logsumexp(lw)
    n = lw.shape[0]
    uniform = jnp.full_like(lw, -jnp.log(n))
    ok = jnp.isfinite(total)
    return NormalizedWeights(jnp.where(ok, lw - total, uniform), jnp.where(ok, total, -jnp.inf))


def effective_sample_size(log_weights: Array) -> Array:
    """ESS = (sum w)^2 / sum w^2 of (possibly unnormalised) log-weights, in log space.

    Args:
      log_weights: (N,).

    Returns:
      () the effective sample size in [1, N].
    """
    lw = normalize_log_weights(log_weights).log_weights
    return jnp.exp(-logsumexp(2.0 * lw))


def log_survival_rate(log_likelihoods: Array, beta: Array) -> Array:
    """log of Deutscher's particle survival rate of the weights exp(beta * l).

    ``alpha(beta) = (sum_i e^{beta l_i})^2 / (N sum_i e^{2 beta l_i}) = ESS / N``, computed as
    ``2 lse(beta l) - log N - lse(2 beta l)``. It decreases from 1 at beta = 0.

    Args:
      log_likelihoods: (N,).
      beta: () annealing exponent >= 0.

    Returns:
      () log alpha(beta) <= 0.
    """
    ll = jnp.where(jnp.isfinite(log_likelihoods), log_likelihoods, -jnp.inf)
    ll = ll - jnp.max(ll)
    bl = jnp.where(jnp.isfinite(ll), beta * ll, -jnp.inf)
    n = ll.shape[0]
    return 2.0 * logsumexp(bl) - jnp.log(n) - logsumexp(2.0 * bl)


def annealing_exponent(
    log_likelihoods: Array,
    survival_rate: float = 0.5,
    log_beta_range: tuple[float, float] = (-18.0, 18.0),
    num_iters: int = 60,
) -> Array:
    """The annealing exponent beta whose survival rate is ``survival_rate``, by bisection.

    Deutscher et al. (2000) choose each layer's beta so that a fraction alpha of the particles
    survives resampling; PARSEC bodytrack (``AnnealingFactor.cpp``) bisects
    ``(sum e^{beta l})^2 / (N sum e^{2 beta l}) = alpha``. The survival rate is monotone in beta,
    so the bisection runs on log beta over ``log_beta_range`` (any likelihood scale) with a fixed
    number of iterations (jit-able, no data-dependent loop). If even the largest beta keeps more
    than alpha (all likelihoods equal), the largest beta is returned.

    Args:
      log_likelihoods: (N,) log-likelihoods of the particles.
      survival_rate: alpha in (0, 1).
      log_beta_range: bracket of log beta.
      num_iters: bisection steps (60 halvings of a 36-wide bracket: below 1e-16 in log beta).

    Returns:
      () beta > 0.
    """
    log_alpha = jnp.log(survival_rate)
    dtype = jnp.result_type(log_likelihoods.dtype, jnp.float32)

    def body(_, bracket):
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        too_sharp = log_survival_rate(log_likelihoods, jnp.exp(mid)) < log_alpha
        return jnp.where(too_sharp, lo, mid), jnp.where(too_sharp, mid, hi)

    lo, hi = jax.lax.fori_loop(
        0,
        num_iters,
        body,
        (jnp.asarray(log_beta_range[0], dtype), jnp.asarray(log_beta_range[1], dtype)),
    )
    return jnp.exp(0.5 * (lo + hi))
