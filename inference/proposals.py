"""The pure proposals of the model search (paper Sect. 5.1.1; Beal's VBMFA birth and death; SMEM).

Each takes responsibilities and returns new ones (fixed capacity: a proposal moves mass between
slots and switches masks, it never changes shapes), so :mod:`gcmfa.inference.selection` can
re-converge any of them without recompiling.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

__all__ = [
    "choose_parent",
    "merge_components",
    "merge_likelihood_ratios",
    "prune_components",
    "split_component",
]


@jax.jit
def split_component(
    key: Array, resp: Array, x: Array, means: Array, covariances: Array, parent, child, axis=-1
) -> tuple[Array, Array]:
    """Beal's birth: hard-partition component ``parent``'s responsibilities into slot ``child``.

    Args:
      key: PRNG key for the split direction.
      resp: (N, K) responsibilities.
      x: (N, D) data.
      means: (K, D) component means $E[\\mu_s]$.
      covariances: (K, D, D) local covariances ($\\Lambda_s \\Sigma_s \\Lambda_s^T + \\Psi$).
      parent, child: slot indices (int scalars; the child slot must be inactive).
      axis: -1 for Beal's random direction $\\delta \\sim N(0, \\text{cov}_s)$; k >= 0 for the
        k-th principal axis of $\\text{cov}_s$ (decreasing variance).

    Returns:
      ``(new_resp (N, K), delta (D,))``: the parent keeps the points with
      $\\delta^T(x_n - \\mu_s) \\le 0$, the child takes the others.
    """
    cov = covariances[parent]
    chol = jnp.linalg.cholesky(
        cov + 1e-9 * jnp.trace(cov) * jnp.eye(cov.shape[-1], dtype=cov.dtype)
    )
    random = chol @ jax.random.normal(key, (cov.shape[-1],), cov.dtype)
    _, vecs = jnp.linalg.eigh(cov)
    principal = vecs[:, ::-1][:, jnp.clip(axis, 0, cov.shape[-1] - 1)]
    delta = jnp.where(axis < 0, random, principal)
    side = (x - means[parent]) @ delta > 0  # (N,)
    r_parent = resp[:, parent]
    new = resp.at[:, child].set(jnp.where(side, r_parent, 0.0))
    new = new.at[:, parent].set(jnp.where(side, 0.0, r_parent))
    return new, delta


@jax.jit
def prune_components(resp: Array, active: Array, threshold: float = 1.0) -> tuple[Array, Array]:
    """Remove active components whose responsibility mass is below ``threshold`` (Beal: 1 point).

    Args:
      resp: (N, K) responsibilities; active: (K,) bool.

    Returns:
      ``(resp, active)``: the removed components' responsibilities are zeroed and each row is
      renormalised over the remaining ones (a row left with no mass is spread uniformly).
    """
    mass = jnp.sum(resp, axis=0)
    keep = active & (mass >= threshold)
    r = jnp.where(keep[None], resp, 0.0)
    row = jnp.sum(r, axis=1, keepdims=True)
    uniform = keep.astype(resp.dtype)[None] / jnp.maximum(jnp.sum(keep), 1)
    r = jnp.where(row > 0, r / jnp.where(row > 0, row, 1.0), uniform)
    return r, keep


def merge_components(resp: Array, keep: int, drop: int) -> Array:
    """A merge proposal (SMEM, Ueda et al. 2000): slot ``drop``'s responsibilities join
    ``keep``'s."""
    resp = jnp.asarray(resp)
    return resp.at[:, keep].add(resp[:, drop]).at[:, drop].set(0.0)


@jax.jit
def merge_likelihood_ratios(x: Array, resp: Array, ridge) -> Array:
    """How well one Gaussian explains each pair of components' points: a merge ranking.

    $L_{ac} = \\ell(a \\cup c) - \\ell(a) - \\ell(c)$ with $\\ell(A) = -\\tfrac{N_A}{2}(\\log|C_A +
    \\text{ridge}\\,I| + D)$ the maximised Gaussian log-likelihood of the soft set A (weights
    ``resp``, moments $N_A$, mean, covariance $C_A$). Two pieces of one flat component (what a
    greedy split search leaves) lose little when pooled; two components with different means or
    subspaces lose much. The (fold) score of :meth:`Backend.merge_scores` is ~0 for such pieces
    (they agree along their shared embedding), so the search ranks them by this one as well
    (``SearchConfig.likelihood_merges``). The ridge (the mean noise variance) keeps a component of
    fewer than D points from scoring as a perfect fit. A ranking only: F decides.

    Args:
      x: (N, D) data; resp: (N, K) responsibilities; ridge: a scalar variance.

    Returns:
      (K, K) symmetric, the diagonal ``-inf``; pairs with an empty side ``-inf``.
    """
    x = x - jnp.mean(x, axis=0)  # centred, so that E[x x^T] - m m^T keeps its digits
    n_k = jnp.sum(resp, axis=0)  # (K,)
    safe = jnp.maximum(n_k, 1e-12)
    mean = (resp.T @ x) / safe[:, None]  # (K, D)
    second = jnp.einsum("nk,ni,nj->kij", resp, x, x) / safe[:, None, None]
    cov = second - mean[:, :, None] * mean[:, None, :]
    eye = jnp.eye(x.shape[1], dtype=x.dtype)

    def ell(n, c):
        return -0.5 * n * (jnp.linalg.slogdet(c + ridge * eye)[1] + x.shape[1])

    n_ac = n_k[:, None] + n_k[None]
    w_a = n_k[:, None] / jnp.maximum(n_ac, 1e-12)
    diff = mean[:, None] - mean[None]  # (K, K, D)
    pooled = (w_a[..., None, None] * cov[:, None] + (1 - w_a)[..., None, None] * cov[None]
              + (w_a * (1 - w_a))[..., None, None] * diff[..., :, None] * diff[..., None, :])  # fmt: skip
    own = ell(n_k, cov)
    ratio = ell(n_ac, pooled) - own[:, None] - own[None]
    usable = (n_k[:, None] > 0) & (n_k[None] > 0) & ~jnp.eye(len(n_k), dtype=bool)
    return jnp.where(usable, ratio, -jnp.inf)


def choose_parent(key: Array, scores: np.ndarray, candidates: np.ndarray, omega: float) -> int:
    """Draw a parent with probability $\\propto \\exp(-\\omega F_s)$ over ``candidates`` (paper 5.1.1)."""
    scores = np.asarray(scores, dtype=np.float64)
    logits = np.where(candidates & np.isfinite(scores), -omega * scores, -np.inf)
    logits = logits - np.max(logits)
    p = np.exp(logits)
    p = p / p.sum()
    u = float(jax.random.uniform(key))
    return int(min(np.searchsorted(np.cumsum(p), u), len(p) - 1))
