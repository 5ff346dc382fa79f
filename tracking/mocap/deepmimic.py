"""DeepMimic humanoid motion clips (JSON) and the ``humanoid.urdf`` skeleton, with their own FK.

Motion file: ``{"Loop": ..., "Frames": [[dt, 43 values], ...]}``: ``dt | root position xyz (m,
Y up) | root quaternion | chest | neck | right hip | right knee (rad) | right ankle | right
shoulder | right elbow (rad) | left hip | left knee | left ankle | left shoulder | left elbow``;
quaternions are (w, x, y, z). Skeleton: joint origins in the parent link frame from the URDF,
multiplied by the URDF's ``globalScaling = 0.25`` (the URDF is in units of 1/4 m); knees and
elbows are revolute about the URDF axis. FK: ``R_world(child) = R_world(parent) R_local``,
``pos(child) = pos(parent) + R_world(parent) origin(child)``.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap.kinematics import axis_angle_to_matrix_np, quaternion_to_matrix
from gcmfa.tracking.mocap.text import read_text

URDF_SCALE = 0.25
# (name, parent, kind) in the order of the motion file; kind: q = quaternion (4), h = hinge (1)
JOINTS = (
    ("root", None, "q"),
    ("chest", "root", "q"),
    ("neck", "chest", "q"),
    ("right_hip", "root", "q"),
    ("right_knee", "right_hip", "h"),
    ("right_ankle", "right_knee", "q"),
    ("right_shoulder", "chest", "q"),
    ("right_elbow", "right_shoulder", "h"),
    ("left_hip", "root", "q"),
    ("left_knee", "left_hip", "h"),
    ("left_ankle", "left_knee", "q"),
    ("left_shoulder", "chest", "q"),
    ("left_elbow", "left_shoulder", "h"),
)
#: extra points (name, link, offset in URDF units): wrists are fixed joints, the head top and the
#: toe tips come from the URDF collision shapes (neck sphere top, foot box front-bottom edge)
POINTS = (
    ("right_wrist", "right_elbow", None),
    ("left_wrist", "left_elbow", None),
    ("head_top", "neck", (0.0, 0.70 + 0.41, 0.0)),
    ("right_toe", "right_ankle", (0.18 + 0.354, -0.09 - 0.11, 0.0)),
    ("left_toe", "left_ankle", (0.18 + 0.354, -0.09 - 0.11, 0.0)),
)


class DeepMimicSkeleton(NamedTuple):
    """Joint origins (m) in the parent frame, hinge axes, fixed points (m), from the URDF."""

    origins: dict
    axes: dict
    points: dict
    path: str


class DeepMimicMotion(NamedTuple):
    """A parsed DeepMimic clip.

    Attributes:
      root_pos: (T, 3) metres, Y up.
      rotations: dict joint name -> (T, 4) quaternion (w, x, y, z) or (T,) hinge angle (rad).
      frame_time: seconds per frame (the first frame's dt).
      loop: the file's ``Loop`` value.
      path: the file.
    """

    root_pos: np.ndarray
    rotations: dict
    frame_time: float
    loop: str
    path: str

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


def read_urdf(path: str | os.PathLike) -> DeepMimicSkeleton:
    """Read joint origins and axes of the DeepMimic ``humanoid.urdf`` (scaled to metres)."""
    path = Path(path)
    text = read_text(path)
    origins, axes = {}, {}
    for m in re.finditer(r'<joint name="(\w+)".*?</joint>', text, re.S):
        body = m.group(0)
        o = re.search(r'<origin[^>]*xyz\s*=\s*"([^"]+)"', body)
        if o is None:
            continue
        origins[m.group(1)] = np.array([float(v) for v in o.group(1).split()]) * URDF_SCALE
        a = re.search(r'<axis\s+xyz\s*=\s*"([^"]+)"', body)
        if a is not None:
            axes[m.group(1)] = np.array([float(v) for v in a.group(1).split()])
    missing = [name for name, _, _ in JOINTS[1:] if name not in origins]
    if missing:
        raise InputError(f"{path}: no joint {missing[0]!r} (not the DeepMimic humanoid URDF)")
    points = {}
    for name, link, off in POINTS:
        if off is None:
            if name not in origins:
                raise InputError(f"{path}: no joint {name!r}")
            points[name] = (link, origins[name])
        else:
            points[name] = (link, np.asarray(off) * URDF_SCALE)
    return DeepMimicSkeleton(origins=origins, axes=axes, points=points, path=str(path))


def read_deepmimic(path: str | os.PathLike) -> DeepMimicMotion:
    """Read a DeepMimic JSON motion clip.

    Raises:
      InputError: unreadable or malformed file, wrong number of values, non-finite values.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"{path}: not a readable DeepMimic JSON clip ({err})") from err
    frames = doc.get("Frames") if isinstance(doc, dict) else None
    if not frames:
        raise InputError(f"{path}: no 'Frames'")
    width = 1 + 3 + sum(4 if k == "q" else 1 for _, _, k in JOINTS)
    bad = [t for t, f in enumerate(frames) if not isinstance(f, list) or len(f) != width]
    if bad:
        raise InputError(f"{path}: frame {bad[0]} does not have {width} values")
    arr = np.asarray(frames, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        t = int(np.nonzero(~np.all(np.isfinite(arr), axis=1))[0][0])
        raise InputError(f"{path}: frame {t} has NaN or infinite values")
    dt = float(arr[0, 0])
    if not dt > 0:
        raise InputError(f"{path}: bad frame duration {dt}")
    rots = {}
    k = 4
    for name, _, kind in JOINTS:
        n = 4 if kind == "q" else 1
        v = arr[:, k : k + n]
        rots[name] = v if n == 4 else v[:, 0]
        k += n
    return DeepMimicMotion(
        root_pos=arr[:, 1:4],
        rotations=rots,
        frame_time=dt,
        loop=str(doc.get("Loop", "")),
        path=str(path),
    )


def deepmimic_forward_kinematics(
    motion: DeepMimicMotion, skeleton: DeepMimicSkeleton
) -> tuple[dict, dict]:
    """The clip's own FK: world positions (m, Y up) and rotations of every joint and point.

    Returns:
      positions: dict name -> (T, 3) (joints and ``POINTS``); rotations: dict joint -> (T, 3, 3).
    """
    pos, rot = {}, {}
    for name, parent, kind in JOINTS:
        v = motion.rotations[name]
        if kind == "q":
            local = quaternion_to_matrix(v)
        else:
            axis = skeleton.axes[name]
            local = axis_angle_to_matrix_np(axis / np.linalg.norm(axis), v)
        if parent is None:
            pos[name] = motion.root_pos.copy()
            rot[name] = local
        else:
            pos[name] = pos[parent] + rot[parent] @ skeleton.origins[name]
            rot[name] = rot[parent] @ local
    for name, (link, off) in skeleton.points.items():
        pos[name] = pos[link] + rot[link] @ off
    return pos, rot
