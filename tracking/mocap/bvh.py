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
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap.text import check_count, check_frame_time, check_values, number, read_text
from gcmfa.tracking.mocap.tree import MAX_DEPTH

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


#: the words of the HIERARCHY grammar (never a joint name)
_KEYWORDS = {"HIERARCHY", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "{", "}", "MOTION"}
_CHANNELS = {f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}
MAX_JOINTS = 1024
"""The most joints a BVH file may declare (the shipped skeletons have 31 and 43)."""
_MOTION = re.compile(r"(?<!\S)MOTION(?!\S)")


def _parse_hierarchy(tokens: list[str], where: str):
    """The HIERARCHY grammar, iteratively (an explicit stack, no recursion)::

        ROOT name { OFFSET x y z CHANNELS n c1 .. cn  (JOINT name { ... } | End Site { OFFSET x y z })* }

    Keywords out of order, a joint outside the ROOT, an End Site outside a joint, repeated names
    or channels, position channels on a joint other than the root, non-finite or huge numbers:
    InputError naming the token.
    """
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}
    stack: list[int] = []  # the open joints
    n = len(tokens)
    i = 0

    def at(k: int, what: str) -> str:
        if k >= n:
            raise InputError(f"{where}: truncated HIERARCHY (expected {what})")
        return tokens[k]

    def expect(k: int, word: str, context: str) -> None:
        tok = at(k, word)
        if tok != word:
            raise InputError(f"{where}: expected {word!r} {context}, got {tok[:40]!r}")

    def vector(k: int, context: str) -> list[float]:
        return [number(at(k + d, f"OFFSET of {context}"), f"OFFSET of {context}", where)
                for d in range(3)]  # fmt: skip

    if not tokens or tokens[0] != "ROOT":
        got = repr(tokens[0][:40]) if tokens else "nothing"
        raise InputError(f"{where}: {got} before ROOT (expected ROOT right after HIERARCHY)")
    while i < n:
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            if tok == "ROOT" and names:
                raise InputError(f"{where}: more than one ROOT (not supported)")
            if tok == "JOINT" and not stack:
                raise InputError(f"{where}: JOINT outside the ROOT's braces")
            name = at(i + 1, f"a name after {tok}")
            if name in _KEYWORDS or len(name) > 64:
                raise InputError(f"{where}: {tok} without a name (got {name[:40]!r})")
            if name in names:
                raise InputError(f"{where}: joint name {name!r} appears twice")
            check_count(len(names) + 1, MAX_JOINTS, "joints", where)
            check_count(len(stack) + 1, MAX_DEPTH, "levels of nested joints", where)
            expect(i + 2, "{", f"after {tok} {name}")
            expect(i + 3, "OFFSET", f"first in joint {name!r}")
            offset = vector(i + 4, f"joint {name!r}")
            expect(i + 7, "CHANNELS", f"after the OFFSET of joint {name!r}")
            count = at(i + 8, f"the CHANNELS count of joint {name!r}")
            if not (count.isascii() and count.isdigit() and int(count) <= 6):
                raise InputError(f"{where}: bad CHANNELS count {count[:40]!r} of joint {name!r}")
            chans = tuple(
                at(i + 9 + c, f"the channels of joint {name!r}") for c in range(int(count))
            )
            for c in chans:
                if c not in _CHANNELS:
                    raise InputError(f"{where}: unknown channel {c[:40]!r} of joint {name!r}")
                if c.endswith("position") and stack:
                    raise InputError(
                        f"{where}: position channel {c} on joint {name!r} (only the root may have one)"
                    )
            if len(set(chans)) != len(chans):
                raise InputError(
                    f"{where}: repeated channel in {' '.join(chans)} of joint {name!r}"
                )
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append(offset)
            channels.append(chans)
            stack.append(len(names) - 1)
            i += 9 + len(chans)
        elif tok == "End":
            if not stack:
                raise InputError(
                    f"{where}: End Site outside a joint (before ROOT or after its braces)"
                )
            owner = names[stack[-1]]
            expect(i + 1, "Site", "after End")
            expect(i + 2, "{", "after End Site")
            expect(i + 3, "OFFSET", f"in the End Site of joint {owner!r}")
            vec = vector(i + 4, f"the End Site of joint {owner!r}")
            expect(i + 7, "}", f"after the OFFSET of the End Site of joint {owner!r}")
            if stack[-1] in end_sites:
                raise InputError(f"{where}: joint {owner!r} has two End Sites")
            end_sites[stack[-1]] = np.asarray(vec)
            i += 8
        elif tok == "}":
            if not stack:
                raise InputError(f"{where}: unbalanced braces in HIERARCHY")
            stack.pop()
            i += 1
            if not stack and i < n:
                raise InputError(
                    f"{where}: unexpected {tokens[i][:40]!r} after the ROOT's closing brace"
                )
        else:
            context = f"in joint {names[stack[-1]]!r}" if stack else "outside the ROOT"
            raise InputError(
                f"{where}: unexpected token {tok[:40]!r} {context} (keywords out of order?)"
            )
    if stack:
        raise InputError(f"{where}: truncated HIERARCHY (unclosed braces)")
    return names, parents, offsets, channels, end_sites


def _motion_header(lines: list[str], where: str) -> tuple[int, float, int]:
    """``Frames: N`` and ``Frame Time: t`` (either order) at the start of ``lines``.

    Returns:
      (N, t, index of the first line after the header).
    """
    header: dict[str, str] = {}
    k = 0
    while k < len(lines) and len(header) < 2:
        line = lines[k].strip()
        k += 1
        if not line:
            continue
        key, _, val = line.partition(":")
        key = key.strip().lower()
        if key not in ("frames", "frame time") or key in header:
            raise InputError(f"{where}: expected 'Frames:' and 'Frame Time:', got {line[:40]!r}")
        header[key] = val.strip()
    try:
        num_frames = int(header["frames"])
        frame_time = float(header["frame time"])
    except (KeyError, ValueError) as err:
        raise InputError(f"{where}: missing or bad 'Frames:'/'Frame Time:' header") from err
    if num_frames <= 0:
        raise InputError(f"{where}: bad Frames ({num_frames})")
    check_frame_time(frame_time, where)
    return num_frames, frame_time, k


def split_motion(text: str, where: str) -> tuple[list[str], list[str]]:
    """The HIERARCHY tokens (after the keyword) and the lines after the ``MOTION`` keyword."""
    m = _MOTION.search(text)
    if m is None:
        raise InputError(f"{where}: no MOTION section (truncated or not a BVH file)")
    htok = text[: m.start()].split()
    if not htok or htok[0] != "HIERARCHY":
        raise InputError(f"{where}: does not start with HIERARCHY (not a BVH file)")
    return htok[1:], text[m.end() :].splitlines()


def frame_header(text: str, where: str) -> tuple[int, float]:
    """(Frames, Frame Time) of a BVH text (for a cheap frame count; the frames are not read)."""
    _, lines = split_motion(text, where)
    n, ft, _ = _motion_header(lines, where)
    return n, ft


def read_bvh(path: str | os.PathLike) -> BVHMotion:
    """Read a BVH file.

    Args:
      path: the ``.bvh`` file.

    Returns:
      A :class:`BVHMotion`.

    Raises:
      InputError: unreadable, truncated or malformed file (see :func:`_parse_hierarchy`), a
        ``Frames:`` count that is not the number of frame lines, a frame with the wrong number of
        values, non-finite or huge values, a frame time out of range.
    """
    path = Path(path)
    where = str(path)
    htok, lines = split_motion(read_text(path), where)
    names, parents, offsets, channels, end_sites = _parse_hierarchy(htok, where)
    counts = np.array([len(c) for c in channels])
    chan_index = np.concatenate([[0], np.cumsum(counts)[:-1]])
    num_channels = int(counts.sum())
    if num_channels == 0:
        raise InputError(f"{where}: the HIERARCHY declares no channels")
    num_frames, frame_time, k = _motion_header(lines, where)
    rows = [ln for ln in lines[k:] if ln.strip()]
    if len(rows) != num_frames:
        what = "truncated: " if len(rows) < num_frames else ""
        raise InputError(f"{where}: {what}header says {num_frames} frames, found {len(rows)}")
    split = [row.split() for row in rows]
    for t, vals in enumerate(split):
        if len(vals) != num_channels:
            raise InputError(
                f"{where}: frame {t} has {len(vals)} values, "
                f"the HIERARCHY declares {num_channels} channels"
            )
    flat = [v for vals in split for v in vals]
    try:
        values = np.array(flat, dtype=np.float64).reshape(num_frames, num_channels)
    except ValueError as err:
        raise InputError(f"{where}: non-numeric value in MOTION") from err
    check_values(values, where)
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
