"""From each source's parsed motion to the shared pose vector, skeleton and markers.

Every source is first reduced to a *rig*: named world positions (mm) and world rotations in our
axes (``(x, y, z)_ours = (z, x, y)_source``, Z up) for every frame and for the source's rest pose,
plus a mapping onto the shared tree (:mod:`gcmfa.tracking.mocap.skeleton`). :func:`rig_to_motion` then

* takes the per-subject :class:`~gcmfa.tracking.mocap.skeleton.Skeleton` from the rest pose,
* splits the root rotation into heading (yaw about Z) and tilt (swing),
* maps the spine and neck chains link by link (a source with fewer links splits a rotation
  evenly over zero-length links: ``r/2, r/2`` or ``r/3, r/3, r/3``, whose product is exact),
* fits each limb (shoulder/elbow/wrist, hip/knee/ankle) *exactly*: the hinge angle from the
  root-to-end distance (law of cosines about the hinge axis), then the upper body's rotation is
  the source's, turned about the upper bone's axis so that the end point lands on the source's.
  For true hinges (ASF, MotionBuilder BVH, DeepMimic) that turn is zero; the Daz BVH's elbows and
  knees have three channels and small off-axis rotations, which the turn absorbs.

Our FK from the result reproduces the source's own FK at the 15 markers to float precision (the
tests check 1 mm). Frame 0 of the Hahne BVH releases (a T-pose) is dropped, and for the Daz
release also the four frames that blend out of it (``BVH_SKIP_FRAMES``); 120 Hz clips are
resampled to 60 Hz by keeping every second frame (:func:`resample`).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap import asfamc, bvh, deepmimic
from gcmfa.tracking.mocap.kinematics import (
    exp_map_continuity,
    exp_map_to_matrix_np,
    matrix_to_exp_map,
    quaternion_to_matrix,
    rotation_z_np,
    swing_twist_z,
)
from gcmfa.tracking.mocap.skeleton import (
    JOINT_NAMES,
    MARKER_NAMES,
    NUM_BODIES,
    NUM_JOINTS,
    POSE_DIM,
    Skeleton,
    pose_layout,
)

#: source axes -> ours: ours = P @ source (x_ours = z_src, y_ours = x_src, z_ours = y_src)
P_YUP_TO_ZUP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


class Motion(NamedTuple):
    """One clip on the shared skeleton.

    Attributes:
      pose: (T, POSE_DIM) pose vectors (heading beside x).
      heading: (T,) yaw of the pelvis about world Z (radians, unwrapped: continuous).
      pelvis: (T, 3) pelvis position (mm, world, Z up).
      skeleton: the subject's :class:`Skeleton` (numpy float64 arrays, mm).
      source_markers: (T, 15, 3) the 15 markers from the *source's own* FK (mm, our axes).
      fps: frames per second.
      source: ``bvh_daz``, ``bvh_mb``, ``asf_amc`` or ``deepmimic``.
      name: clip id or file name.
    """

    pose: np.ndarray
    heading: np.ndarray
    pelvis: np.ndarray
    skeleton: Skeleton
    source_markers: np.ndarray
    fps: float
    source: str
    name: str

    @property
    def num_frames(self) -> int:
        return int(self.pose.shape[0])


class Rig(NamedTuple):
    """A source reduced to named world points/rotations in our axes (mm) and a mapping."""

    points: dict  # name -> (T, 3)
    rots: dict  # name -> (T, 3, 3)
    rest_points: dict  # name -> (3,)
    hinge_axes: dict  # "l_elbow", "r_elbow", "l_knee", "r_knee" -> (3,) in the lower link's frame
    spec: dict
    fps: float
    source: str
    name: str


# --- small numpy helpers ------------------------------------------------------------------
def _rotate_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(T, 3) unit axes, (T,) angles -> (T, 3, 3)."""
    half = 0.5 * angle
    q = np.concatenate([np.cos(half)[..., None], np.sin(half)[..., None] * axis], axis=-1)
    return quaternion_to_matrix(q)


def _unit(v, eps=1e-12):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def _align(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Minimal rotations taking directions u (T, 3) onto v (T, 3)."""
    u, v = _unit(u), _unit(v)
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(u * v, axis=-1)
    angle = np.arctan2(s, c)
    axis = np.where(s[..., None] > 1e-12, axis / np.maximum(s, 1e-12)[..., None], [1.0, 0, 0])
    return _rotate_axis_angle(axis, angle)


def _conj(R: np.ndarray) -> np.ndarray:
    return P_YUP_TO_ZUP @ R @ P_YUP_TO_ZUP.T


def _pts(p: np.ndarray, scale: float) -> np.ndarray:
    return (np.asarray(p) * scale) @ P_YUP_TO_ZUP.T


def _t(R):
    return np.swapaxes(R, -1, -2)


def fit_limb(R_par, R_up, A, B, C, o1, o2, axis, theta_ref):
    """Exact two-link fit of a limb (numpy, vectorised over frames).

    Args:
      R_par: (T, 3, 3) world rotation of the limb's parent body (ours).
      R_up: (T, 3, 3) the source's world rotation of the upper link (twist reference).
      A, B, C: (T, 3) source positions of the root (shoulder/hip), middle (elbow/knee) and end
        (wrist/ankle) joints, mm.
      o1: (3,) rest offset of B from A (upper link frame); o2: (3,) of C from B (lower frame).
      axis: (3,) unit hinge axis in the lower link's rest frame.
      theta_ref: (T,) the source's hinge angle (picks the right one of the two solutions).

    Returns:
      local (T, 3, 3) rotation of the upper link relative to its parent, theta (T,) hinge angle.
    """
    d2 = np.sum((C - A) ** 2, axis=-1)
    alpha = (o1 @ axis) * (o2 @ axis)
    beta = o1 @ o2 - alpha
    gamma = o1 @ np.cross(axis, o2)
    K = 0.5 * (d2 - o1 @ o1 - o2 @ o2) - alpha
    rho = np.hypot(beta, gamma)
    phi = np.arctan2(gamma, beta)
    delta = np.arccos(np.clip(K / rho, -1.0, 1.0))

    def wrap(x):
        return np.arctan2(np.sin(x), np.cos(x))

    c0, c1 = wrap(phi + delta), wrap(phi - delta)  # the two solutions, in (-pi, pi]
    theta = np.where(np.abs(wrap(c0 - theta_ref)) <= np.abs(wrap(c1 - theta_ref)), c0, c1)
    # upper rotation: the source's, with its bone direction aligned exactly, then turned about it
    R0 = R_up
    R0 = _align(np.einsum("tab,b->ta", R0, o1), B - A) @ R0
    rot_h = _rotate_axis_angle(np.broadcast_to(axis, theta.shape + (3,)), theta)
    v_pred = np.einsum("tab,tb->ta", R0, o1 + np.einsum("tab,b->ta", rot_h, o2))
    v_true = C - A
    n = _unit(B - A)
    p = v_pred - np.sum(v_pred * n, -1, keepdims=True) * n
    q = v_true - np.sum(v_true * n, -1, keepdims=True) * n
    psi = np.arctan2(np.sum(n * np.cross(p, q), -1), np.sum(p * q, -1))
    small = (np.linalg.norm(p, axis=-1) < 1e-6) | (np.linalg.norm(q, axis=-1) < 1e-6)
    psi = np.where(small, 0.0, psi)
    R_u = _rotate_axis_angle(n, psi) @ R0
    return _t(R_par) @ R_u, theta


def _log(R):
    return matrix_to_exp_map(R)


def _hinge_axis_from_data(L: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axis of the exp-maps of (T, 3, 3) local rotations; sign: mean angle >= 0."""
    r = _log(L)
    _, _, vt = np.linalg.svd(r, full_matrices=False)
    a = vt[0]
    if np.mean(r @ a) < 0:
        a = -a
    return a, r @ a


# --- the generic conversion -----------------------------------------------------------------
def rig_to_motion(rig: Rig) -> Motion:
    """Convert a :class:`Rig` to a :class:`Motion` (pose vectors, heading, pelvis, skeleton)."""
    sp, pts, rots, rest = rig.spec, rig.points, rig.rots, rig.rest_points
    root_rot, root_pt = sp["root"]
    T = pts[root_pt].shape[0]
    layout = dict(pose_layout(False))
    pose = np.zeros((T, POSE_DIM))
    body_off = np.zeros((NUM_BODIES, 3))
    hinge = np.zeros((NUM_BODIES, 3))
    point_off = np.zeros((NUM_JOINTS, 3))

    R0 = rots[root_rot]
    heading, tilt = swing_twist_z(R0)
    heading = np.unwrap(heading)
    pose[:, layout["root_tilt"]] = tilt
    pelvis = pts[root_pt]

    def chain(links, parent_R, names, origin_prev, first_offset_body):
        """Map a 1-3 link source chain onto the 3 bodies ``names``; returns the last world R."""
        k = len(links)
        if not 1 <= k <= 3:
            raise ValueError("chains have 1 to 3 links")
        W = [rots[r] for r, _ in links]
        L = [_t(parent_R) @ W[0]] + [_t(W[i - 1]) @ W[i] for i in range(1, k)]
        r = [_log(x) for x in L]
        if k == 3:
            rr = r
        elif k == 2:
            rr = [r[0], 0.5 * r[1], 0.5 * r[1]]
        else:
            rr = [r[0] / 3.0, r[0] / 3.0, r[0] / 3.0]
        for name, v in zip(names, rr, strict=True):
            pose[:, layout[name]] = v
        origins = [rest[p] for _, p in links]
        offs = [origins[0] - origin_prev] + [origins[i] - origins[i - 1] for i in range(1, k)]
        offs += [np.zeros(3)] * (3 - k)
        if k == 1:  # a single link: the split links all turn about the same point
            offs = [offs[0], np.zeros(3), np.zeros(3)]
        for i, b in enumerate(first_offset_body):
            body_off[b] = offs[i]
        return W[-1], origins[-1]

    # spine: bodies 1-3 (spine1, spine2, chest)
    R_chest, chest_o = chain(
        sp["spine"], R0, ("spine1", "spine2", "chest"), rest[root_pt], (1, 2, 3)
    )
    thorax = sp["thorax"]
    body_off[4] = rest[thorax] - chest_o
    # neck: bodies 4-6 (neck1 at the thorax, neck2, head)
    if sp["neck"][0][1] != thorax:
        raise ValueError("the first neck link must start at the thorax point")
    R_head, head_o = chain(sp["neck"], R_chest, ("neck1", "neck2", "head"), rest[thorax], (4, 5, 6))
    body_off[4] = rest[thorax] - chest_o
    point_off[JOINT_NAMES.index("head")] = rest[sp["head"]] - head_o

    limbs = (
        ("l_arm", 7, 8, R_chest, chest_o, "l_shoulder", "l_elbow", "l_wrist", None),
        ("r_arm", 9, 10, R_chest, chest_o, "r_shoulder", "r_elbow", "r_wrist", None),
        ("l_leg", 11, 12, R0, rest[root_pt], "l_hip", "l_knee", "l_ankle", "l_toe"),
        ("r_leg", 13, 14, R0, rest[root_pt], "r_hip", "r_knee", "r_ankle", "r_toe"),
    )
    for key, bu, bl, R_par, par_o, n_root, n_mid, n_end, n_toe in limbs:
        up_rot, low_rot, a, b, c, *toe = sp[key]
        o1 = rest[b] - rest[a]
        o2 = rest[c] - rest[b]
        axis = rig.hinge_axes[n_mid]
        theta_ref = _log(_t(rots[up_rot]) @ rots[low_rot]) @ axis
        local, theta = fit_limb(
            R_par, rots[up_rot], pts[a], pts[b], pts[c], o1, o2, axis, theta_ref
        )
        pose[:, layout[n_root]] = _log(local)
        pose[:, layout[n_mid]] = theta[:, None]
        body_off[bu] = rest[a] - par_o
        body_off[bl] = o1
        hinge[bl] = axis
        point_off[JOINT_NAMES.index(n_end)] = o2
        if n_toe is not None:
            point_off[JOINT_NAMES.index(n_toe)] = rest[toe[0]] - rest[b]

    # exp-map continuity over frames for every 3-vector block
    for _, sl in pose_layout(False):
        if sl.stop - sl.start == 3:
            pose[:, sl] = exp_map_continuity(pose[:, sl])
    markers = np.stack([pts[sp["markers"][m]] for m in MARKER_NAMES], axis=1)
    skel = Skeleton(body_off, hinge, point_off)
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(pelvis))):
        raise InputError(f"{rig.name}: non-finite pose after conversion")
    return Motion(
        pose=pose,
        heading=heading,
        pelvis=pelvis,
        skeleton=skel,
        source_markers=markers,
        fps=round(float(rig.fps), 2),  # 1 / 0.00833333 -> 120.0
        source=rig.source,
        name=rig.name,
    )


# --- BVH ------------------------------------------------------------------------------------
DAZ_REQUIRED = (
    "hip", "abdomen", "chest", "neck", "head", "leftEye", "rightEye", "lShldr", "lForeArm",
    "lHand", "rShldr", "rForeArm", "rHand", "lThigh", "lShin", "lFoot", "rThigh", "rShin", "rFoot",
)  # fmt: skip
MB_REQUIRED = (
    "Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftArm", "LeftForeArm",
    "LeftHand", "RightArm", "RightForeArm", "RightHand", "LeftUpLeg", "LeftLeg", "LeftFoot",
    "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
)  # fmt: skip
#: leading frames dropped: frame 0 of both Hahne releases is a T-pose; in the Daz release
#: frames 1-4 blend out of it (joint angles step 0.2-0.7 rad per frame at 120 Hz, against at
#: most 0.2 afterwards, in all 43 clips), so the Daz clips start at frame 5.
BVH_SKIP_FRAMES = {"bvh_daz": 5, "bvh_mb": 1}
BVH_DAZ_MM = 10.0
#: hinge axes of the Daz skeleton (source axes, flexion positive)
DAZ_HINGE_AXES = {
    "l_elbow": (-0.120, -0.858, 0.500),
    "r_elbow": (-0.120, 0.858, -0.500),
    "l_knee": (1.0, 0.0, 0.0),
    "r_knee": (1.0, 0.0, 0.0),
}  # Daz release: centimetres
BVH_MB_MM = asfamc.INCH_MM / 0.45  # MotionBuilder release: the CMU ASF unit


def _markers_spec(d):
    return {
        "thorax": d["thorax"], "pelvis": d["pelvis"], "head": d["head"],
        "l_shoulder": d["l_arm"][2], "l_elbow": d["l_arm"][3], "l_wrist": d["l_arm"][4],
        "r_shoulder": d["r_arm"][2], "r_elbow": d["r_arm"][3], "r_wrist": d["r_arm"][4],
        "l_hip": d["l_leg"][2], "l_knee": d["l_leg"][3], "l_ankle": d["l_leg"][4],
        "r_hip": d["r_leg"][2], "r_knee": d["r_leg"][3], "r_ankle": d["r_leg"][4],
    }  # fmt: skip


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
    return kind


def _bvh_points(motion, values, scale):
    m = motion._replace(values=values)
    pos, rot = bvh.bvh_forward_kinematics(m)
    pts = {n: _pts(pos[:, i], scale) for i, n in enumerate(motion.joint_names)}
    rts = {n: _conj(rot[:, i]) for i, n in enumerate(motion.joint_names)}
    for j, off in motion.end_sites.items():
        name = motion.joint_names[j] + "_end"
        pts[name] = _pts(pos[:, j] + rot[:, j] @ off, scale)
    if "leftEye" in pts:
        pts["eyes"] = 0.5 * (pts["leftEye"] + pts["rightEye"])
    return pts, rts


def rig_from_bvh(motion: bvh.BVHMotion, name: str | None = None, drop_first: bool = True) -> Rig:
    """Reduce a CMU Daz or MotionBuilder BVH motion to a :class:`Rig`.

    Args:
      motion: the parsed file.
      name: clip name (default: the file name).
      drop_first: drop the leading T-pose frames (``BVH_SKIP_FRAMES``).
    """
    kind = bvh_kind(motion)
    skip = BVH_SKIP_FRAMES[kind] if drop_first else 0
    if motion.num_frames <= skip:
        raise InputError(f"{motion.path}: only {motion.num_frames} frames")
    values = motion.values[skip:]
    scale = BVH_DAZ_MM if kind == "bvh_daz" else BVH_MB_MM
    pts, rts = _bvh_points(motion, values, scale)
    rest_vals = np.zeros((1, values.shape[1]))
    rp, _ = _bvh_points(motion, rest_vals, scale)
    rest = {k: v[0] for k, v in rp.items()}
    if kind == "bvh_daz":
        spec = {
            "root": ("hip", "hip"),
            "spine": [("abdomen", "abdomen"), ("chest", "chest")],
            "thorax": "neck",
            "neck": [("neck", "neck"), ("head", "head")],
            "head": "eyes",
            "l_arm": ("lShldr", "lForeArm", "lShldr", "lForeArm", "lHand"),
            "r_arm": ("rShldr", "rForeArm", "rShldr", "rForeArm", "rHand"),
            "l_leg": ("lThigh", "lShin", "lThigh", "lShin", "lFoot", "lFoot_end"),
            "r_leg": ("rThigh", "rShin", "rThigh", "rShin", "rFoot", "rFoot_end"),
            "pelvis": "hip",
        }
    else:
        spec = {
            "root": ("Hips", "Hips"),
            "spine": [("LowerBack", "LowerBack"), ("Spine", "Spine"), ("Spine1", "Spine1")],
            "thorax": "Neck",
            "neck": [("Neck", "Neck"), ("Neck1", "Neck1"), ("Head", "Head")],
            "head": "Head_end",
            "l_arm": ("LeftArm", "LeftForeArm", "LeftArm", "LeftForeArm", "LeftHand"),
            "r_arm": ("RightArm", "RightForeArm", "RightArm", "RightForeArm", "RightHand"),
            "l_leg": ("LeftUpLeg", "LeftLeg", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase"),
            "r_leg": (
                "RightUpLeg",
                "RightLeg",
                "RightUpLeg",
                "RightLeg",
                "RightFoot",
                "RightToeBase",
            ),  # fmt: skip
            "pelvis": "Hips",
        }
    spec["markers"] = _markers_spec(spec)
    if kind == "bvh_daz":
        # the Daz skeleton is the same in every clip: fixed axes (the principal axes of the
        # forearm/shin rotations, identical to 3 decimals over the clean clips; in 09_10 the
        # shins are twisted by about 175 degrees and a data-driven axis would be wrong)
        axes = {k: P_YUP_TO_ZUP @ _unit(np.asarray(v)) for k, v in DAZ_HINGE_AXES.items()}
    else:
        axes = {}
        for key, mid in (("l_arm", "l_elbow"), ("r_arm", "r_elbow"), ("l_leg", "l_knee"),
                         ("r_leg", "r_knee")):  # fmt: skip
            up, low = spec[key][0], spec[key][1]
            axes[mid], _ = _hinge_axis_from_data(_t(rts[up]) @ rts[low])
    return Rig(
        points=pts,
        rots=rts,
        rest_points=rest,
        hinge_axes=axes,
        spec=spec,
        fps=1.0 / motion.frame_time,
        source=kind,
        name=name or os.path.basename(motion.path),
    )


# --- ASF/AMC ----------------------------------------------------------------------------------
ASF_REQUIRED = (
    "lowerback", "upperback", "thorax", "lowerneck", "upperneck", "head", "lclavicle",
    "lhumerus", "lradius", "rclavicle", "rhumerus", "rradius", "lhipjoint", "lfemur", "ltibia",
    "lfoot", "rhipjoint", "rfemur", "rtibia", "rfoot",
)  # fmt: skip


def _amc_points(motion, scale):
    s, e, r = asfamc.amc_forward_kinematics(motion)
    names = motion.skeleton.bone_names
    pts = {}
    rts = {}
    for i, n in enumerate(names):
        pts[n + ".start"] = _pts(s[:, i], scale)
        pts[n + ".end"] = _pts(e[:, i], scale)
        rts[n] = _conj(r[:, i])
    return pts, rts


def rig_from_amc(motion: asfamc.AMCMotion, name: str | None = None) -> Rig:
    """Reduce an ASF/AMC motion (HDM05, CMU) to a :class:`Rig`."""
    sk = motion.skeleton
    missing = [n for n in ASF_REQUIRED if n not in sk.bone_names]
    if missing:
        raise InputError(f"{sk.path}: missing bone {missing[0]!r} of the CMU/HDM05 skeleton")
    scale = sk.unit_mm
    pts, rts = _amc_points(motion, scale)
    zero = {k: np.zeros((1, v.shape[1])) for k, v in motion.values.items()}
    rest_motion = motion._replace(values=zero)
    rp, _ = _amc_points(rest_motion, scale)
    rest = {k: v[0] for k, v in rp.items()}
    spec = {
        "root": ("root", "root.start"),
        "spine": [
            ("lowerback", "lowerback.start"),
            ("upperback", "upperback.start"),
            ("thorax", "thorax.start"),
        ],  # fmt: skip
        "thorax": "lowerneck.start",
        "neck": [
            ("lowerneck", "lowerneck.start"),
            ("upperneck", "upperneck.start"),
            ("head", "head.start"),
        ],  # fmt: skip
        "head": "head.end",
        "l_arm": ("lhumerus", "lradius", "lhumerus.start", "lradius.start", "lradius.end"),
        "r_arm": ("rhumerus", "rradius", "rhumerus.start", "rradius.start", "rradius.end"),
        "l_leg": ("lfemur", "ltibia", "lfemur.start", "ltibia.start", "ltibia.end", "lfoot.end"),
        "r_leg": ("rfemur", "rtibia", "rfemur.start", "rtibia.start", "rtibia.end", "rfoot.end"),
        "pelvis": "root.start",
    }
    spec["markers"] = _markers_spec(spec)
    axes = {}
    for key, mid in (("l_arm", "l_elbow"), ("r_arm", "r_elbow"), ("l_leg", "l_knee"),
                     ("r_leg", "r_knee")):  # fmt: skip
        low = spec[key][1]
        c = sk.axes[sk.index(low)]
        axes[mid] = P_YUP_TO_ZUP @ c[:, 0]  # the bone's local x axis: its one dof is rx
    return Rig(
        points=pts,
        rots=rts,
        rest_points=rest,
        hinge_axes=axes,
        spec=spec,
        fps=motion.fps,
        source="asf_amc",
        name=name or os.path.basename(motion.path),
    )


# --- DeepMimic ------------------------------------------------------------------------------
def rig_from_deepmimic(
    motion: deepmimic.DeepMimicMotion, skeleton: deepmimic.DeepMimicSkeleton, name=None
) -> Rig:
    """Reduce a DeepMimic clip to a :class:`Rig` (1-link spine and neck, split in thirds)."""
    pos, rot = deepmimic.deepmimic_forward_kinematics(motion, skeleton)
    pts = {k: _pts(v, 1000.0) for k, v in pos.items()}
    rts = {k: _conj(v) for k, v in rot.items()}
    rest_m = motion._replace(
        root_pos=np.zeros((1, 3)),
        rotations={
            k: (np.array([[1.0, 0, 0, 0]]) if v.ndim == 2 else np.zeros(1))
            for k, v in motion.rotations.items()
        },
    )
    rp, _ = deepmimic.deepmimic_forward_kinematics(rest_m, skeleton)
    rest = {k: _pts(v[0], 1000.0) for k, v in rp.items()}
    spec = {
        "root": ("root", "root"),
        "spine": [("chest", "chest")],
        "thorax": "neck",
        "neck": [("neck", "neck")],
        "head": "head_top",
        "l_arm": ("left_shoulder", "left_elbow", "left_shoulder", "left_elbow", "left_wrist"),
        "r_arm": ("right_shoulder", "right_elbow", "right_shoulder", "right_elbow", "right_wrist"),
        "l_leg": ("left_hip", "left_knee", "left_hip", "left_knee", "left_ankle", "left_toe"),
        "r_leg": ("right_hip", "right_knee", "right_hip", "right_knee", "right_ankle", "right_toe"),
        "pelvis": "root",
    }
    spec["markers"] = _markers_spec(spec)
    axes = {
        mid: P_YUP_TO_ZUP @ skeleton.axes[j]
        for mid, j in (
            ("l_elbow", "left_elbow"),
            ("r_elbow", "right_elbow"),
            ("l_knee", "left_knee"),
            ("r_knee", "right_knee"),
        )  # fmt: skip
    }
    return Rig(
        points=pts,
        rots=rts,
        rest_points=rest,
        hinge_axes=axes,
        spec=spec,
        fps=motion.fps,
        source="deepmimic",
        name=name or os.path.basename(motion.path),
    )


# --- resampling and the heading option ------------------------------------------------------
def resample(motion: Motion, target_fps: float = 60.0) -> Motion:
    """Keep every k-th frame, k = round(fps / target_fps) (>= 1): 120 Hz -> 60 Hz keeps every 2nd.

    Clips at or below the target rate are returned unchanged (no interpolation).
    """
    k = max(1, int(round(motion.fps / target_fps)))
    if k == 1:
        return motion
    return motion._replace(
        pose=motion.pose[::k],
        heading=motion.heading[::k],
        pelvis=motion.pelvis[::k],
        source_markers=motion.source_markers[::k],
        fps=motion.fps / k,
    )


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
      asf: the ASF skeleton file for an AMC motion.
      target_fps: resample to this rate (None: keep the file's rate).
      drop_first: BVH only: drop the leading T-pose frames (``BVH_SKIP_FRAMES``).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        rig = rig_from_bvh(bvh.read_bvh(path), drop_first=drop_first)
    elif suffix == ".amc":
        if asf is None:
            raise InputError(f"{path}: an AMC motion needs its skeleton: pass --asf FILE.asf")
        if not Path(asf).exists():
            raise InputError(f"{asf}: no such ASF file")
        sk = asfamc.read_asf(asf)
        rig = rig_from_amc(asfamc.read_amc(path, sk))
    elif suffix in (".txt", ".json"):
        urdf = Path(os.environ.get("GCMFA_DEEPMIMIC_URDF", path.parent / "humanoid.urdf"))
        if not urdf.exists():
            urdf = path.parent.parent / "humanoid.urdf"
        if not urdf.exists():
            raise InputError(f"{path}: DeepMimic clip needs humanoid.urdf next to it")
        rig = rig_from_deepmimic(deepmimic.read_deepmimic(path), deepmimic.read_urdf(urdf))
    else:
        raise InputError(f"{path}: unknown mocap format {suffix!r} (expected .bvh, .amc, .txt)")
    motion = rig_to_motion(rig)
    if target_fps is not None:
        motion = resample(motion, target_fps)
    return motion
