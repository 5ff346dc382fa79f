"""Each source's parsed motion reduced to a :class:`~gcmfa.tracking.mocap.conversion.Rig`.

A rig holds named world positions (mm) and world rotations in our axes,
``(x, y, z)_ours = (z, x, y)_source`` (Z up; :data:`P_YUP_TO_ZUP`), for every frame and for the
source's rest pose (all channels zero), the hinge axes of the elbows and knees, and a ``spec``
that says which source joints play which part of the shared tree:

* ``root``: (rotation, point) of the pelvis; ``spine`` and ``neck``: 1-3 (rotation, origin)
  links; ``thorax``: the point where the neck chain starts; ``head``: the head-top point;
* ``l_arm`` ... ``r_leg``: (upper rotation, lower rotation, root, middle, end[, toe]) points;
* ``pelvis`` and ``markers``: the points of the 15 HumanEva markers.

Frame 0 of the Hahne BVH releases (a T-pose) is dropped, and for the Daz release also the four
frames that blend out of it (``BVH_SKIP_FRAMES``).
"""

from __future__ import annotations

import os

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap import asfamc, bvh, deepmimic
from gcmfa.tracking.mocap.conversion import MIN_BONE_MM, MIN_FRAMES, Rig, unit
from gcmfa.tracking.mocap.kinematics import matrix_to_exp_map
from gcmfa.tracking.mocap.tree import check_links

#: source axes -> ours: ours = P @ source (x_ours = z_src, y_ours = x_src, z_ours = y_src)
P_YUP_TO_ZUP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: the limbs' spec keys and their hinge joints
HINGES = (("l_arm", "l_elbow"), ("r_arm", "r_elbow"), ("l_leg", "l_knee"), ("r_leg", "r_knee"))

DAZ_REQUIRED = (
    "hip", "abdomen", "chest", "neck", "head", "leftEye", "rightEye", "lShldr", "lForeArm",
    "lHand", "rShldr", "rForeArm", "rHand", "lThigh", "lShin", "lFoot", "rThigh", "rShin", "rFoot",
)  # fmt: skip
MB_REQUIRED = (
    "Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftArm", "LeftForeArm",
    "LeftHand", "RightArm", "RightForeArm", "RightHand", "LeftUpLeg", "LeftLeg", "LeftFoot",
    "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
)  # fmt: skip
#: (child, parent) links and (joint, ancestor) relations each rig relies on: the limbs are
#: two-link chains (hinge under the upper bone, end point under the hinge), the spine and neck
#: chains follow each other, shoulders hang under the chest and hips under the pelvis
DAZ_LINKS = (
    ("abdomen", "hip"), ("chest", "abdomen"), ("neck", "chest"), ("head", "neck"),
    ("leftEye", "head"), ("rightEye", "head"), ("lForeArm", "lShldr"), ("lHand", "lForeArm"),
    ("rForeArm", "rShldr"), ("rHand", "rForeArm"), ("lShin", "lThigh"), ("lFoot", "lShin"),
    ("rShin", "rThigh"), ("rFoot", "rShin"),
)  # fmt: skip
DAZ_UNDER = (("lShldr", "chest"), ("rShldr", "chest"), ("lThigh", "hip"), ("rThigh", "hip"))
MB_LINKS = (
    ("LowerBack", "Hips"), ("Spine", "LowerBack"), ("Spine1", "Spine"), ("Neck", "Spine1"),
    ("Neck1", "Neck"), ("Head", "Neck1"), ("LeftForeArm", "LeftArm"),
    ("LeftHand", "LeftForeArm"), ("RightForeArm", "RightArm"), ("RightHand", "RightForeArm"),
    ("LeftLeg", "LeftUpLeg"), ("LeftFoot", "LeftLeg"), ("LeftToeBase", "LeftFoot"),
    ("RightLeg", "RightUpLeg"), ("RightFoot", "RightLeg"), ("RightToeBase", "RightFoot"),
)  # fmt: skip
MB_UNDER = (
    ("LeftArm", "Spine1"), ("RightArm", "Spine1"), ("LeftUpLeg", "Hips"), ("RightUpLeg", "Hips"),
)  # fmt: skip
#: the End Sites each BVH rig uses (Daz: the toes; MotionBuilder: the head top)
BVH_END_SITES = {"bvh_daz": ("lFoot", "rFoot"), "bvh_mb": ("Head",)}
#: leading frames dropped: frame 0 of both Hahne releases is a T-pose; in the Daz release
#: frames 1-4 blend out of it (joint angles step 0.2-0.7 rad per frame at 120 Hz, against at
#: most 0.2 afterwards, in all 43 clips), so the Daz clips start at frame 5.
BVH_SKIP_FRAMES = {"bvh_daz": 5, "bvh_mb": 1}
BVH_DAZ_MM = 10.0  # Daz release: centimetres
#: hinge axes of the Daz skeleton (source axes, flexion positive)
DAZ_HINGE_AXES = {
    "l_elbow": (-0.120, -0.858, 0.500),
    "r_elbow": (-0.120, 0.858, -0.500),
    "l_knee": (1.0, 0.0, 0.0),
    "r_knee": (1.0, 0.0, 0.0),
}
BVH_MB_MM = asfamc.INCH_MM / 0.45  # MotionBuilder release: the CMU ASF unit
ASF_REQUIRED = (
    "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head", "lclavicle",
    "lhumerus", "lradius", "rclavicle", "rhumerus", "rradius", "lhipjoint", "lfemur", "ltibia",
    "lfoot", "rhipjoint", "rfemur", "rtibia", "rfoot",
)  # fmt: skip
ASF_LINKS = (
    ("lowerback", "root"), ("upperback", "lowerback"), ("thorax", "upperback"),
    ("lowerneck", "thorax"), ("upperneck", "lowerneck"), ("head", "upperneck"),
    ("lradius", "lhumerus"), ("rradius", "rhumerus"), ("ltibia", "lfemur"), ("rtibia", "rfemur"),
    ("lfoot", "ltibia"), ("rfoot", "rtibia"),
)  # fmt: skip
ASF_UNDER = (("lhumerus", "thorax"), ("rhumerus", "thorax"), ("lfemur", "root"), ("rfemur", "root"))
DEEPMIMIC_MM = 1000.0  # metres


def _rotations(R: np.ndarray) -> np.ndarray:
    """Source-axes rotations -> ours."""
    return P_YUP_TO_ZUP @ R @ P_YUP_TO_ZUP.T


def _points(p: np.ndarray, scale: float) -> np.ndarray:
    """Source-axes points (file units) -> ours (mm)."""
    return (np.asarray(p) * scale) @ P_YUP_TO_ZUP.T


def _hinge_axis_from_data(L: np.ndarray) -> np.ndarray:
    """Principal axis of the exp-maps of (T, 3, 3) local rotations; sign: mean angle >= 0."""
    r = matrix_to_exp_map(L)
    _, _, vt = np.linalg.svd(r, full_matrices=False)
    a = vt[0]
    if np.mean(r @ a) < 0:
        a = -a
    return a


def _windowed(frames: slice) -> str:
    return "" if frames == slice(None) else f", window {frames.start}:{frames.stop}"


def _check_frames(n: int, where: str, how: str) -> None:
    """At least :data:`~gcmfa.tracking.mocap.conversion.MIN_FRAMES` frames kept."""
    if n < MIN_FRAMES:
        raise InputError(
            f"{where}: {n} usable frame{'s' if n != 1 else ''} ({how}); a clip needs at least "
            f"{MIN_FRAMES}"
        )


def _check_geometry(points, rots, rest, hinge_axes, spec, where) -> None:
    """Finite points and rotations, and limbs whose hinge angle is defined: both bones at least
    :data:`~gcmfa.tracking.mocap.conversion.MIN_BONE_MM` long, not along a unit hinge axis."""
    for kind, table in (("point", points), ("rotation", rots), ("rest point", rest)):
        for k, v in table.items():
            if not np.all(np.isfinite(v)):
                raise InputError(f"{where}: non-finite {kind} {k!r} (degenerate skeleton)")
    for key, mid in HINGES:
        a, b, c = (rest[n] for n in spec[key][2:5])
        axis = np.asarray(hinge_axes[mid], dtype=np.float64)
        if not abs(float(np.linalg.norm(axis)) - 1.0) < 1e-6:
            raise InputError(f"{where}: the {mid} hinge axis is not a unit vector")
        o1, o2 = b - a, c - b
        n1, n2 = float(np.linalg.norm(o1)), float(np.linalg.norm(o2))
        for bone, length in ((spec[key][2:4], n1), (spec[key][3:5], n2)):
            if not length >= MIN_BONE_MM:
                raise InputError(
                    f"{where}: {key} bone {bone[0]!r} -> {bone[1]!r} is {length:.3g} mm long "
                    f"(at least {MIN_BONE_MM:g} mm; a zero-length limb)"
                )
        alpha = (o1 @ axis) * (o2 @ axis)
        rho = np.hypot(o1 @ o2 - alpha, o1 @ np.cross(axis, o2))
        if not rho > 1e-3 * n1 * n2:
            raise InputError(f"{where}: {key} bones lie along the {mid} hinge axis (degenerate)")


def _rig(points, rots, rest_points, hinge_axes, spec, fps, source, name, where) -> Rig:
    """The :class:`Rig`, with the markers' points added to ``spec`` (its geometry checked; the
    messages name ``where``, the file the skeleton came from)."""
    _check_geometry(points, rots, rest_points, hinge_axes, spec, where)
    markers = {"thorax": spec["thorax"], "pelvis": spec["pelvis"], "head": spec["head"]}
    for key, parts in (("l_arm", ("l_shoulder", "l_elbow", "l_wrist")),
                       ("r_arm", ("r_shoulder", "r_elbow", "r_wrist")),
                       ("l_leg", ("l_hip", "l_knee", "l_ankle")),
                       ("r_leg", ("r_hip", "r_knee", "r_ankle"))):  # fmt: skip
        markers.update(zip(parts, spec[key][2:5], strict=True))
    return Rig(points, rots, rest_points, hinge_axes, {**spec, "markers": markers}, fps, source,
               name)  # fmt: skip


# --- BVH ------------------------------------------------------------------------------------
DAZ_SPEC = {
    "root": ("hip", "hip"),
    "spine": (("abdomen", "abdomen"), ("chest", "chest")),
    "thorax": "neck",
    "neck": (("neck", "neck"), ("head", "head")),
    "head": "eyes",
    "l_arm": ("lShldr", "lForeArm", "lShldr", "lForeArm", "lHand"),
    "r_arm": ("rShldr", "rForeArm", "rShldr", "rForeArm", "rHand"),
    "l_leg": ("lThigh", "lShin", "lThigh", "lShin", "lFoot", "lFoot_end"),
    "r_leg": ("rThigh", "rShin", "rThigh", "rShin", "rFoot", "rFoot_end"),
    "pelvis": "hip",
}
MB_SPEC = {
    "root": ("Hips", "Hips"),
    "spine": (("LowerBack", "LowerBack"), ("Spine", "Spine"), ("Spine1", "Spine1")),
    "thorax": "Neck",
    "neck": (("Neck", "Neck"), ("Neck1", "Neck1"), ("Head", "Head")),
    "head": "Head_end",
    "l_arm": ("LeftArm", "LeftForeArm", "LeftArm", "LeftForeArm", "LeftHand"),
    "r_arm": ("RightArm", "RightForeArm", "RightArm", "RightForeArm", "RightHand"),
    "l_leg": ("LeftUpLeg", "LeftLeg", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"),
    "r_leg": ("RightUpLeg", "RightLeg", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"),
    "pelvis": "Hips",
}


def bvh_kind(motion: bvh.BVHMotion) -> str:
    """``bvh_daz`` or ``bvh_mb`` from the joint names; InputError for other skeletons."""
    names = set(motion.joint_names)
    if "abdomen" in names:
        need, kind = DAZ_REQUIRED, "bvh_daz"
    elif "LowerBack" in names:
        need, kind = MB_REQUIRED, "bvh_mb"
    else:
        raise InputError(
            f"{motion.path}: unknown joint names (root {motion.joint_names[0]!r}); "
            "expected the CMU Daz-friendly (hip, abdomen, ...) or MotionBuilder-friendly "
            "(Hips, LowerBack, ...) skeleton"
        )
    missing = [n for n in need if n not in names]
    if missing:
        raise InputError(f"{motion.path}: missing joint {missing[0]!r} of the {kind} skeleton")
    links, under = (DAZ_LINKS, DAZ_UNDER) if kind == "bvh_daz" else (MB_LINKS, MB_UNDER)
    check_links(motion.joint_names, motion.parents, links, under, motion.path, kind)
    for joint in BVH_END_SITES[kind]:
        if motion.index(joint) not in motion.end_sites:
            raise InputError(
                f"{motion.path}: joint {joint!r} has no End Site (the {kind} rig uses it)"
            )
    return kind


def _bvh_points(motion, values, scale):
    m = motion._replace(values=values)
    pos, rot = bvh.bvh_forward_kinematics(m)
    pts = {n: _points(pos[:, i], scale) for i, n in enumerate(motion.joint_names)}
    rts = {n: _rotations(rot[:, i]) for i, n in enumerate(motion.joint_names)}
    for j, off in motion.end_sites.items():
        name = motion.joint_names[j] + "_end"
        pts[name] = _points(pos[:, j] + rot[:, j] @ off, scale)
    if "leftEye" in pts:
        pts["eyes"] = 0.5 * (pts["leftEye"] + pts["rightEye"])
    return pts, rts


def rig_from_bvh(
    motion: bvh.BVHMotion, name: str | None = None, drop_first: bool = True, frames=slice(None)
) -> Rig:
    """Reduce a CMU Daz or MotionBuilder BVH motion to a :class:`Rig`.

    Args:
      motion: the parsed file.
      name: clip name (default: the file name).
      drop_first: drop the leading T-pose frames (``BVH_SKIP_FRAMES``).
      frames: the frames to keep, counted after the dropped ones.
    """
    kind = bvh_kind(motion)
    skip = BVH_SKIP_FRAMES[kind] if drop_first else 0
    values = motion.values[skip:][frames]
    dropped = {0: "", 1: ", frame 0 dropped (T-pose)"}.get(skip, f", frames 0-{skip - 1} dropped")
    how = f"{motion.num_frames} in the file{dropped}"
    _check_frames(values.shape[0], motion.path, how + _windowed(frames))
    scale = BVH_DAZ_MM if kind == "bvh_daz" else BVH_MB_MM
    pts, rts = _bvh_points(motion, values, scale)
    rp, _ = _bvh_points(motion, np.zeros((1, values.shape[1])), scale)
    rest = {k: v[0] for k, v in rp.items()}
    spec = DAZ_SPEC if kind == "bvh_daz" else MB_SPEC
    if kind == "bvh_daz":
        # the Daz skeleton is the same in every clip: fixed axes (the principal axes of the
        # forearm/shin rotations, identical to 3 decimals over the clean clips; in 09_10 the
        # shins are twisted by about 175 degrees and a data-driven axis would be wrong)
        axes = {k: P_YUP_TO_ZUP @ unit(np.asarray(v)) for k, v in DAZ_HINGE_AXES.items()}
    else:
        axes = {}
        for key, mid in HINGES:
            up, low = spec[key][0], spec[key][1]
            axes[mid] = _hinge_axis_from_data(np.swapaxes(rts[up], -1, -2) @ rts[low])
    return _rig(pts, rts, rest, axes, spec, 1.0 / motion.frame_time, kind,
                name or os.path.basename(motion.path), motion.path)  # fmt: skip


# --- ASF/AMC ----------------------------------------------------------------------------------
ASF_SPEC = {
    "root": ("root", "root.start"),
    "spine": (
        ("lowerback", "lowerback.start"),
        ("upperback", "upperback.start"),
        ("thorax", "thorax.start"),
    ),
    "thorax": "lowerneck.start",
    "neck": (
        ("lowerneck", "lowerneck.start"),
        ("upperneck", "upperneck.start"),
        ("head", "head.start"),
    ),
    "head": "head.end",
    "l_arm": ("lhumerus", "lradius", "lhumerus.start", "lradius.start", "lradius.end"),
    "r_arm": ("rhumerus", "rradius", "rhumerus.start", "rradius.start", "rradius.end"),
    "l_leg": ("lfemur", "ltibia", "lfemur.start", "ltibia.start", "ltibia.end", "lfoot.end"),
    "r_leg": ("rfemur", "rtibia", "rfemur.start", "rtibia.start", "rtibia.end", "rfoot.end"),
    "pelvis": "root.start",
}


def _amc_points(motion, scale):
    s, e, r = asfamc.amc_forward_kinematics(motion)
    pts = {}
    rts = {}
    for i, n in enumerate(motion.skeleton.bone_names):
        pts[n + ".start"] = _points(s[:, i], scale)
        pts[n + ".end"] = _points(e[:, i], scale)
        rts[n] = _rotations(r[:, i])
    return pts, rts


def rig_from_amc(motion: asfamc.AMCMotion, name: str | None = None, frames=slice(None)) -> Rig:
    """Reduce an ASF/AMC motion (HDM05, CMU) to a :class:`Rig` (``frames``: the frames kept)."""
    sk = motion.skeleton
    missing = [n for n in ASF_REQUIRED if n not in sk.bone_names]
    if missing:
        raise InputError(f"{sk.path}: missing bone {missing[0]!r} of the CMU/HDM05 skeleton")
    check_links(sk.bone_names, sk.parents, ASF_LINKS, ASF_UNDER, sk.path, "CMU/HDM05 ASF")
    n_all = motion.num_frames
    motion = motion._replace(values={k: v[frames] for k, v in motion.values.items()})
    _check_frames(motion.num_frames, motion.path, f"{n_all} in the file" + _windowed(frames))
    pts, rts = _amc_points(motion, sk.unit_mm)
    zero = {k: np.zeros((1, v.shape[1])) for k, v in motion.values.items()}
    rp, _ = _amc_points(motion._replace(values=zero), sk.unit_mm)
    rest = {k: v[0] for k, v in rp.items()}
    # the lower bone's local x axis: its one dof is rx
    axes = {mid: P_YUP_TO_ZUP @ sk.axes[sk.index(ASF_SPEC[key][1])][:, 0] for key, mid in HINGES}
    return _rig(pts, rts, rest, axes, ASF_SPEC, motion.fps, "asf_amc",
                name or os.path.basename(motion.path), sk.path)  # fmt: skip


# --- DeepMimic ------------------------------------------------------------------------------
DEEPMIMIC_SPEC = {
    "root": ("root", "root"),
    "spine": (("chest", "chest"),),
    "thorax": "neck",
    "neck": (("neck", "neck"),),
    "head": "head_top",
    "l_arm": ("left_shoulder", "left_elbow", "left_shoulder", "left_elbow", "left_wrist"),
    "r_arm": ("right_shoulder", "right_elbow", "right_shoulder", "right_elbow", "right_wrist"),
    "l_leg": ("left_hip", "left_knee", "left_hip", "left_knee", "left_ankle", "left_toe"),
    "r_leg": ("right_hip", "right_knee", "right_hip", "right_knee", "right_ankle", "right_toe"),
    "pelvis": "root",
}


def rig_from_deepmimic(
    motion: deepmimic.DeepMimicMotion,
    skeleton: deepmimic.DeepMimicSkeleton,
    name: str | None = None,
    frames=slice(None),
) -> Rig:
    """Reduce a DeepMimic clip to a :class:`Rig` (1-link spine and neck, split in thirds)."""
    n_all = motion.num_frames
    motion = motion._replace(
        root_pos=motion.root_pos[frames],
        rotations={k: v[frames] for k, v in motion.rotations.items()},
    )
    _check_frames(motion.num_frames, motion.path, f"{n_all} in the file" + _windowed(frames))
    pos, rot = deepmimic.deepmimic_forward_kinematics(motion, skeleton)
    pts = {k: _points(v, DEEPMIMIC_MM) for k, v in pos.items()}
    rts = {k: _rotations(v) for k, v in rot.items()}
    rest_m = motion._replace(
        root_pos=np.zeros((1, 3)),
        rotations={
            k: (np.array([[1.0, 0, 0, 0]]) if v.ndim == 2 else np.zeros(1))
            for k, v in motion.rotations.items()
        },
    )
    rp, _ = deepmimic.deepmimic_forward_kinematics(rest_m, skeleton)
    rest = {k: _points(v[0], DEEPMIMIC_MM) for k, v in rp.items()}
    axes = {mid: P_YUP_TO_ZUP @ skeleton.axes[DEEPMIMIC_SPEC[key][1]] for key, mid in HINGES}
    return _rig(pts, rts, rest, axes, DEEPMIMIC_SPEC, motion.fps, "deepmimic",
                name or os.path.basename(motion.path), skeleton.path)  # fmt: skip
