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

:func:`post_coordinate` turns the aligned VBMFA into :class:`gcmfa.models.types.GCMFAParams`, so the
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


def fit_post_coordination(
    x,
    *,
    max_components: int = 20,
    max_latent_dim: int = 5,
    components: int | None = None,
    latent_dim: int | None = None,
    init: str = "lle",
    seed: int = 0,
    prior=None,
    dtype=None,
    max_iter: int = 500,
    tol: float = 1e-6,
    omega: float = 1.0,
    max_failures: int = 20,
    ard_threshold: float = 1.0,
    n_neighbors: int = 12,
    eigen_solver: str = "auto",
    noise: str = "diagonal",
    tries_per_parent: int = 1,
    split_axes: int = 0,
    merge_tries: int = 0,
    restarts: int = 1,
    progress=None,
    **_unused,
):
    """The post-coordination comparator (paper Sect. 5.3): VBMFA with Beal's births and deaths,
    then the Teh-Roweis alignment.

    S is chosen by :func:`gcmfa.inference.selection.select_structure` with the VBMFA backend; the
    global d by the same ARD rule on the mass-weighted, per-component sorted column variances
    $\\|E[\\Lambda_{s,:j}]\\|^2$ (local $z \\sim N(0, I)$) against the mean noise variance. Each
    component contributes its d largest columns as local coordinates to the alignment.
    ``init`` only names the k-means space of fixed-S starts (VBMFA has no global coordinates).
    ``tries_per_parent``, ``split_axes``, ``merge_tries`` (SMEM merges ranked by the cosine of
    the responsibilities) and ``restarts`` (keep the VBMFA fit with the highest bound over seeds
    ``seed, seed + 1, ...``) set the split search as for the VBGCMFA (defaults: Beal's rule, no
    merges, one run).

    Returns:
      :class:`gcmfa.inference.selection.FitOutput`; ``fitted.params`` has full (S, d, d) latent
      covariances.
    """
    import time

    import jax

    from gcmfa.inference.initialise import kmeans_responsibilities
    from gcmfa.inference.io import FittedModel
    from gcmfa.inference.selection import (
        FitOutput,
        VBMFABackend,
        active_dimensions,
        best_of_restarts,
        describe_prior,
        select_structure,
        summary_of,
    )
    from gcmfa.models.types import GCMFAConfig

    t0 = time.perf_counter()
    x = np.asarray(x)
    fixed = components is not None and latent_dim is not None
    k_cap = int(components) if fixed else int(max_components)
    d_cap = int(latent_dim) if fixed else int(max_latent_dim)
    backend = VBMFABackend(
        x,
        GCMFAConfig(k_cap, d_cap, x.shape[1]),
        prior,
        dtype=dtype,
        max_iter=max_iter,
        tol=tol,
        noise=noise,
    )

    def run(seed_r: int):
        resp0 = kmeans_responsibilities(x, k_cap if fixed else 1, k_cap, seed=seed_r)
        return select_structure(
            backend,
            resp0,
            None,
            key=jax.random.PRNGKey(seed_r),
            omega=omega,
            max_failures=max_failures,
            ard_threshold=ard_threshold,
            prune_dims=False,
            select_components=not fixed,
            tries_per_parent=tries_per_parent,
            split_axes=split_axes,
            merge_tries=merge_tries,
            progress=progress,
        )

    result, restart_elbos = best_of_restarts(run, seed, restarts)
    st = result.fit.state
    active = np.asarray(st.active)
    if fixed:
        d = d_cap
    else:
        d = int(np.sum(active_dimensions(result.dim_variance, result.noise_level, ard_threshold)))
        d = max(d, 1)
    resp = np.asarray(st.resp)[:, active]
    resp = resp / resp.sum(axis=1, keepdims=True)
    lam = np.asarray(st.load_mean[..., 1:])[active]  # (S, D, d_max)
    order = np.argsort(-np.sum(lam**2, axis=1), axis=1)[:, :d]  # (S, d) largest columns
    lam = np.take_along_axis(lam, order[:, None, :], axis=2)
    z = np.asarray(st.z_mean)[:, active]  # (N, S, d_max)
    z = np.take_along_axis(z, order[None], axis=2)
    # local columns pruned by the ARD rule (variance below the noise) carry no coordinate
    col_var = np.sum(lam**2, axis=1)  # (S, d)
    keep = col_var > ard_threshold * result.noise_level
    keep[:, 0] = True
    z = z * keep[None]
    lam = lam * keep[:, None, :]
    alignment = align(x, resp, z, d, n_neighbors=n_neighbors)
    u = np.asarray(st.dirichlet)[active]
    params = aligned_params(
        u / u.sum(),
        np.asarray(st.load_mean[..., 0])[active],
        lam,
        np.asarray(st.noise_var),
        alignment,
    )
    seconds = time.perf_counter() - t0
    summary = summary_of(result, "post-coordination", seconds)
    summary["latent_dim"] = d
    meta = {
        "method": "post-coordination",
        "elbo": float(result.elbo),
        "elbo_kind": "VBMFA bound (Beal 2003), not comparable with the VBGCMFA bound",
        "seed": int(seed),
        "restarts": {"count": int(restarts), "elbo": restart_elbos},
        "noise": noise,
        "capacity": {"max_components": k_cap, "max_latent_dim": d_cap},
        "prior": describe_prior(backend.prior),
        "alignment": {"n_neighbors": n_neighbors, "eigenvalues": alignment.eigenvalues.tolist()},
        "ard_rule": {
            "rule": "keep d = #{j: sum_s (N_s/N) sorted_j ||E[Lambda_s[:, j]]||^2 "
            "> threshold * mean_i Psi_ii}",
            "threshold": ard_threshold,
            "dim_variance": result.dim_variance.tolist(),
            "noise_level": result.noise_level,
        },
        "summary": {k: v for k, v in summary.items() if k != "elbo_trace"},
    }
    fitted = FittedModel(
        params=params, posterior=None, meta=meta, history=[r.to_json() for r in result.history]
    )
    out = FitOutput(fitted, summary, result)
    out.selection.extra["alignment"] = alignment
    return out
