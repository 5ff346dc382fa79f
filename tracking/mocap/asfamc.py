"""Acclaim ASF/AMC reader (HDM05 cut files, CMU subject 02; LF or CRLF line endings).

ASF conventions (checked on the shipped files): ``:units length L`` means one length unit is
``1/L`` inch (HDM05 and CMU: L = 0.45, 56.444 mm). Each bone has a ``direction`` (unit vector in
the world frame of the rest pose), a ``length``, an ``axis ax ay az XYZ`` defining its local frame
``C = Rz(az) Ry(ay) Rx(ax)`` and ``dof`` (a subset of rx ry rz, in the order the AMC lists them).
AMC values per frame: ``M = Rz(rz) Ry(ry) Rx(rx)`` (degrees; absent dofs are 0);
``R_world(bone) = R_world(parent) C M C^T`` with ``R_world(root) = Rz Ry Rx`` of the root's
RX RY RZ; a bone starts where its parent ends (root children start at the root position) and
ends at ``start + R_world(bone) direction length``. The root ``order`` line gives the AMC column
order of TX TY TZ RX RY RZ. Y is up; conversion to mm and Z-up is in :mod:`gcmfa.tracking.mocap.rigs`.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap.bvh import axis_rotations
from gcmfa.tracking.mocap.text import read_text

INCH_MM = 25.4


class ASFSkeleton(NamedTuple):
    """A parsed ASF skeleton.

    Attributes:
      bone_names: (B,) bone names; index 0 is ``root``.
      parents: (B,) parent bone index, -1 for the root.
      directions: (B, 3) unit direction of each bone (world frame of the rest pose).
      lengths: (B,) bone lengths (ASF units).
      axes: (B, 3, 3) local frame C of each bone.
      dofs: (B,) tuple of dof names (e.g. ("rx", "ry", "rz")), in AMC column order.
      root_order: the root's AMC columns, e.g. ("TX", "TY", "TZ", "RX", "RY", "RZ").
      root_axis: the root's rotation order string (e.g. "XYZ").
      unit_mm: millimetres per ASF length unit.
      angle_in_degrees: whether AMC angles are degrees.
      path: the file the skeleton came from.
    """

    bone_names: tuple[str, ...]
    parents: np.ndarray
    directions: np.ndarray
    lengths: np.ndarray
    axes: np.ndarray
    dofs: tuple[tuple[str, ...], ...]
    root_order: tuple[str, ...]
    root_axis: str
    unit_mm: float
    angle_in_degrees: bool
    path: str

    def index(self, name: str) -> int:
        return self.bone_names.index(name)


class AMCMotion(NamedTuple):
    """A parsed AMC motion.

    Attributes:
      skeleton: the :class:`ASFSkeleton` it was read against.
      values: dict bone name -> (T, len(dofs)) values (degrees for angles, ASF units for TX..TZ).
      frame_time: seconds per frame (120 Hz unless the file name says ``_<fps>.amc``).
      path: the file the motion came from.
    """

    skeleton: ASFSkeleton
    values: dict
    frame_time: float
    path: str

    @property
    def num_frames(self) -> int:
        return int(self.values["root"].shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


def euler_xyz(angles_deg: np.ndarray, order: str = "XYZ") -> np.ndarray:
    """``R = R_last ... R_first`` for an Acclaim axis/order string (``XYZ`` -> Rz Ry Rx).

    Args:
      angles_deg: (..., 3) angles about X, Y, Z in degrees.
      order: the order in which the axis rotations are applied (first letter first).

    Returns:
      (..., 3, 3).
    """
    a = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    out = np.broadcast_to(np.eye(3), a.shape[:-1] + (3, 3)).copy()
    for ch in order:
        k = "XYZ".index(ch)
        out = axis_rotations(k, a[..., k]) @ out
    return out


def read_asf(path: str | os.PathLike) -> ASFSkeleton:
    """Read an Acclaim ASF skeleton file.

    Raises:
      InputError: unreadable or malformed file.
    """
    path = Path(path)
    where = str(path)
    text = read_text(path)
    lines = [ln.strip() for ln in text.replace("\r", "\n").split("\n")]
    lines = [ln for ln in lines if ln and not ln.startswith("#")]
    sections: dict[str, list[str]] = {}
    cur = None
    for ln in lines:
        if ln.startswith(":"):
            key, _, rest = ln[1:].partition(" ")
            cur = key.lower()
            sections[cur] = [rest] if rest.strip() else []
        elif cur is not None:
            sections[cur].append(ln)
    for need in ("units", "root", "bonedata", "hierarchy"):
        if need not in sections:
            raise InputError(f"{where}: no :{need} section (not an ASF file, or truncated)")
    length_unit = 1.0
    degrees = True
    for ln in sections["units"]:
        parts = ln.split()
        if len(parts) >= 2 and parts[0] == "length":
            length_unit = float(parts[1])
        if len(parts) >= 2 and parts[0] == "angle":
            degrees = parts[1].lower().startswith("deg")
    root_order = ("TX", "TY", "TZ", "RX", "RY", "RZ")
    root_axis = "XYZ"
    for ln in sections["root"]:
        parts = ln.split()
        if parts and parts[0] == "order":
            root_order = tuple(p.upper() for p in parts[1:])
        elif parts and parts[0] == "axis":
            root_axis = parts[1].upper()
    names = ["root"]
    directions = [np.zeros(3)]
    lengths = [0.0]
    axes = [np.eye(3)]
    dofs: list[tuple[str, ...]] = [root_order]
    bone: dict | None = None
    try:
        for ln in sections["bonedata"]:
            parts = ln.split()
            if parts[0] == "begin":
                bone = {"dof": ()}
            elif parts[0] == "end":
                if bone is None or "name" not in bone:
                    raise InputError(f"{where}: bone without a name in :bonedata")
                names.append(bone["name"])
                directions.append(np.asarray(bone.get("direction", [0, 0, 0]), dtype=float))
                lengths.append(float(bone.get("length", 0.0)))
                ax = bone.get("axis", ([0.0, 0.0, 0.0], "XYZ"))
                axes.append(euler_xyz(np.asarray(ax[0]), ax[1]))
                dofs.append(tuple(bone["dof"]))
                bone = None
            elif bone is not None:
                if parts[0] == "name":
                    bone["name"] = parts[1]
                elif parts[0] == "direction":
                    bone["direction"] = [float(v) for v in parts[1:4]]
                elif parts[0] == "length":
                    bone["length"] = float(parts[1])
                elif parts[0] == "axis":
                    bone["axis"] = ([float(v) for v in parts[1:4]], parts[4].upper())
                elif parts[0] == "dof":
                    bone["dof"] = tuple(p.lower() for p in parts[1:])
    except (ValueError, IndexError) as err:
        raise InputError(f"{where}: malformed :bonedata ({err})") from err
    parents = [-1] * len(names)
    for ln in sections["hierarchy"]:
        parts = ln.split()
        if parts[0] in ("begin", "end"):
            continue
        for child in parts[1:]:
            if parts[0] not in names or child not in names:
                raise InputError(f"{where}: :hierarchy names an unknown bone ({ln!r})")
            parents[names.index(child)] = names.index(parts[0])
    # order bones so that parents come first (the FK loop relies on it)
    order = []
    seen = set()

    def visit(b):
        if b in seen:
            return
        if parents[b] >= 0:
            visit(parents[b])
        seen.add(b)
        order.append(b)

    for b in range(len(names)):
        visit(b)
    remap = {old: new for new, old in enumerate(order)}
    return ASFSkeleton(
        bone_names=tuple(names[b] for b in order),
        parents=np.asarray([remap[parents[b]] if parents[b] >= 0 else -1 for b in order]),
        directions=np.asarray([directions[b] for b in order]),
        lengths=np.asarray([lengths[b] for b in order]),
        axes=np.asarray([axes[b] for b in order]),
        dofs=tuple(dofs[b] for b in order),
        root_order=root_order,
        root_axis=root_axis,
        unit_mm=INCH_MM / length_unit,
        angle_in_degrees=degrees,
        path=where,
    )


_FPS_IN_NAME = re.compile(r"_(\d+)\.amc$", re.IGNORECASE)


def read_amc(path: str | os.PathLike, skeleton: ASFSkeleton, fps: float | None = None) -> AMCMotion:
    """Read an AMC motion file against its ASF skeleton.

    Args:
      path: the ``.amc`` file.
      skeleton: the subject's :class:`ASFSkeleton`.
      fps: frame rate; default: from an HDM05-style ``_<fps>.amc`` suffix, else 120 (CMU).

    Raises:
      InputError: unreadable, truncated or malformed file, an unknown bone, a wrong number of
        values for a bone, non-finite values.
    """
    path = Path(path)
    where = str(path)
    text = read_text(path)
    if fps is None:
        m = _FPS_IN_NAME.search(path.name)
        fps = float(m.group(1)) if m and int(m.group(1)) in (30, 60, 120, 240) else 120.0
    lines = text.replace("\r", "").split("\n")
    # header: comments and ':' keywords until the first frame number
    start = 0
    while start < len(lines) and (not lines[start].strip() or lines[start].startswith(("#", ":"))):
        start += 1
    body = [ln for ln in lines[start:] if ln.strip()]
    if not body:
        raise InputError(f"{where}: no frames")
    frame_idx = [k for k, ln in enumerate(body) if ln.strip().isdigit()]
    if not frame_idx or frame_idx[0] != 0:
        raise InputError(f"{where}: expected a frame number, got {body[0][:40]!r}")
    per = frame_idx[1] - frame_idx[0] if len(frame_idx) > 1 else len(body)
    num_frames = len(frame_idx)
    if len(body) != num_frames * per or any(frame_idx[k] != k * per for k in range(num_frames)):
        # irregular: locate the first bad frame
        for k in range(num_frames):
            end = frame_idx[k + 1] if k + 1 < num_frames else len(body)
            if end - frame_idx[k] != per:
                raise InputError(
                    f"{where}: frame {body[frame_idx[k]].strip()} has {end - frame_idx[k] - 1} "
                    f"bone lines, frame 1 has {per - 1} (truncated or malformed)"
                )
    block = np.asarray(body, dtype=object).reshape(num_frames, per)[:, 1:]
    names_first = [ln.split(None, 1)[0] for ln in block[0]]
    values: dict[str, np.ndarray] = {}
    for k, name in enumerate(names_first):
        if name not in skeleton.bone_names:
            raise InputError(f"{where}: unknown joint {name!r} (not in {skeleton.path})")
        col = block[:, k]
        flat = " ".join(col).split()
        ndof = len(skeleton.dofs[skeleton.index(name)])
        if len(flat) != num_frames * (ndof + 1):
            for t, ln in enumerate(col):
                parts = ln.split()
                if parts[0] != name:
                    raise InputError(
                        f"{where}: frame {t + 1}: expected bone {name!r}, got {parts[0]!r}"
                    )
                if len(parts) != ndof + 1:
                    raise InputError(
                        f"{where}: frame {t + 1}: bone {name!r} has {len(parts) - 1} values, "
                        f"the ASF declares {ndof} dofs"
                    )
        arr = np.asarray(flat, dtype=object).reshape(num_frames, ndof + 1)
        if not np.all(arr[:, 0] == name):
            t = int(np.nonzero(arr[:, 0] != name)[0][0])
            raise InputError(f"{where}: frame {t + 1}: bone lines out of order")
        try:
            vals = arr[:, 1:].astype(np.float64)
        except ValueError as err:
            raise InputError(f"{where}: non-numeric value for bone {name!r}") from err
        if not np.all(np.isfinite(vals)):
            t = int(np.nonzero(~np.all(np.isfinite(vals), axis=1))[0][0])
            raise InputError(f"{where}: frame {t + 1} has NaN or infinite values ({name})")
        values[name] = vals
    if "root" not in values:
        raise InputError(f"{where}: no root line in the frames")
    return AMCMotion(skeleton=skeleton, values=values, frame_time=1.0 / fps, path=where)


def amc_forward_kinematics(motion: AMCMotion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ASF/AMC file's own forward kinematics (ASF units, file axes).

    Returns:
      starts (T, B, 3), ends (T, B, 3) of every bone, world rotations (T, B, 3, 3).
    """
    sk = motion.skeleton
    T, B = motion.num_frames, len(sk.bone_names)
    rot = np.zeros((T, B, 3, 3))
    start = np.zeros((T, B, 3))
    end = np.zeros((T, B, 3))
    rv = motion.values["root"]
    order = sk.root_order
    trans = np.stack([rv[:, order.index(c)] for c in ("TX", "TY", "TZ")], axis=-1)
    ang = np.stack([rv[:, order.index(c)] for c in ("RX", "RY", "RZ")], axis=-1)
    rot[:, 0] = euler_xyz(ang, sk.root_axis)
    start[:, 0] = end[:, 0] = trans
    for b in range(1, B):
        p = sk.parents[b]
        ang = np.zeros((T, 3))
        if sk.bone_names[b] in motion.values:
            v = motion.values[sk.bone_names[b]]
            for k, d in enumerate(sk.dofs[b]):
                if d in ("rx", "ry", "rz"):
                    ang[:, "xyz".index(d[1])] = v[:, k]
        m = euler_xyz(ang, "XYZ")
        c = sk.axes[b]
        rot[:, b] = rot[:, p] @ c @ m @ c.T
        start[:, b] = end[:, p]
        end[:, b] = start[:, b] + rot[:, b] @ (sk.directions[b] * sk.lengths[b])
    return start, end, rot
