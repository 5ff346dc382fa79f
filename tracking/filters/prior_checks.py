"""What a tracking prior is learned from and read back from, checked in one place.

:func:`check_training_clips` checks training clips (``gcmfa track --train`` files, mocap clips,
arrays): real, finite (T_i, D) pose clips of one D, at least one of 2 frames (the per-frame pose
change); pelvis (T_i, 3) and heading (T_i,) clips of the same lengths, finite, at least one of 3
frames (the root dynamics). :func:`check_prior_fields` checks the fields of a
:class:`~gcmfa.tracking.filters.base.TrackingPrior` (learned, about to be written, or read from
``MODEL.tracking.npz``), and :func:`root_from_header` the root dynamics of that file's header.
Every refusal is one :class:`~gcmfa.errors.InputError` naming the file (or clip) and the field.
"""

from __future__ import annotations

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.filters.dynamics import DampedVelocity, RootDynamics, root_dynamics_from_dict
from gcmfa.tracking.observe.arrays import MAX_ANGLE_RAD, MAX_WORLD_MM, check_array

ROOT_FIELDS = ("pelvis_damping", "pelvis_noise_std", "heading_damping", "heading_noise_std")


def check_training_clips(poses, pelvis=None, heading=None, sources=None) -> tuple:
    """Check training clips; returns (the non-empty pose clips, pelvis clips, heading clips) as
    float64 arrays (pelvis and heading ``None`` unless both are given)."""
    poses = list(poses)
    names = list(sources) if sources is not None else [f"training clip {i}" for i in range(len(poses))]  # fmt: skip
    if len(names) != len(poses):
        raise ValueError("check_training_clips: one source name per clip")
    dims: dict = {}
    checked, lengths = [], []
    for p, name in zip(poses, names, strict=True):
        clip_dims = {"D": dims["D"]} if "D" in dims else {}
        p = check_array(p, "pose", name, shape=("T", "D"), dims=clip_dims, bound=MAX_ANGLE_RAD)
        dims["D"] = clip_dims["D"]
        lengths.append(p.shape[0])
        if p.shape[0] > 0:
            checked.append(p)
    if not checked or dims.get("D", 0) < 1:
        raise InputError("training data: no poses")
    if max(lengths) < 2:
        raise InputError("training data: no clip has 2 frames (the per-frame pose change)")
    if pelvis is None or heading is None:
        return checked, None, None
    pelvis, heading = list(pelvis), list(heading)
    if len(pelvis) != len(poses) or len(heading) != len(poses):
        raise InputError(
            f"training data: {len(poses)} pose clips, {len(pelvis)} pelvis and "
            f"{len(heading)} heading clips"
        )
    pelvis = [check_array(a, "pelvis", name, shape=(n, 3), bound=MAX_WORLD_MM)
              for a, name, n in zip(pelvis, names, lengths, strict=True)]  # fmt: skip
    heading = [check_array(a, "heading", name, shape=(n,), bound=MAX_ANGLE_RAD)
               for a, name, n in zip(heading, names, lengths, strict=True)]  # fmt: skip
    if max(lengths) < 3:
        raise InputError("training data: no clip has 3 frames (the root dynamics)")
    return checked, pelvis, heading


def check_prior_fields(root, pose_step_std, pose_low, pose_high, poses, clip_ids, stride, *,
                       where: str) -> tuple:  # fmt: skip
    """Check the fields of a tracking prior; returns them as float64 / int64 arrays.

    The root dynamics have 3 pelvis and 1 heading coordinates, dampings in [0, 1] and finite
    positive noise; the pose arrays agree on D and N (N >= 1), are finite, ``pose_low <=
    pose_high``; clip ids are non-negative integers; ``stride`` a positive integer.
    """
    try:
        parts = [(f"root.{part}.{field}", getattr(getattr(root, part), field))
                 for part in ("pelvis", "heading") for field in ("damping", "noise_std")]  # fmt: skip
    except AttributeError:
        raise InputError(f"{where}: root dynamics missing") from None
    fixed = []
    for name, a in parts:
        size = 3 if ".pelvis." in name else 1
        if name.endswith("damping"):
            fixed.append(check_array(a, name, where, shape=(size,), low=0.0, high=1.0))
            continue
        a = check_array(a, name, where, shape=(size,), bound=MAX_WORLD_MM)
        if np.any(a <= 0):
            raise InputError(f"{where}: {name!r} must be positive")
        fixed.append(a)
    root = RootDynamics(DampedVelocity(fixed[0], fixed[1]), DampedVelocity(fixed[2], fixed[3]))
    dims: dict = {}
    step = check_array(pose_step_std, "pose_step_std", where, shape=("D",), dims=dims, low=0.0,
                       bound=MAX_ANGLE_RAD)  # fmt: skip
    low, high = (check_array(a, n, where, shape=("D",), dims=dims, bound=2 * MAX_ANGLE_RAD)
                 for a, n in ((pose_low, "pose_low"), (pose_high, "pose_high")))  # fmt: skip
    if dims["D"] < 1 or np.any(low > high):
        raise InputError(f"{where}: pose bounds empty or with pose_low > pose_high")
    poses = check_array(poses, "poses", where, shape=("N", "D"), dims=dims, bound=MAX_ANGLE_RAD)
    if dims["N"] < 1:
        raise InputError(f"{where}: 'poses' has no training pose")
    ids = check_array(clip_ids, "clip_ids", where, kind="int", shape=("N",), dims=dims, low=0)
    if isinstance(stride, bool) or not isinstance(stride, int | np.integer) or stride < 1:
        raise InputError(f"{where}: 'stride' must be a positive integer, got {stride!r}"[:300])
    return root, step, low, high, poses, ids, int(stride)


def root_from_header(root, where: str) -> RootDynamics:
    """The root dynamics of a tracking prior file's header: a JSON object of four lists of
    numbers (:data:`ROOT_FIELDS`; their sizes and ranges are :func:`check_prior_fields`')."""
    if not isinstance(root, dict) or any(
        not isinstance(root.get(f), list)
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in root[f])
        for f in ROOT_FIELDS
    ):
        raise InputError(
            f"{where}: malformed root dynamics in the header (lists of numbers {list(ROOT_FIELDS)})"
        )
    return root_dynamics_from_dict(root)
