"""The multiple-hypothesis tracker in the GCMFA latent space (paper Sect. 6.2, Algorithm 2).

State of a mode: X = (pelvis P (3,) mm, heading (), latent point g (d,)) (Sect. 6.2 keeps P and
g; the heading is tracked beside them because our pose vector leaves it out, DESIGN §5). The
posterior ``p(X_t | Z_t)`` is a weighted set of at most ``max_modes`` modes (a fixed capacity with
an ``active`` mask, so shapes never change). One frame, all in one jitted call:

**Prediction** (Algorithm 2): each mode moves by a damped constant-velocity model,
``g' = g + a_g (g - g_prev)``, the root by the dynamics learned from the training mocap
(:mod:`gcmfa.tracking.filters.dynamics`, Sect. 7).

**Likelihood computation**

1. *Hypothesis seeds.* ``hypotheses_per_mode`` samples around each predicted mode:
   ``g ~ N(g', c^2 Sigma_s)`` with ``Sigma_s`` the latent covariance of the mode's cluster
   ``s = argmax_s p(s | g')`` (Algorithm 2 (1): "samples of g are drawn around the modes ...
   based on the covariance matrix of each cluster"), ``P ~ N(P', (c_r q_P)^2)``,
   ``heading ~ N(h', (c_r q_h)^2)``; the first sample of each mode is the prediction itself.
   That is ``latent_spread="cluster"``; the default ``"motion"`` draws ``g ~ N(g', c^2 diag(m^2))``
   with ``m`` the rms one-frame change of g in the training clips instead, because the cluster
   covariances shrink as S grows and the search then cannot follow the motion (measured, see
   :class:`MHTConfig`). The initial cluster search (below) still uses ``Sigma_s``.
   Each is mapped by f_g->x (Eq. 7), posed, projected and scored by the shared chamfer likelihood.
2. *Likelihood modes* (Algorithm 2 (2)). The ``seeds_per_mode`` best hypotheses of each mode are
   refined by local optimisation of ``J = log p(z|X)/T + prior_weight log N(X; X', spread^2)``
   (``prior_weight`` = 0.1 by default: the likelihood mode with a weak pull towards the
   prediction that keeps g near the clusters; 1 gives the posterior mode of Eq. 12), by gradient ascent through the differentiable
   likelihood (``jax.value_and_grad`` through f_g->x, the forward kinematics, the projection and
   the bilinear distance-transform lookups). Steps are taken in whitened coordinates
   ``u = (X - X') / spread``: ``u <- u + eta grad / |grad|``, accepted only if the objective
   increases, otherwise ``eta`` is halved (a monotone, shape-static line search).
3. *Local statistics* (Algorithm 2 (3)): per mode, the likelihood-weighted mean and covariance of
   its hypotheses (importance weights ``p(z|X)^{1/T}``, the hypotheses being draws from the
   predictive piece), and the Monte Carlo evidence of the piece
   ``E_k = (1/H) sum_h p(z | X_h)^{1/T}``.

**Cluster pieces.** Besides the predicted modes, the prior of every frame has one piece per
latent cluster, ``N(kappa_s, Sigma_s)`` at the heaviest mode's predicted root, with total mass
``cluster_weight`` (split by the mixing weights pi_s); ``cluster_hypotheses`` samples each; of the
``cluster_refine`` pieces of highest posterior weight the best sample is refined, and its candidate
starts with zero latent velocity (the other pieces are pruned). They are how a lost mode
is re-seeded from the clusters (see :class:`MHTConfig`).

**Posterior update (Eq. 12)**: ``p(X_t|Z_t) ∝ p(z_t|X_t) p(X_t|Z_{t-1})``; for the piecewise
Gaussian prior this gives piece weights ``w_k' ∝ w_k E_k``. A piece's mass is split among its
refined seeds in proportion to their posterior density ``exp(J)``; each refined seed is a
candidate mode located at its optimum.

**Merge and prune (documented rules).** Candidates are visited in order of decreasing weight; a
candidate within ``merge_radius`` of an already kept one (Euclidean distance in the whitened
coordinates of the kept one's sampling spread: g in units of ``c sqrt(diag Sigma_s)``, P and h
in units of their sampling sd) is merged into the nearest such one (weights added). Candidates
whose weight is below ``prune_weight`` times the best weight are dropped, and the
``max_modes`` heaviest survivors are kept. Weights are renormalised in log space.

The estimate of a frame is the heaviest mode (the MAP piece), decoded by f_g->x.

**Missing frame** (no usable silhouette): prediction only; weights unchanged.

**Initialisation from the silhouettes** (the default): one piece per cluster, centred at the
latent centre ``kappa_s`` with covariance ``Sigma_s`` (Sect. 6.2: "make use of the centers of
the clusters as the initial modes"), ``init_hypotheses`` samples each with uniform headings and
pelvis positions around the triangulated silhouette centre; the same seed / refine / merge /
prune steps keep the best ``max_modes``; then ``init_refine_steps`` ordinary updates on frame 0.
With a given start state (``--init-from-groundtruth``) a single mode starts at the embedding
f_x->g (Eq. 6) of the true pose with the true root.

References:
  Li, Tian, Sclaroff & Yang (2010), IJCV 87(1), Sect. 6.2, Algorithm 2, Eq. 12.
  Cham & Rehg (1999), A multiple hypothesis approach to figure tracking, CVPR.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.scipy.special import logsumexp

from gcmfa.inference.mappings import data_to_latent, latent_responsibilities, latent_to_data
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.filters.base import (
    LogLikFn,
    TrackEstimate,
    TrackingPrior,
    triangulate_silhouettes,
    wrap_angle,
)
from gcmfa.tracking.filters.dynamics import DampedVelocity, as_jax, fit_damped_velocity, predict


@dataclass(frozen=True)
class MHTConfig:
    """Static settings of the multiple-hypothesis tracker.

    Attributes:
      max_modes: K, capacity of the mode set.
      hypotheses_per_mode: H, samples per mode per frame.
      seeds_per_mode: M, best hypotheses of each mode refined by local optimisation.
      latent_scale: c, hypotheses ``g ~ N(g', c^2 Sigma_s)``.
      latent_spread: ``"cluster"`` (Algorithm 2: the covariance of the mode's cluster) or
        ``"motion"`` (``g ~ N(g', c^2 diag(m^2))`` with ``m`` the rms one-frame change of g in the
        training clips, embedded by f_x->g: a spread that does not shrink with the clusters).
        ``"both"``: ``c^2 (Sigma_s + diag(m^2))``. Default ``"motion"`` with c = 1, measured on 40 frames of walk 07_11 and jog 09_11 with
        two models each (S = 3 / 12 and 12 / 12): "cluster", c = 0.5 gave 43.5 / 77.3 mm (walk)
        and 56.0 / 173.4 mm (jog); "motion", c = 1 gave 31.6 / 35.7 mm and 81.9 / 70.8 mm. On the
        Table 6 models (walk / jog / throw_catch / box): cluster c = 0.5 43.5 / 56.0 / 65.1 / 38.3,
        motion c = 1 31.6 / 81.9 / 102.0 / 40.3, both c = 0.7 30.4 / 93.4 / 71.7 / 33.9 mm; single
        runs, so the differences between the last two are within their spread.
      root_scale: c_r, pelvis/heading hypotheses in units of the dynamics' one-step noise.
      opt_steps: gradient steps of the local optimisation (20: on the walk test clip 07_11,
        40 frames, 8 steps gave 36.5 mm, 20 steps 30.9 mm, 40 steps 32.3 mm; 0.07 / 0.11 /
        0.23 s per frame).
      opt_step: initial step length (whitened units).
      temperature: T in ``p(z|X) = exp(log_lik / T)`` for Eq. 12.
      prior_weight: weight of the predictive Gaussian in the refined objective (0: pure
        likelihood modes, as Algorithm 2 (2) words it; 1: the posterior of Eq. 12).
      merge_radius: merge distance (whitened units).
      prune_weight: drop modes lighter than this times the heaviest.
      min_pelvis_sd, min_heading_sd: floors (mm, rad) of the root sampling sd.
      init_hypotheses: samples per cluster at frame 0 (from the silhouettes).
      init_refine_steps: ordinary updates on frame 0 after the cluster search.
      init_pelvis_std: spread (mm) of the initial pelvis samples around the silhouette centre.
      latent_damping: the constant-velocity damping of g; ``None``: fitted from the training
        poses of the tracking prior (embedded by f_x->g).
      cluster_weight: epsilon, the prior mass of the *cluster pieces*: every frame the prior is
        ``(1 - eps) sum_k w_k N(X'_k) + eps sum_s pi_s N((kappa_s, root'), (Sigma_s, root sd))``,
        the predicted modes plus one piece per latent cluster at the heaviest mode's predicted
        root (the fitted clusters reused as modes, Sect. 6.2). 0 turns them off. Why: a mode that
        has lost the pose can only drift back by the motion spread; a cluster piece re-seeds it
        from where the training poses are. Measured on the Table 6 models and clips (40 frames,
        tracker seeds 0 and 1): off / eps = 0.3 gave jog 81.3 / 52.8, throw_catch 101.0 / 44.0,
        box 40.2 / 36.0, walk 31.3 / 31.3 mm; gesture swung from 108 to 242 mm with the seed
        alone, 150-160 mm with the pieces; eps = 0.05 and 0.5 were within those spreads. The Table 6
        run over 200 frames, 3 seeds (README), off / on: walk 39.3 / 37.5, jog 65.5 / 51.4,
        throw_catch 152.9 / 78.9, gesture 158.8 / 151.8, box 51.9 / 38.5 mm.
      cluster_hypotheses: samples per cluster piece (the best one is refined). 16: 40 gave the
        same errors for a third more time per frame.
      cluster_refine: refine only the cluster pieces of the ``cluster_refine`` highest posterior
        weights ``w_k E_k`` (Eq. 12; the others are pruned before the local optimisation), so a
        frame's cost does not grow with S (``None``: all S). Measured on the validation clips of
        :mod:`gcmfa.experiments.table6_validation` with S = 10-20, d = 8 models, 100 frames, two
        seeds, all / 6: jog 33.0 / 33.0, throw_catch 48.6 / 50.0, gesture 97.4 / 94.3, box
        35.3 / 35.1, walk 30.4 / 31.3 mm, at 0.12-0.17 / 0.10-0.13 s per frame.
      dtype: float dtype.
    """

    max_modes: int = 6
    hypotheses_per_mode: int = 40
    seeds_per_mode: int = 2
    latent_scale: float = 1.0
    latent_spread: str = "motion"
    root_scale: float = 2.0
    opt_steps: int = 20
    opt_step: float = 1.0
    temperature: float = 1.0
    prior_weight: float = 0.1
    merge_radius: float = 1.0
    prune_weight: float = 1e-3
    min_pelvis_sd: float = 10.0
    min_heading_sd: float = 0.02
    init_hypotheses: int = 96
    init_refine_steps: int = 2
    init_pelvis_std: float = 150.0
    latent_damping: float | None = None
    cluster_weight: float = 0.3
    cluster_hypotheses: int = 16
    cluster_refine: int | None = 6
    dtype: str = "float32"


class MHTState(NamedTuple):
    """K modes (fixed capacity).

    Attributes:
      g, g_prev: (K, d) latent points at t and t - 1.
      pelvis, pelvis_prev: (K, 3) mm.
      heading, heading_prev: (K,) rad.
      log_weight: (K,) normalised over active modes, -inf for inactive ones.
      cov: (K, d, d) local covariance of g measured at the mode (Algorithm 2 (3)).
    """

    g: Array
    g_prev: Array
    pelvis: Array
    pelvis_prev: Array
    heading: Array
    heading_prev: Array
    log_weight: Array
    cov: Array

    @property
    def active(self) -> Array:
        return jnp.isfinite(self.log_weight)


class MHTInfo(NamedTuple):
    """Diagnostics of one update: per candidate log-evidence, the number of active modes, and the
    objective before/after the local optimisation (per seed)."""

    log_evidence: Array
    num_modes: Array
    objective_before: Array
    objective_after: Array


def fit_latent_damping(params: GCMFAParams, prior: TrackingPrior) -> float:
    """Constant-velocity damping of g from the training poses embedded by f_x->g (Eq. 6).

    The stored poses are every ``stride``-th frame, so the fitted lag-``stride`` damping ``a_s``
    is converted to one frame as ``a_s ** (1 / stride)`` (exact for an AR(1) velocity).
    """
    g = np.asarray(data_to_latent(params, jnp.asarray(prior.poses, params.means.dtype)).mean)
    clips = [g[prior.clip_ids == c] for c in np.unique(prior.clip_ids)]
    clips = [c for c in clips if len(c) >= 3]
    if not clips:
        return 0.5
    a = float(fit_damped_velocity(clips, groups=[list(range(g.shape[1]))]).damping[0])
    return float(a ** (1.0 / max(prior.stride, 1)))


def fit_latent_motion(params: GCMFAParams, prior: TrackingPrior) -> np.ndarray:
    """rms one-frame change of each latent coordinate over the training clips (d,).

    The stored poses are every ``stride``-th frame; the lag-``stride`` change is divided by the
    stride (a smooth-motion approximation). Falls back to the mean cluster sd without clips.
    """
    g = np.asarray(data_to_latent(params, jnp.asarray(prior.poses, params.means.dtype)).mean)
    steps = [np.diff(g[prior.clip_ids == c], axis=0) for c in np.unique(prior.clip_ids)]
    steps = [st for st in steps if len(st)]
    if not steps:
        return np.sqrt(np.mean(np.asarray(params.latent_variances), axis=0))
    rms = np.sqrt(np.mean(np.concatenate(steps) ** 2, axis=0))
    return rms / max(prior.stride, 1)


class MultipleHypothesisTracker:
    """Algorithm 2 with the shared likelihood; see the module docstring.

    Args:
      log_lik: ``f(pose (H, D), heading (H,), pelvis (H, 3), obs) -> (H,)``.
      params: the fitted GCMFA (S clusters, latent dimension d).
      prior: the :class:`~gcmfa.tracking.filters.base.TrackingPrior` (root dynamics; training poses
        for the latent damping).
      cameras: stacked cameras (for the silhouette-centre initialisation).
      config: :class:`MHTConfig`.
    """

    def __init__(
        self, log_lik: LogLikFn, params: GCMFAParams, prior: TrackingPrior, cameras, config=None
    ):
        config = config or MHTConfig()
        dt = jnp.dtype(config.dtype)
        self._dtype = dt
        self.params = GCMFAParams(*(jnp.asarray(a, dt) for a in params))
        damping = config.latent_damping
        if damping is None:
            damping = fit_latent_damping(self.params, prior)
        self.latent_damping = float(damping)
        var = self.params.latent_variances  # (S, d) diagonals, or (S, d, d) (post-coordination)
        self._latent_sd = jnp.sqrt(var if var.ndim == 2 else jnp.diagonal(var, axis1=-2, axis2=-1))
        if not 0.0 <= config.cluster_weight < 1.0:
            raise ValueError(
                f"MHTConfig.cluster_weight must be in [0, 1), got {config.cluster_weight}"
            )
        if config.latent_spread not in ("cluster", "motion", "both"):
            raise ValueError("MHTConfig.latent_spread must be 'cluster', 'motion' or 'both'")
        self._motion_sd = (
            jnp.asarray(fit_latent_motion(self.params, prior), dt)
            if config.latent_spread in ("motion", "both")
            else None
        )
        self.config = config
        self.cameras = cameras
        self._log_lik = log_lik
        self._root = as_jax(prior.root, dt)
        d = self.params.latent_dim
        self._latent_dyn = DampedVelocity(jnp.full((d,), damping, dt), jnp.zeros((d,), dt))
        self._step = jax.jit(self._step_impl)
        self._predict = jax.jit(self._predict_impl)
        self._init_search = jax.jit(self._init_impl)

    # -- helpers ------------------------------------------------------------------------------
    @property
    def latent_dim(self) -> int:
        return self.params.latent_dim

    def _cluster_sd(self, g: Array) -> Array:
        """sqrt(diag Sigma_s) of the cluster of each g (K, d) -> (K, d)."""
        s = jnp.argmax(latent_responsibilities(self.params, g), axis=-1)
        return self._latent_sd[s]

    def _root_sd(self) -> tuple[Array, Array]:
        c = self.config.root_scale
        pel = jnp.maximum(c * self._root.pelvis.noise_std, self.config.min_pelvis_sd)
        head = jnp.maximum(c * self._root.heading.noise_std, self.config.min_heading_sd)
        return pel, head

    def _decode(self, z: Array) -> tuple[Array, Array, Array]:
        """Whitened-free state vectors z (..., d + 4) -> (pose, heading, pelvis)."""
        d = self.latent_dim
        g, pel, head = z[..., :d], z[..., d : d + 3], z[..., d + 3]
        return latent_to_data(self.params, g), head, pel

    def _score(self, z: Array, obs) -> Array:
        """log p(z_t | X) / T for states z (N, d + 4) -> (N,)."""
        pose, head, pel = self._decode(z)
        ll = self._log_lik(pose, head, pel, obs).astype(self._dtype) / self.config.temperature
        return jnp.where(jnp.isfinite(ll), ll, -1e30)

    # -- the update shared by frame 0 and every later frame -----------------------------------
    def _candidates(
        self,
        key,
        pred,
        spread,
        log_w,
        parents,
        obs,
        num_h,
        num_seeds,
        uniform_heading,
        num_keep=None,
    ):
        """Sample, score and refine one group of prior pieces (Algorithm 2 (1)-(3), Eq. 12).

        Args:
          pred: (K', d + 4) predicted piece centres (g, pelvis, heading).
          spread: (K', d + 4) sampling standard deviations of each piece.
          log_w: (K',) prior piece weights (-inf: inactive).
          parents: (K', d + 4) each piece's state at t - 1 (for the velocities of new modes).
          num_h: hypotheses per piece; num_seeds: refined seeds per piece (static).
          uniform_heading: draw headings uniformly in [-pi, pi) (frame-0 search; static).
          num_keep: refine only the ``num_keep`` pieces of highest posterior weight
            ``w_k E_k`` (Eq. 12; static; ``None``: all); the others are pruned before the
            local optimisation.

        Returns:
          ``(z, scale, log_w, parent, cov)`` of the K' * num_seeds candidates, and
          ``(log_ev (K',), J before, J after)``.
        """
        kp, dz = pred.shape
        d = self.latent_dim
        m = num_seeds
        k1, k2 = jax.random.split(key)
        # (1) hypothesis seeds around every piece; hypothesis 0 is the prediction itself.
        eps = jax.random.normal(k1, (kp, num_h, dz), self._dtype)
        eps = eps.at[:, 0].set(0.0)
        hyp = pred[:, None, :] + spread[:, None, :] * eps
        if uniform_heading:
            head = jax.random.uniform(k2, (kp, num_h), self._dtype, -jnp.pi, jnp.pi)
            hyp = hyp.at[..., d + 3].set(head)
        ll = self._score(hyp.reshape(kp * num_h, dz), obs).reshape(kp, num_h)
        # (3) local statistics and the Monte Carlo evidence of each piece.
        log_ev = logsumexp(ll, axis=1) - jnp.log(num_h)
        if num_keep is not None and num_keep < kp:
            _, keep = jax.lax.top_k(
                jnp.where(jnp.isfinite(log_w), log_w + log_ev, -jnp.inf), num_keep
            )
            pred, spread, log_w, parents = pred[keep], spread[keep], log_w[keep], parents[keep]
            hyp, ll, log_ev, kp = hyp[keep], ll[keep], log_ev[keep], num_keep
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
        if uniform_heading:  # no heading prior in the search
            centre = centre.at[:, d + 3].set(seeds.reshape(-1, dz)[:, d + 3])
        u0 = (seeds.reshape(kp * m, dz) - centre) / scale
        u, j0, j1 = self._refine(u0, centre, scale, obs)
        z = centre + scale * u
        # Eq. 12: piece weight times evidence, split among the piece's seeds by exp(J).
        share = jax.nn.log_softmax(j1.reshape(kp, m), axis=1)
        cand_logw = ((log_w + log_ev)[:, None] + share).reshape(-1)
        cand_logw = jnp.where(jnp.isfinite(cand_logw), cand_logw, -jnp.inf)
        cands = (z, scale, cand_logw, jnp.repeat(parents, m, axis=0), jnp.repeat(cov, m, axis=0))
        return cands, (log_ev, j0, j1)

    def _update(
        self,
        key,
        pred: Array,
        spread: Array,
        log_w: Array,
        parents: Array,
        obs,
        num_h,
        uniform_heading: bool,
        clusters: tuple | None = None,
    ):
        """Sample, score, refine, weight (Eq. 12), merge and prune.

        ``pred``, ``spread``, ``log_w``, ``parents`` and ``num_h`` describe the predicted pieces
        (see :meth:`_candidates`); ``clusters`` optionally adds the re-seeding pieces
        ``(pred, spread, log_w, parents)`` of :attr:`MHTConfig.cluster_weight`, whose
        candidates start with zero latent velocity.

        Returns:
          (MHTState, MHTInfo).
        """
        cfg = self.config
        k1, k2 = jax.random.split(key)
        cands, (log_ev, j0, j1) = self._candidates(
            k1, pred, spread, log_w, parents, obs, num_h, cfg.seeds_per_mode, uniform_heading
        )
        if clusters is not None:
            c_cands, _ = self._candidates(
                k2,
                *clusters,
                obs,
                cfg.cluster_hypotheses,
                1,
                uniform_heading,
                cfg.cluster_refine,
            )
            d = self.latent_dim
            z_c, parent_c = c_cands[0], c_cands[3]
            c_cands = c_cands[:3] + (parent_c.at[:, :d].set(z_c[:, :d]),) + c_cands[4:]
            cands = tuple(jnp.concatenate([a, b]) for a, b in zip(cands, c_cands, strict=True))
        state = self._merge_prune(*cands)
        info = MHTInfo(log_ev, jnp.sum(state.active), j0, j1)
        return state, info

    def _refine(self, u0: Array, centre: Array, scale: Array, obs):
        """Monotone normalised gradient ascent of J(u) = log p(z|X)/T - w |u|^2 / 2 per seed."""
        cfg = self.config

        def objective(u):
            prior = 0.5 * cfg.prior_weight * jnp.sum(u * u, axis=-1)
            return self._score(centre + scale * u, obs) - prior

        def value_and_grad(u):
            val, vjp = jax.vjp(objective, u)
            (grad,) = vjp(jnp.ones_like(val))
            return val, grad

        j0, g0 = value_and_grad(u0)
        eta0 = jnp.full(u0.shape[:1], cfg.opt_step, self._dtype)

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

        u, j1, _, _ = jax.lax.fori_loop(0, cfg.opt_steps, body, (u0, j0, g0, eta0))
        return u, j0, j1

    def _merge_prune(self, z, scale, logw, parent, cov) -> MHTState:
        """Greedy merge in order of decreasing weight, prune, keep the K heaviest."""
        cfg = self.config
        c = z.shape[0]
        d = self.latent_dim
        order = jnp.argsort(-logw)

        def body(i, carry):
            keep, owner = carry
            ci = order[i]
            diff = (z[ci] - z).at[:, d + 3].set(wrap_angle(z[ci, d + 3] - z[:, d + 3]))
            dist = jnp.sqrt(jnp.sum((diff / scale) ** 2, axis=-1))  # (C,) in j's units
            close = keep & (dist < cfg.merge_radius)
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
        merged = jnp.where(merged >= best + jnp.log(cfg.prune_weight), merged, -jnp.inf)
        k = cfg.max_modes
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

    # -- prediction ---------------------------------------------------------------------------
    def _predicted(self, state: MHTState) -> MHTState:
        g = predict(self._latent_dyn, state.g, state.g_prev)
        pel = predict(self._root.pelvis, state.pelvis, state.pelvis_prev)
        head = predict(self._root.heading, state.heading[:, None], state.heading_prev[:, None])[
            :, 0
        ]
        return MHTState(
            g, state.g, pel, state.pelvis, head, state.heading, state.log_weight, state.cov
        )

    def _pack(self, g, pel, head):
        return jnp.concatenate([g, pel, head[:, None]], axis=-1)

    def _estimate(self, state: MHTState) -> TrackEstimate:
        k = jnp.argmax(state.log_weight)
        pose = latent_to_data(self.params, state.g[k])
        return TrackEstimate(pose, state.heading[k], state.pelvis[k])

    def _step_impl(self, key, state: MHTState, obs):
        p = self._predicted(state)
        pel_sd, head_sd = self._root_sd()
        c, mode = self.config.latent_scale, self.config.latent_spread
        if mode == "cluster":
            g_sd = c * self._cluster_sd(p.g)
        elif mode == "motion":
            g_sd = c * jnp.broadcast_to(self._motion_sd, p.g.shape)
        else:
            g_sd = c * jnp.sqrt(self._cluster_sd(p.g) ** 2 + self._motion_sd**2)

        def with_root_sd(g_sd):  # (K', d) latent sds -> (K', d + 4) piece sds
            k = g_sd.shape[0]
            return jnp.concatenate(
                [g_sd, jnp.broadcast_to(pel_sd, (k, 3)), jnp.broadcast_to(head_sd, (k, 1))], -1
            )

        spread = with_root_sd(g_sd)
        pred = self._pack(p.g, p.pelvis, p.heading)
        parents = self._pack(state.g, state.pelvis, state.heading)
        log_w, clusters = state.log_weight, None
        eps = self.config.cluster_weight
        if eps > 0:  # the cluster pieces of the prior (MHTConfig.cluster_weight)
            s = self.params.num_components
            b = jnp.argmax(state.log_weight)
            centres = self.params.centres

            def at_best_root(pel, head):  # every cluster centre with mode b's root
                return self._pack(
                    centres, jnp.broadcast_to(pel[b], (s, 3)), jnp.broadcast_to(head[b], (s,))
                )

            # the parents' g is a placeholder: _update gives these candidates zero velocity
            clusters = (
                at_best_root(p.pelvis, p.heading),
                with_root_sd(self._latent_sd),
                jnp.log(eps) + jnp.log(self.params.weights),
                at_best_root(state.pelvis, state.heading),
            )
            log_w = log_w + jnp.log1p(-eps)
        new, info = self._update(
            key,
            pred,
            spread,
            log_w,
            parents,
            obs,
            self.config.hypotheses_per_mode,
            False,
            clusters,
        )
        return new, self._estimate(new), info

    def _predict_impl(self, state: MHTState):
        p = self._predicted(state)
        return p, self._estimate(p)

    def _init_impl(self, key, centre: Array, obs):
        cfg = self.config
        s = self.params.num_components
        kappa = self.params.centres
        g_sd = self._latent_sd
        pel = jnp.broadcast_to(centre, (s, 3))
        spread = jnp.concatenate(
            [g_sd, jnp.full((s, 3), cfg.init_pelvis_std, self._dtype), jnp.full((s, 1), jnp.pi)],
            axis=-1,
        )
        pred = self._pack(kappa, pel, jnp.zeros((s,), self._dtype))
        log_w = jnp.log(self.params.weights)
        state, info = self._update(key, pred, spread, log_w, pred, obs, cfg.init_hypotheses, True)
        # frame 0 has no velocity: the previous state of every mode is the mode itself
        state = state._replace(g_prev=state.g, pelvis_prev=state.pelvis, heading_prev=state.heading)
        return state, info

    # -- public API ---------------------------------------------------------------------------
    def init(self, key, obs, start: TrackEstimate | None = None):
        """Frame 0: from the silhouettes (``start=None``: cluster search) or a given state."""
        cfg = self.config
        k = cfg.max_modes
        d = self.latent_dim
        if start is not None:
            post = data_to_latent(self.params, jnp.asarray(start.pose, self._dtype)[None])
            g = jnp.broadcast_to(post.mean[0], (k, d))
            pel = jnp.broadcast_to(jnp.asarray(start.pelvis, self._dtype), (k, 3))
            head = jnp.full((k,), jnp.asarray(start.heading, self._dtype))
            logw = jnp.full((k,), -jnp.inf, self._dtype).at[0].set(0.0)
            cov = jnp.broadcast_to(post.cov[0], (k, d, d))
            state = MHTState(g, g, pel, pel, head, head, logw, cov)
            if obs is None:
                return state, self._estimate(state)
            key, sub = jax.random.split(key)
            state, est, self.last_info = self._step(sub, state, obs)
            return state, est
        if obs is None:
            raise ValueError("MHT.init: frame 0 has no usable silhouette and no start state")
        centre = jnp.asarray(triangulate_silhouettes(obs, self.cameras), self._dtype)
        key, sub = jax.random.split(key)
        state, self.last_info = self._init_search(sub, centre, obs)
        est = self._estimate(state)
        for _ in range(cfg.init_refine_steps):
            key, sub = jax.random.split(key)
            state, est, self.last_info = self._step(sub, state, obs)
            state = state._replace(
                g_prev=state.g, pelvis_prev=state.pelvis, heading_prev=state.heading
            )
        return state, est

    def step(self, key, state: MHTState, obs):
        """One frame of Algorithm 2; prediction only if ``obs`` is ``None``."""
        if obs is None:
            return self._predict(state)
        state, est, self.last_info = self._step(key, state, obs)
        return state, est
