"""What the trackers share: the tracker protocol and its frame shell, the estimate type, the
tracking prior, the root initialiser and the frame loop.

A tracker (MHT, APF, GPLVM-PF; see :mod:`gcmfa.tracking.filters.registry`) is a :class:`Tracker`:

- ``init(key, obs0, start=None) -> TrackStep`` for frame 0: from the silhouettes alone
  (``start=None``, the default) or from a given state (``--init-from-groundtruth``);
- ``step(key, state, obs) -> TrackStep`` for every later frame; ``obs=None`` (no usable
  silhouette in this frame) means prediction only,

where :class:`TrackStep` is ``(state, TrackEstimate, info)``: the tracker's state and diagnostics
are NamedTuples it returns (no attribute is set as a side effect), and ``info`` is ``None`` for a
prediction-only frame. The PRNG key is explicit, as in blackjax's kernels. :class:`TrackerShell`
is the ``step`` they all share: ``obs is None`` -> the tracker's jitted prediction, else its jitted
update, each one jitted call per frame over all its particles / modes / hypotheses. They all
score hypotheses with the same likelihood, ``log_lik(pose (H, D), heading (H,), pelvis (H, 3),
obs) -> (H,)`` (:func:`gcmfa.tracking.observe.likelihood.make_log_likelihood_fn`).

:class:`TrackingPrior` is what the trackers learn from the training mocap besides the GCMFA: root
dynamics (Sect. 7), the per-frame pose change (APF diffusion), pose bounds (APF joint limits) and
a subsample of training poses (APF/GPLVM initialisation, GPLVM fit). It is saved next to the model
(``MODEL.tracking.npz``).
"""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.filters.dynamics import (
    DampedVelocity,
    RootDynamics,
    default_root_dynamics,
    fit_damped_velocity,
    fit_root_dynamics,
    pose_step_std,
    root_dynamics_to_dict,
)
from gcmfa.tracking.filters.prior_checks import (
    check_prior_fields,
    check_training_clips,
    root_from_header,
)
from gcmfa.tracking.observe.arrays import check_array, read_npz

LogLikFn = Callable[[Array, Array, Array, Any], Array]
TRACKING_PRIOR_VERSION = 1


class TrackEstimate(NamedTuple):
    """The state estimate of one frame: pose (D,), heading () rad, pelvis (3,) mm."""

    pose: Array
    heading: Array
    pelvis: Array


class TrackStep(NamedTuple):
    """What a tracker returns for a frame: its state, the frame's estimate and its diagnostics
    (the tracker's info NamedTuple; ``None`` for a prediction-only frame)."""

    state: Any
    estimate: TrackEstimate
    info: Any = None


class Tracker(Protocol):
    """A tracker: frame 0 by :meth:`init`, every later frame by :meth:`step` (module docstring)."""

    def init(self, key: Array, obs0: Any, start: TrackEstimate | None = None) -> TrackStep:
        """Frame 0: from the silhouettes of ``obs0`` (``start=None``) or from ``start``."""
        ...

    def step(self, key: Array, state: Any, obs: Any | None) -> TrackStep:
        """One later frame; prediction only if ``obs`` is ``None`` (``info`` is then ``None``)."""
        ...


class TrackerShell:
    """The frame step every tracker shares: prediction only when the frame has no usable
    silhouette, else one update of the tracker's algorithm.

    Args:
      predict: ``state -> (state, TrackEstimate)``, jitted: the dynamics alone (weights kept).
      update: ``(key, state, obs) -> (state, TrackEstimate, info)``, jitted: one frame.
    """

    def __init__(self, predict, update):
        self.predict = predict
        self.update = update

    def step(self, key: Array, state: Any, obs: Any | None) -> TrackStep:
        """One frame: ``update`` with the frame's silhouettes, ``predict`` if ``obs`` is None."""
        if obs is None:
            return TrackStep(*self.predict(state), None)
        return TrackStep(*self.update(key, state, obs))


class TrackingPrior(NamedTuple):
    """What the trackers learn from training mocap (NumPy arrays).

    Attributes:
      root: :class:`~gcmfa.tracking.filters.dynamics.RootDynamics` of pelvis and heading.
      pose_step_std: (D,) rms one-frame change of each pose coordinate.
      pose_low, pose_high: (D,) bounds of the training poses (widened by 10 % of the range).
      poses: (N, D) training poses (a subsample in temporal order), for initialisation and the
        GPLVM.
      clip_ids: (N,) int, which clip each of ``poses`` comes from.
      stride: () int, frames between consecutive rows of ``poses`` within one clip.
    """

    root: RootDynamics
    pose_step_std: np.ndarray
    pose_low: np.ndarray
    pose_high: np.ndarray
    poses: np.ndarray
    clip_ids: np.ndarray
    stride: int

    @property
    def pose_dim(self) -> int:
        return int(self.pose_step_std.shape[0])


class BuildContext(NamedTuple):
    """What a tracker is built from (:func:`gcmfa.tracking.filters.registry.build_tracker`).

    Attributes:
      log_lik: the shared likelihood (module docstring).
      params: the fitted GCMFA.
      prior: the :class:`TrackingPrior`.
      cameras: stacked cameras of the sequence (silhouette-centre initialisation).
      model_path: the model file, whose folder holds caches (``MODEL.gplvm.npz``); or ``None``.
    """

    log_lik: LogLikFn
    params: GCMFAParams
    prior: TrackingPrior
    cameras: Any
    model_path: Path | None = None


def tracking_prior_from_clips(
    poses: list[np.ndarray],
    pelvis: list[np.ndarray] | None = None,
    heading: list[np.ndarray] | None = None,
    max_poses: int = 500,
    sources: list[str] | None = None,
) -> TrackingPrior:
    """Learn a :class:`TrackingPrior` from training clips.

    Args:
      poses: clips, each (T_i, D) (empty clips are skipped).
      pelvis: the clips' pelvis trajectories (T_i, 3) mm, or ``None`` (default root dynamics).
      heading: the clips' headings (T_i,) rad, or ``None``.
      max_poses: size of the stored pose subsample (every ``stride``-th frame of every clip).
      sources: the clips' names for messages (e.g. their files; default ``training clip i``).

    Returns:
      :class:`TrackingPrior`.

    Raises:
      InputError: no poses; a clip that is not a finite real (T_i, D) array, of another D than
        the others; pelvis or heading clips that are not (T_i, 3) / (T_i,) finite arrays of the
        pose clip's length; no clip of 2 frames (the pose change), or with a root no clip of 3
        frames (the root dynamics).
    """
    if not isinstance(max_poses, int) or max_poses < 1:
        raise InputError(f"training data: max_poses must be a positive integer, got {max_poses}")
    poses, pelvis, heading = check_training_clips(poses, pelvis, heading, sources)
    root = default_root_dynamics() if pelvis is None else fit_root_dynamics(pelvis, heading)
    all_poses = np.concatenate(poses)
    lo, hi = all_poses.min(axis=0), all_poses.max(axis=0)
    margin = 0.1 * (hi - lo) + 1e-3
    stride = max(1, int(np.ceil(all_poses.shape[0] / max_poses)))
    sub = [p[::stride] for p in poses]
    ids = np.concatenate([np.full(len(s), i) for i, s in enumerate(sub)])
    prior = TrackingPrior(
        root=root,
        pose_step_std=pose_step_std(poses),
        pose_low=lo - margin,
        pose_high=hi + margin,
        poses=np.concatenate(sub)[:max_poses],
        clip_ids=ids[:max_poses].astype(np.int64),
        stride=stride,
    )
    return check_tracking_prior(prior, "training data")


def check_tracking_prior(prior: TrackingPrior, where: str) -> TrackingPrior:
    """Check every field of a :class:`TrackingPrior` (read from a file, learned or about to be
    written): :func:`gcmfa.tracking.filters.prior_checks.check_prior_fields`.

    Returns:
      The prior with NumPy float64 / int64 arrays.

    Raises:
      InputError: ``where: ...`` naming the field.
    """
    return TrackingPrior(*check_prior_fields(*prior, where=where))


def save_tracking_prior(path, prior: TrackingPrior, meta: dict | None = None) -> None:
    """Write a :class:`TrackingPrior` as ``.npz`` + JSON header (atomic, no pickle).

    Raises:
      InputError: a prior :func:`load_tracking_prior` would refuse (nothing non-finite is
        written).
    """
    prior = check_tracking_prior(prior, str(path))
    header = {
        "format": "gcmfa-tracking-prior",
        "format_version": TRACKING_PRIOR_VERSION,
        "root": root_dynamics_to_dict(prior.root),
        "stride": int(prior.stride),
        **(meta or {}),
    }
    with atomic_file(path) as tmp:
        np.savez(
            tmp,
            header=np.asarray(json.dumps(header)),
            pose_step_std=prior.pose_step_std,
            pose_low=prior.pose_low,
            pose_high=prior.pose_high,
            poses=prior.poses,
            clip_ids=prior.clip_ids,
        )


def load_tracking_prior(path) -> TrackingPrior:
    """Read what :func:`save_tracking_prior` wrote, checked (:func:`check_tracking_prior`).

    Raises:
      InputError: no such file, unreadable or truncated, another format or version, a missing
        array or header field, or a value :func:`check_tracking_prior` refuses.
    """
    arrays = read_npz(path, "tracking prior file")
    if "header" not in arrays:
        raise InputError(f"{path}: not a tracking prior file (no header)")
    try:
        header = json.loads(str(check_array(arrays["header"], "header", str(path), kind="str")))
    except (ValueError, RecursionError):  # InputError, JSONDecodeError
        header = None
    if not isinstance(header, dict) or header.get("format") != "gcmfa-tracking-prior":
        raise InputError(f"{path}: not a tracking prior file")
    version = header.get("format_version")
    if isinstance(version, bool) or version != TRACKING_PRIOR_VERSION:
        raise InputError(f"{path}: tracking prior format_version {version!r}"[:300])
    missing = [k for k in ("pose_step_std", "pose_low", "pose_high", "poses", "clip_ids")
               if k not in arrays] + [k for k in ("root", "stride") if k not in header]  # fmt: skip
    if missing:
        raise InputError(f"{path}: tracking prior file without {missing}")
    root = root_from_header(header["root"], str(path))
    prior = TrackingPrior(
        root=root,
        pose_step_std=arrays["pose_step_std"],
        pose_low=arrays["pose_low"],
        pose_high=arrays["pose_high"],
        poses=arrays["poses"],
        clip_ids=arrays["clip_ids"],
        stride=header["stride"],
    )
    return check_tracking_prior(prior, str(path))


def latent_damping(trajectories: list[np.ndarray]) -> DampedVelocity:
    """Constant-velocity model of latent trajectories (all d coordinates share one damping)."""
    d = np.asarray(trajectories[0]).shape[-1]
    return fit_damped_velocity(trajectories, groups=[list(range(d))], min_noise_std=1e-4)


# ----------------------------------------------------------------------------- initial root


def triangulate_silhouettes(obs, cameras) -> np.ndarray:
    """A first guess of the body centre: the 3-D point nearest to the rays through the silhouette
    centroids of the valid cameras (least squares; lens distortion and skew are ignored).

    Args:
      obs: a :class:`gcmfa.tracking.observe.observations.FrameObservation` (samples (C, S, 2), valid (C,)).
      cameras: stacked cameras (C, ...).

    Returns:
      (3,) mm world point. With a single valid camera, the point on its ray at 4 m depth.
    """
    samples = np.asarray(obs.samples, np.float64)
    valid = np.asarray(obs.valid) > 0
    a_sum = np.zeros((3, 3))
    b_sum = np.zeros(3)
    rays = []
    for c in np.flatnonzero(valid):
        uv = samples[c].mean(axis=0)
        fc, cc = np.asarray(cameras.fc[c], float), np.asarray(cameras.cc[c], float)
        R, T = np.asarray(cameras.R[c], float), np.asarray(cameras.T[c], float)
        d_cam = np.array([(uv[0] - cc[0]) / fc[0], (uv[1] - cc[1]) / fc[1], 1.0])
        d = R.T @ d_cam
        d /= np.linalg.norm(d)
        o = -R.T @ T
        proj = np.eye(3) - np.outer(d, d)
        a_sum += proj
        b_sum += proj @ o
        rays.append((o, d))
    if not rays:
        raise InputError("frame 0: no usable silhouette to initialise from")
    if len(rays) == 1:
        o, d = rays[0]
        return o + 4000.0 * d
    return np.linalg.solve(a_sum + 1e-9 * np.eye(3), b_sum)


# ----------------------------------------------------------------------------- frame loop


class TrackResult(NamedTuple):
    """A tracked sequence (NumPy): pose (T, D), heading (T,), pelvis (T, 3), frames (T,),
    observed (T,) bool (False = prediction only), seconds_per_frame (), seconds (T,), and info:
    the tracker's diagnostics of each frame (``None`` for prediction-only frames)."""

    pose: np.ndarray
    heading: np.ndarray
    pelvis: np.ndarray
    frames: np.ndarray
    observed: np.ndarray
    seconds_per_frame: float
    seconds: np.ndarray
    info: tuple = ()


_NO_FRAME = object()  # sentinel: an empty observation stream


def run_tracker(
    tracker: Tracker,
    observations: Iterable,
    key: Array,
    start: TrackEstimate | None = None,
    progress: bool = False,
) -> TrackResult:
    """Track a sequence frame by frame (one jitted tracker call per frame).

    Args:
      tracker: a :class:`Tracker`.
      observations: per frame a ``FrameObservation`` or ``None`` (no usable silhouette); any
        iterable, consumed one frame at a time.
      key: PRNG key; frame t is given the second half of the t-th split.
      start: the frame-0 state for ``--init-from-groundtruth``; ``None``: from the silhouettes.
      progress: show a tqdm bar on stderr.

    Returns:
      :class:`TrackResult`. ``seconds_per_frame`` is the median wall time of the frames after the
      first two (which include compilation), or the mean if there are fewer than four.
    """
    frames = iter(observations)  # streamed: a long sequence is never held in memory at once
    first = next(frames, _NO_FRAME)
    if first is _NO_FRAME:
        raise InputError("sequence: no frames")
    if first is None and start is None:
        raise InputError("frame 0: no usable silhouette to initialise from")
    it = itertools.chain([first], frames)
    if progress:
        from tqdm import tqdm

        total = len(observations) if hasattr(observations, "__len__") else None
        it = tqdm(it, desc="track", leave=False, total=total)
    estimates, seconds, observed, infos = [], [], [], []
    state = None
    for t, obs in enumerate(it):
        key, sub = jax.random.split(key)
        tic = time.perf_counter()
        if t == 0:
            state, est, info = tracker.init(sub, obs, start)
        else:
            state, est, info = tracker.step(sub, state, obs)
        est = jax.tree_util.tree_map(np.asarray, jax.block_until_ready(est))
        seconds.append(time.perf_counter() - tic)
        estimates.append(est)
        observed.append(obs is not None)
        infos.append(info)
    seconds = np.asarray(seconds)
    spf = float(np.median(seconds[2:])) if len(seconds) >= 4 else float(np.mean(seconds))
    return TrackResult(
        pose=np.stack([e.pose for e in estimates]),
        heading=np.asarray([float(e.heading) for e in estimates]),
        pelvis=np.stack([e.pelvis for e in estimates]),
        frames=np.arange(len(estimates)),
        observed=np.asarray(observed),
        seconds_per_frame=spf,
        seconds=seconds,
        info=tuple(infos),
    )


def wrap_angle(a: Array) -> Array:
    """Wrap angles to [-pi, pi)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def circular_mean(angles: Array, weights: Array) -> Array:
    """Weighted circular mean of angles (N,) with normalised weights (N,) -> ()."""
    return jnp.arctan2(jnp.sum(weights * jnp.sin(angles)), jnp.sum(weights * jnp.cos(angles)))
