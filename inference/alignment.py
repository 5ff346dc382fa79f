"""Teh & Roweis (2002) locally linear coordination (LLC): align the local coordinates of a fitted
mixture of factor analysers into one global coordinate system (post-coordination, paper Sect. 5.3).

Given responsibilities $r_{ns}$ and local coordinates $z_{ns}$ (posterior means of component s's
latent for point n), the global coordinate is $g_n = \\sum_s r_{ns} (L_s z_{ns} + l_s) = \\mathcal{L} u_n$
with $u_n = [r_{n1} z_{n1}; r_{n1}; \\dots; r_{nS} z_{nS}; r_{nS}]$. LLC chooses $\\mathcal{L}$ so that
the $g_n$ keep the data's locally linear (LLE) reconstruction weights $W$: minimise
$\\sum_n \\|g_n - \\sum_m W_{nm} g_m\\|^2 = \\mathrm{tr}(\\mathcal{L} U^T M U \\mathcal{L}^T)$, $M = (I - W)^T(I - W)$,
subject to $\\frac1N G^T G = I$: the generalised eigenproblem $A v = \\lambda B v$ with $A = U^T M U$ and
$B = U^T U$; the constant solution (eigenvalue 0, since $\\sum_s r_{ns} = 1$) is dropped and the next d
eigenvectors kept. $B$-orthogonality to the constant makes the $g_n$ zero-mean, unit-variance.

:func:`post_coordinate` turns an aligned VBMFA into :class:`gcmfa.models.types.GCMFAParams`, so the
same mappings (:mod:`gcmfa.inference.mappings`) reconstruct: with $z \\sim N(0, I)$ in component s,
$g = L_s z + l_s$ gives $\\kappa_s = l_s$, $\\Sigma_s = L_s L_s^T$ (a **full** d x d matrix, which the
mappings accept) and $\\Lambda^{g}_s = \\Lambda_s L_s^{+}$.

Note: drtoolbox's ``llc.m`` zeroes every valid LLE weight (``w(~isnan(w)) = 0``) and cannot serve as an
oracle (notes/model_anchors.md §1.7); this is a fresh implementation from the paper.

References:
  Teh, Roweis. Automatic alignment of local representations. NIPS 2002.
  Roweis, Saul. Nonlinear dimensionality reduction by locally linear embedding. Science 2000.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.sparse
from sklearn.neighbors import NearestNeighbors

from gcmfa.models.types import GCMFAParams


class Alignment(NamedTuple):
    """The LLC solution.

    :param maps: $L_s$, (S, d_out, d_local).
    :param offsets: $l_s$, (S, d_out).
    :param embedding: the aligned global coordinates of the training points $g_n$, (N, d_out).
    :param eigenvalues: the d_out eigenvalues kept (the LLE cost of each coordinate), (d_out,).
    """

    maps: np.ndarray
    offsets: np.ndarray
    embedding: np.ndarray
    eigenvalues: np.ndarray


def lle_weights(x: np.ndarray, n_neighbors: int = 12, reg: float = 1e-3) -> scipy.sparse.csr_matrix:
    """LLE reconstruction weights (Roweis & Saul 2000), rows sum to one, (N, N) sparse.

    The local Gram matrix is regularised by ``reg * trace`` as Roweis' ``lle.m`` does.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    k = min(n_neighbors, n - 1)
    nn = NearestNeighbors(n_neighbors=k + 1).fit(x)
    idx = nn.kneighbors(x, return_distance=False)[:, 1:]  # (N, k), self excluded
    diff = x[idx] - x[:, None, :]  # (N, k, D)
    gram = np.einsum("nkd,nld->nkl", diff, diff)
    tr = np.trace(gram, axis1=1, axis2=2)
    gram = gram + (reg * np.maximum(tr, 1e-12))[:, None, None] * np.eye(k)[None]
    w = np.linalg.solve(gram, np.ones((n, k, 1)))[..., 0]
    w = w / np.sum(w, axis=1, keepdims=True)
    rows = np.repeat(np.arange(n), k)
    return scipy.sparse.csr_matrix((w.ravel(), (rows, idx.ravel())), shape=(n, n))


def align(
    x: np.ndarray,
    resp: np.ndarray,
    local_coords: np.ndarray,
    latent_dim: int,
    *,
    n_neighbors: int = 12,
    reg: float = 1e-3,
    weights: scipy.sparse.spmatrix | None = None,
) -> Alignment:
    """Solve the LLC generalised eigenproblem.

    Args:
      x: (N, D) data (for the LLE weights), unused if ``weights`` is given.
      resp: (N, S) responsibilities (rows sum to one).
      local_coords: (N, S, d_local) local coordinates $z_{ns}$.
      latent_dim: d_out, the global dimension.
      n_neighbors, reg: LLE weight parameters.
      weights: precomputed LLE weights (N, N), optional.

    Returns:
      :class:`Alignment`.
    """
    resp = np.asarray(resp, dtype=np.float64)
    z = np.asarray(local_coords, dtype=np.float64)
    n, s, dl = z.shape
    if weights is None:
        weights = lle_weights(x, n_neighbors, reg)
    u = np.concatenate([resp[:, :, None] * z, resp[:, :, None]], axis=-1).reshape(n, s * (dl + 1))
    # Local coordinates that are identically zero (pruned columns) are left out of the
    # eigenproblem: they make B singular and admit spurious zero-cost solutions.
    used = np.sum(u**2, axis=0) > 1e-12 * np.max(np.sum(u**2, axis=0))
    uu = u[:, used]
    e = uu - weights @ uu  # (I - W) U
    a = e.T @ e
    b = uu.T @ uu
    # Regularise B (components with little mass make it near-singular).
    jitter = 1e-7 * np.trace(b) / b.shape[0]
    b = b + jitter * np.eye(b.shape[0])
    a = 0.5 * (a + a.T)
    evals, evecs = scipy.linalg.eigh(a, b, subset_by_index=[0, latent_dim])
    v = np.zeros((u.shape[1], latent_dim))
    v[used] = evecs[:, 1 : latent_dim + 1] * np.sqrt(n)  # drop the constant; unit variance
    g = u @ v
    blocks = v.T.reshape(latent_dim, s, dl + 1)  # (d_out, S, d_local + 1)
    maps = np.transpose(blocks[:, :, :dl], (1, 0, 2))  # (S, d_out, d_local)
    offsets = blocks[:, :, dl].T  # (S, d_out)
    return Alignment(maps, offsets, g, evals[1 : latent_dim + 1])


def aligned_params(
    weights: np.ndarray,
    means: np.ndarray,
    loadings: np.ndarray,
    noise_variances: np.ndarray,
    alignment: Alignment,
    *,
    jitter: float = 1e-6,
) -> GCMFAParams:
    """Express an aligned MFA as GCMFA point parameters (full latent covariances).

    Args:
      weights: (S,) mixing weights; means: (S, D); loadings: (S, D, d_local) local loadings
        ($z \\sim N(0, I)$); noise_variances: (D,).
      alignment: the LLC maps for the same S components.
      jitter: added to $\\Sigma_s = L_s L_s^T$ (relative to its trace) so it stays invertible.

    Returns:
      :class:`GCMFAParams` with ``latent_variances`` of shape (S, d, d).
    """
    maps, offsets = alignment.maps, alignment.offsets
    sig = np.einsum("skl,sml->skm", maps, maps)
    d = sig.shape[-1]
    tr = np.trace(sig, axis1=1, axis2=2) / d
    sig = sig + (jitter * np.maximum(tr, 1e-12))[:, None, None] * np.eye(d)[None]
    lam_g = np.einsum("sil,slk->sik", loadings, np.linalg.pinv(maps))  # Lambda_s L_s^+
    return GCMFAParams(
        weights=np.asarray(weights, np.float64) / np.sum(weights),
        means=np.asarray(means, np.float64),
        loadings=lam_g,
        centres=np.asarray(offsets, np.float64),
        latent_variances=sig,
        noise_variances=np.asarray(noise_variances, np.float64),
    )


def post_coordinate(
    state, x: np.ndarray, latent_dim: int, noise_level: float, *, ard_threshold: float = 1.0,
    n_neighbors: int = 12,
) -> tuple[GCMFAParams, Alignment]:  # fmt: skip
    """Align a fitted VBMFA (Beal's model: local $z \\sim N(0, I)$) into one d-dimensional space.

    Each active component contributes its ``latent_dim`` largest local columns
    ($\\|E[\\Lambda_{s,:j}]\\|^2$) as local coordinates; columns the ARD rule reads as noise
    (variance below ``ard_threshold`` times ``noise_level``) carry no coordinate. The LLC
    alignment (:func:`align`) then gives the GCMFA point parameters (:func:`aligned_params`).

    Args:
      state: a :class:`gcmfa.inference.vbmfa.VBMFAState` (capacity K, d_max).
      x: (N, D) the data it was fitted to.
      latent_dim: d, the global latent dimension.
      noise_level: the mean noise variance of the ARD rule.

    Returns:
      ``(params, alignment)``; ``params.latent_variances`` are full (S, d, d) matrices.
    """
    active = np.asarray(state.active)
    d = latent_dim
    resp = np.asarray(state.resp)[:, active]
    resp = resp / resp.sum(axis=1, keepdims=True)
    lam = np.asarray(state.load_mean[..., 1:])[active]  # (S, D, d_max)
    order = np.argsort(-np.sum(lam**2, axis=1), axis=1)[:, :d]  # (S, d) largest columns
    lam = np.take_along_axis(lam, order[:, None, :], axis=2)
    z = np.asarray(state.z_mean)[:, active]  # (N, S, d_max)
    z = np.take_along_axis(z, order[None], axis=2)
    # local columns pruned by the ARD rule (variance below the noise) carry no coordinate
    col_var = np.sum(lam**2, axis=1)  # (S, d)
    keep = col_var > ard_threshold * noise_level
    keep[:, 0] = True
    z = z * keep[None]
    lam = lam * keep[:, None, :]
    alignment = align(x, resp, z, d, n_neighbors=n_neighbors)
    u = np.asarray(state.dirichlet)[active]
    params = aligned_params(
        u / u.sum(),
        np.asarray(state.load_mean[..., 0])[active],
        lam,
        np.asarray(state.noise_var),
        alignment,
    )
    return params, alignment
