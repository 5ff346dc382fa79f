"""The complete variational lower bound F of the GCMFA, with every constant (paper Eq. 11).

F is the ELBO of the NumPyro model :func:`gcmfa.models.gcmfa.gcmfa_model` (same densities: Gamma
with rate, Normal loading rows with precision $\\rho_s$, diagonal Gaussians for $\\mu_s$,
$\\kappa_s$, $g_n \\mid s_n$ and $x_n \\mid g_n, s_n$) under the mean-field guide of
:mod:`gcmfa.inference.posterior`, with $q(s_n)$ enumerated exactly:

.. math::

    F = \\sum_{n,s} r_{ns} \\big( E[\\log p(x_n \\mid g_n, s)] + E[\\log p(g_n \\mid s)]
        + E[\\log \\pi_s] - \\log r_{ns} \\big) + \\sum_n H[q(g_n)]
        - KL_\\pi - \\sum_s (KL_{\\Lambda\\mu,s} + KL_{\\rho,s} + KL_{\\kappa,s} + KL_{\\tau,s}) - KL_\\psi

Only active components and latent dimensions enter (masked exactly: the Dirichlet is over the
active components, and every sum over j runs over the active dimensions), so F equals the ELBO of
the compact model. Expected quadratics use all second moments (Beal 2003, ch. 4; notes
``model_anchors.md`` §2): with $w_{si} = [\\Lambda_{si\\cdot}, \\mu_{si}]$ and
$h_{ns} = [g_n - \\kappa_s; 1]$,

.. math::

    E[(x_{ni} - w_{si}^T h_{ns})^2] = x_{ni}^2 - 2 x_{ni} \\bar w_{si}^T \\bar h_{ns}
        + \\mathrm{tr}(E[w_{si} w_{si}^T]\\, E[h_{ns} h_{ns}^T]),\\quad
    E[h h^T]_{gg} = C_n + C_{\\kappa,s} + (m_n - \\bar\\kappa_s)(m_n - \\bar\\kappa_s)^T,

since $w$, $g_n$ and $\\kappa_s$ are independent under q. The KL and entropy helpers are in this
module and tested against scipy / NumPyro; the moments they share with the CAVI updates are in
:mod:`gcmfa.inference.expectations` (``tests/inference/test_kl_helpers.py``).

References:
  Li, Tian, Sclaroff, Yang. IJCV 87(1), 2010, Eqs. 10-11 and the Appendix.
  Beal. Variational algorithms for approximate Bayesian inference. PhD thesis, UCL, 2003, ch. 4.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jax.scipy.special import digamma, gammaln, xlogy

from gcmfa.inference.expectations import (
    LOG_2PI,
    Moments,
    PriorVectors,
    expected_log_terms,
    masked_local,
    moments,
    prior_vectors,
)
from gcmfa.inference.posterior import (
    ELBOTerms,
    LocalPosterior,
    Posterior,
    QPoint,
    expected_log_precision,
    expected_precision,
)
from gcmfa.models.priors import GCMFAPrior

__all__ = [
    "ELBOTerms",
    "component_shares",
    "elbo",
    "elbo_terms",
    "gaussian_entropy",
    "kl_dirichlet",
    "kl_gamma",
    "kl_gaussian_diag_prior",
    "masked_logdet",
]


# ----------------------------------------------------------------------------- KL / entropy


def kl_gamma(shape_q: Array, rate_q: Array, shape_p: Array, rate_p: Array) -> Array:
    """Elementwise $KL[\\mathrm{Gamma}(a, b) \\| \\mathrm{Gamma}(a_0, b_0)]$ (shape, **rate**).

    $(a - a_0)\\psi(a) - \\log\\Gamma(a) + \\log\\Gamma(a_0) + a_0(\\log b - \\log b_0) + a (b_0 - b)/b$.
    """
    return (
        (shape_q - shape_p) * digamma(shape_q)
        - gammaln(shape_q)
        + gammaln(shape_p)
        + shape_p * (jnp.log(rate_q) - jnp.log(rate_p))
        + shape_q * (rate_p - rate_q) / rate_q
    )


def kl_dirichlet(alpha_q: Array, alpha_p: Array, mask: Array | None = None) -> Array:
    """$KL[\\mathrm{Dir}(\\alpha) \\| \\mathrm{Dir}(\\alpha_0)]$ over the entries where ``mask`` is true.

    Args:
      alpha_q: (K,) posterior concentration.
      alpha_p: (K,) prior concentration.
      mask: (K,) bool; the distributions live on the simplex of the masked entries only.
    """
    if mask is None:
        mask = jnp.ones(alpha_q.shape, bool)
    a = jnp.where(mask, alpha_q, 1.0)
    a0 = jnp.where(mask, alpha_p, 1.0)
    total = jnp.sum(jnp.where(mask, a, 0.0))
    total0 = jnp.sum(jnp.where(mask, a0, 0.0))
    per = -gammaln(a) + gammaln(a0) + (a - a0) * (digamma(a) - digamma(total))
    return gammaln(total) - gammaln(total0) + jnp.sum(jnp.where(mask, per, 0.0))


def masked_logdet(cov: Array, mask: Array) -> Array:
    """$\\log\\det$ of the sub-matrix of ``cov`` on the ``mask`` rows/columns, (...,).

    Args:
      cov: (..., p, p) symmetric positive definite on the masked block.
      mask: (p,) bool.
    """
    m = mask.astype(cov.dtype)
    eye = jnp.eye(cov.shape[-1], dtype=cov.dtype)
    sub = cov * m[:, None] * m[None, :] + eye * (1.0 - m)
    chol = jnp.linalg.cholesky(sub)
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)


def gaussian_entropy(logdet: Array, dim: Array) -> Array:
    """Entropy of a ``dim``-dimensional Gaussian with covariance log-determinant ``logdet``."""
    return 0.5 * dim * (1.0 + LOG_2PI) + 0.5 * logdet


def kl_gaussian_diag_prior(
    mean: Array, cov: Array, prior_mean: Array, prior_precision: Array, mask: Array
) -> Array:
    """$KL[N(m, C) \\| N(m_0, \\mathrm{diag}(\\beta)^{-1})]$ on the ``mask`` coordinates, (...,).

    Args:
      mean: (..., p); cov: (..., p, p); prior_mean, prior_precision: broadcastable to (..., p);
      mask: (p,) bool.
    """
    m = mask.astype(mean.dtype)
    diag = jnp.diagonal(cov, axis1=-2, axis2=-1)
    quad = jnp.sum(m * prior_precision * (diag + (mean - prior_mean) ** 2), axis=-1)
    log_prec = jnp.sum(m * jnp.log(jnp.broadcast_to(prior_precision, mean.shape)), axis=-1)
    return 0.5 * (quad - jnp.sum(m) - log_prec - masked_logdet(cov, mask))


# ----------------------------------------------------------------------------- the bound


def _kl_loadings(posterior: Posterior, mom: Moments, pv: PriorVectors) -> Array:
    """$\\sum_{s \\in A} \\sum_i E_{q(\\rho)} KL[q(w_{si}) \\| p(\\Lambda_{si} \\mid \\rho_s) p(\\mu_{si})]$."""
    dm = mom.dim_mask
    d_act = jnp.sum(dm)
    e_rho = expected_precision(posterior.ard_precision) * dm  # (K, d)
    e_log_rho = expected_log_precision(posterior.ard_precision) * dm
    w2 = jnp.diagonal(mom.w_outer, axis1=-2, axis2=-1)  # (K, D, d+1), E[w^2]
    mu_sq = mom.w_cov[..., -1, -1] + (mom.w[..., -1] - pv.mu0) ** 2  # (K, D)
    # -E[log p(w_si)]
    neg_log_p = (
        0.5 * (d_act + 1.0) * LOG_2PI
        - 0.5 * (jnp.sum(e_log_rho, axis=-1)[:, None] + jnp.log(pv.mu_prec)[None])
        + 0.5 * (jnp.einsum("sj,sij->si", e_rho, w2[..., :-1]) + pv.mu_prec * mu_sq)
    )
    aug_active = mom.aug_mask > 0
    ent = gaussian_entropy(masked_logdet(posterior.loadings.cov, aug_active), d_act + 1.0)
    per_comp = jnp.sum(neg_log_p - ent, axis=-1)
    return jnp.sum(jnp.where(posterior.active, per_comp, 0.0))


def _gamma_kl_sum(q, a0, b0, comp_mask, dim_mask) -> Array:
    kl = kl_gamma(q.shape, q.rate, a0, b0)
    return jnp.sum(jnp.where(comp_mask[:, None] & dim_mask[None, :], kl, 0.0))


@jax.jit
def elbo_terms(
    posterior: Posterior, local: LocalPosterior, data: Array, prior: GCMFAPrior
) -> ELBOTerms:
    """The bound F as named terms (see :class:`gcmfa.inference.posterior.ELBOTerms`).

    Args:
      posterior: global factors (capacity K, d).
      local: q(s_n) q(g_n), (N, K) and (N, d).
      data: x, (N, D).
      prior: the conjugate priors (:func:`gcmfa.models.priors.check_conjugate`).
    """
    mom = moments(posterior)
    pv = prior_vectors(prior, posterior)
    local = masked_local(local, posterior)
    loglik, latent_ll = expected_log_terms(posterior, local, data, mom)
    r = local.resp
    act = posterior.active
    dims = posterior.active_dims
    d_act = jnp.sum(mom.dim_mask)

    expected_loglik = jnp.sum(r * loglik)
    latent_loglik = jnp.sum(r * latent_ll)
    assignment_loglik = jnp.sum(r * mom.log_weights[None])
    assignment_entropy = -jnp.sum(jnp.where(act[None], xlogy(r, r), 0.0))
    latent_entropy = jnp.sum(gaussian_entropy(masked_logdet(local.latent_cov, dims), d_act))

    kl_w = kl_dirichlet(posterior.weights.concentration, pv.u, act)
    kl_l = _kl_loadings(posterior, mom, pv)
    kl_a = _gamma_kl_sum(posterior.ard_precision, pv.ard_a, pv.ard_b, act, dims)
    kl_c = kl_gaussian_diag_prior(
        posterior.centres.mean, posterior.centres.cov, pv.kappa0, pv.kappa_prec, dims
    )
    kl_c = jnp.sum(jnp.where(act, kl_c, 0.0))
    kl_t = _gamma_kl_sum(posterior.latent_precision, pv.tau_a, pv.tau_b, act, dims)
    if isinstance(posterior.noise_precision, QPoint) or pv.psi_a is None:
        kl_n = jnp.zeros((), data.dtype)
    else:
        q = posterior.noise_precision
        kl_n = kl_gamma(q.shape, q.rate, pv.psi_a, pv.psi_b)
        if kl_n.ndim == 2:  # one Psi_s per component: only the active ones are in the model
            kl_n = jnp.where(act[:, None], kl_n, 0.0)
        kl_n = jnp.sum(kl_n)
    return ELBOTerms(
        expected_loglik=expected_loglik,
        latent_loglik=latent_loglik,
        assignment_loglik=assignment_loglik,
        assignment_entropy=assignment_entropy,
        latent_entropy=latent_entropy,
        kl_weights=kl_w,
        kl_loadings=kl_l,
        kl_ard=kl_a,
        kl_centres=kl_c,
        kl_latent_precision=kl_t,
        kl_noise=kl_n,
    )


def elbo(posterior: Posterior, local: LocalPosterior, data: Array, prior: GCMFAPrior) -> Array:
    """F, the complete lower bound (scalar); see :func:`elbo_terms` (jitted)."""
    return elbo_terms(posterior, local, data, prior).total()


@jax.jit
def component_shares(
    posterior: Posterior, local: LocalPosterior, data: Array, prior: GCMFAPrior
) -> Array:
    """Per-component share $F_s$ of the bound for the split heuristic (paper Sect. 5.1.1), (K,).

    $F_s$ is "the last bracketed term of Eq. 10 normalised by $\\sum_n q(s_n)$":

    .. math::

        F_s = \\frac{\\sum_n r_{ns} \\big(E[\\log p(x_n \\mid g_n, s)] + E[\\log p(g_n \\mid s)]
              + E[\\log\\pi_s] - \\log r_{ns} + H[q(g_n)]\\big)}{\\sum_n r_{ns}}

    The entropy of q(g_n) (not per component in the GCMFA) is shared out by $r_{ns}$, so that
    $\\sum_s N_s F_s$ is exactly the local part of F. Inactive components (and active ones with no
    responsibility mass) get $+\\infty$, so $\\exp(-\\omega F_s) = 0$ for them.
    """
    mom = moments(posterior)
    local = masked_local(local, posterior)
    loglik, latent_ll = expected_log_terms(posterior, local, data, mom)
    r = local.resp
    d_act = jnp.sum(mom.dim_mask)
    ent = gaussian_entropy(masked_logdet(local.latent_cov, posterior.active_dims), d_act)
    per = r * (loglik + latent_ll + mom.log_weights[None] + ent[:, None]) - xlogy(r, r)
    mass = jnp.sum(r, axis=0)
    ok = posterior.active & (mass > 0)
    return jnp.where(ok, jnp.sum(per, axis=0) / jnp.where(ok, mass, 1.0), jnp.inf)
