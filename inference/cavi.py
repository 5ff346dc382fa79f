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
        \\begin{pmatrix} Q^{gg}_s & Q^{g1}_s \\ Q^{1g}_s & Q^{11}_s \\end{pmatrix},\\qquad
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
- ``update_noise``: with $R_{si} = \\sum_n r_{ns} x_{ni}^2 - 2\\bar w_{si}^T G_{si}
  + \\mathrm{tr}(E[w_{si}w_{si}^T] H_s)$ and $R_i = \\sum_s R_{si}$: $a = a^*_\\Psi + N/2$,
  $b = b^*_\\Psi + R_i/2$; or the ML-II point estimate $\\psi_i = N / R_i$ when the prior on the
  noise is ``None``. The other noise structures (declared by the prior,
  :func:`gcmfa.models.priors.noise_structure`): one $\\psi$ with $a^* + ND/2$, $b^* + \\sum_i R_i/2$
  (isotropic), or $\\psi_{si}$ with $a^*_i + N_s/2$, $b^*_i + R_{si}/2$ (per component).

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

import jax
import jax.numpy as jnp
from jax import Array

from gcmfa.inference.elbo import elbo_terms
from gcmfa.inference.expectations import (
    SuffStats,
    augmented_stats,
    expected_log_terms,
    masked_inverse,
    masked_local,
    moments,
    prior_vectors,
    sufficient_statistics,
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
from gcmfa.models.priors import GCMFAPrior, noise_structure
from gcmfa.models.types import GCMFAConfig

__all__ = [  # fmt: skip
    "UPDATE_ORDER", "cavi_step", "e_step", "m_step", "update_ard", "update_assignments",
    "update_centres", "update_latent_precisions", "update_latents", "update_loadings",
    "update_noise", "update_weights",
]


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
    y = jnp.einsum("ni,sij->nsj", data, mom.w[..., :-1] * mom.psi[..., None])  # (N, K, d)
    lin = r @ lin_s + jnp.einsum("ns,nsj->nj", r, y)
    cov = masked_inverse(prec, mom.dim_mask)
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
    alpha = jnp.where(posterior.active, pv.u + st.count, pv.u)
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
    h, _ = augmented_stats(st, mom.kappa, mom.kappa_cov)
    hdiag = jnp.diagonal(h[:, :-1, :-1], axis1=-2, axis2=-1)  # (K, d)
    shape = pv.tau_a + 0.5 * st.count[:, None]
    rate = pv.tau_b + 0.5 * hdiag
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
    prec = jnp.diag(pv.kappa_prec)[None] + n[:, None, None] * v
    lam_psi_x = jnp.einsum("sij,si,si->sj", mom.w[..., :-1], mom.psi, st.data_sum)
    lin = (
        (pv.kappa_prec * pv.kappa0)[None]
        + jnp.einsum("sjk,sk->sj", v, st.latent_sum)
        - lam_psi_x
        + n[:, None] * qg1
    )
    cov = masked_inverse(prec, mom.dim_mask)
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
    h, g = augmented_stats(st, mom.kappa, mom.kappa_cov)
    k, obs_dim, d1 = posterior.loadings.mean.shape
    e_rho = expected_precision(posterior.ard_precision)
    prior_prec = jnp.concatenate(
        [
            jnp.broadcast_to(e_rho[:, None, :], (k, obs_dim, d1 - 1)),
            jnp.broadcast_to(pv.mu_prec[None, :, None], (k, obs_dim, 1)),
        ],
        axis=-1,
    )
    prec = prior_prec[..., :, None] * jnp.eye(d1, dtype=prior_prec.dtype) + (
        mom.psi[:, :, None, None] * h[:, None]
    )
    prior_lin = jnp.concatenate(
        [
            jnp.zeros((k, obs_dim, d1 - 1), prec.dtype),
            jnp.broadcast_to((pv.mu_prec * pv.mu0)[None, :, None], (k, obs_dim, 1)),
        ],
        axis=-1,
    )
    lin = (prior_lin + mom.psi[:, :, None] * g) * mom.aug_mask
    cov = masked_inverse(prec, mom.aug_mask)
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
    return posterior._replace(ard_precision=QGamma(pv.ard_a + 0.5 * obs_dim, pv.ard_b + 0.5 * lam2))


@jax.jit
def update_noise(
    posterior: Posterior,
    local: LocalPosterior,
    data: Array,
    prior: GCMFAPrior,
    stats: SuffStats | None = None,
) -> Posterior:
    """Update $q(\\psi)$ in the noise structure the prior declares (Beal: inferpsii).

    With $R_{si} = \\sum_n r_{ns} E[(x_{ni} - w_{si}^T h_{ns})^2]$ the expected squared residual of
    coordinate i in component s (Algorithm 3 line 11, normalised by N rather than per component:
    correction 5):

    - shared diagonal $\\Psi$ (``GammaPrior``, the paper): $q(\\psi_i) = \\mathrm{Gamma}(a^*_i + N/2,
      b^*_i + \\sum_s R_{si}/2)$, or the ML-II point estimate $\\psi_i = N / \\sum_s R_{si}$ when the
      prior is ``None``;
    - isotropic (``IsotropicGammaPrior``): $q(\\psi) = \\mathrm{Gamma}(a^* + ND/2, b^* + \\sum_{si}
      R_{si}/2)$;
    - per component (``ComponentGammaPrior``): $q(\\psi_{si}) = \\mathrm{Gamma}(a^*_i + N_s/2,
      b^*_i + R_{si}/2)$ on active components (inactive ones keep the prior).

    Each is the exact coordinate maximum of F: the noise precisions enter F only through
    $\\tfrac12 \\sum_{n,s} r_{ns} \\sum_i (E[\\log\\psi_{si}] - E[\\psi_{si}] E[(x_{ni} - w_{si}^T h_{ns})^2])$
    and their KL, and the Gamma is conjugate to that.
    """
    st = _stats(stats, local, data, posterior)
    mom = moments(posterior)
    pv = prior_vectors(prior, posterior)
    h, g = augmented_stats(st, mom.kappa, mom.kappa_cov)
    act = posterior.active
    cross = jnp.einsum("sij,sij->si", mom.w, g)
    quad = jnp.einsum("sijk,sjk->si", mom.w_outer, h)
    resid = jnp.where(act[:, None], st.data_sq_comp - 2.0 * cross + quad, 0.0)  # R_si, (K, D)
    # R >= 0, but the three sums cancel: below eps * sum_n x_ni^2 it is rounding error. In
    # float32 with exactly collinear columns (the Daz rig copies spine2's rotation onto chest's
    # and neck2's onto head's) it came out negative, so b < 0 and F NaN (walk, 2000 frames).
    eps = jnp.finfo(data.dtype).eps
    structure = noise_structure(prior.noise_precision)
    if structure == "component":
        resid = jnp.maximum(resid, eps * st.data_sq_comp)
        shape = jnp.where(act[:, None], pv.psi_a + 0.5 * st.count[:, None], pv.psi_a)
        rate = jnp.where(act[:, None], pv.psi_b + 0.5 * resid, pv.psi_b)
        return posterior._replace(noise_precision=QGamma(shape, rate))
    resid = jnp.maximum(jnp.sum(resid, axis=0), eps * st.data_sq)  # R_i, (D,)
    num = jnp.sum(st.count)
    if structure == "isotropic":
        return posterior._replace(
            noise_precision=QGamma(
                pv.psi_a + 0.5 * num * resid.shape[0], pv.psi_b + 0.5 * jnp.sum(resid)
            )
        )
    if isinstance(posterior.noise_precision, QPoint):
        tiny = jnp.finfo(data.dtype).tiny
        return posterior._replace(noise_precision=QPoint(num / jnp.maximum(resid, tiny)))
    return posterior._replace(noise_precision=QGamma(pv.psi_a + 0.5 * num, pv.psi_b + 0.5 * resid))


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
    posterior: Posterior,
    local: LocalPosterior,
    data: Array,
    prior: GCMFAPrior,
) -> Posterior:
    """Update the global factors in the order of :data:`UPDATE_ORDER` (statistics computed once).

    Each update is its own jitted function; the composition is pure and jit-able. The noise
    update is in the structure the prior declares (:func:`update_noise`).
    """
    stats = sufficient_statistics(local, data, posterior)
    for name in UPDATE_ORDER[2:]:
        posterior = _GLOBAL_UPDATES[name](posterior, local, data, prior, stats)
    return posterior


def cavi_step(
    state: CAVIState,
    data: Array,
    prior: GCMFAPrior,
    config: GCMFAConfig,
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
    check_shapes(state.posterior, data, config)
    local = e_step(state.posterior, state.local, data, prior)
    posterior = m_step(state.posterior, local, data, prior)
    terms = elbo_terms(posterior, local, data, prior)
    f = terms.total()
    new = CAVIState(posterior, local, f, state.step + 1)
    return new, CAVIInfo(elbo_terms=terms, delta=f - state.elbo)


def check_shapes(posterior: Posterior, data: Array, config: GCMFAConfig) -> None:
    """Refuse a posterior whose capacity or data whose width is not ``config``'s."""
    k, obs_dim, d1 = posterior.loadings.mean.shape
    if (k, d1 - 1, obs_dim) != (config.num_components, config.latent_dim, config.obs_dim):
        raise ValueError(
            f"posterior capacity (K={k}, d={d1 - 1}, D={obs_dim}) does not match {config}"
        )
    if data.ndim != 2 or data.shape[1] != config.obs_dim:
        raise ValueError(f"data must have shape (N, {config.obs_dim}), got {data.shape}")
