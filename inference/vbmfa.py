"""Beal's variational Bayesian mixture of factor analysers (VBMFA), the first step of the
post-coordination comparator of paper Sect. 5.3 (Teh & Roweis 2002 alignment follows, in
:mod:`gcmfa.inference.alignment`).

Model (Beal 2003, ch. 4; paper Sect. 5.1, Eq. 10): $s_n \\sim \\mathrm{Cat}(\\pi)$, local
$z_n \\mid s_n \\sim N(0, I)$ (no coordination), $x_n \\mid z_n, s_n \\sim N(\\mu_s + \\Lambda_s z_n, \\Psi)$,
with the same prior objects as the GCMFA (:class:`gcmfa.models.priors.GCMFAPrior`): $\\pi \\sim
\\mathrm{Dir}(u^*)$, ARD $\\rho_{s,j} \\sim \\mathrm{Gamma}(a^*, b^*)$ on the columns of $\\Lambda_s$,
$\\mu_s \\sim N(\\mu^*, \\mathrm{diag}(\\beta^*_\\mu)^{-1})$.

Variational family (Beal's): $q(\\pi) \\prod_s q(\\rho_s) \\prod_{s,i} q([\\mu_{si}, \\Lambda_{s,i\\cdot}])
\\prod_n q(s_n) q(z_n \\mid s_n)$: the mean and the loading row are jointly Gaussian per output row
(the augmented loading $\\tilde\\Lambda_s = [\\mu_s, \\Lambda_s]$, latent $\\tilde z = [1; z]$).
$\\Psi$ is a point estimate (ML-II) shared by all components, as in Beal's ``inferpsii`` (floored);
``VBMFAConfig.isotropic_noise`` ties it to $\\sigma^2 I$.
Every update is a closed-form coordinate maximum, so the bound F never decreases within a structure.

A fixed capacity K of components with an ``active`` mask keeps the shapes fixed, so births and deaths
(see :mod:`gcmfa.inference.selection`) change values, not shapes, and nothing recompiles.

References:
  Beal. Variational algorithms for approximate Bayesian inference. PhD thesis, UCL, 2003, ch. 4.
  Ghahramani, Beal. Variational inference for Bayesian mixtures of factor analysers. NIPS 1999.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.scipy.special import digamma, gammaln

from gcmfa.models.priors import GCMFAPrior, default_prior

_LOG_2PI = 1.8378770664093453


@dataclass(frozen=True)
class VBMFAConfig:
    """Static shapes: capacity K (``num_components``), d_max (``latent_dim``), D (``obs_dim``)."""

    num_components: int
    latent_dim: int
    obs_dim: int
    noise_floor: float = 1e-5
    isotropic_noise: bool = False


class VBMFAState(NamedTuple):
    """The variational posterior of the VBMFA (capacity K, local dimension d, data N x D).

    :param resp: $q(s_n)$, (N, K); zero on inactive components.
    :param z_mean: means of $q(z_n \\mid s_n)$, (N, K, d).
    :param z_cov: covariance of $q(z_n \\mid s_n)$ (shared by all n), (K, d, d).
    :param load_mean: means of $q([\\mu_{si}, \\Lambda_{s,i\\cdot}])$, (K, D, d+1); column 0 is $\\mu_s$.
    :param load_cov: their covariances, (K, D, d+1, d+1).
    :param ard_shape: shape of $q(\\rho_{s,j})$, scalar (shared).
    :param ard_rate: rates of $q(\\rho_{s,j})$, (K, d).
    :param dirichlet: concentrations of $q(\\pi)$, (K,).
    :param noise_var: the point estimate of diag $\\Psi$, (D,).
    :param active: which of the K components are in use, (K,) bool.
    """

    resp: Array
    z_mean: Array
    z_cov: Array
    load_mean: Array
    load_cov: Array
    ard_shape: Array
    ard_rate: Array
    dirichlet: Array
    noise_var: Array
    active: Array


class VBMFABound(NamedTuple):
    """Terms of the VBMFA bound F (every constant included)."""

    local: Array  # sum_n sum_s q_ns [E log pi_s - log q_ns + E log p(x|z,s) - KL_z], ()
    local_per_component: Array  # (K,) the same before the sum over s
    kl_weights: Array  # KL[q(pi) || p(pi)] over the active components
    kl_ard: Array  # sum_s KL[q(rho_s) || p(rho_s)]
    kl_loadings: Array  # sum_{s,i} E_rho KL[q(L~_si) || p(L~_si | rho_s)]
    total: Array


def _prior_arrays(prior: GCMFAPrior, config: VBMFAConfig, dtype):
    d, dd = config.latent_dim, config.obs_dim
    mu0 = jnp.broadcast_to(jnp.asarray(prior.means.mean, dtype), (dd,))
    beta0 = jnp.broadcast_to(jnp.asarray(prior.means.precision, dtype), (dd,))
    a0 = jnp.asarray(prior.ard.shape, dtype)
    b0 = jnp.broadcast_to(jnp.asarray(prior.ard.rate, dtype), (d,))
    u0 = jnp.asarray(prior.weights.concentration, dtype)
    return mu0, beta0, a0, b0, u0


def _kl_gamma(a, b, a0, b0):
    """KL[Gamma(a, b) || Gamma(a0, b0)] (shape, rate)."""
    return (
        (a - a0) * digamma(a)
        - gammaln(a)
        + gammaln(a0)
        + a0 * (jnp.log(b) - jnp.log(b0))
        + a * (b0 - b) / b
    )


def _kl_dirichlet(u, u0, mask):
    """KL[Dir(u) || Dir(u0)] over the components where ``mask`` is True."""
    u = jnp.where(mask, u, 1.0)
    u0 = jnp.where(mask, u0, 1.0)
    us, u0s = jnp.sum(jnp.where(mask, u, 0.0)), jnp.sum(jnp.where(mask, u0, 0.0))
    terms = jnp.where(mask, gammaln(u0) - gammaln(u) + (u - u0) * (digamma(u) - digamma(us)), 0.0)
    return gammaln(us) - gammaln(u0s) + jnp.sum(terms)


def _expected_ztz_stats(state: VBMFAState):
    """Sufficient statistics: N_s (K,), sum_n q E[z~] (K, d+1), sum_n q E[z~ z~^T] (K, d+1, d+1)."""
    q = state.resp
    ns = jnp.sum(q, axis=0)
    qm = jnp.einsum("nk,nkd->kd", q, state.z_mean)
    qmm = jnp.einsum("nk,nkd,nke->kde", q, state.z_mean, state.z_mean) + ns[:, None, None] * (
        state.z_cov
    )
    s1 = jnp.concatenate([ns[:, None], qm], axis=-1)  # (K, d+1)
    top = jnp.concatenate([ns[:, None, None], qm[:, None, :]], axis=-1)  # (K, 1, d+1)
    bottom = jnp.concatenate([qm[:, :, None], qmm], axis=-1)  # (K, d, d+1)
    s2 = jnp.concatenate([top, bottom], axis=1)  # (K, d+1, d+1)
    return ns, s1, s2


def _loading_second_moment(state: VBMFAState, psi_inv):
    """A_s = sum_i psi_i^-1 E[L~_si L~_si^T], (K, d+1, d+1)."""
    lm, lc = state.load_mean, state.load_cov
    return jnp.einsum("i,kide->kde", psi_inv, lc) + jnp.einsum("i,kid,kie->kde", psi_inv, lm, lm)


def _local_logits(state: VBMFAState, x, psi_inv):
    """E-step pieces: z_cov, z_mean, and the per-(n, s) local bound term (without -log q)."""
    d = state.z_cov.shape[-1]
    a = _loading_second_moment(state, psi_inv)  # (K, d+1, d+1)
    prec = jnp.eye(d, dtype=x.dtype) + a[:, 1:, 1:]
    z_cov = jnp.linalg.inv(prec)
    z_cov = 0.5 * (z_cov + jnp.swapaxes(z_cov, -1, -2))
    h = jnp.einsum("kid,i,ni->nkd", state.load_mean[..., 1:], psi_inv, x) - a[None, :, 1:, 0]
    z_mean = jnp.einsum("kde,nke->nkd", z_cov, h)
    # E log p(x | z, s) with E[z~] = [1, m], E[z~ z~^T] = [[1, m^T], [m, C + m m^T]].
    xpx = jnp.einsum("ni,i->n", x**2, psi_inv)  # (N,)
    cross = jnp.einsum("ni,i,ki->nk", x, psi_inv, state.load_mean[..., 0]) + jnp.einsum(
        "ni,i,kid,nkd->nk", x, psi_inv, state.load_mean[..., 1:], z_mean
    )
    tr = (
        a[None, :, 0, 0]
        + 2.0 * jnp.einsum("kd,nkd->nk", a[:, 0, 1:], z_mean)
        + jnp.einsum("kde,ked->k", a[:, 1:, 1:], z_cov)[None]
        + jnp.einsum("kde,nkd,nke->nk", a[:, 1:, 1:], z_mean, z_mean)
    )
    obs_dim = x.shape[-1]
    loglik = (
        -0.5 * xpx[:, None]
        + cross
        - 0.5 * tr
        + 0.5 * jnp.sum(jnp.log(psi_inv))
        - 0.5 * obs_dim * _LOG_2PI
    )
    logdet_c = jnp.linalg.slogdet(z_cov)[1]  # (K,)
    kl_z = 0.5 * (
        jnp.trace(z_cov, axis1=-2, axis2=-1)[None]
        + jnp.sum(z_mean**2, axis=-1)
        - d
        - logdet_c[None]
    )
    return z_cov, z_mean, loglik - kl_z


def _elog_pi(state: VBMFAState):
    u = jnp.where(state.active, state.dirichlet, 1.0)
    total = jnp.sum(jnp.where(state.active, state.dirichlet, 0.0))
    return digamma(u) - digamma(total)


def update_local(state: VBMFAState, x, prior: GCMFAPrior, config: VBMFAConfig) -> VBMFAState:
    """Update q(s_n) q(z_n | s_n) jointly (their exact coordinate maximum given the globals)."""
    psi_inv = 1.0 / state.noise_var
    z_cov, z_mean, local = _local_logits(state, x, psi_inv)
    logits = jnp.where(state.active[None], _elog_pi(state)[None] + local, -jnp.inf)
    resp = jax.nn.softmax(logits, axis=-1)
    return state._replace(resp=resp, z_mean=z_mean, z_cov=z_cov)


def update_loadings(state: VBMFAState, x, prior: GCMFAPrior, config: VBMFAConfig) -> VBMFAState:
    """Update q([mu_si, Lambda_si]) per component s and output row i (Beal's ``inferQL``)."""
    mu0, beta0, a0, b0, _ = _prior_arrays(prior, config, x.dtype)
    psi_inv = 1.0 / state.noise_var
    _, _, s2 = _expected_ztz_stats(state)
    e_rho = state.ard_shape / state.ard_rate  # (K, d)
    prior_prec = jnp.concatenate(
        [
            jnp.broadcast_to(beta0[None, :, None], (e_rho.shape[0], x.shape[1], 1)),
            jnp.broadcast_to(e_rho[:, None, :], (e_rho.shape[0], x.shape[1], e_rho.shape[1])),
        ],
        axis=-1,
    )  # (K, D, d+1)
    prec = jax.vmap(jax.vmap(jnp.diag))(prior_prec) + psi_inv[None, :, None, None] * s2[:, None]
    cov = jnp.linalg.inv(prec)
    cov = 0.5 * (cov + jnp.swapaxes(cov, -1, -2))
    qx = jnp.einsum("nk,ni->ki", state.resp, x)  # (K, D)
    qxz = jnp.einsum("nk,ni,nkd->kid", state.resp, x, state.z_mean)  # (K, D, d)
    rhs = jnp.concatenate([qx[..., None], qxz], axis=-1) * psi_inv[None, :, None]
    rhs = rhs.at[..., 0].add(beta0 * mu0)
    mean = jnp.einsum("kide,kie->kid", cov, rhs)
    return state._replace(load_mean=mean, load_cov=cov)


def update_ard(state: VBMFAState, x, prior: GCMFAPrior, config: VBMFAConfig) -> VBMFAState:
    """Update q(rho_sj) = Gamma(a* + D/2, b* + E[||Lambda_s col j||^2] / 2) (Beal's ``inferQnu``)."""
    _, _, a0, b0, _ = _prior_arrays(prior, config, x.dtype)
    sq = jnp.sum(
        jnp.diagonal(state.load_cov, axis1=-2, axis2=-1)[..., 1:] + state.load_mean[..., 1:] ** 2,
        axis=1,
    )  # (K, d)
    return state._replace(ard_shape=a0 + 0.5 * x.shape[1], ard_rate=b0 + 0.5 * sq)


def update_weights(state: VBMFAState, x, prior: GCMFAPrior, config: VBMFAConfig) -> VBMFAState:
    """Update q(pi) = Dir(u* + N_s) on the active components."""
    *_, u0 = _prior_arrays(prior, config, x.dtype)
    ns = jnp.sum(state.resp, axis=0)
    return state._replace(dirichlet=jnp.where(state.active, u0 + ns, u0))


def update_noise(state: VBMFAState, x, prior: GCMFAPrior, config: VBMFAConfig) -> VBMFAState:
    """ML-II point estimate of diag Psi (Beal's ``inferpsii``), floored at ``noise_floor * var``."""
    ns, s1, s2 = _expected_ztz_stats(state)
    q = state.resp
    qx = jnp.einsum("nk,ni->ki", q, x)
    qxz = jnp.einsum("nk,ni,nkd->kid", q, x, state.z_mean)
    xz = jnp.concatenate([qx[..., None], qxz], axis=-1)  # sum_n q x_ni E[z~], (K, D, d+1)
    lm, lc = state.load_mean, state.load_cov
    e_ll = lc + jnp.einsum("kid,kie->kide", lm, lm)
    resid = (
        jnp.sum(x**2, axis=0)
        - 2.0 * jnp.einsum("kid,kid->i", lm, xz)
        + jnp.einsum("kide,ked->i", e_ll, s2)
    ) / x.shape[0]
    floor = config.noise_floor * jnp.var(x, axis=0)
    if config.isotropic_noise:  # Psi = sigma^2 I: the ML-II estimate is the mean residual variance
        return state._replace(noise_var=jnp.maximum(jnp.full_like(resid, jnp.mean(resid)), floor))
    return state._replace(noise_var=jnp.maximum(resid, floor))


def bound(state: VBMFAState, x, prior: GCMFAPrior, config: VBMFAConfig) -> VBMFABound:
    """The VBMFA lower bound F (Beal 2003 Eq. 4.29 / ``Fcalc``), with every constant."""
    mu0, beta0, a0, b0, u0 = _prior_arrays(prior, config, x.dtype)
    psi_inv = 1.0 / state.noise_var
    active = state.active
    # Local terms at the current q(z|s), q(s): recompute E log p(x|z,s) - KL_z at these moments.
    a = _loading_second_moment(state, psi_inv)
    d = state.z_cov.shape[-1]
    xpx = jnp.einsum("ni,i->n", x**2, psi_inv)
    cross = jnp.einsum("ni,i,ki->nk", x, psi_inv, state.load_mean[..., 0]) + jnp.einsum(
        "ni,i,kid,nkd->nk", x, psi_inv, state.load_mean[..., 1:], state.z_mean
    )
    tr = (
        a[None, :, 0, 0]
        + 2.0 * jnp.einsum("kd,nkd->nk", a[:, 0, 1:], state.z_mean)
        + jnp.einsum("kde,ked->k", a[:, 1:, 1:], state.z_cov)[None]
        + jnp.einsum("kde,nkd,nke->nk", a[:, 1:, 1:], state.z_mean, state.z_mean)
    )
    loglik = (
        -0.5 * xpx[:, None]
        + cross
        - 0.5 * tr
        + 0.5 * jnp.sum(jnp.log(psi_inv))
        - 0.5 * x.shape[1] * _LOG_2PI
    )
    kl_z = 0.5 * (
        jnp.trace(state.z_cov, axis1=-2, axis2=-1)[None]
        + jnp.sum(state.z_mean**2, axis=-1)
        - d
        - jnp.linalg.slogdet(state.z_cov)[1][None]
    )
    q = state.resp
    log_q = jnp.where(q > 0, jnp.log(jnp.where(q > 0, q, 1.0)), 0.0)
    per = jnp.where(active[None], q * (_elog_pi(state)[None] - log_q + loglik - kl_z), 0.0)
    local_k = jnp.sum(per, axis=0)
    kl_pi = _kl_dirichlet(state.dirichlet, jnp.broadcast_to(u0, state.dirichlet.shape), active)
    kl_rho = jnp.sum(
        jnp.where(active[:, None], _kl_gamma(state.ard_shape, state.ard_rate, a0, b0), 0.0)
    )
    # E_rho KL[N(m, C) || N(m0, diag(prec0)^-1)] per (s, i), prec0 = [beta_mu_i, rho_s].
    e_rho = state.ard_shape / state.ard_rate
    e_log_rho = digamma(state.ard_shape) - jnp.log(state.ard_rate)
    diag_c = jnp.diagonal(state.load_cov, axis1=-2, axis2=-1)  # (K, D, d+1)
    m = state.load_mean
    kl_mu = beta0 * (diag_c[..., 0] + (m[..., 0] - mu0) ** 2) - jnp.log(beta0)  # (K, D)
    kl_lam = jnp.sum(
        e_rho[:, None, :] * (diag_c[..., 1:] + m[..., 1:] ** 2) - e_log_rho[:, None], axis=-1
    )
    logdet_c = jnp.linalg.slogdet(state.load_cov)[1]
    kl_load = 0.5 * (kl_mu + kl_lam - logdet_c - (d + 1))
    kl_load = jnp.sum(jnp.where(active[:, None], kl_load, 0.0))
    local = jnp.sum(local_k)
    total = local - kl_pi - kl_rho - kl_load
    return VBMFABound(local, local_k, kl_pi, kl_rho, kl_load, total)


UPDATES = (update_local, update_loadings, update_ard, update_weights, update_noise)


@partial(jax.jit, static_argnames="config")
def vbmfa_step(state: VBMFAState, x, prior: GCMFAPrior, config: VBMFAConfig):
    """One sweep (Beal's ``learn`` order: q(s,z), q(L~), q(rho), q(pi), Psi); returns (state, F)."""
    for update in UPDATES:
        state = update(state, x, prior, config)
    return state, bound(state, x, prior, config).total


@partial(jax.jit, static_argnames="config")
def init_from_responsibilities(resp, x, prior: GCMFAPrior, config: VBMFAConfig) -> VBMFAState:
    """Build a VBMFA posterior from responsibilities (N, K) by weighted PCA per component.

    The active mask is ``sum_n resp > 0``. Loadings start at the top-d principal directions of each
    component's weighted covariance, scaled by sqrt(eigenvalue - residual variance); Psi at the
    mean residual variance; q(rho) from those loadings; then one local update sets q(z|s), q(s).
    """
    k, d, dd = config.num_components, config.latent_dim, config.obs_dim
    dtype = x.dtype
    ns = jnp.sum(resp, axis=0)
    active = ns > 0
    w = resp / jnp.maximum(ns, 1e-12)
    mu = jnp.einsum("nk,ni->ki", w, x)
    xc = x[:, None, :] - mu[None]
    cov = jnp.einsum("nk,nki,nkj->kij", w, xc, xc) + 1e-6 * jnp.diag(jnp.var(x, axis=0))[None]
    evals, evecs = jnp.linalg.eigh(cov)  # ascending
    evals, evecs = evals[:, ::-1], evecs[:, :, ::-1]
    nd = min(d, dd)
    if dd > nd:
        resid = jnp.mean(evals[:, nd:], axis=-1)
    else:
        resid = 1e-2 * evals[:, -1]
    scale = jnp.sqrt(jnp.maximum(evals[:, :nd] - resid[:, None], 1e-6 * evals[:, :1]))
    lam = jnp.zeros((k, dd, d), dtype).at[:, :, :nd].set(evecs[:, :, :nd] * scale[:, None, :])
    load_mean = jnp.concatenate([mu[..., None], lam], axis=-1)
    load_cov = jnp.broadcast_to(1e-6 * jnp.eye(d + 1, dtype=dtype), (k, dd, d + 1, d + 1))
    mean_resid = jnp.sum(jnp.where(active, ns * resid, 0.0)) / jnp.sum(ns)
    noise_var = jnp.maximum(jnp.full((dd,), mean_resid, dtype), 1e-3 * jnp.var(x, axis=0))
    _, _, a0, b0, u0 = _prior_arrays(prior, config, dtype)
    state = VBMFAState(
        resp=resp,
        z_mean=jnp.zeros((x.shape[0], k, d), dtype),
        z_cov=jnp.broadcast_to(jnp.eye(d, dtype=dtype), (k, d, d)),
        load_mean=load_mean,
        load_cov=load_cov,
        ard_shape=a0 + 0.5 * dd,
        ard_rate=jnp.broadcast_to(b0, (k, d)).astype(dtype),
        dirichlet=jnp.where(active, u0 + ns, u0),
        noise_var=noise_var,
        active=active,
    )
    state = update_ard(state, x, prior, config)
    return update_local(state, x, prior, config)


def fit_vbmfa(
    resp,
    x,
    prior: GCMFAPrior | None = None,
    config: VBMFAConfig | None = None,
    *,
    max_iter: int = 300,
    tol: float = 1e-6,
) -> tuple[VBMFAState, np.ndarray]:
    """Fit the VBMFA from initial responsibilities (N, K) until the relative change of F < tol.

    Returns:
      The converged state and the per-sweep trace of F (float64 NumPy array).
    """
    x = jnp.asarray(x)
    if prior is None:
        prior = default_prior(x, resp.shape[1], dtype=x.dtype)
    if config is None:
        config = VBMFAConfig(resp.shape[1], 2, x.shape[1])
    state = init_from_responsibilities(jnp.asarray(resp, x.dtype), x, prior, config)
    trace = []
    for _ in range(max_iter):
        state, f = vbmfa_step(state, x, prior, config)
        trace.append(float(f))
        if len(trace) > 1 and abs(trace[-1] - trace[-2]) <= tol * abs(trace[-1]):
            break
    return state, np.asarray(trace)


def component_scores(state: VBMFAState, x, prior: GCMFAPrior, config: VBMFAConfig) -> Array:
    """F_s: each component's share of the local bound divided by its mass N_s (paper Sect. 5.1.1)."""
    b = bound(state, x, prior, config)
    ns = jnp.sum(state.resp, axis=0)
    return jnp.where(state.active, b.local_per_component / jnp.maximum(ns, 1e-12), jnp.inf)


def component_covariances(state: VBMFAState) -> Array:
    """E[Lambda_s] E[Lambda_s]^T + Psi per component, (K, D, D) (for Beal's birth direction)."""
    lam = state.load_mean[..., 1:]
    return jnp.einsum("kid,kjd->kij", lam, lam) + jnp.diag(state.noise_var)[None]


def component_means(state: VBMFAState) -> Array:
    """E[mu_s], (K, D)."""
    return state.load_mean[..., 0]
