"""Expectations shared by the CAVI updates and the bound: masked moments, prior vectors, statistics.

Every CAVI update (:mod:`gcmfa.inference.cavi`) and every term of F (:mod:`gcmfa.inference.elbo`)
reads the global factors through the same masked moments (:class:`Moments`: the expected
augmented loadings $w_{si} = [\\Lambda_{si\\cdot}, \\mu_{si}]$ with their covariances, $E[\\psi]$,
$E[\\tau]$, $q(\\kappa)$, $E[\\log\\pi]$), the prior hyperparameters broadcast to the capacity
shapes (:class:`PriorVectors`), the per-(n, s) expected log densities
(:func:`expected_log_terms`) and the responsibility-weighted statistics of the local factors
(:class:`SuffStats`, :func:`augmented_stats`), and the masked inverses of the Gaussian updates.
One module, so the updates and the bound cannot
drift apart: a missing second-moment term shows up as a bound that decreases (DESIGN §8).

Only active components and latent dimensions enter (masks ``Posterior.active`` and
``Posterior.active_dims``), so capacity changes values, not shapes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from gcmfa.inference.posterior import (
    LocalPosterior,
    Posterior,
    expected_log_precision,
    expected_log_weights,
    expected_precision,
)
from gcmfa.models.priors import GCMFAPrior, noise_shape

LOG_2PI = 1.8378770664093453  # log(2 pi)

__all__ = [
    "LOG_2PI",
    "Moments",
    "PriorVectors",
    "SuffStats",
    "augmented_stats",
    "broadcast_prior",
    "expected_log_terms",
    "masked_inverse",
    "masked_local",
    "moments",
    "prior_vectors",
    "sufficient_statistics",
]


# ----------------------------------------------------------------------------- moments


class Moments(NamedTuple):
    """Masked posterior moments shared by the bound and the CAVI updates (K, d capacity).

    :param dim_mask: (d,) float, 1 on active latent dimensions.
    :param aug_mask: (d+1,) float, ``[dim_mask, 1]`` (the last entry is the mean $\\mu$).
    :param w: $E[w_{si}]$, (K, D, d+1), zero on inactive dimensions.
    :param w_cov: $\\mathrm{Cov}[w_{si}]$, (K, D, d+1, d+1), zero on inactive dimensions.
    :param w_outer: $E[w_{si} w_{si}^T]$, (K, D, d+1, d+1).
    :param psi: $E[\\psi_{si}]$, (K, D): the noise precision of coordinate i in component s,
        broadcast from the noise structure's shape (() isotropic, (D,) shared, (K, D) per component).
    :param log_psi: $E[\\log\\psi_{si}]$, (K, D).
    :param q_mat: $Q_s = \\sum_i E[\\psi_{si}] E[w_{si} w_{si}^T]$, (K, d+1, d+1).
    :param tau: $E[\\tau_{sj}]$ masked, (K, d).
    :param log_tau: $E[\\log\\tau_{sj}]$ masked, (K, d).
    :param kappa: $E[\\kappa_s]$ masked, (K, d).
    :param kappa_cov: $\\mathrm{Cov}[\\kappa_s]$ masked, (K, d, d).
    :param log_weights: $E[\\log\\pi_s]$, (K,), 0 on inactive components.
    """

    dim_mask: Array
    aug_mask: Array
    w: Array
    w_cov: Array
    w_outer: Array
    psi: Array
    log_psi: Array
    q_mat: Array
    tau: Array
    log_tau: Array
    kappa: Array
    kappa_cov: Array
    log_weights: Array


def moments(posterior: Posterior) -> Moments:
    """Compute the masked moments of the global factors (see :class:`Moments`)."""
    dtype = posterior.loadings.mean.dtype
    dm = posterior.active_dims.astype(dtype)
    am = jnp.concatenate([dm, jnp.ones((1,), dtype)])
    w = posterior.loadings.mean * am
    w_cov = posterior.loadings.cov * am[:, None] * am[None, :]
    w_outer = w_cov + w[..., :, None] * w[..., None, :]
    kd = posterior.loadings.mean.shape[:2]  # (K, D)
    psi = jnp.broadcast_to(expected_precision(posterior.noise_precision), kd)
    log_psi = jnp.broadcast_to(expected_log_precision(posterior.noise_precision), kd)
    q_mat = jnp.einsum("si,sijk->sjk", psi, w_outer)
    tau = expected_precision(posterior.latent_precision) * dm
    log_tau = expected_log_precision(posterior.latent_precision) * dm
    kappa = posterior.centres.mean * dm
    kappa_cov = posterior.centres.cov * dm[:, None] * dm[None, :]
    log_w = expected_log_weights(posterior.weights, posterior.active)
    return Moments(
        dm, am, w, w_cov, w_outer, psi, log_psi, q_mat, tau, log_tau, kappa, kappa_cov, log_w
    )


def masked_local(local: LocalPosterior, posterior: Posterior) -> LocalPosterior:
    """Zero the inactive components' responsibilities and the inactive dimensions of q(g)."""
    dtype = local.latent_mean.dtype
    dm = posterior.active_dims.astype(dtype)
    return LocalPosterior(
        resp=jnp.where(posterior.active[None, :], local.resp, 0.0),
        latent_mean=local.latent_mean * dm,
        latent_cov=local.latent_cov * dm[:, None] * dm[None, :],
    )


def expected_log_terms(
    posterior: Posterior, local: LocalPosterior, data: Array, mom: Moments | None = None
) -> tuple[Array, Array]:
    """Per (n, s) expected log densities under q(g_n) and the global factors.

    Returns:
      loglik: $E[\\log N(x_n \\mid \\mu_s + \\Lambda_s(g_n - \\kappa_s), \\Psi)]$, (N, K).
      latent_loglik: $E[\\log N(g_n \\mid \\kappa_s, \\Sigma_s)]$ over active dims, (N, K).
      Both are 0 on inactive components.
    """
    if mom is None:
        mom = moments(posterior)
    local = masked_local(local, posterior)
    x, m, c = data, local.latent_mean, local.latent_cov
    obs_dim = x.shape[-1]
    d_act = jnp.sum(mom.dim_mask)
    kap, kcov, q = mom.kappa, mom.kappa_cov, mom.q_mat
    qgg, qg1, q11 = q[:, :-1, :-1], q[:, :-1, -1], q[:, -1, -1]

    # -2 sum_i psi_i x_ni wbar_si^T hbar_ns, hbar_ns = [m_n - kappa_s; 1]
    a = jnp.einsum("ni,sij->nsj", x, mom.w * mom.psi[..., None])  # (N, K, d+1)
    cross = (
        jnp.einsum("nsj,nj->ns", a[..., :-1], m)
        - jnp.einsum("nsj,sj->ns", a[..., :-1], kap)
        + a[..., -1]
    )
    # tr(Q_s E[h h^T]): tr(Qgg (C_n + Ck_s)) + d^T Qgg d + 2 Qg1^T d + Q11, d = m_n - kappa_s
    quad = (
        jnp.einsum("sjk,njk->ns", qgg, c)
        + jnp.einsum("sjk,sjk->s", qgg, kcov)[None]
        + jnp.einsum("nj,sjk,nk->ns", m, qgg, m)
        - 2.0 * jnp.einsum("nj,sjk,sk->ns", m, qgg, kap)
        + jnp.einsum("sj,sjk,sk->s", kap, qgg, kap)[None]
        + 2.0 * (m @ qg1.T - jnp.sum(qg1 * kap, axis=-1)[None])
        + q11[None]
    )
    energy = (x * x) @ mom.psi.T - 2.0 * cross + quad
    loglik = 0.5 * (jnp.sum(mom.log_psi, axis=-1)[None] - obs_dim * LOG_2PI) - 0.5 * energy

    # sum_j tau_sj E[(g_nj - kappa_sj)^2] over active j
    g2 = jnp.diagonal(c, axis1=-2, axis2=-1) + m * m  # (N, d)
    k2 = jnp.diagonal(kcov, axis1=-2, axis2=-1) + kap * kap  # (K, d)
    genergy = g2 @ mom.tau.T - 2.0 * m @ (mom.tau * kap).T + jnp.sum(mom.tau * k2, axis=-1)[None]
    latent_loglik = 0.5 * (jnp.sum(mom.log_tau, axis=-1)[None] - d_act * LOG_2PI) - 0.5 * genergy
    active = posterior.active[None, :]
    return jnp.where(active, loglik, 0.0), jnp.where(active, latent_loglik, 0.0)


# ----------------------------------------------------------------------------- prior vectors


class PriorVectors(NamedTuple):
    """The prior hyperparameters broadcast to the capacity shapes (K components, d dimensions).

    :param u: Dirichlet concentration $u^*_s$, (K,).
    :param ard_a, ard_b: Gamma shape and rate of the ARD precisions $\\rho_{sj}$, (K, d).
    :param mu0, mu_prec: mean and precision of $\\mu_s$, (D,).
    :param kappa0, kappa_prec: mean and precision of $\\kappa_s$, (d,).
    :param tau_a, tau_b: Gamma shape and rate of the latent precisions $\\tau_{sj}$, (K, d).
    :param psi_a, psi_b: Gamma shape and rate of the noise precisions, in the noise structure's
      shape (:func:`gcmfa.models.priors.noise_shape`: () isotropic, (D,) shared, (K, D) per
      component); ``None`` when the noise is an ML-II point estimate
      (``prior.noise_precision is None``).
    """

    u: Array
    ard_a: Array
    ard_b: Array
    mu0: Array
    mu_prec: Array
    kappa0: Array
    kappa_prec: Array
    tau_a: Array
    tau_b: Array
    psi_a: Array | None
    psi_b: Array | None


def broadcast_prior(
    prior: GCMFAPrior, num_components: int, latent_dim: int, obs_dim: int, dtype
) -> PriorVectors:
    """Broadcast the prior hyperparameters to their full shapes (:class:`PriorVectors`)."""

    def b(v, shape):
        return jnp.broadcast_to(jnp.asarray(v, dtype), shape)

    noise = prior.noise_precision
    nshape = noise_shape(noise, num_components, obs_dim)
    return PriorVectors(
        u=b(prior.weights.concentration, (num_components,)),
        ard_a=b(prior.ard.shape, (num_components, latent_dim)),
        ard_b=b(prior.ard.rate, (num_components, latent_dim)),
        mu0=b(prior.means.mean, (obs_dim,)),
        mu_prec=b(prior.means.precision, (obs_dim,)),
        kappa0=b(prior.centres.mean, (latent_dim,)),
        kappa_prec=b(prior.centres.precision, (latent_dim,)),
        tau_a=b(prior.latent_precision.shape, (num_components, latent_dim)),
        tau_b=b(prior.latent_precision.rate, (num_components, latent_dim)),
        psi_a=None if noise is None else b(noise.shape, nshape),
        psi_b=None if noise is None else b(noise.rate, nshape),
    )


def prior_vectors(prior: GCMFAPrior, posterior: Posterior) -> PriorVectors:
    """The prior hyperparameters broadcast to the posterior's capacity shapes."""
    k, obs_dim, d1 = posterior.loadings.mean.shape
    return broadcast_prior(prior, k, d1 - 1, obs_dim, posterior.loadings.mean.dtype)


# ----------------------------------------------------------------------------- statistics of the local factors


class SuffStats(NamedTuple):
    """Responsibility-weighted sufficient statistics of the local factors (sums over n).

    :param count: $N_s = \\sum_n r_{ns}$, (K,).
    :param latent_sum: $M_s = \\sum_n r_{ns} m_n$, (K, d).
    :param latent_outer: $\\sum_n r_{ns} (C_n + m_n m_n^T)$, (K, d, d).
    :param data_sum: $X_s = \\sum_n r_{ns} x_n$, (K, D).
    :param data_latent: $\\sum_n r_{ns} x_n m_n^T$, (K, D, d).
    :param data_sq: $\\sum_n x_n \\circ x_n$, (D,).
    :param data_sq_comp: $\\sum_n r_{ns}\\, x_n \\circ x_n$, (K, D) (per-component noise).
    """

    count: Array
    latent_sum: Array
    latent_outer: Array
    data_sum: Array
    data_latent: Array
    data_sq: Array
    data_sq_comp: Array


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
        data_sq_comp=r.T @ (data * data),
    )


def augmented_stats(stats: SuffStats, kappa: Array, kappa_cov: Array) -> tuple[Array, Array]:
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


# ----------------------------------------------------------------------------- masked inverses


def _spd_inv(p: Array) -> Array:
    """Inverse of a batch of symmetric positive definite matrices via Cholesky, symmetrised."""
    chol = jnp.linalg.cholesky(p)
    eye = jnp.broadcast_to(jnp.eye(p.shape[-1], dtype=p.dtype), p.shape)
    inv = jax.scipy.linalg.cho_solve((chol, True), eye)
    return 0.5 * (inv + jnp.swapaxes(inv, -1, -2))


def masked_inverse(p: Array, mask: Array) -> Array:
    """Inverse of the ``mask`` block of the SPD matrices ``p`` (..., q, q), zero outside it: the
    covariance of a Gaussian factor over the active dimensions only (the CAVI updates)."""
    outer = mask[:, None] * mask[None, :]
    eye = jnp.eye(p.shape[-1], dtype=p.dtype)
    return _spd_inv(p * outer + eye * (1.0 - mask)) * outer
