"""The mean-field variational family of the GCMFA and the state types of coordinate-ascent VB.

The family (paper Sect. 5.2, Eq. 11; DESIGN.md §3), with K the component *capacity* and d the
latent *capacity* (d_max):

.. math::

    q = q(\\pi)\\, \\prod_s \\Big[ q(\\rho_s)\\, \\prod_{i=1}^D q([\\Lambda_s, \\mu_s]_{i\\cdot})\\,
        q(\\kappa_s)\\, q(\\Sigma_s^{-1}) \\Big]\\, q(\\Psi^{-1})\\, \\prod_n q(s_n)\\, q(g_n)

- $q(\\pi) = \\mathrm{Dir}(\\alpha)$ over the active components;
- $q(\\rho_{s,j}) = \\mathrm{Gamma}(a, b)$ (rate $b$), the ARD precision of loading column j;
- $q([\\Lambda_s, \\mu_s]_{i\\cdot}) = N(\\bar w_{si}, C_{si})$ jointly over the d loadings and the mean
  of output row i (Beal's augmented loading; the **last** entry of the row is $\\mu_{s,i}$);
- $q(\\kappa_s) = N(\\bar\\kappa_s, C_{\\kappa,s})$, full d x d covariance;
- $q(\\tau_{s,j}) = \\mathrm{Gamma}$, $\\tau_{s,j} = 1/\\Sigma_{s,jj}$;
- $q(\\psi_i) = \\mathrm{Gamma}$, $\\psi_i = 1/\\Psi_{ii}$ (one $\\psi$ when isotropic, one $\\psi_{si}$ per
  component when the prior declares per-component noise), or a point mass :class:`QPoint` when the
  prior on the noise is ``None`` (Beal's ML-II estimate; the bound then has no noise KL term and
  $E[\\log\\psi] = \\log\\psi$);
- $q(s_n)$ categorical (responsibilities) and $q(g_n) = N(m_n, C_n)$, independent of $s_n$
  (the coordination constraint of Sect. 4).

Structure changes (splits, deaths, ARD pruning) change values, not shapes: ``Posterior.active``
marks the components in use and ``Posterior.active_dims`` the latent dimensions in use. Inactive
components have zero responsibility and contribute exactly 0 to the bound; inactive latent
dimensions have zero loading columns (mean and covariance), zero latent mean/covariance and zero
centre mean/covariance, and contribute exactly 0. The bound therefore equals the bound of the
compact model with only the active components and dimensions (the NumPyro model with
``GCMFAConfig(num_active, num_active_dims, D)``).

All types are NamedTuples (pytrees), so they pass through ``jax.jit``; update them with
``_replace``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.scipy.special import digamma

from gcmfa.models.types import GCMFAParams


class QDirichlet(NamedTuple):
    """$q(\\pi) = \\mathrm{Dir}(\\alpha)$ (over the active components only).

    :param concentration: $\\alpha$, (K,); entries of inactive components are ignored.
    """

    concentration: Array


class QGamma(NamedTuple):
    """Elementwise $\\mathrm{Gamma}(a, b)$ with shape $a$ and **rate** $b$ (mean a/b).

    :param shape: $a$, any shape ((K, d) for ARD and latent precisions, (D,) for the noise).
    :param rate: $b$, same shape.
    """

    shape: Array
    rate: Array


class QPoint(NamedTuple):
    """A point estimate (ML-II) standing in for a Gamma factor, $q = \\delta(\\text{value})$.

    Used for the noise precisions when ``prior.noise_precision is None``. Its bound contribution
    is the plug-in likelihood (no entropy, no KL).

    :param value: the precision $\\psi$, (D,).
    """

    value: Array


class QRowGaussian(NamedTuple):
    """Joint Gaussian over each output row of the augmented loading $[\\Lambda_s, \\mu_s]$.

    Row i of component s is $w_{si} = ([\\Lambda_s]_{i1}, \\dots, [\\Lambda_s]_{id}, \\mu_{s,i})$,
    $q(w_{si}) = N(\\bar w_{si}, C_{si})$, including the loading-mean cross covariance.

    :param mean: $\\bar w$, (K, D, d+1); ``mean[..., :d]`` is $E[\\Lambda_s]$, ``mean[..., d]``
        is $E[\\mu_s]$.
    :param cov: $C$, (K, D, d+1, d+1).
    """

    mean: Array
    cov: Array

    @property
    def loadings_mean(self) -> Array:
        """$E[\\Lambda_s]$, (K, D, d)."""
        return self.mean[..., :-1]

    @property
    def means_mean(self) -> Array:
        """$E[\\mu_s]$, (K, D)."""
        return self.mean[..., -1]


class QGaussian(NamedTuple):
    """Full-covariance Gaussian per component, used for $q(\\kappa_s)$.

    :param mean: $\\bar\\kappa_s$, (K, d).
    :param cov: $C_{\\kappa,s}$, (K, d, d).
    """

    mean: Array
    cov: Array


class Posterior(NamedTuple):
    """All global factors of the mean-field posterior, plus the structure masks.

    Field names follow the NumPyro model's site names (:mod:`gcmfa.models.gcmfa`); ``loadings``
    holds the joint factor of the ``"loadings"`` and ``"means"`` sites.

    :param weights: $q(\\pi)$, :class:`QDirichlet` (K,).
    :param ard_precision: $q(\\rho)$, :class:`QGamma` (K, d).
    :param loadings: $q([\\Lambda_s, \\mu_s])$, :class:`QRowGaussian` (K, D, d+1).
    :param centres: $q(\\kappa)$, :class:`QGaussian` (K, d).
    :param latent_precision: $q(\\Sigma_s^{-1})$ (diagonal), :class:`QGamma` (K, d).
    :param noise_precision: $q(\\Psi^{-1})$ (diagonal), :class:`QGamma` in the noise structure's
        shape ((D,) shared, () isotropic, (K, D) per component), or :class:`QPoint` (D,) for the
        ML-II point estimate.
    :param active: (K,) bool, components in use.
    :param active_dims: (d,) bool, latent dimensions in use (shared by all components).
    """

    weights: QDirichlet
    ard_precision: QGamma
    loadings: QRowGaussian
    centres: QGaussian
    latent_precision: QGamma
    noise_precision: QGamma | QPoint
    active: Array
    active_dims: Array


class LocalPosterior(NamedTuple):
    """The per-data-point factors $q(s_n)\\, q(g_n)$.

    :param resp: $q(s_n = s)$, (N, K); rows sum to one over the active components, 0 elsewhere.
    :param latent_mean: $m_n = E[g_n]$, (N, d); 0 on inactive dimensions.
    :param latent_cov: $C_n = \\mathrm{Cov}[g_n]$, (N, d, d); 0 on inactive dimensions.
    """

    resp: Array
    latent_mean: Array
    latent_cov: Array


class ELBOTerms(NamedTuple):
    """The named terms of the bound F (nats, scalars); ``total()`` is F.

    F = expected_loglik + latent_loglik + assignment_loglik + assignment_entropy + latent_entropy
    - kl_weights - kl_loadings - kl_ard - kl_centres - kl_latent_precision - kl_noise.

    :param expected_loglik: $\\sum_{n,s} q(s_n{=}s) E_q[\\log N(x_n \\mid \\mu_s + \\Lambda_s(g_n-\\kappa_s), \\Psi)]$.
    :param latent_loglik: $\\sum_{n,s} q(s_n{=}s) E_q[\\log N(g_n \\mid \\kappa_s, \\Sigma_s)]$.
    :param assignment_loglik: $\\sum_{n,s} q(s_n{=}s) E_q[\\log \\pi_s]$.
    :param assignment_entropy: $\\sum_n H[q(s_n)]$.
    :param latent_entropy: $\\sum_n H[q(g_n)]$.
    :param kl_weights: $KL[q(\\pi) \\| p(\\pi)]$ over the active components.
    :param kl_loadings: $\\sum_s E_{q(\\rho)} KL[q(\\Lambda_s,\\mu_s) \\| p(\\Lambda_s \\mid \\rho_s) p(\\mu_s)]$.
    :param kl_ard: $\\sum_{s,j} KL[q(\\rho_{sj}) \\| p(\\rho_{sj})]$.
    :param kl_centres: $\\sum_s KL[q(\\kappa_s) \\| p(\\kappa_s)]$.
    :param kl_latent_precision: $\\sum_{s,j} KL[q(\\tau_{sj}) \\| p(\\tau_{sj})]$.
    :param kl_noise: $\\sum_i KL[q(\\psi_i) \\| p(\\psi_i)]$ (0 for the ML-II point estimate).
    """

    expected_loglik: Array
    latent_loglik: Array
    assignment_loglik: Array
    assignment_entropy: Array
    latent_entropy: Array
    kl_weights: Array
    kl_loadings: Array
    kl_ard: Array
    kl_centres: Array
    kl_latent_precision: Array
    kl_noise: Array

    def total(self) -> Array:
        """F, the full bound with all constants."""
        return (
            self.expected_loglik
            + self.latent_loglik
            + self.assignment_loglik
            + self.assignment_entropy
            + self.latent_entropy
            - self.kl_weights
            - self.kl_loadings
            - self.kl_ard
            - self.kl_centres
            - self.kl_latent_precision
            - self.kl_noise
        )


class CAVIState(NamedTuple):
    """State of coordinate-ascent VB.

    :param posterior: the global factors, :class:`Posterior`.
    :param local: the local factors, :class:`LocalPosterior`.
    :param elbo: F at this state, scalar.
    :param step: number of sweeps done, int scalar.
    """

    posterior: Posterior
    local: LocalPosterior
    elbo: Array
    step: Array


class CAVIInfo(NamedTuple):
    """Diagnostics of one CAVI sweep (kept apart from the state, as blackjax does).

    :param elbo_terms: :class:`ELBOTerms` after the sweep.
    :param delta: F after minus F before the sweep, scalar.
    """

    elbo_terms: ELBOTerms
    delta: Array


# ----------------------------------------------------------------------------- moments


def expected_precision(q: QGamma | QPoint) -> Array:
    """$E_q[\\tau]$ of a Gamma factor (a/b) or the value of a point estimate."""
    if isinstance(q, QPoint):
        return q.value
    return q.shape / q.rate


def expected_log_precision(q: QGamma | QPoint) -> Array:
    """$E_q[\\log \\tau]$ of a Gamma factor ($\\psi(a) - \\log b$) or $\\log$ of a point estimate."""
    if isinstance(q, QPoint):
        return jnp.log(q.value)
    return digamma(q.shape) - jnp.log(q.rate)


def expected_log_weights(q: QDirichlet, active: Array) -> Array:
    """$E_q[\\log \\pi_s] = \\psi(\\alpha_s) - \\psi(\\sum_{s' \\in A} \\alpha_{s'})$, (K,); 0 when inactive."""
    alpha = q.concentration
    total = jnp.sum(jnp.where(active, alpha, 0.0))
    return jnp.where(active, digamma(alpha) - digamma(total), 0.0)


def posterior_means(posterior: Posterior) -> GCMFAParams:
    """Point parameters from the posterior means, compact (active components and dimensions only).

    Host-side (not jit-able: the output shape depends on the masks).

    - ``weights``: $E[\\pi_s] = \\alpha_s / \\sum_{A} \\alpha$ over the active components.
    - ``means``, ``loadings``, ``centres``: posterior means.
    - ``latent_variances``, ``noise_variances``: reciprocals of the posterior mean precisions,
      $1/E[\\tau] = b/a$ (the precision every CAVI update plugs in), not $E[1/\\tau]$.

    Args:
      posterior: a :class:`Posterior` with capacity K, d.

    Returns:
      :class:`gcmfa.models.types.GCMFAParams` with S = ``active.sum()``, d = ``active_dims.sum()``.
    """
    active = np.asarray(posterior.active, dtype=bool)
    dims = np.asarray(posterior.active_dims, dtype=bool)
    alpha = np.asarray(posterior.weights.concentration)[active]
    w_mean = np.asarray(posterior.loadings.mean)[active]
    loadings = w_mean[:, :, :-1][:, :, dims]
    means = w_mean[:, :, -1]
    centres = np.asarray(posterior.centres.mean)[active][:, dims]
    latent_var = 1.0 / np.asarray(expected_precision(posterior.latent_precision))[active][:, dims]
    noise_var = 1.0 / np.asarray(expected_precision(posterior.noise_precision))
    if noise_var.ndim == 2:  # one Psi_s per component
        noise_var = noise_var[active]
    else:  # shared: (D,), or one isotropic variance broadcast to (D,)
        noise_var = np.broadcast_to(noise_var, w_mean.shape[1:2]).copy()
    return GCMFAParams(
        weights=jnp.asarray(alpha / alpha.sum()),
        means=jnp.asarray(means),
        loadings=jnp.asarray(loadings),
        centres=jnp.asarray(centres),
        latent_variances=jnp.asarray(latent_var),
        noise_variances=jnp.asarray(noise_var),
    )
