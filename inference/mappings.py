"""The two mappings of a fitted GCMFA: f_x->g (paper Eq. 6) and f_g->x (paper Eq. 7).

Both take the compact point parameters :class:`gcmfa.models.types.GCMFAParams` (the posterior means
of a fit, only active components) and any number of leading batch axes. ``latent_variances`` may be
the diagonals (S, d) of the VBGCMFA or full matrices (S, d, d), which the post-coordination
comparator (:mod:`gcmfa.inference.alignment`) produces. They are pure and jit-able;
the per-component d x d inverses are computed once per call (DESIGN §8: invert the S small
matrices, then einsum), never a batched solve over (N, S).

Notation (per component s): $V_s = \\Sigma_s^{-1} + \\Lambda_s^T \\Psi^{-1} \\Lambda_s$ (d x d, the
posterior precision of g given x and s), $b_s(x) = \\Lambda_s^T \\Psi^{-1} (x - \\mu_s)$,
$m_s(x) = \\kappa_s + V_s^{-1} b_s(x)$ (paper Appendix, Algorithm 3, line 4).

Two versions of f_x->g are offered:

- ``method="variational"`` (default): the paper's own E-step for a new point with the parameters
  fixed (Appendix, Algorithm 3 lines 2-4): one Gaussian $q(g \\mid x)$ shared by all components and
  $q(s \\mid x)$, iterated to a fixed point. This is the factorised q(g)q(s) that coordinates the
  components, the same family as the training posterior q(g_n)q(s_n), so embeddings of training
  points agree with the fitted latent means.
- ``method="exact"``: the exact posterior of Eq. 6, $p(g \\mid x) = \\sum_s p(s \\mid x)
  N(g; m_s, V_s^{-1})$ with $p(s \\mid x) \\propto \\pi_s N(x; \\mu_s, \\Lambda_s \\Sigma_s \\Lambda_s^T + \\Psi)$,
  summarised by its mean and covariance (moment matching of the mixture).

Decision: the Appendix's $\\xi_n^{(s)}$ writes ``Tr{Sigma_gn (Sigma_gn + g g^T)}``; the expected
Gaussian log density needs $\\mathrm{Tr}\\{\\Sigma_s^{-1}(\\Sigma_{g_n} + g g^T)\\}$ (a typo, also noted
for Field's CFA.m in notes/model_anchors.md §1.5), which is what is used here.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from gcmfa.models.types import GCMFAParams

_LOG_2PI = 1.8378770664093453


class LatentPosterior(NamedTuple):
    """The embedding of data points, f_x->g.

    :param resp: $q(s \\mid x)$ (or $p(s \\mid x)$ for ``method="exact"``), (..., S).
    :param mean: $E[g \\mid x]$, (..., d).
    :param cov: $\\mathrm{Cov}[g \\mid x]$, (..., d, d).
    """

    resp: Array
    mean: Array
    cov: Array


def _latent_precision(params: GCMFAParams) -> tuple[Array, Array]:
    """Sigma_s^-1 as (S, d, d) matrices and log|Sigma_s| (S,), from a diagonal or full Sigma_s."""
    lv = params.latent_variances
    if lv.ndim == params.centres.ndim + 1:  # full (S, d, d), e.g. from post-coordination
        chol = jnp.linalg.cholesky(lv)
        eye = jnp.eye(lv.shape[-1], dtype=lv.dtype)
        inv = jax.vmap(lambda c: jax.scipy.linalg.cho_solve((c, True), eye))(chol)
        logdet = 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)
        return 0.5 * (inv + jnp.swapaxes(inv, -1, -2)), logdet
    return jax.vmap(jnp.diag)(1.0 / lv), jnp.sum(jnp.log(lv), axis=-1)


def _component_terms(params: GCMFAParams):
    """Per-component quantities shared by both mappings (computed once per call)."""
    # (S, D): a shared Psi broadcast, or each component's Psi_s
    psi_inv = jnp.broadcast_to(1.0 / params.noise_variances, params.means.shape)
    sig_inv, _ = _latent_precision(params)  # (S, d, d)
    lam = params.loadings  # (S, D, d)
    ltpl = jnp.einsum("sik,si,sil->skl", lam, psi_inv, lam)  # Lambda^T Psi^-1 Lambda, (S, d, d)
    v = ltpl + sig_inv  # V_s, (S, d, d)
    v_chol = jnp.linalg.cholesky(v)
    eye = jnp.eye(v.shape[-1], dtype=v.dtype)
    v_inv = jax.vmap(lambda c: jax.scipy.linalg.cho_solve((c, True), eye))(v_chol)
    v_inv = 0.5 * (v_inv + jnp.swapaxes(v_inv, -1, -2))
    logdet_v = 2.0 * jnp.sum(jnp.log(jnp.diagonal(v_chol, axis1=-2, axis2=-1)), axis=-1)  # (S,)
    return psi_inv, sig_inv, ltpl, v, v_inv, logdet_v


def latent_responsibilities(params: GCMFAParams, g: Array) -> Array:
    """Return $p(s \\mid g) \\propto \\pi_s N(g; \\kappa_s, \\Sigma_s)$, computed in log space.

    Args:
      params: the GCMFA point parameters (S components, latent dimension d).
      g: (..., d) global latent coordinates.

    Returns:
      (..., S) responsibilities, summing to one over the last axis.
    """
    diff = g[..., None, :] - params.centres  # (..., S, d)
    sig_inv, logdet = _latent_precision(params)
    quad = jnp.einsum("...sk,skl,...sl->...s", diff, sig_inv, diff)
    log_n = -0.5 * (quad + logdet + diff.shape[-1] * _LOG_2PI)
    logits = jnp.log(params.weights) + log_n
    return jax.nn.softmax(logits, axis=-1)


@jax.jit
def latent_to_data(params: GCMFAParams, g: Array) -> Array:
    """Map global latent coordinates to data space, f_g->x (paper Eq. 7).

    $f(g) = \\sum_s p(s \\mid g)\\,(\\mu_s + \\Lambda_s (g - \\kappa_s))$, the mean of $p(x \\mid g)$.

    Args:
      params: the GCMFA point parameters.
      g: (..., d) global latent coordinates.

    Returns:
      (..., D) reconstructed data points.
    """
    resp = latent_responsibilities(params, g)  # (..., S)
    diff = g[..., None, :] - params.centres  # (..., S, d)
    local = params.means + jnp.einsum("sik,...sk->...si", params.loadings, diff)  # (..., S, D)
    return jnp.einsum("...s,...si->...i", resp, local)


def _exact_posterior(params: GCMFAParams, x: Array, terms) -> tuple[Array, Array, Array]:
    """Exact $p(s \\mid x)$, per-component means $m_s(x)$ and the log marginal per component."""
    psi_inv, sig_inv, _, _, v_inv, logdet_v = terms
    r = x[..., None, :] - params.means  # (..., S, D)
    b = jnp.einsum("sik,si,...si->...sk", params.loadings, psi_inv, r)  # (..., S, d)
    vb = jnp.einsum("skl,...sl->...sk", v_inv, b)  # V^-1 b, (..., S, d)
    # Woodbury: r^T (Psi + L Sig L^T)^-1 r = r^T Psi^-1 r - b^T V^-1 b;
    # log|Psi + L Sig L^T| = log|Psi| + log|Sig| + log|V|.
    quad = jnp.einsum("...si,si->...s", r**2, psi_inv) - jnp.sum(b * vb, axis=-1)
    logdet = -jnp.sum(jnp.log(psi_inv), axis=-1) + _latent_precision(params)[1] + logdet_v
    obs_dim = params.means.shape[-1]
    log_marg = -0.5 * (quad + logdet + obs_dim * _LOG_2PI)  # (..., S)
    logits = jnp.log(params.weights) + log_marg
    resp = jax.nn.softmax(logits, axis=-1)
    m = params.centres + vb  # (..., S, d)
    return resp, m, logits


@partial(jax.jit, static_argnames=("method", "num_iter"))
def data_to_latent(
    params: GCMFAParams, x: Array, *, method: str = "variational", num_iter: int = 30
) -> LatentPosterior:
    """Embed data points in the global latent space, f_x->g (paper Eq. 6).

    Args:
      params: the GCMFA point parameters.
      x: (..., D) data points.
      method: ``"variational"`` (the paper's factorised E-step, q(s|x) q(g|x), the default) or
        ``"exact"`` (moments of the exact mixture posterior of Eq. 6). See the module docstring.
      num_iter: fixed-point iterations of the variational E-step (started from the exact
        responsibilities; each iteration is one q(g) update then one q(s) update).

    Returns:
      :class:`LatentPosterior` with ``resp`` (..., S), ``mean`` (..., d), ``cov`` (..., d, d).
    """
    if method not in ("variational", "exact"):
        raise ValueError(f"data_to_latent: method must be 'variational' or 'exact', got {method!r}")
    terms = _component_terms(params)
    psi_inv, sig_inv, ltpl, v, v_inv, _ = terms
    resp, m, _ = _exact_posterior(params, x, terms)

    if method == "exact":
        mean = jnp.einsum("...s,...sk->...k", resp, m)
        dm = m - mean[..., None, :]
        cov = jnp.einsum("...s,skl->...kl", resp, v_inv) + jnp.einsum(
            "...s,...sk,...sl->...kl", resp, dm, dm
        )
        return LatentPosterior(resp, mean, cov)

    # Variational fixed point (Algorithm 3, lines 2-4), parameters fixed.
    vm = jnp.einsum("skl,...sl->...sk", v, m)  # V_s m_s, (..., S, d)
    r = x[..., None, :] - params.means  # (..., S, D)
    log_pi = jnp.log(params.weights)
    _, logdet_sig = _latent_precision(params)  # (S,)
    logdet_psi = -jnp.sum(jnp.log(psi_inv), axis=-1)  # (S,)

    def q_g(q_s):
        prec = jnp.einsum("...s,skl->...kl", q_s, v)  # Sigma_g^-1 = sum_s q_s V_s
        cov = jnp.linalg.inv(prec)
        cov = 0.5 * (cov + jnp.swapaxes(cov, -1, -2))
        mean = jnp.einsum("...kl,...l->...k", cov, jnp.einsum("...s,...sk->...k", q_s, vm))
        return mean, cov

    def q_s_of(mean, cov):
        gk = mean[..., None, :] - params.centres  # g_n^(s), (..., S, d)
        res = r - jnp.einsum("sik,...sk->...si", params.loadings, gk)  # (..., S, D)
        # xi_n^(s) up to terms constant in s (Appendix, Eq. 13), with Sigma_s^-1 in the trace
        # and log|Psi_s| (which the paper's shared Psi makes constant).
        xi = (
            -log_pi
            + 0.5 * logdet_sig
            + 0.5 * logdet_psi  # constant in s unless each component has its own Psi_s
            + 0.5 * jnp.einsum("...sk,skl,...sl->...s", gk, sig_inv, gk)
            + 0.5 * jnp.einsum("skl,...lk->...s", sig_inv, cov)
            + 0.5 * jnp.einsum("...kl,slk->...s", cov, ltpl)
            + 0.5 * jnp.einsum("...si,si->...s", res**2, psi_inv)
        )
        return jax.nn.softmax(-xi, axis=-1)

    def body(_, q_s):
        mean, cov = q_g(q_s)
        return q_s_of(mean, cov)

    resp = jax.lax.fori_loop(0, num_iter, body, resp)
    mean, cov = q_g(resp)
    return LatentPosterior(resp, mean, cov)


@jax.jit
def log_density(params: GCMFAParams, x: Array) -> Array:
    """Return $\\log p(x) = \\log \\sum_s \\pi_s N(x; \\mu_s, \\Lambda_s \\Sigma_s \\Lambda_s^T + \\Psi)$.

    The GCMFA as a density over the whole data space (the normaliser of Eq. 6's $p(s \\mid x)$),
    by Woodbury and the matrix determinant lemma: $O(S D d^2)$ per point, never a $D \\times D$
    inverse. x (..., D) -> (...,).
    """
    _, _, logits = _exact_posterior(params, x, _component_terms(params))
    return jax.scipy.special.logsumexp(logits, axis=-1)


def with_measurement_noise(params: GCMFAParams, sd) -> GCMFAParams:
    """The model of $x + \\epsilon$, $\\epsilon \\sim N(0, \\text{sd}^2 I)$: $\\Psi + \\text{sd}^2 I$.

    A fitted GCMFA puts $E[\\Psi_{ii}]$ at its prior's floor on coordinates whose training variance
    the loadings explain completely (the Heywood case of factor analysis; on the walk poses the
    rotations a two-link source rig copies over two links, ``bench/pose_density.py``), and any
    pose that moves there is then ruled out. Convolving the density with the precision of the
    pose measurement (mocap, rig conversion) is exact for poses observed through that noise and
    leaves the fit as it was. sd: a scalar or (D,) standard deviation, in the data's units.
    """
    return params._replace(noise_variances=params.noise_variances + jnp.square(sd))


@jax.jit
def component_posterior(params: GCMFAParams, x: Array) -> Array:
    """Return the exact $p(s \\mid x)$ of Eq. 6, (..., S): the soft assignment of each point."""
    resp, _, _ = _exact_posterior(params, x, _component_terms(params))
    return resp


@partial(jax.jit, static_argnames=("method", "num_iter"))
def reconstruct(
    params: GCMFAParams, x: Array, *, method: str = "variational", num_iter: int = 30
) -> Array:
    """Return f_g->x(E[g | x]): embed with Eq. 6, then map back with Eq. 7. x (..., D) -> (..., D)."""
    post = data_to_latent(params, x, method=method, num_iter=num_iter)
    return latent_to_data(params, post.mean)
