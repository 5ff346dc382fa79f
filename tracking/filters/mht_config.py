"""The multiple-hypothesis tracker's settings (with the measurements behind their defaults), its
state and diagnostics, and the latent dynamics it learns from the training mocap (Algorithm 2's
constant-velocity predictor and motion spread in the latent space, embedded by f_x->g, Eq. 6).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from gcmfa.inference.mappings import data_to_latent
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.filters.base import TrackingPrior
from gcmfa.tracking.filters.dynamics import fit_damped_velocity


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
