"""The multiple-hypothesis tracker's update of one frame (Algorithm 2 (1)-(3), Eq. 12), shared by
frame 0 and every later frame: sample hypotheses around prior pieces, score them, refine the best
by local optimisation, weight the candidates and merge and prune them into the next mode set.

The prior pieces are a :class:`Pieces` (the predicted modes, the cluster pieces, or frame 0's
clusters), searched as a :class:`Search` says; the result is a :class:`Candidates` set, reduced
to at most ``max_modes`` modes by :func:`merge_prune`. A state vector ``z`` is ``(g (d,),
pelvis (3,), heading ())``; ``score(z (N, d + 4), obs) -> (N,)`` is ``log p(z_t | X) / T``.
All of it is pure and traced inside the tracker's jitted update.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.scipy.special import logsumexp

from gcmfa.tracking.filters.base import wrap_angle
from gcmfa.tracking.filters.mht_config import MHTConfig, MHTState

ScoreFn = Callable[[Array, Any], Array]


class Pieces(NamedTuple):
    """K' Gaussian pieces of the prior ``p(X_t | Z_{t-1})``.

    Attributes:
      pred: (K', d + 4) predicted piece centres (g, pelvis, heading).
      spread: (K', d + 4) sampling standard deviations of each piece.
      log_w: (K',) prior piece weights (-inf: inactive).
      parents: (K', d + 4) each piece's state at t - 1 (for the velocities of new modes).
    """

    pred: Array
    spread: Array
    log_w: Array
    parents: Array


class Search(NamedTuple):
    """How a group of pieces is searched (static: Python numbers under ``jit``).

    Attributes:
      hypotheses: samples per piece.
      seeds: best hypotheses of each piece refined by local optimisation.
      uniform_heading: draw headings uniformly in [-pi, pi) (frame-0 search).
      keep: refine only the ``keep`` pieces of highest posterior weight ``w_k E_k`` (Eq. 12);
        the others are pruned before the local optimisation. ``None``: all.
    """

    hypotheses: int
    seeds: int
    uniform_heading: bool
    keep: int | None = None


class Candidates(NamedTuple):
    """Refined candidates of the next mode set (C = K' x seeds).

    Attributes:
      z: (C, d + 4) refined states.
      scale: (C, d + 4) their pieces' sampling spreads (the merge distance's units).
      log_w: (C,) posterior weights (Eq. 12), -inf for dead ones.
      parent: (C, d + 4) the state at t - 1 of each (its velocity).
      cov: (C, d, d) local covariance of g of its piece (Algorithm 2 (3)).
    """

    z: Array
    scale: Array
    log_w: Array
    parent: Array
    cov: Array

    def at_rest(self) -> Candidates:
        """The candidates with zero latent velocity (new modes re-seeded from the clusters)."""
        d = self.z.shape[1] - 4
        return self._replace(parent=self.parent.at[:, :d].set(self.z[:, :d]))

    def join(self, other: Candidates) -> Candidates:
        """Both candidate sets, this one first."""
        return Candidates(*(jnp.concatenate([a, b]) for a, b in zip(self, other, strict=True)))


class PieceStats(NamedTuple):
    """Diagnostics of a search: log-evidence (K',) of each piece and the objective J of each
    refined seed before and after the local optimisation."""

    log_evidence: Array
    objective_before: Array
    objective_after: Array


def search_pieces(
    key: Array, pieces: Pieces, obs, search: Search, score: ScoreFn, config: MHTConfig
) -> tuple[Candidates, PieceStats]:
    """Sample, score and refine one group of prior pieces (Algorithm 2 (1)-(3), Eq. 12).

    Returns:
      The ``K' * search.seeds`` candidates (``K' = search.keep`` where that prunes), and the
      search's :class:`PieceStats`.
    """
    pred, spread, log_w, parents = pieces
    kp, dz = pred.shape
    d = dz - 4
    m, num_h = search.seeds, search.hypotheses
    k1, k2 = jax.random.split(key)
    # (1) hypothesis seeds around every piece; hypothesis 0 is the prediction itself.
    eps = jax.random.normal(k1, (kp, num_h, dz), pred.dtype)
    eps = eps.at[:, 0].set(0.0)
    hyp = pred[:, None, :] + spread[:, None, :] * eps
    if search.uniform_heading:
        head = jax.random.uniform(k2, (kp, num_h), pred.dtype, -jnp.pi, jnp.pi)
        hyp = hyp.at[..., d + 3].set(head)
    ll = score(hyp.reshape(kp * num_h, dz), obs).reshape(kp, num_h)
    # (3) local statistics and the Monte Carlo evidence of each piece.
    log_ev = logsumexp(ll, axis=1) - jnp.log(num_h)
    if search.keep is not None and search.keep < kp:
        _, keep = jax.lax.top_k(
            jnp.where(jnp.isfinite(log_w), log_w + log_ev, -jnp.inf), search.keep
        )
        pred, spread, log_w, parents = pred[keep], spread[keep], log_w[keep], parents[keep]
        hyp, ll, log_ev, kp = hyp[keep], ll[keep], log_ev[keep], search.keep
    w_h = jax.nn.softmax(ll, axis=1)
    g_h = hyp[..., :d]
    g_mean = jnp.einsum("kh,khd->kd", w_h, g_h)
    dg = g_h - g_mean[:, None]
    cov = jnp.einsum("kh,khd,khe->kde", w_h, dg, dg)
    # (2) likelihood modes: refine the M best hypotheses of each piece.
    top = jnp.argsort(-ll, axis=1)[:, :m]  # (K', M)
    seeds = jnp.take_along_axis(hyp, top[..., None], axis=1)  # (K', M, dz)
    centre = jnp.repeat(pred, m, axis=0)
    scale = jnp.repeat(spread, m, axis=0)
    if search.uniform_heading:  # no heading prior in the search
        centre = centre.at[:, d + 3].set(seeds.reshape(-1, dz)[:, d + 3])
    u0 = (seeds.reshape(kp * m, dz) - centre) / scale
    u, j0, j1 = refine_seeds(u0, centre, scale, obs, score, config)
    z = centre + scale * u
    # Eq. 12: piece weight times evidence, split among the piece's seeds by exp(J).
    share = jax.nn.log_softmax(j1.reshape(kp, m), axis=1)
    cand_logw = ((log_w + log_ev)[:, None] + share).reshape(-1)
    cand_logw = jnp.where(jnp.isfinite(cand_logw), cand_logw, -jnp.inf)
    cands = Candidates(
        z, scale, cand_logw, jnp.repeat(parents, m, axis=0), jnp.repeat(cov, m, axis=0)
    )
    return cands, PieceStats(log_ev, j0, j1)


def refine_seeds(
    u0: Array, centre: Array, scale: Array, obs, score: ScoreFn, config: MHTConfig
) -> tuple[Array, Array, Array]:
    """Monotone normalised gradient ascent of ``J(u) = log p(z|X)/T - w |u|^2 / 2`` per seed, in
    whitened coordinates ``u = (X - centre) / scale``; returns ``(u, J(u0), J(u))``."""

    def objective(u):
        prior = 0.5 * config.prior_weight * jnp.sum(u * u, axis=-1)
        return score(centre + scale * u, obs) - prior

    def value_and_grad(u):
        val, vjp = jax.vjp(objective, u)
        (grad,) = vjp(jnp.ones_like(val))
        return val, grad

    j0, g0 = value_and_grad(u0)
    eta0 = jnp.full(u0.shape[:1], config.opt_step, u0.dtype)

    def body(_, carry):
        u, j, g, eta = carry
        gn = jnp.sqrt(jnp.sum(g * g, axis=-1, keepdims=True)) + 1e-12
        prop = u + eta[:, None] * g / gn
        jp, gp = value_and_grad(prop)
        better = jp > j
        u = jnp.where(better[:, None], prop, u)
        g = jnp.where(better[:, None], gp, g)
        j = jnp.where(better, jp, j)
        eta = jnp.where(better, eta * 1.2, eta * 0.5)
        return u, j, g, eta

    u, j1, _, _ = jax.lax.fori_loop(0, config.opt_steps, body, (u0, j0, g0, eta0))
    return u, j0, j1


def merge_prune(cands: Candidates, config: MHTConfig) -> MHTState:
    """Greedy merge in order of decreasing weight, prune, keep the ``max_modes`` heaviest."""
    z, scale, logw, parent, cov = cands
    c = z.shape[0]
    d = z.shape[1] - 4
    order = jnp.argsort(-logw)

    def body(i, carry):
        keep, owner = carry
        ci = order[i]
        diff = (z[ci] - z).at[:, d + 3].set(wrap_angle(z[ci, d + 3] - z[:, d + 3]))
        dist = jnp.sqrt(jnp.sum((diff / scale) ** 2, axis=-1))  # (C,) in j's units
        close = keep & (dist < config.merge_radius)
        has = jnp.any(close)
        j = jnp.argmin(jnp.where(close, dist, jnp.inf))
        alive = jnp.isfinite(logw[ci])
        keep = keep.at[ci].set(alive & ~has)
        owner = owner.at[ci].set(jnp.where(has, j, ci).astype(owner.dtype))
        return keep, owner

    keep, owner = jax.lax.fori_loop(
        0, c, body, (jnp.zeros((c,), bool), jnp.arange(c, dtype=jnp.int32))
    )
    member = owner[:, None] == jnp.arange(c)[None, :]  # (C, C): candidate i merged into j
    merged = logsumexp(jnp.where(member, logw[:, None], -jnp.inf), axis=0)
    merged = jnp.where(keep, merged, -jnp.inf)
    best = jnp.max(merged)
    merged = jnp.where(merged >= best + jnp.log(config.prune_weight), merged, -jnp.inf)
    k = config.max_modes
    if c >= k:
        top_w, idx = jax.lax.top_k(merged, k)
    else:  # fewer candidates than capacity: pad with inactive copies
        idx = jnp.concatenate([jnp.argsort(-merged), jnp.zeros((k - c,), jnp.int32)])
        top_w = jnp.concatenate([merged[idx[:c]], jnp.full((k - c,), -jnp.inf, merged.dtype)])
    # Never lose everything: if all weights are -inf keep the first candidate.
    top_w = jnp.where(jnp.all(~jnp.isfinite(top_w)), top_w.at[0].set(0.0), top_w)
    top_w = top_w - logsumexp(top_w)
    zk, pk = z[idx], parent[idx]
    return MHTState(
        g=zk[:, :d],
        g_prev=pk[:, :d],
        pelvis=zk[:, d : d + 3],
        pelvis_prev=pk[:, d : d + 3],
        heading=zk[:, d + 3],
        heading_prev=pk[:, d + 3],
        log_weight=top_w,
        cov=cov[idx],
    )
