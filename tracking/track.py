"""Track a silhouette sequence with one of the registered trackers: the code behind ``gcmfa track``.

:func:`track_sequence` opens a sequence folder (:mod:`gcmfa.tracking.observe.sequence`), takes the
subject's skeleton from its ground truth if present (HumanEva gives each subject's body
measurements; a sequence without ground truth uses the default adult skeleton), builds the shared
likelihood (:func:`gcmfa.tracking.observe.likelihood.make_log_likelihood_fn`), preprocesses every frame
(a frame without a usable silhouette becomes ``None``: prediction only), runs the tracker named
in :mod:`gcmfa.tracking.filters.registry` and returns the estimates with their 15 HumanEva
markers (:class:`TrackedSequence`).

What the trackers need from training mocap besides the GCMFA (:class:`TrackingPrior`: root
dynamics, per-frame pose change, pose bounds, a pose subsample for the APF/GPLVM) is read from
``MODEL.tracking.npz`` next to the model. ``gcmfa track --train`` (mocap files or an ``.npz``
with ``pose`` [``pelvis``, ``heading``]) writes it; the Table 6 experiment writes it when it fits
the model. Without it, poses sampled from the fitted GCMFA itself stand in for the training poses
and the root dynamics default to undamped constant velocity (a warning says so).

Inputs are checked where they are read, each by one reader: the sequence folder by
:func:`~gcmfa.tracking.observe.sequence.open_sequence` and ``read_groundtruth``; a training
``.npz`` by :func:`load_training_clips` (readable, ``pose``, ``pelvis`` and ``heading`` together
or not at all) and its arrays by :func:`~gcmfa.tracking.filters.base.tracking_prior_from_clips`
(finite real (T, D) clips of one D, 2 frames for the pose change, 3 for the root dynamics); the
cache by :func:`~gcmfa.tracking.filters.base.load_tracking_prior`. Each refusal is one
:class:`~gcmfa.errors.InputError` naming the file.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.errors import InputError
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.filters import registry
from gcmfa.tracking.filters.base import (
    BuildContext,
    TrackEstimate,
    TrackingPrior,
    load_tracking_prior,
    run_tracker,
    save_tracking_prior,
    tracking_prior_from_clips,
)
from gcmfa.tracking.mocap.kinematics import forward_kinematics, markers_from_joints
from gcmfa.tracking.mocap.poses import load_file
from gcmfa.tracking.mocap.skeleton import POSE_DIM, Skeleton, default_skeleton, make_skeleton
from gcmfa.tracking.observe.arrays import read_npz
from gcmfa.tracking.observe.body import body_from_skeleton
from gcmfa.tracking.observe.likelihood import make_log_likelihood_fn
from gcmfa.tracking.observe.observations import load_frame
from gcmfa.tracking.observe.sequence import open_sequence, read_groundtruth


class TrackedSequence(NamedTuple):
    """A tracked sequence: the arrays of a RESULT file (``_asdict()``).

    Attributes:
      markers: (T, 15, 3) mm, the HumanEva markers of the estimates.
      pose: (T, D); pelvis: (T, 3) mm; heading: (T,) rad.
      frames: (T,) frame indices; observed: (T,) bool (False: prediction only).
      seconds_per_frame: () the median wall time per frame after the first two.
      seconds: (T,) the wall time of each frame.
      setup_seconds: () building the tracker (e.g. fitting the GPLVM).
    """

    markers: np.ndarray
    pose: np.ndarray
    pelvis: np.ndarray
    heading: np.ndarray
    frames: np.ndarray
    observed: np.ndarray
    seconds_per_frame: np.ndarray
    seconds: np.ndarray
    setup_seconds: np.ndarray


def tracking_prior_path(model_path) -> Path:
    """``MODEL.tracking.npz`` next to ``MODEL.npz``."""
    p = Path(model_path)
    return p.with_name(p.stem + ".tracking.npz")


def check_pose_dim(params: GCMFAParams, source: str = "model") -> None:
    """Refuse a model whose data dimension is not the skeleton's pose dimension."""
    if params.obs_dim != POSE_DIM:
        raise InputError(
            f"{source}: pose dimension {params.obs_dim}, but the tracker's skeleton has pose "
            f"vectors of {POSE_DIM} numbers (gcmfa.tracking.mocap.skeleton.POSE_LAYOUT); fit the model "
            "on mocap poses"
        )


def prior_from_model_samples(params: GCMFAParams, num: int = 500, seed: int = 0) -> TrackingPrior:
    """A stand-in tracking prior from ancestral samples of the fitted GCMFA (Eqs. 4-5)."""
    rng = np.random.default_rng(seed)
    p = [np.asarray(a, np.float64) for a in params]
    w, mu, lam, kappa, sig, psi = p
    s = rng.choice(len(w), size=num, p=w / w.sum())
    g = kappa[s] + np.sqrt(sig[s]) * rng.normal(size=kappa[s].shape)
    x = (
        mu[s]
        + np.einsum("nij,nj->ni", lam[s], g - kappa[s])
        + np.sqrt(psi) * rng.normal(size=(num, len(psi)))
    )
    prior = tracking_prior_from_clips([x], max_poses=num)
    # samples are independent, not a clip: take a tenth of the pose spread as per-frame change
    return prior._replace(
        pose_step_std=0.1 * x.std(axis=0) + 1e-3, clip_ids=np.arange(len(prior.poses))
    )


def load_training_clips(sources) -> tuple[list, list, list, list]:
    """Poses, pelvis and heading clips from mocap files or ``.npz`` files, with their names.

    A ``.npz`` holds ``pose`` (T, D) and optionally both ``pelvis`` (T, 3) and ``heading`` (T,)
    (one clip); one of the two alone is refused. Mocap files are read by
    :func:`gcmfa.tracking.mocap.poses.load_file` at 60 Hz. The arrays are checked by
    :func:`gcmfa.tracking.filters.base.tracking_prior_from_clips`, which names each file.

    Returns:
      (poses, pelvis, heading, names); pelvis and heading are ``None`` unless every clip has a
      root trajectory.

    Raises:
      InputError: no source, an unreadable or truncated file, a ``.npz`` without ``pose``.
    """
    sources = list(sources or [])
    if not sources:
        raise InputError("--train: no training file given")
    poses, pelvis, heading, names = [], [], [], []
    for src in sources:
        path = Path(src)
        if path.suffix.lower() == ".npz":
            arrays = read_npz(path, "training .npz")
            if "pose" not in arrays:
                raise InputError(f"{path}: expected an array 'pose' (T, D)")
            if ("pelvis" in arrays) != ("heading" in arrays):
                raise InputError(f"{path}: give both 'pelvis' (T, 3) and 'heading' (T,) or neither")
            poses.append(arrays["pose"])
            if "pelvis" in arrays:
                pelvis.append(arrays["pelvis"])
                heading.append(arrays["heading"])
        else:
            m = load_file(path)
            poses.append(m.pose)
            pelvis.append(m.pelvis)
            heading.append(m.heading)
        names.append(str(path))
    if len(pelvis) != len(poses):
        pelvis, heading = None, None
    return poses, pelvis, heading, names


def get_tracking_prior(
    model_path, params: GCMFAParams, train=None, *, write_cache: bool = True
) -> TrackingPrior:
    """The tracking prior: from ``train`` sources (and cached), the cache, or model samples.

    Args:
      write_cache: with ``train``, write ``MODEL.tracking.npz`` now (``gcmfa track`` writes it
        itself once tracking has succeeded, with :func:`write_tracking_prior`).
    """
    cache = tracking_prior_path(model_path)
    if train:
        poses, pelvis, heading, names = load_training_clips(train)
        prior = tracking_prior_from_clips(poses, pelvis, heading, sources=names)
        if prior.pose_dim != params.obs_dim:
            raise InputError(
                f"--train: poses have {prior.pose_dim} numbers, the model {params.obs_dim}"
            )
        if write_cache:
            write_tracking_prior(model_path, prior, train)
        return prior
    if cache.exists():
        prior = load_tracking_prior(cache)
        if prior.pose_dim != params.obs_dim:
            raise InputError(f"{cache}: pose dimension {prior.pose_dim}, model {params.obs_dim}")
        return prior
    warnings.warn(
        f"{cache} not found and no --train given: the APF/GPLVM training poses are sampled "
        "from the GCMFA and the root dynamics are undamped constant velocity",
        stacklevel=2,
    )
    return prior_from_model_samples(params)


def write_tracking_prior(model_path, prior: TrackingPrior, train) -> Path:
    """Cache a prior learned from ``train`` as ``MODEL.tracking.npz`` (atomic)."""
    cache = tracking_prior_path(model_path)
    save_tracking_prior(cache, prior, {"sources": [str(s) for s in train]})
    return cache


def sequence_skeleton(gt):
    """The subject's skeleton from the ground truth (``skeleton_*`` arrays) or the default."""
    if gt is not None and all(f"skeleton_{f}" in gt for f in Skeleton._fields):
        return make_skeleton(*(gt[f"skeleton_{f}"] for f in Skeleton._fields))
    return default_skeleton()


def iter_observations(seq, num_frames: int | None = None, seed: int = 0):
    """Per-frame observations of a sequence, read one frame at a time (``None`` for frames
    without a usable silhouette).

    A generator, because a frame's distance transforms take C x H x W floats (3.7 MB for three
    640 x 480 cameras): a HumanEva trial of 1200 frames held at once would take 4.4 GB.
    """
    n = seq.num_frames if num_frames is None else min(num_frames, seq.num_frames)
    for t in range(n):
        yield load_frame(seq, t, seed=seed)


def load_observations(seq, num_frames: int | None = None, seed: int = 0):
    """All per-frame observations as a list, for tracking one sequence several times."""
    return list(iter_observations(seq, num_frames, seed))


def track_sequence(
    params: GCMFAParams,
    seq_path,
    method: str,
    prior: TrackingPrior,
    *,
    model_path=None,
    seed: int = 0,
    init_from_groundtruth: bool = False,
    num_frames: int | None = None,
    num_particles: int | None = None,
    config=None,
    observations=None,
    progress: bool = False,
) -> TrackedSequence:
    """Track a sequence folder with the registered tracker ``method``.

    The sequence is opened and checked whole (:func:`gcmfa.tracking.observe.sequence.open_sequence`,
    :func:`~gcmfa.tracking.observe.sequence.read_groundtruth`) before anything is built; a frame's
    images are decoded when the tracker reaches it (a damaged one raises
    :class:`~gcmfa.errors.InputError` then).

    Args:
      seq_path: the sequence folder, or an open :class:`~gcmfa.tracking.observe.sequence.Sequence`.
      config: the tracker's config (an instance of its spec's ``config_type``; default its
        defaults); ``num_particles`` overrides the particles of a config that has them.
      observations: the sequence's observations, if already read (:func:`load_observations`).

    Returns:
      :class:`TrackedSequence`.
    """
    check_pose_dim(params, str(model_path or "model"))
    seq = open_sequence(seq_path)  # the whole folder is checked here, before any tracking work
    gt = read_groundtruth(seq)
    if init_from_groundtruth and gt is None:
        raise InputError(f"{seq.root}: --init-from-groundtruth needs groundtruth.npz")
    if num_frames is not None and num_frames < 1:
        raise InputError(f"num_frames: must be at least 1, got {num_frames}")
    skeleton = sequence_skeleton(gt)
    cameras = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), seq.cameras)
    log_lik = make_log_likelihood_fn(skeleton, cameras, body_from_skeleton(skeleton))
    obs = observations if observations is not None else iter_observations(seq, num_frames, seed)
    start = None
    if init_from_groundtruth:
        start = TrackEstimate(gt["pose"][0], gt["heading"][0], gt["pelvis"][0])
    tic = time.perf_counter()
    context = BuildContext(log_lik, params, prior, cameras, model_path)
    tracker = registry.build_tracker(method, context, config, num_particles)
    setup = time.perf_counter() - tic
    res = run_tracker(
        tracker, obs, jax.random.PRNGKey(seed), start, progress=progress and sys.stderr.isatty()
    )
    fk = jax.jit(jax.vmap(forward_kinematics, in_axes=(0, 0, 0, None)))
    joints = fk(
        jnp.asarray(res.pose, jnp.float32),
        jnp.asarray(res.heading, jnp.float32),
        jnp.asarray(res.pelvis, jnp.float32),
        skeleton,
    )
    markers = np.asarray(markers_from_joints(joints), np.float64)
    return TrackedSequence(
        markers=markers,
        pose=res.pose.astype(np.float64),
        pelvis=res.pelvis.astype(np.float64),
        heading=res.heading.astype(np.float64),
        frames=res.frames,
        observed=res.observed,
        seconds_per_frame=np.asarray(res.seconds_per_frame),
        seconds=res.seconds,
        setup_seconds=np.asarray(setup),
    )
