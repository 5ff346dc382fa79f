"""BVH reader (CMU Daz-friendly and MotionBuilder-friendly releases by B. Hahne).

Reads the HIERARCHY (joint names, parents, OFFSETs, per-joint CHANNELS lines, End Sites) and the
MOTION block (``Frames:``, ``Frame Time:``, one line of channel values per frame) with numpy, and
gives the file's own forward kinematics (:func:`bvh_forward_kinematics`) for the tests.

BVH conventions (checked on the shipped files): a joint's local rotation is the product of its
rotation channels in the order they are listed, ``R = R_first @ R_second @ R_third`` (degrees);
``R_world(child) = R_world(parent) @ R_local(child)`` and
``pos(child) = pos(parent) + R_world(parent) @ OFFSET(child)``; the root's position channels give
its position directly. Units are the file's (cm for the Daz release, the CMU ASF unit for the
MotionBuilder release); Y is up. Conversion to mm and Z-up happens in :mod:`gcmfa.tracking.mocap.rigs`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap.text import read_text

_AXES = {"X": 0, "Y": 1, "Z": 2}


class BVHMotion(NamedTuple):
    """A parsed BVH file.

    Attributes:
      joint_names: (J,) joint names in file order (End Sites excluded).
      parents: (J,) index of each joint's parent, -1 for the root.
      offsets: (J, 3) OFFSET of each joint in its parent's frame (file units).
      end_sites: dict joint index -> (3,) OFFSET of that joint's End Site (file units).
      channels: (J,) tuple of channel-name tuples, e.g. ("Zrotation", "Xrotation", "Yrotation").
      channel_index: (J,) start column of each joint's channels in ``values``.
      values: (T, C) channel values per frame (file units, degrees).
      frame_time: seconds per frame (the file's ``Frame Time``).
      path: the file the motion came from.
    """

    joint_names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    end_sites: dict
    channels: tuple[tuple[str, ...], ...]
    channel_index: np.ndarray
    values: np.ndarray
    frame_time: float
    path: str

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        return self.joint_names.index(name)


def _parse_hierarchy(tokens: list[str], where: str):
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}
    stack: list[int] = []
    i = 0
    n = len(tokens)
    pending_end = False

    def need(k):
        if i + k > n:
            raise InputError(f"{where}: truncated HIERARCHY")

    while i < n:
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            need(2)
            if tok == "ROOT" and names:
                raise InputError(f"{where}: more than one ROOT (not supported)")
            names.append(tokens[i + 1])
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            channels.append(())
            i += 2
        elif tok == "End":
            need(2)
            pending_end = True
            i += 2
        elif tok == "{":
            stack.append(-2 if pending_end else len(names) - 1)
            i += 1
        elif tok == "}":
            if not stack:
                raise InputError(f"{where}: unbalanced braces in HIERARCHY")
            stack.pop()
            pending_end = False
            i += 1
        elif tok == "OFFSET":
            need(4)
            try:
                vec = [float(v) for v in tokens[i + 1 : i + 4]]
            except ValueError as err:
                raise InputError(f"{where}: bad OFFSET {tokens[i + 1 : i + 4]}") from err
            if pending_end:
                owner = next(j for j in reversed(stack[:-1]) if j >= 0)
                end_sites[owner] = np.asarray(vec)
            else:
                offsets[-1] = vec
            i += 4
        elif tok == "CHANNELS":
            need(2)
            try:
                k = int(tokens[i + 1])
            except ValueError as err:
                raise InputError(f"{where}: bad CHANNELS count {tokens[i + 1]!r}") from err
            need(2 + k)
            chans = tuple(tokens[i + 2 : i + 2 + k])
            for c in chans:
                if c not in {f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}:
                    raise InputError(f"{where}: unknown channel {c!r} of joint {names[-1]!r}")
            channels[-1] = chans
            i += 2 + k
        else:
            raise InputError(f"{where}: unexpected token {tok!r} in HIERARCHY")
    if stack:
        raise InputError(f"{where}: truncated HIERARCHY (unclosed braces)")
    if not names:
        raise InputError(f"{where}: no ROOT joint")
    return names, parents, offsets, channels, end_sites


def read_bvh(path: str | os.PathLike) -> BVHMotion:
    """Read a BVH file.

    Args:
      path: the ``.bvh`` file.

    Returns:
      A :class:`BVHMotion`.

    Raises:
      InputError: unreadable, truncated or malformed file, a frame with the wrong number of values,
        non-finite values.
    """
    path = Path(path)
    where = str(path)
    text = read_text(path)
    head, sep, motion = text.partition("MOTION")
    if not sep:
        raise InputError(f"{where}: no MOTION section (truncated or not a BVH file)")
    htok = head.split()
    if not htok or htok[0] != "HIERARCHY":
        raise InputError(f"{where}: does not start with HIERARCHY (not a BVH file)")
    names, parents, offsets, channels, end_sites = _parse_hierarchy(htok[1:], where)
    counts = np.array([len(c) for c in channels])
    chan_index = np.concatenate([[0], np.cumsum(counts)[:-1]])
    num_channels = int(counts.sum())

    lines = motion.splitlines()
    header: dict[str, str] = {}
    k = 0
    while k < len(lines) and len(header) < 2:
        line = lines[k].strip()
        k += 1
        if not line:
            continue
        key, _, val = line.partition(":")
        key = key.strip().lower()
        if key not in ("frames", "frame time"):
            raise InputError(f"{where}: expected 'Frames:' and 'Frame Time:', got {line[:40]!r}")
        header[key] = val.strip()
    try:
        num_frames = int(header["frames"])
        frame_time = float(header["frame time"])
    except (KeyError, ValueError) as err:
        raise InputError(f"{where}: missing or bad 'Frames:'/'Frame Time:' header") from err
    if num_frames <= 0 or not np.isfinite(frame_time) or frame_time <= 0:
        raise InputError(f"{where}: bad Frames ({num_frames}) or Frame Time ({frame_time})")
    rows = [ln for ln in lines[k:] if ln.strip()]
    if len(rows) < num_frames:
        raise InputError(f"{where}: truncated: header says {num_frames} frames, found {len(rows)}")
    rows = rows[:num_frames]
    flat = " ".join(rows).split()
    if len(flat) != num_frames * num_channels:
        for t, row in enumerate(rows):
            if len(row.split()) != num_channels:
                raise InputError(
                    f"{where}: frame {t} has {len(row.split())} values, "
                    f"the HIERARCHY declares {num_channels} channels"
                )
    try:
        values = np.array(flat, dtype=np.float64).reshape(num_frames, num_channels)
    except ValueError as err:
        raise InputError(f"{where}: non-numeric value in MOTION") from err
    if not np.all(np.isfinite(values)):
        bad = int(np.nonzero(~np.all(np.isfinite(values), axis=1))[0][0])
        raise InputError(f"{where}: frame {bad} has NaN or infinite values")
    return BVHMotion(
        joint_names=tuple(names),
        parents=np.asarray(parents, dtype=np.int64),
        offsets=np.asarray(offsets, dtype=np.float64),
        end_sites=end_sites,
        channels=tuple(channels),
        channel_index=chan_index.astype(np.int64),
        values=values,
        frame_time=frame_time,
        path=where,
    )


def axis_rotations(axis: np.ndarray | int, angles: np.ndarray) -> np.ndarray:
    """Rotation matrices about a coordinate axis (0, 1, 2 = X, Y, Z).

    Args:
      axis: 0, 1 or 2.
      angles: (...,) radians.

    Returns:
      (..., 3, 3) rotation matrices.
    """
    c, s = np.cos(angles), np.sin(angles)
    o, z = np.ones_like(angles), np.zeros_like(angles)
    if axis == 0:
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == 1:
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.stack([np.stack(r, axis=-1) for r in m], axis=-2)


def local_rotations(motion: BVHMotion) -> np.ndarray:
    """Local rotation of every joint in every frame, from its rotation channels in file order.

    Returns:
      (T, J, 3, 3).
    """
    T, J = motion.num_frames, len(motion.joint_names)
    rot = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    for j, chans in enumerate(motion.channels):
        for c, name in enumerate(chans):
            if name.endswith("rotation"):
                ang = np.deg2rad(motion.values[:, motion.channel_index[j] + c])
                rot[:, j] = rot[:, j] @ axis_rotations(_AXES[name[0]], ang)
    return rot


def bvh_forward_kinematics(motion: BVHMotion) -> tuple[np.ndarray, np.ndarray]:
    """The file's own forward kinematics.

    Returns:
      positions (T, J, 3) of every joint origin (file units, file axes) and world rotations
      (T, J, 3, 3).
    """
    local = local_rotations(motion)
    T, J = local.shape[:2]
    pos = np.zeros((T, J, 3))
    rot = np.zeros((T, J, 3, 3))
    for j in range(J):
        p = motion.parents[j]
        chans = motion.channels[j]
        if p < 0:
            base = motion.offsets[j][None, :].repeat(T, 0)
            for c, name in enumerate(chans):
                if name.endswith("position"):
                    base[:, _AXES[name[0]]] = motion.values[:, motion.channel_index[j] + c]
            pos[:, j] = base
            rot[:, j] = local[:, j]
        else:
            pos[:, j] = pos[:, p] + rot[:, p] @ motion.offsets[j]
            rot[:, j] = rot[:, p] @ local[:, j]
    return pos, rot
