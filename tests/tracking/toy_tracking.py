"""A toy tracking problem with a closed-form likelihood (no images), for the filter machinery."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.inference.mappings import latent_to_data
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.filters.base import TrackEstimate, tracking_prior_from_clips


class ToyObs(NamedTuple):
    pose: jax.Array
    pelvis: jax.Array
    heading: jax.Array


POSE_SD, PELVIS_SD, HEADING_SD = 0.05, 5.0, 0.05


def toy_log_lik(pose, heading, pelvis, obs):
    """Gaussian 'likelihood' around the true state: (H,)."""
    return -0.5 * (
        jnp.sum((pose - obs.pose) ** 2, -1) / POSE_SD**2
        + jnp.sum((pelvis - obs.pelvis) ** 2, -1) / PELVIS_SD**2
        + (heading - obs.heading) ** 2 / HEADING_SD**2
    )


def toy_problem(num_frames=30, seed=0):
    """A 3-cluster GCMFA (D=6, d=2), a latent circle trajectory and a walking root."""
    rng = np.random.default_rng(seed)
    s, d, dim = 3, 2, 6
    centres = np.stack([np.cos(np.arange(s) * 2.0), np.sin(np.arange(s) * 2.0)], 1) * 2
    lam = rng.normal(size=(s, dim, d))
    mu = np.einsum("sij,sj->si", lam, centres)
    params = GCMFAParams(np.ones(s) / s, mu, lam, centres, np.full((s, d), 0.5), np.full(dim, 0.01))
    tt = np.linspace(0, 3, num_frames)
    g = np.stack([np.cos(tt) * 1.5, np.sin(tt) * 1.5], 1)
    pose = np.asarray(latent_to_data(params, jnp.asarray(g)))
    pelvis = np.stack([tt * 300, tt * 0, np.full(num_frames, 1000.0)], 1)
    pelvis = pelvis + rng.normal(size=pelvis.shape) * 3
    heading = tt * 0.2
    prior = tracking_prior_from_clips([pose], [pelvis], [heading])
    obs = [
        ToyObs(jnp.asarray(pose[t]), jnp.asarray(pelvis[t]), jnp.asarray(heading[t]))
        for t in range(num_frames)
    ]
    start = TrackEstimate(pose[0], heading[0], pelvis[0])
    return params, prior, obs, start, (pose, heading, pelvis)
