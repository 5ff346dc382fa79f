"""Initial local factors for CAVI: latent coordinates (LLE or PCA) and responsibilities.

The paper initialises the global coordinates with LLE (Appendix; Roweis & Saul 2000), as Verbeek's
and Field's coordinated MFAs do. scikit-learn's ``LocallyLinearEmbedding`` returns unit-*norm*
columns (std $1/\\sqrt N$) whereas Roweis' ``lle.m`` returns unit-*variance* ones; the priors on
$\\kappa_s$, $\\Sigma_s$ and $g_n$ are scaled for unit variance, so every coordinate is standardised
here (notes/model_anchors.md §4.3 and gotcha 12). PCA scores are standardised the same way.

Responsibilities come from k-means (in the latent initialisation or in data space) as one-hot
rows in the first S of the K capacity columns; with S = 1 (the start of model selection) every
point belongs to component 0.

A *restart* is the same recipe with another seed (k-means seeds, and the random directions of
model-selection splits): :func:`initialisations` yields one :class:`Initialisation` per restart.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np
from scipy.sparse import SparseEfficiencyWarning
from sklearn.cluster import KMeans
from sklearn.manifold import LocallyLinearEmbedding

from gcmfa.errors import InputError

METHODS = ("lle", "pca", "isomap")


class Initialisation(NamedTuple):
    """Initial local factors, the inputs of :func:`gcmfa.inference.cavi.init_state`.

    :param resp: initial $q(s_n)$, (N, K), one-hot on the first S columns.
    :param latent_mean: initial $E[g_n]$, (N, d), unit variance per dimension.
    """

    resp: np.ndarray
    latent_mean: np.ndarray


def _standardise(z: np.ndarray) -> np.ndarray:
    z = z - z.mean(axis=0)
    std = z.std(axis=0)
    return z / np.where(std > 0, std, 1.0)


def lle_coordinates(
    x: np.ndarray,
    latent_dim: int,
    *,
    n_neighbors: int = 12,
    reg: float = 1e-3,
    eigen_solver: str = "auto",
    seed: int = 0,
) -> np.ndarray:
    """Standard LLE embedding rescaled to zero mean and unit variance per dimension, (N, d).

    Args:
      x: (N, D) data.
      latent_dim: d.
      n_neighbors, reg: LLE neighbourhood size and regulariser (Roweis' ``lle.m`` uses 1e-3).
      eigen_solver: ``"dense"`` is deterministic (use it in tests and for small N); ``"auto"``
        uses ARPACK for large N.
      seed: random state of the ARPACK solver.
    """
    x = np.asarray(x, dtype=np.float64)
    k = min(n_neighbors, x.shape[0] - 1)
    if k <= latent_dim:
        raise InputError(f"LLE needs more than {latent_dim + 1} data points, got {x.shape[0]}")
    lle = LocallyLinearEmbedding(
        n_neighbors=k,
        n_components=latent_dim,
        reg=reg,
        eigen_solver=eigen_solver,
        random_state=seed,
    )
    return _standardise(lle.fit_transform(x))


def isomap_coordinates(x: np.ndarray, latent_dim: int, *, n_neighbors: int = 10) -> np.ndarray:
    """Isomap coordinates (Tenenbaum et al. 2000), centred and scaled *jointly*, (N, d).

    An alternative to LLE for manifolds that are isometric to a flat domain (the S-curve, the
    Swiss roll): geodesic MDS returns the flat coordinates *linearly*, whereas LLE (like any
    spectral embedding of a domain longer than twice its width) can return a harmonic of the
    long coordinate before the short one. Measured on the S-curve (N=1200, noise 0.06, seeds 0-1,
    both generators): |Spearman| of (t, height) with LLE's (k=12, d=3) best coordinates
    0.85-0.98 / 0.58-0.87 (height spread over two coordinates), with Isomap's (k=10) 1.00 / 0.98-1.00.
    All coordinates are divided by the standard deviation of the first (largest) one, so the
    embedding stays isometric and surplus dimensions (noise) start small, for ARD to prune.
    """
    from sklearn.manifold import Isomap

    x = np.asarray(x, dtype=np.float64)
    k = min(n_neighbors, x.shape[0] - 1)
    if k <= latent_dim:
        raise InputError(f"Isomap needs more than {latent_dim + 1} data points, got {x.shape[0]}")
    with warnings.catch_warnings():
        # scikit-learn's completion of a disconnected neighbour graph edits a CSR matrix in place;
        # scipy warns once per edit (hundreds of lines on clustered data), about its speed only
        warnings.simplefilter("ignore", SparseEfficiencyWarning)
        z = Isomap(n_neighbors=k, n_components=min(latent_dim, x.shape[0] - 1)).fit_transform(x)
    z = z - z.mean(axis=0)
    scale = z[:, 0].std()
    return z / (scale if scale > 0 else 1.0)


def pca_coordinates(x: np.ndarray, latent_dim: int, *, seed: int = 0) -> np.ndarray:
    """Standardised principal-component scores, (N, d).

    Dimensions beyond the rank of the data (d > D) are filled with small Gaussian noise
    (std 0.1), which ARD can prune.
    """
    x = np.asarray(x, dtype=np.float64)
    xc = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(xc, full_matrices=False)
    r = min(latent_dim, vt.shape[0])
    z = _standardise(xc @ vt[:r].T)
    if r < latent_dim:
        rng = np.random.default_rng(seed)
        z = np.concatenate([z, 0.1 * rng.standard_normal((x.shape[0], latent_dim - r))], axis=1)
    return z


def kmeans_responsibilities(
    points: np.ndarray, num_components: int, capacity: int, *, seed: int = 0
) -> np.ndarray:
    """One-hot responsibilities (N, K) from k-means with S clusters in the first S columns."""
    n = points.shape[0]
    if num_components > capacity:
        raise InputError(f"{num_components} components exceed the capacity {capacity}")
    resp = np.zeros((n, capacity))
    if num_components == 1:
        resp[:, 0] = 1.0
        return resp
    labels = KMeans(num_components, n_init=4, random_state=seed).fit_predict(points)
    resp[np.arange(n), labels] = 1.0
    return resp


def initialise(
    x: np.ndarray,
    *,
    capacity: int,
    latent_dim: int,
    num_components: int = 1,
    method: str = "lle",
    seed: int = 0,
    n_neighbors: int = 12,
    cluster_space: str = "latent",
    eigen_solver: str = "auto",
) -> Initialisation:
    """Initial responsibilities and latent means for CAVI.

    Args:
      x: (N, D) data.
      capacity: K, the number of component slots.
      latent_dim: d (d_max).
      num_components: S, the number of initially active components (1 for model selection).
      method: ``"lle"`` (the paper's Appendix), ``"pca"`` or ``"isomap"`` (:func:`isomap_coordinates`).
      seed: k-means seed (and ARPACK's).
      n_neighbors: LLE neighbourhood size.
      cluster_space: run k-means on the ``"latent"`` initialisation or in ``"data"`` space.
      eigen_solver: LLE eigen-solver (``"dense"`` for small N / tests).
    """
    if method not in METHODS:
        raise ValueError(f"init method must be one of {METHODS}, got {method!r}")
    if method != "pca" and latent_dim > x.shape[1]:  # PCA pads surplus dimensions with noise
        raise InputError(
            f"the {method} initialisation cannot give {latent_dim} latent dimensions to "
            f"{x.shape[1]}-dimensional data: use a latent dimension of at most {x.shape[1]} "
            "(or --init pca)"
        )
    if method == "lle":
        z = lle_coordinates(
            x, latent_dim, n_neighbors=n_neighbors, eigen_solver=eigen_solver, seed=seed
        )
    elif method == "isomap":
        z = isomap_coordinates(x, latent_dim, n_neighbors=n_neighbors)
    else:
        z = pca_coordinates(x, latent_dim, seed=seed)
    points = z if cluster_space == "latent" else np.asarray(x, dtype=np.float64)
    resp = kmeans_responsibilities(points, num_components, capacity, seed=seed)
    return Initialisation(resp, z)


def initialisations(x: np.ndarray, *, num_restarts: int = 1, seed: int = 0, **kwargs):
    """Yield ``num_restarts`` initialisations with seeds ``seed, seed + 1, ...`` (random restarts)."""
    for r in range(num_restarts):
        yield initialise(x, seed=seed + r, **kwargs)
