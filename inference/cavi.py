"""Coordinate-ascent variational Bayes (CAVI) for the GCMFA, one closed-form update per factor.

Every factor of the mean-field family (:mod:`gcmfa.inference.posterior`) is conjugate, so every
update below is the exact coordinate maximum of the bound F (:mod:`gcmfa.inference.elbo`) with the
other factors held fixed, and F never decreases within a fixed structure (tested after every single
update in ``tests/inference/test_cavi_monotone.py``). Notation: $r_{ns} = q(s_n{=}s)$,
$q(g_n) = N(m_n, C_n)$, $w_{si} = [\\Lambda_{si\\cdot}, \\mu_{si}]$ (output row i of the augmented
loading), $h_{ns} = [g_n - \\kappa_s; 1]$, $\\bar\\psi_i = E[\\psi_i]$, $\\bar\\tau_s = E[\\tau_s]$,
$T_s = \\mathrm{diag}(\\bar\\tau_s)$ and

.. math::

    Q_s = \\sum_i \\bar\\psi_i E[w_{si} w_{si}^T] =
        \\begin{pmatrix} Q^{gg}_s & Q^{g1}_s \\\\ Q^{1g}_s & Q^{11}_s \\end{pmatrix},\\qquad
    V_s = T_s + Q^{gg}_s,

    H_s = \\sum_n r_{ns} E[h_{ns} h_{ns}^T],\\qquad G_{si} = \\sum_n r_{ns} x_{ni} E[h_{ns}].

Updates (each maximises F over its factor; Beal 2003 ch. 4 for the MFA parts, paper Appendix
Algorithm 3 for the coordination parts, here with every expectation over the parameter factors):

- ``update_latents``: $C_n^{-1} = \\sum_s r_{ns} V_s$,
  $m_n = C_n \\sum_s r_{ns} (V_s \\bar\\kappa_s - Q^{g1}_s + \\bar\\Lambda_s^T \\bar\\Psi^{-1} x_n)$.
- ``update_assignments``: $\\log r_{ns} = E[\\log\\pi_s] + E[\\log p(g_n \\mid s)]
  + E[\\log p(x_n \\mid g_n, s)] + \\text{const}$ (softmax over the active components).
- ``update_weights``: $\\alpha_s = u^*_s + N_s$, $N_s = \\sum_n r_{ns}$.
- ``update_latent_precisions``: $a = a^*_\\Sigma + N_s/2$, $b = b^*_\\Sigma + \\tfrac12 [H^{gg}_s]_{jj}$.
- ``update_centres``: $C_{\\kappa,s}^{-1} = \\mathrm{diag}(\\beta^*_\\kappa) + N_s V_s$,
  $\\bar\\kappa_s = C_{\\kappa,s}(\\mathrm{diag}(\\beta^*_\\kappa)\\kappa^* + V_s M_s
  - \\bar\\Lambda_s^T \\bar\\Psi^{-1} X_s + N_s Q^{g1}_s)$ with $M_s = \\sum_n r_{ns} m_n$,
  $X_s = \\sum_n r_{ns} x_n$.
- ``update_loadings``: per row, $C_{si}^{-1} = \\mathrm{diag}(E[\\rho_s], \\beta^*_{\\mu,i}) + \\bar\\psi_i H_s$,
  $\\bar w_{si} = C_{si} ([0, \\beta^*_{\\mu,i}\\mu^*_i] + \\bar\\psi_i G_{si})$.
- ``update_ard``: $a = a^* + D/2$, $b_{sj} = b^* + \\tfrac12 \\sum_i E[\\Lambda_{sij}^2]$.
- ``update_noise``: with $R_i = \\sum_n x_{ni}^2 - 2\\sum_s \\bar w_{si}^T G_{si}
  + \\sum_s \\mathrm{tr}(E[w_{si}w_{si}^T] H_s)$: $a = a^*_\\Psi + N/2$, $b = b^*_\\Psi + R_i/2$; or the
  ML-II point estimate $\\psi_i = N / R_i$ when the prior on the noise is ``None``.

Corrections of and additions to the paper's Appendix (Algorithm 3 is the point-estimate EM of
Verbeek 2006; with VB factors it changes as follows):

1. The trace term of $\\xi_n^{(s)}$ reads $\\mathrm{Tr}\\{\\Sigma_{g_n}(\\Sigma_{g_n} + g g^T)\\}$; it must be
   $\\mathrm{Tr}\\{\\Sigma_s^{-1}(\\Sigma_{g_n} + g g^T)\\}$ (the precision of $p(g \\mid s)$; the same slip
   as in Field's CFA.m, ``notes/model_anchors.md`` §1.5).
2. Line 3 writes $\\Sigma_{g_n} = (q_n^{(s)} V^{(s)})^{-1}$; it is $(\\sum_s q_n^{(s)} V^{(s)})^{-1}$ (line 4
   has the sum).
3. Under VB, $V_s$ uses $E[\\Lambda_s^T\\Psi^{-1}\\Lambda_s] = \\sum_i \\bar\\psi_i(\\bar\\Lambda_{si}\\bar\\Lambda_{si}^T
   + \\mathrm{Cov}\\,\\Lambda_{si})$, the mean of q(g_n) gets the term $-Q^{g1}_s$ (the loading-mean
   cross covariance) and $E[\\log|\\Sigma_s|]$, $E[\\log|\\Psi|]$ are digamma expectations; the energy
   of q(s_n) gets $\\mathrm{tr}(Q^{gg}_s C_{\\kappa,s})$ from q(kappa).
4. Line 9 ($\\Sigma^{(s)}$) is a full matrix; here $\\Sigma_s$ is diagonal (model decision 1 in
   :mod:`gcmfa.models.gcmfa`), so only its diagonal is updated, as Gamma posteriors.
5. Line 11 ($\\Psi$) normalises by $\\tilde q$ within each component and sums over s, which counts
   each point S times; the correct normaliser is N (``update_noise``).
6. $\\mu_s$ and $\\Lambda_s$ are updated jointly (Beal's augmented loading). Line 8 sets $\\mu_s$ to
   the weighted data mean, which is the maximum only when $\\kappa_s$ is exactly the weighted
   mean of the $m_n$ (true at the ML fixed point of line 6, not under the priors here).

Order of one sweep (``cavi_step``): E-step ``latents, assignments``, then M-step
``weights, latent_precisions, centres, loadings, ard, noise`` (Beal's ``learn``: X, Q(s), then
parameters). The sufficient statistics of the local factors are computed once after the E-step.

Capacity: K components and d latent dimensions are fixed array sizes; ``Posterior.active`` and
``Posterior.active_dims`` mark what is in use, so splits, deaths and ARD pruning change values, not
shapes (no recompilation; DESIGN §8).

References:
  Li, Tian, Sclaroff, Yang. IJCV 87(1), 2010, Sect. 5 and Appendix (Algorithm 3).
  Beal. Variational algorithms for approximate Bayesian inference. PhD thesis, UCL, 2003, ch. 4.
  Verbeek. Learning nonlinear image manifolds by global alignment of local linear models.
  IEEE TPAMI 28(8), 2006.
"""

from __future__ import annotations

import sys
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from tqdm.auto import tqdm

from gcmfa.inference.elbo import (
    _prior_vectors,
    elbo_terms,
    expected_log_terms,
    masked_local,
    moments,
    prior_vectors,
)
from gcmfa.inference.posterior import (
    CAVIInfo,
    CAVIState,
    LocalPosterior,
    Posterior,
    QDirichlet,
    QGamma,
    QGaussian,
    QPoint,
    QRowGaussian,
    expected_precision,
)
from gcmfa.models.priors import GCMFAPrior, check_conjugate
from gcmfa.models.types import GCMFAConfig

__all__ = [
    "ConvergenceWarning",
    "SuffStats",
    "UPDATE_ORDER",
    "cavi_step",
    "e_step",
    "fit_cavi",
    "init_state",
    "m_step",
    "sufficient_statistics",
    "update_ard",
    "update_assignments",
    "update_centres",
    "update_latent_precisions",
    "update_latents",
    "update_loadings",
    "update_noise",
    "update_weights",
]


class ConvergenceWarning(UserWarning):
    """CAVI stopped at ``max_iter`` before the relative change of F fell below ``tol``."""


class SuffStats(NamedTuple):
    """Responsibility-weighted sufficient statistics of the local factors (sums over n).

    :param count: $N_s = \\sum_n r_{ns}$, (K,).
    :param latent_sum: $M_s = \\sum_n r_{ns} m_n$, (K, d).
    :param latent_outer: $\\sum_n r_{ns} (C_n + m_n m_n^T)$, (K, d, d).
    :param data_sum: $X_s = \\sum_n r_{ns} x_n$, (K, D).
    :param data_latent: $\\sum_n r_{ns} x_n m_n^T$, (K, D, d).
    :param data_sq: $\\sum_n x_n \\circ x_n$, (D,).
    """

    count: Array
    latent_sum: Array
    latent_outer: Array
    data_sum: Array
    data_latent: Array
    data_sq: Array


def _spd_inv(p: Array) -> Array:
    """Inverse of a batch of symmetric positive definite matrices via Cholesky, symmetrised."""
    chol = jnp.linalg.cholesky(p)
    eye = jnp.broadcast_to(jnp.eye(p.shape[-1], dtype=p.dtype), p.shape)
    inv = jax.scipy.linalg.cho_solve((chol, True), eye)
    return 0.5 * (inv + jnp.swapaxes(inv, -1, -2))


def _masked_inv(p: Array, mask: Array) -> Array:
    """Inverse of the ``mask`` block of ``p`` (..., q, q), zero outside it."""
    outer = mask[:, None] * mask[None, :]
    eye = jnp.eye(p.shape[-1], dtype=p.dtype)
    return _spd_inv(p * outer + eye * (1.0 - mask)) * outer


@jax.jit
def sufficient_statistics(local: LocalPosterior, data: Array, posterior: Posterior) -> SuffStats:
    """Compute :class:`SuffStats` (masked to the active components and dimensions)."""
    local = masked_local(local, posterior)
    r, m, c = local.resp, local.latent_mean, local.latent_cov
    return SuffStats(
        count=jnp.sum(r, axis=0),
        latent_sum=r.T @ m,
        latent_outer=jnp.einsum("ns,njk->sjk", r, c) + jnp.einsum("ns,nj,nk->sjk", r, m, m),
        data_sum=r.T @ data,
        data_latent=jnp.einsum("ns,ni,nj->sij", r, data, m),
        data_sq=jnp.sum(data * data, axis=0),
    )


def _h_stats(stats: SuffStats, kappa: Array, kappa_cov: Array) -> tuple[Array, Array]:
    """$H_s$ (K, d+1, d+1) and $G_{si}$ (K, D, d+1) from the statistics and the (masked) q(kappa)."""
    n, m1 = stats.count, stats.latent_sum
    hgg = (
        stats.latent_outer
        - kappa[:, :, None] * m1[:, None, :]
        - m1[:, :, None] * kappa[:, None, :]
        + n[:, None, None] * (kappa[:, :, None] * kappa[:, None, :] + kappa_cov)
    )
    hg1 = m1 - n[:, None] * kappa
    top = jnp.concatenate([hgg, hg1[:, :, None]], axis=-1)
    bottom = jnp.concatenate([hg1, n[:, None]], axis=-1)[:, None, :]
    h = jnp.concatenate([top, bottom], axis=-2)
    g = jnp.concatenate(
        [
            stats.data_latent - stats.data_sum[:, :, None] * kappa[:, None, :],
            stats.data_sum[:, :, None],
        ],
        axis=-1,
    )
    return h, g


# ----------------------------------------------------------------------------- local factors


@jax.jit
def update_latents(
    posterior: Posterior, local: LocalPosterior, data: Array, prior: GCMFAPrior
) -> LocalPosterior:
    """Update $q(g_n) = N(m_n, C_n)$ for all n (paper Appendix, Algorithm 3 lines 3-4, corrected).

    $C_n^{-1} = \\sum_s r_{ns} V_s$ with $V_s = E[\\Sigma_s^{-1}] + E[\\Lambda_s^T\\Psi^{-1}\\Lambda_s]$;
    $m_n = C_n \\sum_s r_{ns}(V_s\\bar\\kappa_s - Q^{g1}_s + \\bar\\Lambda_s^T\\bar\\Psi^{-1}x_n)$.
    """
    del prior
    mom = moments(posterior)
    local = masked_local(local, posterior)
    r = local.resp
    qgg, qg1 = mom.q_mat[:, :-1, :-1], mom.q_mat[:, :-1, -1]
    v = qgg + jax.vmap(jnp.diag)(mom.tau)  # (K, d, d)
    prec = jnp.einsum("ns,sjk->njk", r, v)
    lin_s = jnp.einsum("sjk,sk->sj", v, mom.kappa) - qg1  # (K, d)
    y = jnp.einsum("ni,sij->nsj", data * mom.psi, mom.w[..., :-1])  # (N, K, d)
    lin = r @ lin_s + jnp.einsum("ns,nsj->nj", r, y)
    cov = _masked_inv(prec, mom.dim_mask)
    mean = jnp.einsum("njk,nk->nj", cov, lin)
    return local._replace(latent_mean=mean, latent_cov=cov)


@jax.jit
def update_assignments(
    posterior: Posterior, local: LocalPosterior, data: Array, prior: GCMFAPrior
) -> LocalPosterior:
    """Update $q(s_n)$: softmax over active s of $E[\\log\\pi_s] + E[\\log p(g_n|s)] + E[\\log p(x_n|g_n,s)]$.

    (Paper Appendix, Algorithm 3 line 2, with $-\\xi_n^{(s)}$ replaced by its VB expectation.)
    """
    del prior
    mom = moments(posterior)
    loglik, latent_ll = expected_log_terms(posterior, local, data, mom)
    logits = loglik + latent_ll + mom.log_weights[None]
    logits = jnp.where(posterior.active[None], logits, -jnp.inf)
    resp = jax.nn.softmax(logits, axis=-1)
    return local._replace(resp=jnp.where(posterior.active[None], resp, 0.0))


# ----------------------------------------------------------------------------- global factors


def _stats(stats, local, data, posterior):
    return sufficient_statistics(local, data, posterior) if stats is None else stats


@jax.jit
def update_weights(
    posterior: Posterior,
    local: LocalPosterior,
    data: Array,
    prior: GCMFAPrior,
    stats: SuffStats | None = None,
) -> Posterior:
    """Update $q(\\pi) = \\mathrm{Dir}(u^* + N_s)$ (Beal 2003 ch. 4, inferQpi)."""
    st = _stats(stats, local, data, posterior)
    pv = prior_vectors(prior, posterior)
    alpha = jnp.where(posterior.active, pv["u"] + st.count, pv["u"])
    return posterior._replace(weights=QDirichlet(alpha))


@jax.jit
def update_latent_precisions(
    posterior: Posterior,
    local: LocalPosterior,
    data: Array,
    prior: GCMFAPrior,
    stats: SuffStats | None = None,
) -> Posterior:
    """Update $q(\\tau_{sj}) = \\mathrm{Gamma}(a^*_\\Sigma + N_s/2,\\ b^*_\\Sigma + \\tfrac12\\sum_n r_{ns}E[(g_{nj}-\\kappa_{sj})^2])$.

    The VB analogue of Algorithm 3 line 9 (diagonal $\\Sigma_s$).
    """
    st = _stats(stats, local, data, posterior)
    mom = moments(posterior)
    pv = prior_vectors(prior, posterior)
    h, _ = _h_stats(st, mom.kappa, mom.kappa_cov)
    hdiag = jnp.diagonal(h[:, :-1, :-1], axis1=-2, axis2=-1)  # (K, d)
    shape = pv["tau_a"] + 0.5 * st.count[:, None]
    rate = pv["tau_b"] + 0.5 * hdiag
    return posterior._replace(latent_precision=QGamma(shape, rate))


@jax.jit
def update_centres(
    posterior: Posterior,
    local: LocalPosterior,
    data: Array,
    prior: GCMFAPrior,
    stats: SuffStats | None = None,
) -> Posterior:
    """Update $q(\\kappa_s) = N(\\bar\\kappa_s, C_{\\kappa,s})$ (VB analogue of Algorithm 3 line 6).

    $\\kappa_s$ enters both $p(g_n \\mid s)$ and the likelihood mean $\\mu_s + \\Lambda_s(g_n - \\kappa_s)$,
    so its precision is $\\mathrm{diag}(\\beta^*_\\kappa) + N_s V_s$ (full d x d).
    """
    st = _stats(stats, local, data, posterior)
    mom = moments(posterior)
    pv = prior_vectors(prior, posterior)
    qgg, qg1 = mom.q_mat[:, :-1, :-1], mom.q_mat[:, :-1, -1]
    v = qgg + jax.vmap(jnp.diag)(mom.tau)
    n = st.count
    prec = jnp.diag(pv["kappa_prec"])[None] + n[:, None, None] * v
    lam_psi_x = jnp.einsum("sij,i,si->sj", mom.w[..., :-1], mom.psi, st.data_sum)
    lin = (
        (pv["kappa_prec"] * pv["kappa0"])[None]
        + jnp.einsum("sjk,sk->sj", v, st.latent_sum)
        - lam_psi_x
        + n[:, None] * qg1
    )
    cov = _masked_inv(prec, mom.dim_mask)
    mean = jnp.einsum("sjk,sk->sj", cov, lin)
    return posterior._replace(centres=QGaussian(mean, cov))


@jax.jit
def update_loadings(
    posterior: Posterior,
    local: LocalPosterior,
    data: Array,
    prior: GCMFAPrior,
    stats: SuffStats | None = None,
) -> Posterior:
    """Update $q([\\Lambda_s, \\mu_s]_{i\\cdot})$, jointly per output row (Beal 2003 ch. 4, inferQL).

    $C_{si}^{-1} = \\mathrm{diag}(E[\\rho_s], \\beta^*_{\\mu,i}) + \\bar\\psi_i H_s$,
    $\\bar w_{si} = C_{si}([0, \\beta^*_{\\mu,i}\\mu^*_i] + \\bar\\psi_i G_{si})$.
    """
    st = _stats(stats, local, data, posterior)
    mom = moments(posterior)
    pv = prior_vectors(prior, posterior)
    h, g = _h_stats(st, mom.kappa, mom.kappa_cov)
    k, obs_dim, d1 = posterior.loadings.mean.shape
    e_rho = expected_precision(posterior.ard_precision)
    prior_prec = jnp.concatenate(
        [
            jnp.broadcast_to(e_rho[:, None, :], (k, obs_dim, d1 - 1)),
            jnp.broadcast_to(pv["mu_prec"][None, :, None], (k, obs_dim, 1)),
        ],
        axis=-1,
    )
    prec = prior_prec[..., :, None] * jnp.eye(d1, dtype=prior_prec.dtype) + (
        mom.psi[None, :, None, None] * h[:, None]
    )
    prior_lin = jnp.concatenate(
        [
            jnp.zeros((k, obs_dim, d1 - 1), prec.dtype),
            jnp.broadcast_to((pv["mu_prec"] * pv["mu0"])[None, :, None], (k, obs_dim, 1)),
        ],
        axis=-1,
    )
    lin = (prior_lin + mom.psi[None, :, None] * g) * mom.aug_mask
    cov = _masked_inv(prec, mom.aug_mask)
    mean = jnp.einsum("sijk,sik->sij", cov, lin)
    return posterior._replace(loadings=QRowGaussian(mean, cov))


@jax.jit
def update_ard(
    posterior: Posterior,
    local: LocalPosterior,
    data: Array,
    prior: GCMFAPrior,
    stats: SuffStats | None = None,
) -> Posterior:
    """Update $q(\\rho_{sj}) = \\mathrm{Gamma}(a^* + D/2,\\ b^* + \\tfrac12\\sum_i E[\\Lambda_{sij}^2])$ (Beal: inferQnu)."""
    del local, data, stats
    mom = moments(posterior)
    pv = prior_vectors(prior, posterior)
    obs_dim = posterior.loadings.mean.shape[1]
    lam2 = jnp.sum(jnp.diagonal(mom.w_outer, axis1=-2, axis2=-1)[..., :-1], axis=1)  # (K, d)
    return posterior._replace(
        ard_precision=QGamma(pv["ard_a"] + 0.5 * obs_dim, pv["ard_b"] + 0.5 * lam2)
    )


@jax.jit
def update_noise(
    posterior: Posterior,
    local: LocalPosterior,
    data: Array,
    prior: GCMFAPrior,
    stats: SuffStats | None = None,
) -> Posterior:
    """Update $q(\\psi_i)$ (Gamma), or the ML-II point estimate $\\psi_i = N/R_i$ (Beal: inferpsii).

    $R_i = \\sum_{n,s} r_{ns} E[(x_{ni} - w_{si}^T h_{ns})^2]$, the expected squared residual
    (Algorithm 3 line 11, normalised by N rather than per component: correction 5).
    """
    st = _stats(stats, local, data, posterior)
    mom = moments(posterior)
    pv = prior_vectors(prior, posterior)
    h, g = _h_stats(st, mom.kappa, mom.kappa_cov)
    act = posterior.active.astype(data.dtype)
    cross = jnp.einsum("s,sij,sij->i", act, mom.w, g)
    quad = jnp.einsum("s,sijk,sjk->i", act, mom.w_outer, h)
    resid = st.data_sq - 2.0 * cross + quad
    # R_i >= 0, but the three sums cancel: below eps * sum_n x_ni^2 it is rounding error. In
    # float32 with exactly collinear columns (the Daz rig copies spine2's rotation onto chest's
    # and neck2's onto head's) it came out negative, so b < 0 and F NaN (walk, 2000 frames).
    resid = jnp.maximum(resid, jnp.finfo(data.dtype).eps * st.data_sq)
    num = jnp.sum(st.count)
    if isinstance(posterior.noise_precision, QPoint):
        tiny = jnp.finfo(data.dtype).tiny
        return posterior._replace(noise_precision=QPoint(num / jnp.maximum(resid, tiny)))
    return posterior._replace(
        noise_precision=QGamma(pv["psi_a"] + 0.5 * num, pv["psi_b"] + 0.5 * resid)
    )


# ----------------------------------------------------------------------------- sweeps

UPDATE_ORDER = (
    "latents",
    "assignments",
    "weights",
    "latent_precisions",
    "centres",
    "loadings",
    "ard",
    "noise",
)
"""The order of the updates in one :func:`cavi_step` sweep."""

_GLOBAL_UPDATES = {
    "weights": update_weights,
    "latent_precisions": update_latent_precisions,
    "centres": update_centres,
    "loadings": update_loadings,
    "ard": update_ard,
    "noise": update_noise,
}


def e_step(
    posterior: Posterior, local: LocalPosterior, data: Array, prior: GCMFAPrior
) -> LocalPosterior:
    """Update the local factors: q(g_n), then q(s_n) (each a jitted update)."""
    local = update_latents(posterior, local, data, prior)
    return update_assignments(posterior, local, data, prior)


def m_step(
    posterior: Posterior, local: LocalPosterior, data: Array, prior: GCMFAPrior
) -> Posterior:
    """Update the global factors in the order of :data:`UPDATE_ORDER` (statistics computed once).

    Each update is its own jitted function; the composition is pure and jit-able.
    """
    stats = sufficient_statistics(local, data, posterior)
    for name in UPDATE_ORDER[2:]:
        posterior = _GLOBAL_UPDATES[name](posterior, local, data, prior, stats)
    return posterior


def cavi_step(
    state: CAVIState, data: Array, prior: GCMFAPrior, config: GCMFAConfig
) -> tuple[CAVIState, CAVIInfo]:
    """One CAVI sweep (E-step then M-step, :data:`UPDATE_ORDER`) and the bound after it.

    Pure and jit-able. It is a composition of the jitted updates and the jitted bound, not one
    fused jit: their compiled code is shared with :func:`init_state`, with the per-update tests
    and with callers that use single updates, which saves two large compilations (seconds each on
    2 cores; DESIGN §8) for a dispatch overhead of about 1 % of a sweep at N=3000, K=20.
    ``jax.jit(cavi_step, static_argnames="config")`` fuses it.

    Args:
      state: current :class:`CAVIState`.
      data: (N, D).
      prior: conjugate priors (cast to the data's dtype).
      config: capacity K = ``num_components``, d = ``latent_dim`` (used for a shape check).
    """
    _check_shapes(state.posterior, data, config)
    local = e_step(state.posterior, state.local, data, prior)
    posterior = m_step(state.posterior, local, data, prior)
    terms = elbo_terms(posterior, local, data, prior)
    f = terms.total()
    new = CAVIState(posterior, local, f, state.step + 1)
    return new, CAVIInfo(elbo_terms=terms, delta=f - state.elbo)


def _check_shapes(posterior: Posterior, data: Array, config: GCMFAConfig) -> None:
    k, obs_dim, d1 = posterior.loadings.mean.shape
    if (k, d1 - 1, obs_dim) != (config.num_components, config.latent_dim, config.obs_dim):
        raise ValueError(
            f"posterior capacity (K={k}, d={d1 - 1}, D={obs_dim}) does not match {config}"
        )
    if data.ndim != 2 or data.shape[1] != config.obs_dim:
        raise ValueError(f"data must have shape (N, {config.obs_dim}), got {data.shape}")


# ----------------------------------------------------------------------------- init and driver


def _cast_prior(prior: GCMFAPrior, dtype) -> GCMFAPrior:
    return jax.tree.map(lambda v: jnp.asarray(v, dtype), prior)


def init_state(
    data: Array,
    config: GCMFAConfig,
    prior: GCMFAPrior,
    resp: Array,
    latent_mean: Array,
    *,
    latent_cov: Array | None = None,
    active: Array | None = None,
    active_dims: Array | None = None,
    dtype=jnp.float32,
    num_m_steps: int = 2,
) -> CAVIState:
    """A CAVI state from initial local factors (e.g. LLE/PCA coordinates and k-means responsibilities).

    The global factors are built from the given q(s_n), q(g_n) by ``num_m_steps`` M-steps (the
    first starts from $q(\\kappa_s)$ at the responsibility-weighted mean of $m_n$, zero loadings and
    $E[\\psi_i] = 1/\\mathrm{var}(x_i)$). The local factors are kept as given, so the first
    :func:`cavi_step` starts with them.

    Args:
      data: (N, D).
      config: capacity K, d and D.
      prior: conjugate priors.
      resp: (N, K) initial responsibilities (renormalised over the active components).
      latent_mean: (N, d) initial latent means (unit variance scale, Appendix).
      latent_cov: (N, d, d) or None for $10^{-2} I$.
      active: (K,) bool, default all; active_dims: (d,) bool, default all.
      dtype: float dtype of the state.
      num_m_steps: M-steps used to build the global factors.
    """
    check_conjugate(prior)
    x = jnp.asarray(data, dtype)
    prior = _cast_prior(prior, dtype)
    k, d, obs_dim = config.num_components, config.latent_dim, config.obs_dim
    n = x.shape[0]
    if x.shape != (n, obs_dim):
        raise ValueError(f"data must have shape (N, {obs_dim}), got {x.shape}")
    active = jnp.ones((k,), bool) if active is None else jnp.asarray(active, bool)
    active_dims = jnp.ones((d,), bool) if active_dims is None else jnp.asarray(active_dims, bool)
    resp = jnp.where(active[None], jnp.asarray(resp, dtype), 0.0)
    if resp.shape != (n, k) or latent_mean.shape != (n, d):
        raise ValueError(
            f"resp must be (N, K) = ({n}, {k}) and latent_mean (N, d) = ({n}, {d}), got "
            f"{resp.shape} and {latent_mean.shape}"
        )
    row = jnp.sum(resp, axis=-1, keepdims=True)
    uniform = active.astype(dtype)[None] / jnp.sum(active)
    resp = jnp.where(row > 0, resp / jnp.where(row > 0, row, 1.0), uniform)
    if latent_cov is None:
        latent_cov = jnp.broadcast_to(1e-2 * jnp.eye(d, dtype=dtype), (n, d, d))
    local = LocalPosterior(resp, jnp.asarray(latent_mean, dtype), jnp.asarray(latent_cov, dtype))

    pv = _prior_vectors(prior, k, d, obs_dim, dtype)
    count = jnp.sum(local.resp, axis=0)
    kappa0 = (local.resp.T @ local.latent_mean) / jnp.maximum(count, 1e-12)[:, None]
    var = jnp.maximum(jnp.var(x, axis=0), jnp.finfo(dtype).tiny)
    if prior.noise_precision is None:
        noise = QPoint(1.0 / var)
    else:
        shape = pv["psi_a"] + 0.5 * n
        noise = QGamma(shape, shape * var)
    posterior = Posterior(
        weights=QDirichlet(pv["u"]),
        ard_precision=QGamma(pv["ard_a"], pv["ard_b"]),
        loadings=QRowGaussian(
            jnp.zeros((k, obs_dim, d + 1), dtype), jnp.zeros((k, obs_dim, d + 1, d + 1), dtype)
        ),
        centres=QGaussian(kappa0, jnp.zeros((k, d, d), dtype)),
        latent_precision=QGamma(pv["tau_a"], pv["tau_b"]),
        noise_precision=noise,
        active=active,
        active_dims=active_dims,
    )
    local = masked_local(local, posterior)
    for _ in range(max(num_m_steps, 1)):
        posterior = m_step(posterior, local, x, prior)
    f = elbo_terms(posterior, local, x, prior).total()
    return CAVIState(posterior, local, f, jnp.zeros((), jnp.int32))


def _cast_state(state: CAVIState, dtype) -> CAVIState:
    def cast(v):
        v = jnp.asarray(v)
        return v.astype(dtype) if jnp.issubdtype(v.dtype, jnp.floating) else v

    return jax.tree.map(cast, state)


def fit_cavi(
    data: Array,
    config: GCMFAConfig,
    prior: GCMFAPrior,
    init: CAVIState | LocalPosterior | tuple[Array, Array],
    *,
    max_iter: int = 500,
    tol: float = 1e-6,
    dtype=jnp.float32,
    progress: bool = True,
) -> tuple[CAVIState, np.ndarray]:
    """Run CAVI sweeps until the relative change of F is below ``tol`` (or ``max_iter``).

    Args:
      data: (N, D) observations.
      config: capacity K = ``num_components``, d = ``latent_dim`` (d_max) and D.
      prior: conjugate priors (``NotImplementedError`` otherwise, see
        :func:`gcmfa.models.priors.check_conjugate`).
      init: a :class:`CAVIState` (continue from it, e.g. after a split: its ``elbo`` is
        recomputed), a :class:`LocalPosterior`, or a tuple ``(resp (N, K), latent_mean (N, d))``
        passed to :func:`init_state` (all components and dimensions active).
      max_iter: maximum number of sweeps.
      tol: convergence when $|F_t - F_{t-1}| \\le \\mathrm{tol} \\cdot |F_t|$.
      dtype: float32 (default) or float64 (needs ``jax_enable_x64``).
      progress: show a tqdm bar on stderr.

    Returns:
      ``(state, elbo_trace)``: the final :class:`CAVIState` and F at the initial state followed by F
      after every sweep, a float64 NumPy array of length ``iterations + 1``.

    Warns:
      ConvergenceWarning: when ``max_iter`` sweeps did not converge.
    """
    check_conjugate(prior)
    x = jnp.asarray(data, dtype)
    prior = _cast_prior(prior, dtype)
    if isinstance(init, CAVIState):
        state = _cast_state(init, dtype)
        state = state._replace(elbo=elbo_terms(state.posterior, state.local, x, prior).total())
    elif isinstance(init, LocalPosterior):
        state = init_state(
            x, config, prior, init.resp, init.latent_mean, latent_cov=init.latent_cov, dtype=dtype
        )
    else:
        resp, latent_mean = init
        state = init_state(x, config, prior, resp, latent_mean, dtype=dtype)
    _check_shapes(state.posterior, x, config)

    trace = [float(state.elbo)]
    converged = False
    with tqdm(total=max_iter, file=sys.stderr, disable=not progress, desc="CAVI") as bar:
        for _ in range(max_iter):
            state, _info = cavi_step(state, x, prior, config)
            f = float(state.elbo)
            prev = trace[-1]
            trace.append(f)
            bar.update(1)
            bar.set_postfix(F=f"{f:.6g}")
            if not np.isfinite(f):
                warnings.warn(
                    f"CAVI: the bound became {f} at sweep {len(trace) - 1}",
                    ConvergenceWarning,
                    stacklevel=2,
                )
                break
            if abs(f - prev) <= tol * abs(f):
                converged = True
                break
    if not converged and np.isfinite(trace[-1]):
        warnings.warn(
            f"CAVI did not converge in {max_iter} sweeps (last relative change "
            f"{abs(trace[-1] - trace[-2]) / abs(trace[-1]):.3g} > tol={tol:g})",
            ConvergenceWarning,
            stacklevel=2,
        )
    return state, np.asarray(trace, dtype=np.float64)
