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

The settings, state and latent dynamics are in :mod:`gcmfa.tracking.filters.mht_config`, the
update of one frame (seeds, refinement, Eq. 12 weights, merge and prune) in
:mod:`gcmfa.tracking.filters.mht_search`.

References:
  Li, Tian, Sclaroff & Yang (2010), IJCV 87(1), Sect. 6.2, Algorithm 2, Eq. 12.
  Cham & Rehg (1999), A multiple hypothesis approach to figure tracking, CVPR.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from gcmfa.inference.mappings import data_to_latent, latent_responsibilities, latent_to_data
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.filters.base import (
    BuildContext,
    LogLikFn,
    TrackerShell,
    TrackEstimate,
    TrackingPrior,
    TrackStep,
    triangulate_silhouettes,
)
from gcmfa.tracking.filters.dynamics import DampedVelocity, as_jax, predict
from gcmfa.tracking.filters.mht_config import (
    MHTConfig,
    MHTInfo,
    MHTState,
    fit_latent_damping,
    fit_latent_motion,
)
from gcmfa.tracking.filters.mht_search import Pieces, Search, merge_prune, search_pieces


class MultipleHypothesisTracker(TrackerShell):
    """Algorithm 2 with the shared likelihood; see the module docstring. A
    :class:`~gcmfa.tracking.filters.base.Tracker` whose state is :class:`MHTState` and whose
    ``info`` is :class:`MHTInfo`.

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
        self._init_search = jax.jit(self._init_impl)
        super().__init__(jax.jit(self._predict_impl), jax.jit(self._update_impl))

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
    def _update(
        self, key, modes: Pieces, obs, search: Search, clusters: Pieces | None = None
    ) -> tuple[MHTState, MHTInfo]:
        """Sample, score, refine, weight (Eq. 12), merge and prune (:mod:`.mht_search`).

        ``modes`` are the predicted pieces, searched as ``search`` says; ``clusters`` optionally
        adds the re-seeding pieces of :attr:`MHTConfig.cluster_weight` (searched with
        ``cluster_hypotheses`` samples, one seed each, the ``cluster_refine`` heaviest), whose
        candidates start with zero latent velocity.
        """
        cfg = self.config
        k1, k2 = jax.random.split(key)
        cands, stats = search_pieces(k1, modes, obs, search, self._score, cfg)
        if clusters is not None:
            reseed = search._replace(
                hypotheses=cfg.cluster_hypotheses, seeds=1, keep=cfg.cluster_refine
            )
            found, _ = search_pieces(k2, clusters, obs, reseed, self._score, cfg)
            cands = cands.join(found.at_rest())
        state = merge_prune(cands, cfg)
        info = MHTInfo(
            stats.log_evidence, jnp.sum(state.active), stats.objective_before, stats.objective_after
        )
        return state, info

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

    def _update_impl(self, key, state: MHTState, obs):
        """One frame of Algorithm 2: predict the modes, search them and the cluster pieces."""
        p = self._predicted(state)
        pel_sd, head_sd = self._root_sd()
        cfg = self.config
        c, mode = cfg.latent_scale, cfg.latent_spread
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
        modes, clusters = Pieces(pred, spread, state.log_weight, parents), None
        eps = cfg.cluster_weight
        if eps > 0:  # the cluster pieces of the prior (MHTConfig.cluster_weight)
            s = self.params.num_components
            b = jnp.argmax(state.log_weight)
            centres = self.params.centres

            def at_best_root(pel, head):  # every cluster centre with mode b's root
                return self._pack(
                    centres, jnp.broadcast_to(pel[b], (s, 3)), jnp.broadcast_to(head[b], (s,))
                )

            # the parents' g is a placeholder: _update gives these candidates zero velocity
            clusters = Pieces(
                at_best_root(p.pelvis, p.heading),
                with_root_sd(self._latent_sd),
                jnp.log(eps) + jnp.log(self.params.weights),
                at_best_root(state.pelvis, state.heading),
            )
            modes = modes._replace(log_w=modes.log_w + jnp.log1p(-eps))
        search = Search(cfg.hypotheses_per_mode, cfg.seeds_per_mode, False)
        new, info = self._update(key, modes, obs, search, clusters)
        return new, self._estimate(new), info

    def _predict_impl(self, state: MHTState):
        """A frame without silhouettes: the constant-velocity prediction, weights unchanged."""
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
        clusters = Pieces(pred, spread, jnp.log(self.params.weights), pred)
        search = Search(cfg.init_hypotheses, cfg.seeds_per_mode, True)
        state, info = self._update(key, clusters, obs, search)
        # frame 0 has no velocity: the previous state of every mode is the mode itself
        state = state._replace(g_prev=state.g, pelvis_prev=state.pelvis, heading_prev=state.heading)
        return state, info

    # -- public API (step: TrackerShell's) ----------------------------------------------------
    def init(self, key, obs, start: TrackEstimate | None = None) -> TrackStep:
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
                return TrackStep(state, self._estimate(state), None)
            key, sub = jax.random.split(key)
            return TrackStep(*self.update(sub, state, obs))
        if obs is None:
            raise ValueError("MHT.init: frame 0 has no usable silhouette and no start state")
        centre = jnp.asarray(triangulate_silhouettes(obs, self.cameras), self._dtype)
        key, sub = jax.random.split(key)
        state, info = self._init_search(sub, centre, obs)
        est = self._estimate(state)
        for _ in range(cfg.init_refine_steps):
            key, sub = jax.random.split(key)
            state, est, info = self.update(sub, state, obs)
            state = state._replace(
                g_prev=state.g, pelvis_prev=state.pelvis, heading_prev=state.heading
            )
        return TrackStep(state, est, info)


def build(context: BuildContext, config: MHTConfig) -> MultipleHypothesisTracker:
    """The MHT of a tracking run (:mod:`gcmfa.tracking.filters.registry`)."""
    return MultipleHypothesisTracker(
        context.log_lik, context.params, context.prior, context.cameras, config
    )
