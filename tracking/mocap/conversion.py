"""From a :class:`Rig` (any source, in our axes) to a :class:`Motion` on the shared skeleton.

Every source is first reduced to a *rig* (:mod:`gcmfa.tracking.mocap.rigs`): named world
positions (mm) and world rotations in our axes (Z up) for every frame and for the source's rest
pose, plus a mapping onto the shared tree (:mod:`gcmfa.tracking.mocap.skeleton`).
:func:`rig_to_motion` then

* takes the per-subject :class:`~gcmfa.tracking.mocap.skeleton.Skeleton` from the rest pose,
* splits the root rotation into heading (yaw about Z) and tilt (swing),
* maps the spine and neck chains link by link (a source with fewer links splits a rotation
  evenly over zero-length links: ``r/2, r/2`` or ``r/3, r/3, r/3``, whose product is exact),
* fits each limb (shoulder/elbow/wrist, hip/knee/ankle) *exactly* (:func:`fit_limb`): the hinge
  angle from the root-to-end distance (law of cosines about the hinge axis), then the upper
  body's rotation is the source's, turned about the upper bone's axis so that the end point
  lands on the source's. For true hinges (ASF, MotionBuilder BVH, DeepMimic) that turn is zero;
  the Daz BVH's elbows and knees have three channels and small off-axis rotations, which the
  turn absorbs.

Our FK from the result reproduces the source's own FK at the 15 markers to float precision (the
tests check 1 mm).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap.kinematics import (
    axis_angle_to_matrix_np,
    exp_map_continuity,
    matrix_to_exp_map,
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

MIN_FRAMES = 2
"""The fewest frames a clip may have where it is used: after the BVH T-pose frames are dropped,
the frame window is applied (the rigs check that, before any conversion) and the clip is
resampled (:func:`gcmfa.tracking.mocap.poses.load_file` checks that). One pose is no motion: the
trackers' dynamics and the rendered sequences need at least one step from a frame to the next."""
MIN_BONE_MM = 1.0
"""The shortest upper or lower limb bone (mm) a rig may have: a zero-length bone (or one along
the hinge axis) leaves the hinge angle of :func:`fit_limb` undefined."""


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
    """A source reduced to named world points/rotations in our axes (mm) and a mapping.

    Attributes:
      points: name -> (T, 3) world positions.
      rots: name -> (T, 3, 3) world rotations.
      rest_points: name -> (3,) positions in the source's rest pose (all channels zero).
      hinge_axes: ``l_elbow``, ``r_elbow``, ``l_knee``, ``r_knee`` -> (3,) unit axis in the
        lower link's frame.
      spec: the mapping onto the shared tree (keys ``root``, ``spine``, ``thorax``, ``neck``,
        ``head``, ``l_arm``, ``r_arm``, ``l_leg``, ``r_leg``, ``pelvis``, ``markers``; see
        :mod:`gcmfa.tracking.mocap.rigs`).
      fps: frames per second.
      source: ``bvh_daz``, ``bvh_mb``, ``asf_amc`` or ``deepmimic``.
      name: clip id or file name.
    """

    points: dict
    rots: dict
    rest_points: dict
    hinge_axes: dict
    spec: dict
    fps: float
    source: str
    name: str


def unit(v, eps=1e-12):
    """Unit vectors along the last axis (zero vectors stay near zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


def _t(R):
    return np.swapaxes(R, -1, -2)


def _align(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Minimal rotations taking directions u (T, 3) onto v (T, 3)."""
    u, v = unit(u), unit(v)
    axis = np.cross(u, v)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(u * v, axis=-1)
    angle = np.arctan2(s, c)
    axis = np.where(s[..., None] > 1e-12, axis / np.maximum(s, 1e-12)[..., None], [1.0, 0, 0])
    return axis_angle_to_matrix_np(axis, angle)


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
    rot_h = axis_angle_to_matrix_np(np.broadcast_to(axis, theta.shape + (3,)), theta)
    v_pred = np.einsum("tab,tb->ta", R0, o1 + np.einsum("tab,b->ta", rot_h, o2))
    v_true = C - A
    n = unit(B - A)
    p = v_pred - np.sum(v_pred * n, -1, keepdims=True) * n
    q = v_true - np.sum(v_true * n, -1, keepdims=True) * n
    psi = np.arctan2(np.sum(n * np.cross(p, q), -1), np.sum(p * q, -1))
    small = (np.linalg.norm(p, axis=-1) < 1e-6) | (np.linalg.norm(q, axis=-1) < 1e-6)
    psi = np.where(small, 0.0, psi)
    R_u = axis_angle_to_matrix_np(n, psi) @ R0
    return _t(R_par) @ R_u, theta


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
        r = [matrix_to_exp_map(x) for x in L]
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
    # neck: bodies 4-6 (neck1 at the thorax, neck2, head); neck1's origin is the thorax point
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
        theta_ref = matrix_to_exp_map(_t(rots[up_rot]) @ rots[low_rot]) @ axis
        local, theta = fit_limb(
            R_par, rots[up_rot], pts[a], pts[b], pts[c], o1, o2, axis, theta_ref
        )
        pose[:, layout[n_root]] = matrix_to_exp_map(local)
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
