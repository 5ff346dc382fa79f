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
from gcmfa.tracking.mocap.text import check_count, check_values, number, read_text
from gcmfa.tracking.mocap.tree import parents_first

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


MAX_BONES = 1024
"""The most bones an ASF file may declare (the shipped skeletons have 31)."""
_ROOT_ORDER = ("TX", "TY", "TZ", "RX", "RY", "RZ")
_DOFS = ("rx", "ry", "rz")


def _axis_order(token: str, what: str, where: str) -> str:
    """An Acclaim axis order: X, Y and Z, each once (``XYZ``, ``ZXY``, ...)."""
    order = token.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise InputError(
            f"{where}: {what} {token[:40]!r} is not an order of X, Y and Z (each once)"
        )
    return order


def _sections(text: str, where: str) -> dict[str, list[str]]:
    """The ``:keyword`` sections of an ASF file: keyword -> its lines (comments dropped)."""
    lines = [ln.strip() for ln in text.replace("\r", "\n").split("\n")]
    sections: dict[str, list[str]] = {}
    cur = None
    for ln in lines:
        if not ln or ln.startswith("#"):
            continue
        if ln.startswith(":"):
            key, _, rest = ln[1:].partition(" ")
            cur = key.lower()
            if cur in sections:
                raise InputError(f"{where}: section :{cur[:40]} appears twice")
            sections[cur] = [rest] if rest.strip() else []
        elif cur is not None:
            sections[cur].append(ln)
    for need in ("units", "root", "bonedata", "hierarchy"):
        if need not in sections:
            raise InputError(f"{where}: no :{need} section (not an ASF file, or truncated)")
    return sections


def _units(lines: list[str], where: str) -> float:
    """The ``:units length`` L (one ASF unit is 1/L inch); only degrees for angles."""
    length_unit = 1.0
    for ln in lines:
        parts = ln.split()
        if parts[0] == "length":
            if len(parts) != 2:
                raise InputError(f"{where}: ':units {ln[:40]}': expected one number")
            length_unit = number(parts[1], ":units length", where)
            if not 1e-3 <= length_unit <= 1e3:
                raise InputError(f"{where}: :units length {length_unit:g} is not in [0.001, 1000]")
        elif parts[0] == "angle" and (len(parts) != 2 or not parts[1].lower().startswith("deg")):
            raise InputError(f"{where}: ':units {ln[:40]}' is not supported (angle deg only)")
    return length_unit


def _root(lines: list[str], where: str) -> tuple[tuple[str, ...], str]:
    """The root's AMC column ``order`` and rotation ``axis`` order."""
    root_order, root_axis = _ROOT_ORDER, "XYZ"
    for ln in lines:
        parts = ln.split()
        if parts[0] == "order":
            root_order = tuple(p.upper() for p in parts[1:])
            if sorted(root_order) != sorted(_ROOT_ORDER):
                raise InputError(
                    f"{where}: ':root {ln[:60]}': expected TX TY TZ RX RY RZ, each once"
                )
        elif parts[0] == "axis":
            if len(parts) != 2:
                raise InputError(f"{where}: ':root {ln[:40]}': expected one axis order (XYZ)")
            root_axis = _axis_order(parts[1], ":root axis", where)
    return root_order, root_axis


def _bone_field(bone: dict, parts: list[str], where: str) -> None:
    """One line of a bone's ``begin`` .. ``end`` block into ``bone`` (unknown keys ignored)."""
    key, label = parts[0], f"bone {bone.get('name', '?')!r}"
    sizes = {"name": 2, "direction": 4, "length": 2, "axis": 5}
    if key not in sizes and key != "dof":
        return  # id, bodymass, cofmass, limits and their continuation lines
    if key in bone:
        raise InputError(f"{where}: {label}: repeated {key!r}")
    if key in sizes and len(parts) != sizes[key]:
        raise InputError(f"{where}: {label}: {key!r} needs {sizes[key] - 1} value(s)")
    if key == "name":
        if len(parts[1]) > 64:
            raise InputError(f"{where}: bone name {parts[1][:40]!r}... is too long")
        bone["name"] = parts[1]
    elif key == "direction":
        d = [number(v, f"{label} direction", where) for v in parts[1:4]]
        if abs(float(np.linalg.norm(d)) - 1.0) > 0.01:
            raise InputError(
                f"{where}: {label}: direction {' '.join(parts[1:4])} is not a unit vector"
            )
        bone["direction"] = d
    elif key == "length":
        bone["length"] = number(parts[1], f"{label} length", where)
        if bone["length"] < 0:
            raise InputError(f"{where}: {label}: negative length {bone['length']:g}")
    elif key == "axis":
        angles = [number(v, f"{label} axis", where) for v in parts[1:4]]
        bone["axis"] = (angles, _axis_order(parts[4], f"{label} axis", where))
    else:
        dof = tuple(p.lower() for p in parts[1:])
        if not dof or len(set(dof)) != len(dof) or not set(dof) <= set(_DOFS):
            raise InputError(
                f"{where}: {label}: dof {' '.join(parts[1:])[:40]!r} (expected some of rx ry rz, each once)"
            )
        bone["dof"] = dof


def _bones(lines: list[str], where: str) -> list[dict]:
    """The bones of ``:bonedata``: dicts with name, direction, length, axis, dof."""
    bones: list[dict] = []
    bone: dict | None = None
    for ln in lines:
        parts = ln.split()
        if parts[0] == "begin":
            if bone is not None:
                raise InputError(f"{where}: bone {bone.get('name', '?')!r} has no 'end'")
            bone = {}
        elif parts[0] == "end":
            if bone is None:
                raise InputError(f"{where}: 'end' without 'begin' in :bonedata")
            for need in ("name", "direction", "length"):
                if need not in bone:
                    raise InputError(f"{where}: bone {bone.get('name', '?')!r} has no {need}")
            if bone["name"] == "root" or any(b["name"] == bone["name"] for b in bones):
                raise InputError(f"{where}: bone name {bone['name']!r} appears twice")
            bones.append(bone)
            check_count(len(bones) + 1, MAX_BONES, "bones", where)
            bone = None
        elif bone is None:
            raise InputError(f"{where}: {ln[:40]!r} outside a begin/end block in :bonedata")
        else:
            _bone_field(bone, parts, where)
    if bone is not None:
        raise InputError(f"{where}: bone {bone.get('name', '?')!r} has no 'end' (truncated)")
    return bones


def _hierarchy(lines: list[str], names: list[str], where: str) -> list[int]:
    """Each bone's parent index (-1 for the root): every bone but the root has exactly one."""
    index = {n: k for k, n in enumerate(names)}
    parents: list[int | None] = [-1] + [None] * (len(names) - 1)
    for ln in lines:
        parts = ln.split()
        if parts[0] in ("begin", "end"):
            continue
        for child in parts[1:]:
            if parts[0] not in index or child not in index:
                raise InputError(f"{where}: :hierarchy names an unknown bone ({ln[:60]!r})")
            c = index[child]
            if c == 0:
                raise InputError(f"{where}: cyclic :hierarchy: the root is a child of {parts[0]!r}")
            if parents[c] is not None:
                raise InputError(f"{where}: bone {child!r} has two parents in :hierarchy")
            parents[c] = index[parts[0]]
    for b, p in enumerate(parents):
        if p is None:
            raise InputError(f"{where}: bone {names[b]!r} is not in :hierarchy (no parent)")
    return parents  # type: ignore[return-value]


def read_asf(path: str | os.PathLike) -> ASFSkeleton:
    """Read an Acclaim ASF skeleton file.

    Raises:
      InputError: unreadable or malformed file: a missing or repeated section, a ``:units
        length`` that is not a number in [0.001, 1000], angles not in degrees, a root ``order``
        that is not TX TY TZ RX RY RZ in some order, an ``axis`` that is not X, Y, Z in some order,
        a bone without a name, unit direction or non-negative length, dofs other than rx ry rz,
        a repeated bone, a bone without a parent or with two, a cyclic or too deep hierarchy.
    """
    path = Path(path)
    where = str(path)
    sections = _sections(read_text(path), where)
    length_unit = _units(sections["units"], where)
    root_order, root_axis = _root(sections["root"], where)
    bones = _bones(sections["bonedata"], where)
    names = ["root"] + [b["name"] for b in bones]
    directions = [np.zeros(3)] + [np.asarray(b["direction"], dtype=float) for b in bones]
    lengths = [0.0] + [float(b["length"]) for b in bones]
    axes = [np.eye(3)]
    for b in bones:
        ax = b.get("axis", ([0.0, 0.0, 0.0], "XYZ"))
        axes.append(euler_xyz(np.asarray(ax[0]), ax[1]))
    dofs: list[tuple[str, ...]] = [root_order] + [tuple(b.get("dof", ())) for b in bones]
    parents = _hierarchy(sections["hierarchy"], names, where)
    order = parents_first(parents, names, where, "bone")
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
        angle_in_degrees=True,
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
        if lines[start].strip().upper() == ":RADIANS":
            raise InputError(f"{where}: angles in radians are not supported (:DEGREES only)")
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
                    f"{where}: frame {body[frame_idx[k]].strip()[:20]} has {end - frame_idx[k] - 1} "
                    f"bone lines, frame 1 has {per - 1} (truncated or malformed)"
                )
    block = np.asarray(body, dtype=object).reshape(num_frames, per)[:, 1:]
    names_first = [ln.split(None, 1)[0] for ln in block[0]]
    seen: set[str] = set()
    for name in names_first:
        if name in seen:
            raise InputError(f"{where}: frame 1: bone {name[:40]!r} appears twice")
        seen.add(name)
    values: dict[str, np.ndarray] = {}
    for k, name in enumerate(names_first):
        if name not in skeleton.bone_names:
            raise InputError(f"{where}: unknown joint {name[:40]!r} (not in {skeleton.path})")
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
        check_values(vals, where, name, first=1)
        values[name] = vals
    if "root" not in values:
        raise InputError(f"{where}: no root line in the frames")
    for name, dof in zip(skeleton.bone_names, skeleton.dofs, strict=True):
        if dof and name not in values:
            raise InputError(f"{where}: no line for bone {name!r} ({len(dof)} dofs in the ASF)")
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
