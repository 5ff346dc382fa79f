"""What the model search fits: a :class:`Backend` protocol and its two implementations.

The search of :mod:`gcmfa.inference.selection` is written against this small interface, with a
fixed capacity of K component slots and d_max latent dimensions and active masks, so nothing
recompiles as S and d change (DESIGN §8):

- :class:`GCMFABackend`: the VBGCMFA fitted by CAVI (:mod:`gcmfa.inference.cavi`), shared
  diagonal $\\Psi$ (the paper) or $\\Psi = \\sigma^2 I$ (an ML-II point estimate);
- :class:`VBMFABackend`: Beal's VBMFA (:mod:`gcmfa.inference.vbmfa`, local $z \\sim N(0, I)$, no
  coordination), the first stage of the post-coordination comparator.

**The ARD rule** (:func:`active_dimensions`): latent dimension j is kept iff the mass-weighted
data-space variance its loading columns explain, $v_j = \\sum_s \\frac{N_s}{N}
\\|E[\\Lambda_{s,:j}]\\|^2 \\, E[\\Sigma_{s,jj}]$, exceeds ``threshold`` (default 1) times the mean
noise variance $\\bar\\Psi = \\frac1D\\sum_i E[\\Psi_{ii}]$. Why: a direction that explains less
variance than the noise does along it is the one probabilistic PCA's maximum-likelihood solution
drops ($\\lambda_j \\le \\sigma^2$, Tipping & Bishop 1999), and the bound cannot distinguish it from
noise. The mean $E[\\Lambda]$ (not $E[\\Lambda\\Lambda^T]$, which for a pruned column is the prior
variance) and the product with $\\Sigma_{s,jj}$ (the scale split between $\\Lambda_s$ and
$\\Sigma_s$ is not identified) are what matter. An $E[\\rho]$-ratio rule (e.g. $10^3\\times$ the
smallest) cannot work with the default Gamma(1, 1) ARD prior: $E[\\rho_{sj}] = (a^* + D/2)/(b^* +
\\dots) \\le a^* + D/2$, so a dead column's precision saturates at about 2.5 for D = 3. Each backend
reports the rule's inputs (:meth:`Backend.ard`) and says whether its dimensions can be masked
(:meth:`Backend.mask_dims`): the VBGCMFA's latent dimensions are shared by all components, the
VBMFA's local columns are not (post-coordination picks d after the search).
"""

from __future__ import annotations

import warnings
from functools import cached_property
from typing import NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from gcmfa.inference import vbmfa
from gcmfa.inference.cavi_driver import ConvergenceWarning, fit_cavi, init_state
from gcmfa.inference.elbo import component_shares
from gcmfa.inference.mappings import latent_responsibilities
from gcmfa.inference.posterior import expected_precision, posterior_means
from gcmfa.models.priors import (
    NOISE_STRUCTURES,
    GCMFAPrior,
    default_prior,
    noise_structure,
    with_noise_structure,
)
from gcmfa.models.types import GCMFAConfig

__all__ = [
    "ARDReport",
    "Backend",
    "Fit",
    "GCMFABackend",
    "VBMFABackend",
    "active_dimensions",
]


class Fit(NamedTuple):
    """A converged state of a backend and F after every sweep of its last re-convergence."""

    state: object
    trace: np.ndarray

    @property
    def elbo(self) -> float:
        return float(self.trace[-1])


class ARDReport(NamedTuple):
    """The inputs of the ARD rule (module docstring).

    :param dim_variance: $v_j$, the mass-weighted variance explained per latent dimension, (d,).
    :param noise_level: $\\bar\\Psi$, the mean noise variance.
    :param rho: the mass-weighted $E[\\rho_j]$, (d,) (recorded, not used by the rule).
    :param per_component: $\\|E[\\Lambda_{s,:j}]\\|^2 E[\\Sigma_{s,jj}]$ per slot, (K, d).
    """

    dim_variance: np.ndarray
    noise_level: float
    rho: np.ndarray
    per_component: np.ndarray


def active_dimensions(
    dim_variance: np.ndarray, noise_level: float, threshold: float = 1.0
) -> np.ndarray:
    """The ARD rule: dimension j is active iff $v_j > \\text{threshold} \\cdot \\bar\\Psi$."""
    return np.asarray(dim_variance) > threshold * noise_level


class Backend(Protocol):
    """What :func:`gcmfa.inference.selection.select_structure` needs of a model family.

    Attributes: ``x`` (N, D) data in the working dtype, ``config`` (capacity K, d_max, D),
    ``prior``, ``dtype``.
    """

    x: Array
    config: GCMFAConfig
    prior: GCMFAPrior

    def fit(self, resp, latent_mean=None, latent_cov=None, active=None, active_dims=None) -> Fit:
        """Converge from responsibilities (N, K) (and latent means (N, d)) over the active slots."""

    def refit_masked(self, fit: Fit, resp, active, active_dims) -> Fit:
        """Re-converge ``fit`` after components were removed (``resp`` renormalised)."""

    def mask_dims(self, fit: Fit, dims: np.ndarray) -> Fit | None:
        """Re-converge with only ``dims`` active, or ``None`` if this family cannot mask them."""

    def resp(self, fit: Fit) -> Array: ...

    def latent(self, fit: Fit) -> tuple[Array | None, Array | None]: ...

    def active(self, fit: Fit) -> np.ndarray: ...

    def active_dims(self, fit: Fit) -> np.ndarray: ...

    def scores(self, fit: Fit) -> np.ndarray:
        """$F_s$, each component's share of the bound per point (paper Sect. 5.1.1), (K,)."""

    def means(self, fit: Fit) -> Array: ...

    def covariances(self, fit: Fit) -> Array:
        """Local data covariances $\\Lambda_s \\Sigma_s \\Lambda_s^T + \\Psi$, (K, D, D)."""

    def ard(self, fit: Fit) -> ARDReport: ...

    def merge_scores(self, fit: Fit) -> np.ndarray:
        """(K, K) symmetric: how much each pair of components should be merged."""


class _Data:
    """What both backends share: the data and prior in one dtype, the noise model, the stopping rule."""

    def __init__(
        self,
        x,
        config: GCMFAConfig,
        prior: GCMFAPrior | None = None,
        *,
        dtype=None,
        max_iter: int = 500,
        tol: float = 1e-6,
        noise: str | None = None,
    ):
        if noise is not None and noise not in NOISE_STRUCTURES:
            raise ValueError(f"noise must be one of {NOISE_STRUCTURES}, got {noise!r}")
        self.dtype = dtype or (jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)
        self.x = jnp.asarray(x, self.dtype)
        self.config = config
        if prior is None:
            prior = default_prior(x, config.latent_dim, dtype=self.dtype)
        if noise is not None:
            prior = with_noise_structure(prior, noise)
        self.noise = noise_structure(prior.noise_precision)
        self.prior = jax.tree.map(lambda v: jnp.asarray(v, self.dtype), prior)
        self.max_iter, self.tol = max_iter, tol


class GCMFABackend(_Data):
    """The VBGCMFA, fitted by CAVI (:mod:`gcmfa.inference.cavi`).

    ``noise`` recasts the prior's noise structure (:func:`gcmfa.models.priors.with_noise_structure`:
    ``"diagonal"`` the paper's shared $\\Psi$, ``"isotropic"`` $\\sigma^2 I$, ``"component"`` one
    $\\Psi_s$ per component); ``None`` keeps the prior's own.
    """

    def fit(self, resp, latent_mean=None, latent_cov=None, active=None, active_dims=None) -> Fit:
        state = init_state(
            self.x,
            self.config,
            self.prior,
            jnp.asarray(resp, self.dtype),
            jnp.asarray(latent_mean, self.dtype),
            latent_cov=latent_cov,
            active=active,
            active_dims=active_dims,
            dtype=self.dtype,
        )
        with warnings.catch_warnings():  # the search re-converges many times; it reads the trace
            warnings.simplefilter("ignore", ConvergenceWarning)
            state, trace = fit_cavi(
                self.x,
                self.config,
                self.prior,
                state,
                max_iter=self.max_iter,
                tol=self.tol,
                dtype=self.dtype,
                progress=False,
            )
        return Fit(state, trace)

    def refit_masked(self, fit: Fit, resp, active, active_dims) -> Fit:
        loc = fit.state.local
        return self.fit(resp, loc.latent_mean, loc.latent_cov, active, active_dims)

    def mask_dims(self, fit: Fit, dims: np.ndarray) -> Fit:
        lat_mean, lat_cov = self.latent(fit)
        active = jnp.asarray(self.active(fit))
        return self.fit(self.resp(fit), lat_mean, lat_cov, active, jnp.asarray(dims))

    def resp(self, fit: Fit) -> Array:
        return fit.state.local.resp

    def latent(self, fit: Fit):
        return fit.state.local.latent_mean, fit.state.local.latent_cov

    def active(self, fit: Fit) -> np.ndarray:
        return np.asarray(fit.state.posterior.active)

    def active_dims(self, fit: Fit) -> np.ndarray:
        return np.asarray(fit.state.posterior.active_dims)

    def scores(self, fit: Fit) -> np.ndarray:
        st = fit.state
        return np.asarray(component_shares(st.posterior, st.local, self.x, self.prior))

    def means(self, fit: Fit) -> Array:
        return fit.state.posterior.loadings.mean[..., -1]

    def covariances(self, fit: Fit) -> Array:
        post = fit.state.posterior
        dm = post.active_dims.astype(self.dtype)
        lam = post.loadings.mean[..., :-1] * dm
        sig = dm / expected_precision(post.latent_precision)
        k, obs_dim = post.loadings.mean.shape[:2]
        psi = jnp.broadcast_to(1.0 / expected_precision(post.noise_precision), (k, obs_dim))
        return jnp.einsum("sik,sk,sjk->sij", lam, sig, lam) + jax.vmap(jnp.diag)(psi)

    def ard(self, fit: Fit) -> ARDReport:
        post = fit.state.posterior
        active = np.asarray(post.active)
        mass = np.asarray(jnp.sum(fit.state.local.resp, axis=0)) * active
        w = mass / max(mass.sum(), 1e-12)
        lam = np.asarray(post.loadings.mean[..., :-1])  # (K, D, d)
        sig = 1.0 / np.asarray(expected_precision(post.latent_precision))  # (K, d)
        per = np.sum(lam**2, axis=1) * sig * active[:, None]  # (K, d)
        v = np.einsum("k,kd->d", w, per)
        noise = float(np.mean(1.0 / np.asarray(expected_precision(post.noise_precision))))
        rho = np.einsum("k,kd->d", w, np.asarray(expected_precision(post.ard_precision)))
        return ARDReport(v, noise, rho, per)

    def merge_scores(self, fit: Fit) -> np.ndarray:
        """(K, K) symmetric: what blending each pair costs the Eq. 7 reconstruction.

        $M_{ab} = \\sum_n q(s_n{=}a)\\,p(b \\mid E[g_n])\\,\\|f_b(E[g_n]) - f_a(E[g_n])\\|^2_{\\Psi^{-1}}
        + (a \\leftrightarrow b)$, with $f_s(g) = \\mu_s + \\Lambda_s (g - \\kappa_s)$ and $p(s \\mid g)$
        the latent-only responsibilities of Eq. 7: the squared error f_g->x makes on a's points
        because it cannot tell them from b's in the latent space while b's local map disagrees.
        Neighbours along a consistent embedding overlap but agree (small M); two components
        stacked on one latent region with different maps (a fold) score high.
        """
        post, loc = fit.state.posterior, fit.state.local
        active = np.flatnonzero(np.asarray(post.active))
        dims = np.asarray(post.active_dims, dtype=bool)
        p = posterior_means(post)
        g = jnp.asarray(np.asarray(loc.latent_mean)[:, dims], p.centres.dtype)
        q = jnp.asarray(np.asarray(loc.resp)[:, active], p.centres.dtype)  # (N, S)
        pg = latent_responsibilities(p, g)  # (N, S)
        local = p.means + jnp.einsum("sik,nsk->nsi", p.loadings, g[:, None] - p.centres)
        local = local / jnp.sqrt(p.noise_variances)  # in units of the noise sd (Psi^-1 metric)
        norm2 = jnp.sum(local**2, axis=-1)  # (N, S)
        sq = norm2[:, :, None] + norm2[:, None, :] - 2.0 * jnp.einsum("nai,nbi->nab", local, local)
        m = np.asarray(jnp.einsum("na,nb,nab->ab", q, pg, jnp.maximum(sq, 0.0)))
        out = np.zeros((self.config.num_components,) * 2)
        out[np.ix_(active, active)] = m + m.T
        return out


class VBMFABackend(_Data):
    """Beal's VBMFA (:mod:`gcmfa.inference.vbmfa`): no coordination, local z ~ N(0, I)."""

    @cached_property
    def vconfig(self) -> vbmfa.VBMFAConfig:
        if self.noise == "component":
            raise ValueError("the VBMFA shares one Psi (diagonal or isotropic) across components")
        c = self.config
        return vbmfa.VBMFAConfig(
            c.num_components, c.latent_dim, c.obs_dim, isotropic_noise=self.noise == "isotropic"
        )

    def fit(self, resp, latent_mean=None, latent_cov=None, active=None, active_dims=None) -> Fit:
        resp = jnp.asarray(resp, self.dtype)
        if active is not None:
            resp = jnp.where(jnp.asarray(active)[None], resp, 0.0)
            resp = resp / jnp.maximum(jnp.sum(resp, axis=1, keepdims=True), 1e-300)
        state, trace = vbmfa.fit_vbmfa(
            resp, self.x, self.prior, self.vconfig, max_iter=self.max_iter, tol=self.tol
        )
        return Fit(state, trace)

    def refit_masked(self, fit: Fit, resp, active, active_dims) -> Fit:
        return self.fit(resp, active=active)

    def mask_dims(self, fit: Fit, dims: np.ndarray) -> None:
        """Local columns are not shared coordinates: nothing to mask (post-coordination picks d)."""
        return None

    def resp(self, fit: Fit) -> Array:
        return fit.state.resp

    def latent(self, fit: Fit):
        return None, None

    def active(self, fit: Fit) -> np.ndarray:
        return np.asarray(fit.state.active)

    def active_dims(self, fit: Fit) -> np.ndarray:
        return np.ones(self.config.latent_dim, bool)

    def scores(self, fit: Fit) -> np.ndarray:
        return np.asarray(vbmfa.component_scores(fit.state, self.x, self.prior, self.vconfig))

    def means(self, fit: Fit) -> Array:
        return vbmfa.component_means(fit.state)

    def covariances(self, fit: Fit) -> Array:
        return vbmfa.component_covariances(fit.state)

    def ard(self, fit: Fit) -> ARDReport:
        """Per-component local columns are not shared, so v is mass-weighted over the columns
        sorted by size within each component."""
        st = fit.state
        active = np.asarray(st.active)
        mass = np.asarray(jnp.sum(st.resp, axis=0)) * active
        w = mass / max(mass.sum(), 1e-12)
        per = np.sum(np.asarray(st.load_mean[..., 1:]) ** 2, axis=1) * active[:, None]  # (K, d)
        col = np.sort(per, axis=1)[:, ::-1]
        v = np.einsum("k,kd->d", w, col)
        noise = float(np.mean(np.asarray(st.noise_var)))
        rho = np.einsum("k,kd->d", w, np.sort(np.asarray(st.ard_shape / st.ard_rate), axis=1))
        return ARDReport(v, noise, rho, per)

    def merge_scores(self, fit: Fit) -> np.ndarray:
        """(K, K) SMEM merge criterion (Ueda et al. 2000): the cosine of the responsibility
        vectors, $r_a^T r_b / (\\|r_a\\| \\|r_b\\|)$ (no global latent space to blend in)."""
        r = np.asarray(fit.state.resp) * np.asarray(fit.state.active)[None]
        norm = np.linalg.norm(r, axis=0)
        norm = np.where(norm > 0, norm, 1.0)  # an empty slot's column is 0 anyway
        m = (r.T @ r) / np.outer(norm, norm)
        np.fill_diagonal(m, 0.0)
        return m
