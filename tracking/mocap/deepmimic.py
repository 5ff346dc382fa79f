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
from gcmfa.tracking.mocap.text import MAX_ABS, check_frame_time, check_values, number, read_text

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


MAX_URDF_BYTES = 1 << 20
"""The largest ``humanoid.urdf`` read (the shipped one: 10 kB)."""
_JOINT = re.compile(r'<joint name="(\w+)"')
# bounded repetitions: the scans stay linear on any text
_ORIGIN = re.compile(r'<origin[^>]{0,200}xyz\s{0,20}=\s{0,20}"([^"]{1,200})"')
_RPY = re.compile(r'rpy\s{0,20}=\s{0,20}"([^"]{1,200})"')
_AXIS = re.compile(r'<axis\s{1,20}xyz\s{0,20}=\s{0,20}"([^"]{1,200})"')


def _joint_blocks(text: str):
    """(name, text) of every ``<joint name="...">`` .. ``</joint>`` block, in a linear scan."""
    pos = 0
    while (m := _JOINT.search(text, pos)) is not None:
        end = text.find("</joint>", m.end())
        if end < 0:
            return
        yield m.group(1), text[m.start() : end + len("</joint>")]
        pos = end + len("</joint>")


def _vector(text: str, what: str, where: str) -> np.ndarray:
    parts = text.split()
    if len(parts) != 3:
        raise InputError(f"{where}: {what} {text[:40]!r} is not three numbers")
    return np.array([number(v, what, where) for v in parts])


def read_urdf(path: str | os.PathLike) -> DeepMimicSkeleton:
    """Read joint origins and axes of the DeepMimic ``humanoid.urdf`` (scaled to metres).

    Raises:
      InputError: unreadable file, larger than :data:`MAX_URDF_BYTES`, a joint of the humanoid
        missing, an origin or axis that is not three finite numbers, a rotated joint origin (the
        FK takes joint frames parallel to their links'), a hinge without a (nonzero) axis.
    """
    path = Path(path)
    where = str(path)
    try:
        size = path.stat().st_size
    except OSError as err:
        raise InputError(f"{where}: cannot read ({err.strerror or type(err).__name__})") from None
    if size > MAX_URDF_BYTES:
        raise InputError(f"{where}: {size} bytes, too large for the DeepMimic humanoid URDF")
    text = read_text(path)
    origins, axes = {}, {}
    for name, body in _joint_blocks(text):
        o = _ORIGIN.search(body)
        if o is None:
            continue
        origins[name] = _vector(o.group(1), f"origin of joint {name!r}", where) * URDF_SCALE
        tag = body[o.start() : body.find(">", o.start())]
        rpy = _RPY.search(tag)
        if rpy is not None and np.any(_vector(rpy.group(1), f"rpy of joint {name!r}", where)):
            raise InputError(f"{where}: joint {name!r} has a rotated origin (rpy), not supported")
        a = _AXIS.search(body)
        if a is not None:
            axis = _vector(a.group(1), f"axis of joint {name!r}", where)
            norm = float(np.linalg.norm(axis))
            if not norm > 1e-6:
                raise InputError(f"{where}: joint {name!r} has a zero axis")
            axes[name] = axis / norm
    missing = [name for name, _, _ in JOINTS[1:] if name not in origins]
    if missing:
        raise InputError(f"{path}: no joint {missing[0]!r} (not the DeepMimic humanoid URDF)")
    for name, _, kind in JOINTS:
        if kind == "h" and name not in axes:
            raise InputError(f"{path}: hinge joint {name!r} has no axis")
    points = {}
    for name, link, off in POINTS:
        if off is None:
            if name not in origins:
                raise InputError(f"{path}: no joint {name!r}")
            points[name] = (link, origins[name])
        else:
            points[name] = (link, np.asarray(off) * URDF_SCALE)
    return DeepMimicSkeleton(origins=origins, axes=axes, points=points, path=str(path))


_WIDTH = 1 + 3 + sum(4 if k == "q" else 1 for _, _, k in JOINTS)


def _frames(doc, where: str) -> np.ndarray:
    """The ``Frames`` of a parsed clip as a (T, 44) array of finite, bounded numbers."""
    frames = doc.get("Frames") if isinstance(doc, dict) else None
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{where}: no 'Frames' (a list of frames)")
    for t, f in enumerate(frames):
        if not isinstance(f, list) or len(f) != _WIDTH:
            raise InputError(f"{where}: frame {t} does not have {_WIDTH} values")
        for k, v in enumerate(f):
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise InputError(f"{where}: frame {t} value {k} is {str(v)[:40]!r}, not a number")
            if isinstance(v, int) and abs(v) > MAX_ABS:
                raise InputError(f"{where}: frame {t} value {k} is an integer beyond {MAX_ABS:g}")
    arr = np.asarray(frames, dtype=np.float64)
    check_values(arr, where)
    return arr


def read_deepmimic(path: str | os.PathLike) -> DeepMimicMotion:
    """Read a DeepMimic JSON motion clip.

    Raises:
      InputError: unreadable or malformed file (not JSON, too deeply nested, no list of frames), a
        frame of the wrong width or holding something other than a number, non-finite or huge
        values, a first frame duration out of range, a zero quaternion.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as err:
        reason = str(err).splitlines()[0][:80] if str(err) else type(err).__name__
        raise InputError(f"{path}: not a readable DeepMimic JSON clip ({reason})") from None
    arr = _frames(doc, str(path))
    dt = check_frame_time(float(arr[0, 0]), f"{path}: frame 0")
    rots = {}
    k = 4
    for name, _, kind in JOINTS:
        n = 4 if kind == "q" else 1
        v = arr[:, k : k + n]
        if n == 4:
            small = np.linalg.norm(v, axis=1) < 1e-3
            if np.any(small):
                t = int(np.nonzero(small)[0][0])
                raise InputError(f"{path}: frame {t}: quaternion of {name!r} is (near) zero")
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
