"""The GPLVM particle filter baseline (Tian, Li & Sclaroff 2005): particles in a GPLVM latent space.

Each of the ``num_particles`` (500, Sect. 7) particles is a latent point x (q = the GCMFA's d,
Sect. 7), a heading and a pelvis position. Per frame: the root moves by the same learned
constant-velocity dynamics as in the other trackers (Sect. 7: "the global translation was modeled
separately by simple linear dynamics"), x diffuses with Gaussian noise whose standard deviation is
the rms one-frame latent step of the training clips (consecutive training poses are ``stride``
frames apart, so the step is divided by ``stride``) times ``noise_scale``, the pose is decoded by
the GP mean (:func:`gcmfa.tracking.filters.gplvm.decode`) and scored by the shared likelihood, and the
particles are resampled. The weights are the likelihood ``p(z|X) = exp(log_lik / T)`` with the same
temperature T as the MHT's Eq. 12 weights (a plain bootstrap filter, as Tian et al.'s); a
survival-rate rule here (one annealing layer) would flatten a sharp likelihood and let the cloud
drift (measured on the toy problem of the tests). The estimate is the weighted mean particle,
decoded. Frame 0 (from the silhouettes) anneals with the survival-rate rule like the APF.

It is implemented as the annealed particle filter of :mod:`gcmfa.tracking.filters.apf` run in the
latent space with one layer per frame (:meth:`GPLVMPFConfig.filter_config`; frame 0 uses the same
``init_layers`` search and survival rate as the APF, from latent points of the training poses).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.tracking.filters.apf import AnnealedParticleFilter, APFConfig
from gcmfa.tracking.filters.base import (
    BuildContext,
    LogLikFn,
    TrackerShell,
    TrackEstimate,
    TrackingPrior,
    TrackStep,
)
from gcmfa.tracking.filters.gplvm import (
    GPLVM,
    decode,
    fit_gplvm,
    fit_or_load_gplvm,
    gplvm_cache_path,
)


@dataclass(frozen=True)
class GPLVMPFConfig:
    """Static settings of the GPLVM particle filter; the rest of its latent-space APF is the
    APF's own defaults (:meth:`filter_config`).

    Attributes:
      num_particles: N.
      noise_scale: latent diffusion in units of the rms one-frame latent step of training clips.
      temperature: T of the weights ``exp(log_lik / T)``.
      fit_points: the GPLVM is fitted on about this many of the stored training poses (every
        k-th, so all clips are represented), or loaded from ``MODEL.gplvm.npz`` when that matches.
      fit_iters: L-BFGS-B iterations of the GPLVM fit.
      dtype: float dtype.
    """

    num_particles: int = 500
    noise_scale: float = 2.0
    temperature: float = 1.0
    fit_points: int = 300
    fit_iters: int = 150
    dtype: str = "float32"

    def filter_config(self) -> APFConfig:
        """The APF run in the latent space: one layer per frame weighted by ``exp(log_lik / T)``
        (a bootstrap filter, ``fixed_beta = 1/T``); frame 0 anneals with the APF's survival-rate
        rule and ``init_layers`` from three times the latent noise."""
        return replace(
            APFConfig(),
            num_particles=self.num_particles,
            num_layers=1,
            noise_scale=self.noise_scale,
            init_noise_scale=3.0 * self.noise_scale,
            fixed_beta=1.0 / self.temperature,
            dtype=self.dtype,
        )


def latent_step_std(model: GPLVM, prior: TrackingPrior) -> np.ndarray:
    """rms one-frame step of the training latent points, per latent coordinate, (q,)."""
    x = np.asarray(model.latent)
    ids = np.asarray(prior.clip_ids)[: x.shape[0]]
    steps = [np.diff(x[ids == c], axis=0) for c in np.unique(ids)]
    steps = [s for s in steps if len(s)]
    if not steps:
        return np.full(x.shape[1], 0.05 * float(x.std()))
    s = np.concatenate(steps)
    return np.maximum(np.sqrt(np.mean(s**2, axis=0)) / max(prior.stride, 1), 1e-4)


class GPLVMParticleFilter(TrackerShell):
    """Tian et al.'s GPLVM-PF with the shared likelihood; see the module docstring. A
    :class:`~gcmfa.tracking.filters.base.Tracker` whose state and ``info`` are its latent APF's
    (:class:`~gcmfa.tracking.filters.apf.APFState`, :class:`~gcmfa.tracking.filters.apf.APFInfo`).

    Args:
      log_lik: ``f(pose (H, D), heading (H,), pelvis (H, 3), obs) -> (H,)``.
      model: the fitted :class:`~gcmfa.tracking.filters.gplvm.GPLVM` (q = d).
      prior: the :class:`~gcmfa.tracking.filters.base.TrackingPrior` (root dynamics, clip ids of the
        GPLVM's training points, which must be ``prior.poses[:N]``).
      cameras: stacked cameras (silhouette-centre initialisation).
      config: :class:`GPLVMPFConfig`.
    """

    def __init__(self, log_lik: LogLikFn, model: GPLVM, prior: TrackingPrior, cameras, config=None):
        config = config or GPLVMPFConfig()
        self.config = config
        self.model = model
        dt = jnp.dtype(config.dtype)
        x = np.asarray(model.latent)
        lo, hi = x.min(axis=0), x.max(axis=0)
        margin = 0.25 * (hi - lo)
        latent_prior = prior._replace(
            pose_step_std=latent_step_std(model, prior),
            pose_low=lo - margin,
            pose_high=hi + margin,
            poses=x,
        )

        def latent_log_lik(latent, heading, pelvis, obs):
            return log_lik(decode(model, latent.astype(dt)), heading, pelvis, obs)

        self._filter = AnnealedParticleFilter(
            latent_log_lik, latent_prior, cameras, config.filter_config()
        )
        self._decode = jax.jit(lambda x: decode(model, x))
        self._latent_of = jax.jit(self._nearest_latent)
        super().__init__(self._decoded(self._filter.predict), self._decoded(self._filter.update))

    def _nearest_latent(self, pose):
        """Latent point of the training pose nearest to ``pose`` (for a given start state)."""
        y = (pose - jnp.asarray(self.model.y_mean, pose.dtype)) / jnp.asarray(
            self.model.y_scale, pose.dtype
        )
        train = decode(self.model, jnp.asarray(self.model.latent, pose.dtype))
        train = (train - jnp.asarray(self.model.y_mean, pose.dtype)) / jnp.asarray(
            self.model.y_scale, pose.dtype
        )
        i = jnp.argmin(jnp.sum((train - y) ** 2, axis=-1))
        return jnp.asarray(self.model.latent, pose.dtype)[i]

    def _pose_estimate(self, est: TrackEstimate) -> TrackEstimate:
        """The latent filter's estimate with its latent point decoded to a pose (GP mean)."""
        return TrackEstimate(self._decode(est.pose), est.heading, est.pelvis)

    def _decoded(self, latent_fn):
        """A prediction or update of the latent filter, returning decoded estimates."""

        def fn(*args):
            state, est, *info = latent_fn(*args)
            return (state, self._pose_estimate(est), *info)

        return fn

    def init(self, key, obs, start: TrackEstimate | None = None) -> TrackStep:
        """Frame 0: from the silhouettes (``start=None``) or at the latent point nearest the start."""
        if start is not None:
            dt = jnp.dtype(self.config.dtype)
            start = TrackEstimate(
                self._latent_of(jnp.asarray(start.pose, dt)),
                jnp.asarray(start.heading, dt),
                jnp.asarray(start.pelvis, dt),
            )
        return TrackStep(*self._decoded(self._filter.init)(key, obs, start))


def build(context: BuildContext, config: GPLVMPFConfig) -> GPLVMParticleFilter:
    """The GPLVM-PF of a tracking run (:mod:`gcmfa.tracking.filters.registry`): the GPLVM (latent
    dimension d of the GCMFA) fitted on about ``config.fit_points`` of the stored training poses,
    or loaded from ``MODEL.gplvm.npz`` next to ``context.model_path`` when that matches."""
    prior = context.prior
    every = max(1, int(np.ceil(len(prior.poses) / config.fit_points)))  # spread over all clips
    poses = np.asarray(prior.poses)[::every]
    d = int(context.params.latent_dim)
    if context.model_path is not None:
        path = gplvm_cache_path(context.model_path)
        gp = fit_or_load_gplvm(path, poses, d, max_iter=config.fit_iters)
    else:
        gp = fit_gplvm(poses, d, max_iter=config.fit_iters)
    sub = prior._replace(
        poses=poses, clip_ids=np.asarray(prior.clip_ids)[::every], stride=prior.stride * every
    )
    return GPLVMParticleFilter(context.log_lik, gp, sub, context.cameras, config)
