"""The annealed particle filter (Deutscher, Blake & Reid 2000) in the full pose space.

The state of a particle is the whole pose vector x (D joint angles), the heading and the pelvis
position. Every frame runs ``num_layers`` annealing layers (the paper's baseline: 5 layers x 500
particles) under one ``lax.scan``:

1. diffuse: add Gaussian noise, ``sigma_l = sigma_0 * sqrt(alpha)**l`` (Deutscher's covariance
   shrinks by the survival rate alpha per layer; PARSEC bodytrack applies the *largest* noise in
   the last layer, ``notes/tracking_anchors.md`` §1.2 and Gotcha 9: we follow Deutscher);
   poses are clipped to the training range widened by 10 % (Deutscher's joint limits);
2. weight: ``w ∝ p(z | X)^{beta_l}`` with ``beta_l`` chosen by bisection so that the particle
   survival rate ``(sum w)^2 / (N sum w^2)`` equals alpha = 0.5
   (:func:`gcmfa.tracking.filters.resampling.annealing_exponent`);
3. resample (systematic by default).

The estimate of a frame is the weighted mean of the last layer's particles (circular mean for the
heading). Between frames the particles are shifted by the constant-velocity prediction of the
root (the same learned pelvis/heading dynamics the other trackers use, Sect. 7); poses only
diffuse. ``sigma_0`` is ``noise_scale`` times the rms per-frame change of each coordinate in the
training mocap (pose) or the root dynamics' one-step noise (pelvis, heading).

Initialisation from the silhouettes (default): particles start at random training poses, uniform
headings and pelvis positions around the triangulated silhouette centre, and frame 0 is
annealed with ``init_layers`` layers of wider noise.

References:
  Deutscher, Blake & Reid (2000), Articulated body motion capture by annealed particle
  filtering, CVPR.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from gcmfa.tracking.filters.base import (
    BuildContext,
    LogLikFn,
    TrackerShell,
    TrackEstimate,
    TrackingPrior,
    TrackStep,
    circular_mean,
    triangulate_silhouettes,
)
from gcmfa.tracking.filters.dynamics import as_jax, predict
from gcmfa.tracking.filters.resampling import (
    annealing_exponent,
    get_resampler,
    normalize_log_weights,
)


@dataclass(frozen=True)
class APFConfig:
    """Static settings of the annealed particle filter.

    Attributes:
      num_particles: N per layer.
      num_layers: annealing layers per frame.
      survival_rate: alpha, the target survival rate of every layer.
      noise_scale: first-layer pose noise in units of the training rms per-frame change.
      root_noise_scale: first-layer pelvis/heading noise in units of the dynamics' noise.
      min_pelvis_sd, min_heading_sd: floors (mm, rad) of the first-layer root noise.
      init_layers: annealing layers at frame 0 when initialising from the silhouettes.
      init_noise_scale: first init layer's pose noise (units of the rms per-frame change).
      init_pelvis_std: spread (mm) of the initial pelvis particles around the silhouette centre.
      init_heading_std: first init layer's heading noise (rad).
      resampler: ``systematic``, ``stratified`` or ``multinomial``.
      fixed_beta: use this exponent in every (non-initial) layer instead of the survival-rate
        rule (``1/T``: a plain bootstrap filter with the likelihood ``p(z|X)^{1/T}``).
      dtype: float dtype of the particles.
    """

    num_particles: int = 500
    num_layers: int = 5
    survival_rate: float = 0.5
    noise_scale: float = 2.0
    root_noise_scale: float = 2.0
    min_pelvis_sd: float = 10.0
    min_heading_sd: float = 0.02
    init_layers: int = 10
    init_noise_scale: float = 6.0
    init_pelvis_std: float = 150.0
    init_heading_std: float = 0.6
    resampler: str = "systematic"
    fixed_beta: float | None = None
    dtype: str = "float32"


class Particles(NamedTuple):
    """N particles: pose (N, D), heading (N,), pelvis (N, 3)."""

    pose: Array
    heading: Array
    pelvis: Array


class APFState(NamedTuple):
    """Equally weighted particles after the last resampling, and the root estimates of the last
    two frames for the constant-velocity drift: root_now / root_prev (4,) = (pelvis, heading)."""

    particles: Particles
    root_now: Array
    root_prev: Array


class APFInfo(NamedTuple):
    """Per-layer diagnostics: betas (L,), ess (L,) before resampling, max log-likelihood (L,)."""

    betas: Array
    ess: Array
    max_log_lik: Array


def _weighted_estimate(p: Particles, log_w: Array) -> TrackEstimate:
    w = jnp.exp(log_w)
    return TrackEstimate(
        pose=jnp.einsum("n,nd->d", w, p.pose),
        heading=circular_mean(p.heading, w),
        pelvis=jnp.einsum("n,nd->d", w, p.pelvis),
    )


class AnnealedParticleFilter(TrackerShell):
    """Deutscher's APF with the shared likelihood; see the module docstring. A
    :class:`~gcmfa.tracking.filters.base.Tracker` whose ``info`` is :class:`APFInfo`.

    Args:
      log_lik: ``f(pose (H, D), heading (H,), pelvis (H, 3), obs) -> (H,)``.
      prior: the :class:`~gcmfa.tracking.filters.base.TrackingPrior` learned from training mocap.
      cameras: stacked cameras (for the silhouette-centre initialisation).
      config: :class:`APFConfig`.
    """

    def __init__(self, log_lik: LogLikFn, prior: TrackingPrior, cameras, config=APFConfig()):
        self.config = config
        self.cameras = cameras
        dt = jnp.dtype(config.dtype)
        self._dtype = dt
        self._root = as_jax(prior.root, dt)
        self._pose_std = jnp.asarray(prior.pose_step_std, dt)
        self._low = jnp.asarray(prior.pose_low, dt)
        self._high = jnp.asarray(prior.pose_high, dt)
        self._train_poses = jnp.asarray(prior.poses, dt)
        self._log_lik = log_lik
        self._resample = get_resampler(config.resampler)
        alpha = config.survival_rate
        self._layer_scales = jnp.asarray(np.sqrt(alpha) ** np.arange(config.num_layers), dt)
        self._init_scales = jnp.asarray(np.sqrt(alpha) ** np.arange(config.init_layers), dt)
        self._init_anneal = jax.jit(self._init_impl)
        super().__init__(jax.jit(self._predict_impl), jax.jit(self._update_impl))

    # -- one annealing run over layers -------------------------------------------------------
    def _anneal(
        self,
        key,
        particles: Particles,
        obs,
        scales,
        pose_std,
        pelvis_std,
        heading_std,
        adaptive=False,
    ):
        cfg = self.config
        n = cfg.num_particles

        def layer(carry, scale):
            p, key = carry
            key, k1, k2, k3, k4 = jax.random.split(key, 5)
            pose = p.pose + scale * pose_std * jax.random.normal(k1, p.pose.shape, self._dtype)
            pose = jnp.clip(pose, self._low, self._high)
            pelvis = p.pelvis + scale * pelvis_std * jax.random.normal(
                k2, p.pelvis.shape, self._dtype
            )
            heading = p.heading + scale * heading_std * jax.random.normal(
                k3, p.heading.shape, self._dtype
            )
            p = Particles(pose, heading, pelvis)
            ll = self._log_lik(pose, heading, pelvis, obs).astype(self._dtype)
            ll = jnp.where(jnp.isfinite(ll), ll, -jnp.inf)
            if cfg.fixed_beta is None or adaptive:
                beta = annealing_exponent(ll, cfg.survival_rate)
            else:
                beta = jnp.asarray(cfg.fixed_beta, self._dtype)
            log_w = normalize_log_weights(beta * ll).log_weights
            est = _weighted_estimate(p, log_w)
            ess = jnp.exp(-jax.scipy.special.logsumexp(2.0 * log_w))
            idx = self._resample(k4, jnp.exp(log_w), n)
            p = jax.tree_util.tree_map(lambda a: a[idx], p)
            return (p, key), (est, beta, ess, jnp.max(ll))

        (p, _), (ests, betas, ess, mx) = jax.lax.scan(layer, (particles, key), scales)
        est = jax.tree_util.tree_map(lambda a: a[-1], ests)
        return p, est, APFInfo(betas, ess, mx)

    def _drift(self, state: APFState) -> tuple[Particles, Array]:
        pel_now, head_now = state.root_now[:3], state.root_now[3:]
        pel_next = predict(self._root.pelvis, pel_now, state.root_prev[:3])
        head_next = predict(self._root.heading, head_now, state.root_prev[3:])
        p = state.particles
        moved = Particles(
            p.pose, p.heading + (head_next - head_now)[0], p.pelvis + (pel_next - pel_now)
        )
        return moved, jnp.concatenate([pel_next, head_next])

    def _update_impl(self, key, state: APFState, obs):
        """One frame: the root's constant-velocity drift, then the annealing layers."""
        cfg = self.config
        moved, _ = self._drift(state)
        p, est, info = self._anneal(
            key,
            moved,
            obs,
            self._layer_scales,
            cfg.noise_scale * self._pose_std,
            jnp.maximum(cfg.root_noise_scale * self._root.pelvis.noise_std, cfg.min_pelvis_sd),
            jnp.maximum(cfg.root_noise_scale * self._root.heading.noise_std[0], cfg.min_heading_sd),
        )
        root = jnp.concatenate([est.pelvis, est.heading[None]])
        return APFState(p, root, state.root_now), est, info

    def _predict_impl(self, state: APFState):
        """A frame without silhouettes: the drift alone; the estimate is the mean particle."""
        moved, root = self._drift(state)
        w = jnp.full((self.config.num_particles,), 1.0 / self.config.num_particles, self._dtype)
        est = _weighted_estimate(moved, jnp.log(w))
        return APFState(moved, root, state.root_now), est

    def _init_impl(self, key, particles: Particles, obs, heading_std):
        cfg = self.config
        p, est, info = self._anneal(
            key,
            particles,
            obs,
            self._init_scales,
            cfg.init_noise_scale * self._pose_std,
            jnp.full((3,), cfg.init_pelvis_std / 3.0, self._dtype),
            heading_std,
            adaptive=True,
        )
        root = jnp.concatenate([est.pelvis, est.heading[None]])
        return APFState(p, root, root), est, info

    # -- public API ---------------------------------------------------------------------------
    def init(self, key, obs, start: TrackEstimate | None = None) -> TrackStep:
        """Frame 0: from the silhouettes (``start=None``) or around a given state."""
        cfg = self.config
        n = cfg.num_particles
        k1, k2, k3, k4 = jax.random.split(key, 4)
        if start is None:
            centre = jnp.asarray(triangulate_silhouettes(obs, self.cameras), self._dtype)
            idx = jax.random.randint(k1, (n,), 0, self._train_poses.shape[0])
            pose = self._train_poses[idx]
            heading = jax.random.uniform(k2, (n,), self._dtype, -jnp.pi, jnp.pi)
            pelvis = centre + cfg.init_pelvis_std * jax.random.normal(k3, (n, 3), self._dtype)
            heading_std = jnp.asarray(cfg.init_heading_std, self._dtype)
        else:
            pose = jnp.broadcast_to(
                jnp.asarray(start.pose, self._dtype), (n, self._pose_std.shape[0])
            )
            heading = jnp.full((n,), jnp.asarray(start.heading, self._dtype))
            pelvis = jnp.broadcast_to(jnp.asarray(start.pelvis, self._dtype), (n, 3))
            heading_std = None
        particles = Particles(pose, heading, pelvis)
        if start is not None:  # a given state: an ordinary frame with zero velocity
            root = jnp.concatenate([pelvis[0], heading[:1]])
            state = APFState(particles, root, root)
            if obs is None:
                return TrackStep(state, TrackEstimate(pose[0], heading[0], pelvis[0]), None)
            return self.step(k4, state, obs)
        return TrackStep(*self._init_anneal(k4, particles, obs, heading_std))


def build(context: BuildContext, config: APFConfig) -> AnnealedParticleFilter:
    """The APF of a tracking run (:mod:`gcmfa.tracking.filters.registry`)."""
    return AnnealedParticleFilter(context.log_lik, context.prior, context.cameras, config)
