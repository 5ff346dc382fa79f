"""A mocap file as pose vectors on the shared skeleton, resampling, and the heading option.

:func:`load_file` reads a ``.bvh``, ``.amc`` (with its ASF) or DeepMimic clip through the format
table (:mod:`gcmfa.tracking.mocap.formats`), converts it (:mod:`gcmfa.tracking.mocap.conversion`)
and resamples it: 120 Hz clips go to 60 Hz by keeping every second frame (:func:`resample`).
:func:`heading_into_pose` and :func:`heading_out_of_pose` move the heading into the pose vector
and back (the paper keeps the full root rotation in x).

A clip keeps at least ``MIN_FRAMES`` = 2 frames where it is used
(:data:`gcmfa.tracking.mocap.conversion.MIN_FRAMES`): the rigs refuse fewer at the native rate
(after the BVH T-pose frames and the frame window), :func:`load_file` fewer after resampling (a
120 Hz clip of 3 frames has 1 at 60 Hz). A malformed file is refused by its reader with one
:class:`~gcmfa.errors.InputError` naming the file and the problem, before any conversion.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap import formats
from gcmfa.tracking.mocap.conversion import MIN_FRAMES, Motion, rig_to_motion
from gcmfa.tracking.mocap.kinematics import (
    exp_map_continuity,
    exp_map_to_matrix_np,
    matrix_to_exp_map,
    rotation_z_np,
    swing_twist_z,
)

# re-exported: tests/tracking/test_latent_floor.py imports it from here (it lives in skeleton)
from gcmfa.tracking.mocap.skeleton import POSE_DIM  # noqa: F401


def resample(motion: Motion, target_fps: float = 60.0) -> Motion:
    """Keep every k-th frame, k = round(fps / target_fps) (>= 1): 120 Hz -> 60 Hz keeps every 2nd.

    Clips at or below the target rate are returned unchanged (no interpolation).
    """
    # capped at T + 1 (one frame either way): a tiny target rate gives no infinite step
    k = max(1, int(round(min(motion.fps / target_fps, motion.num_frames + 1.0))))
    if k == 1:
        return motion
    return motion._replace(
        pose=motion.pose[::k],
        heading=motion.heading[::k],
        pelvis=motion.pelvis[::k],
        source_markers=motion.source_markers[::k],
        fps=motion.fps / k,
    )


def check_frames(motion: Motion, where) -> Motion:
    """``motion`` if it has at least :data:`~gcmfa.tracking.mocap.conversion.MIN_FRAMES` frames
    (after resampling); InputError naming ``where`` otherwise."""
    if motion.num_frames < MIN_FRAMES:
        raise InputError(
            f"{where}: {motion.num_frames} frame(s) at {motion.fps:g} Hz; a clip needs at least "
            f"{MIN_FRAMES}"
        )
    return motion


def heading_into_pose(pose: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(T, POSE_DIM), (T,) -> (T, POSE_DIM_HEADING): the root block becomes the full root exp-map
    ``log(Rz(heading) exp([tilt, 0]))`` (continuous over frames); the rest is unchanged."""
    pose = np.asarray(pose, dtype=np.float64)
    tilt = np.concatenate([pose[:, :2], np.zeros((pose.shape[0], 1))], axis=1)
    R = rotation_z_np(heading) @ exp_map_to_matrix_np(tilt)
    root = exp_map_continuity(matrix_to_exp_map(R))
    return np.concatenate([root, pose[:, 2:]], axis=1)


def heading_out_of_pose(pose_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`heading_into_pose`: (T, POSE_DIM_HEADING) -> pose (T, POSE_DIM), heading."""
    pose_h = np.asarray(pose_h, dtype=np.float64)
    R = exp_map_to_matrix_np(pose_h[:, :3])
    heading, tilt = swing_twist_z(R)
    return np.concatenate([tilt, pose_h[:, 3:]], axis=1), np.unwrap(heading)


def load_file(path, asf=None, target_fps: float | None = 60.0, drop_first: bool = True) -> Motion:
    """Read a ``.bvh``, ``.amc`` (with ``asf``) or DeepMimic ``.txt``/``.json`` clip and convert it.

    Args:
      path: the mocap file.
      asf: the ASF skeleton file for an AMC motion (a DeepMimic clip's ``humanoid.urdf`` is
        ``$GCMFA_DEEPMIMIC_URDF``, or found in the clip's folder or the one above).
      target_fps: resample to this rate (None: keep the file's rate).
      drop_first: BVH only: drop the leading T-pose frames (``rigs.BVH_SKIP_FRAMES``).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    fmt = formats.format_of(path)
    skeleton_file = fmt.find_skeleton(path, asf)
    rig = formats.read_rig(path, skeleton_file, fmt=fmt.name, drop_first=drop_first)
    motion = rig_to_motion(rig)
    return check_frames(motion if target_fps is None else resample(motion, target_fps), path)
