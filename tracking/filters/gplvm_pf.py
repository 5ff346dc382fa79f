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

It is implemented as the annealed particle filter of :mod:`gcmfa.tracking.filters.apf` run in the latent
space with one layer per frame (frame 0 uses the same ``init_layers`` search as the APF, from
latent points of the training poses).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.tracking.filters.apf import AnnealedParticleFilter, APFConfig
from gcmfa.tracking.filters.base import LogLikFn, TrackEstimate, TrackingPrior
from gcmfa.tracking.filters.gplvm import GPLVM, decode


@dataclass(frozen=True)
class GPLVMPFConfig:
    """Static settings of the GPLVM particle filter.

    Attributes:
      num_particles: N.
      noise_scale: latent diffusion in units of the rms one-frame latent step of training clips.
      survival_rate: alpha of the frame-0 annealing.
      temperature: T of the weights ``exp(log_lik / T)``.
      init_layers: annealing layers at frame 0 (from the silhouettes).
      dtype: float dtype.
    """

    num_particles: int = 500
    noise_scale: float = 2.0
    survival_rate: float = 0.5
    temperature: float = 1.0
    init_layers: int = 10
    dtype: str = "float32"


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


class GPLVMParticleFilter:
    """Tian et al.'s GPLVM-PF with the shared likelihood; see the module docstring.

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

        apf_cfg = replace(
            APFConfig(),
            num_particles=config.num_particles,
            num_layers=1,
            survival_rate=config.survival_rate,
            noise_scale=config.noise_scale,
            init_layers=config.init_layers,
            init_noise_scale=3.0 * config.noise_scale,
            fixed_beta=1.0 / config.temperature,
            dtype=config.dtype,
        )
        self._filter = AnnealedParticleFilter(latent_log_lik, latent_prior, cameras, apf_cfg)
        self._decode = jax.jit(lambda x: decode(model, x))
        self._latent_of = jax.jit(self._nearest_latent)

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

    def _out(self, state, est: TrackEstimate):
        return state, TrackEstimate(self._decode(est.pose), est.heading, est.pelvis)

    def init(self, key, obs, start: TrackEstimate | None = None):
        """Frame 0: from the silhouettes (``start=None``) or at the latent point nearest the start."""
        if start is not None:
            dt = jnp.dtype(self.config.dtype)
            start = TrackEstimate(
                self._latent_of(jnp.asarray(start.pose, dt)),
                jnp.asarray(start.heading, dt),
                jnp.asarray(start.pelvis, dt),
            )
        return self._out(*self._filter.init(key, obs, start))

    def step(self, key, state, obs):
        """One frame (prediction only if ``obs`` is ``None``)."""
        return self._out(*self._filter.step(key, state, obs))

    @property
    def last_info(self):
        return self._filter.last_info
