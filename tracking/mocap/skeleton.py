"""The one kinematic tree every mocap source maps onto, the pose-vector layout and the markers.

World frame (shared contract): millimetres, Z up. Every source is Y up; points are converted with
the cyclic permutation ``(x, y, z)_ours = (z, x, y)_source`` (a proper rotation), so a subject in
the sources' rest pose faces +X with its left side towards +Y.

Bodies
------
Fifteen rigid frames in a tree. Thirteen of them are the rigid bodies the body model draws
(``SEGMENTS``: pelvis, torso, head, upper/lower arms, upper/lower legs, feet); the torso and the
head are each carried by a chain of three rotations (``spine1 -> spine2 -> chest`` and
``neck1 -> neck2 -> head``). Why three: every source's spine and neck are chains of two or three
rotating joints (CMU/HDM05 ASF: lowerback, upperback, thorax; lowerneck, upperneck, head; CMU
MotionBuilder BVH: LowerBack, Spine, Spine1; Neck, Neck1, Head; Daz BVH: abdomen, chest; neck,
head), and the distances between the pelvis, thorax and shoulders change by 10-65 mm over a clip
(measured on the shipped clips), which no single rigid torso can reproduce. Keeping the chain
makes our forward kinematics reproduce every source's marker positions exactly (see
``tests/tracking/test_mocap_readers.py``). Sources with shorter chains (Daz: 2 links,
DeepMimic: 1) split a rotation evenly over zero-length links (see :mod:`gcmfa.tracking.mocap.conversion`).
Feet carry no degree of freedom: they are rigid with the shin in the rest-pose ankle angle (no
HumanEva marker depends on them).

Each body's frame is parallel to the world frame in the rest pose (the sources' all-zero pose:
a T-pose for CMU/HDM05), so a local rotation is ``R_local = R_world(parent)^T R_world(body)``.
Knees and elbows are hinges ``R_local = exp(theta * axis)`` about a per-subject axis.

Pose vector (``POSE_LAYOUT``, the one place the layout is defined)
----------------------------------------------------------------
``x = [root_tilt 2 | spine1 3 | spine2 3 | chest 3 | neck1 3 | neck2 3 | head 3 |
l_shoulder 3 | l_elbow 1 | r_shoulder 3 | r_elbow 1 | l_hip 3 | l_knee 1 | r_hip 3 | r_knee 1]``,
``POSE_DIM = 36``: exponential maps (axis * angle, radians, ``|r| <= pi``) of the local
rotations, hinges as one angle. The root (pelvis) orientation is
``R_root = Rz(heading) @ exp([tilt_x, tilt_y, 0])``: a swing (pitch/roll, rotation axis in the
horizontal plane) inside x, then the heading (yaw about world Z) *beside* x, with the pelvis
position (mm) also beside x (paper Sect. 6.1 leaves global translation out of x). The swing-twist
split is unique: ``heading = 2 atan2(q_z, q_w)`` of the root quaternion.
With ``heading_in_pose=True`` (the paper's choice) the first block is the full root exp-map
(3 numbers, ``root``) and ``POSE_DIM_HEADING = 37``; the heading argument of the forward
kinematics is then applied on top (pass 0).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

# --- bodies (kinematic frames) -------------------------------------------------------------
BODY_NAMES = (
    "pelvis",
    "spine1",
    "spine2",
    "chest",
    "neck1",
    "neck2",
    "head",
    "l_upper_arm",
    "l_forearm",
    "r_upper_arm",
    "r_forearm",
    "l_thigh",
    "l_shin",
    "r_thigh",
    "r_shin",
)
BODY_PARENTS = (-1, 0, 1, 2, 3, 4, 5, 3, 7, 3, 9, 0, 11, 0, 13)
#: degrees of freedom of each body's local rotation: 0 root (handled apart), 3 ball, 1 hinge
BODY_DOF = (0, 3, 3, 3, 3, 3, 3, 3, 1, 3, 1, 3, 1, 3, 1)
HINGE_BODIES = (8, 10, 12, 14)
NUM_BODIES = len(BODY_NAMES)

# --- joints: points returned by forward_kinematics -----------------------------------------
#: the 15 HumanEva markers in the order of HumanEva's ``@body_pose/error.m`` come first
MARKER_NAMES = (
    "thorax",
    "pelvis",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "l_hip",
    "l_knee",
    "l_ankle",
    "r_hip",
    "r_knee",
    "r_ankle",
    "head",
)
JOINT_NAMES = MARKER_NAMES + (
    "spine1",  # base of the spine chain (origin of body spine1)
    "spine2",
    "chest",
    "neck2",
    "head_base",  # origin of body head
    "l_toe",
    "r_toe",
)
NUM_JOINTS = len(JOINT_NAMES)
NUM_MARKERS = len(MARKER_NAMES)
MARKER_INDEX = tuple(range(NUM_MARKERS))


def _j(name: str) -> int:
    return JOINT_NAMES.index(name)


#: (body, is_origin) of each joint: an origin is the body's own origin (its offset lives in
#: Skeleton.body_offsets); otherwise the joint is a point fixed in that body's frame
#: (Skeleton.point_offsets).
JOINT_BODY = (
    4,  # thorax = origin of neck1
    0,  # pelvis = root origin
    7,
    8,
    8,  # l_shoulder, l_elbow (origins), l_wrist (point in l_forearm)
    9,
    10,
    10,
    11,
    12,
    12,  # l_hip, l_knee (origins), l_ankle (point in l_shin)
    13,
    14,
    14,
    6,  # head top: point in head
    1,
    2,
    3,
    5,
    6,
    12,  # l_toe: point in l_shin (rigid foot)
    14,
)
JOINT_IS_POINT = tuple(
    name in ("l_wrist", "r_wrist", "l_ankle", "r_ankle", "head", "l_toe", "r_toe")
    for name in JOINT_NAMES
)

#: the rigid bodies the body model draws, as (joint_a, joint_b) index pairs
SEGMENT_NAMES = (
    "pelvis",
    "torso",
    "head",
    "l_upper_arm",
    "l_forearm",
    "r_upper_arm",
    "r_forearm",
    "l_thigh",
    "l_shin",
    "l_foot",
    "r_thigh",
    "r_shin",
    "r_foot",
)
SEGMENTS = (
    (_j("l_hip"), _j("r_hip")),
    (_j("pelvis"), _j("thorax")),
    (_j("thorax"), _j("head")),
    (_j("l_shoulder"), _j("l_elbow")),
    (_j("l_elbow"), _j("l_wrist")),
    (_j("r_shoulder"), _j("r_elbow")),
    (_j("r_elbow"), _j("r_wrist")),
    (_j("l_hip"), _j("l_knee")),
    (_j("l_knee"), _j("l_ankle")),
    (_j("l_ankle"), _j("l_toe")),
    (_j("r_hip"), _j("r_knee")),
    (_j("r_knee"), _j("r_ankle")),
    (_j("r_ankle"), _j("r_toe")),
)


# --- pose layout ---------------------------------------------------------------------------
def pose_layout(heading_in_pose: bool = False) -> tuple[tuple[str, slice], ...]:
    """The pose-vector layout: ``(name, slice)`` entries in order.

    Args:
      heading_in_pose: if True the first entry is ``root`` (3: the full root exp-map, the
        paper's choice), else ``root_tilt`` (2: the swing part; heading kept beside x).
    """
    entries = [("root", 3) if heading_in_pose else ("root_tilt", 2)]
    for b in range(1, NUM_BODIES):
        name = BODY_NAMES[b]
        name = {
            "l_upper_arm": "l_shoulder",
            "r_upper_arm": "r_shoulder",
            "l_forearm": "l_elbow",
            "r_forearm": "r_elbow",
            "l_thigh": "l_hip",
            "r_thigh": "r_hip",
            "l_shin": "l_knee",
            "r_shin": "r_knee",
        }.get(name, name)
        entries.append((name, BODY_DOF[b]))
    out = []
    k = 0
    for name, n in entries:
        out.append((name, slice(k, k + n)))
        k += n
    return tuple(out)


POSE_LAYOUT = pose_layout(False)
POSE_DIM = POSE_LAYOUT[-1][1].stop
POSE_LAYOUT_HEADING = pose_layout(True)
POSE_DIM_HEADING = POSE_LAYOUT_HEADING[-1][1].stop


def pose_layout_json(heading_in_pose: bool = False) -> list[dict]:
    """The layout as JSON-able dicts ``{"name", "start", "stop", "kind"}`` (kind: root_swing,
    root_expmap, expmap or hinge)."""
    out = []
    for name, sl in pose_layout(heading_in_pose):
        n = sl.stop - sl.start
        kind = {"root_tilt": "root_swing", "root": "root_expmap"}.get(
            name, "hinge" if n == 1 else "expmap"
        )
        out.append({"name": name, "start": sl.start, "stop": sl.stop, "kind": kind})
    return out


# --- per-subject skeleton ------------------------------------------------------------------
class Skeleton(NamedTuple):
    """Per-subject bone geometry (mm, rest-pose frames parallel to the world frame).

    Attributes:
      body_offsets: (NUM_BODIES, 3) origin of each body in its parent's frame (row 0 unused: the
        pelvis position is an argument of the forward kinematics).
      hinge_axes: (NUM_BODIES, 3) unit hinge axis of the hinge bodies (knees, elbows) in their
        rest frame; zero rows elsewhere.
      point_offsets: (NUM_JOINTS, 3) for joints that are points fixed in a body (wrists, ankles,
        head top, toes), their offset in that body's frame; zero rows elsewhere.
    """

    body_offsets: jnp.ndarray
    hinge_axes: jnp.ndarray
    point_offsets: jnp.ndarray


def make_skeleton(body_offsets, hinge_axes, point_offsets, dtype=jnp.float32) -> Skeleton:
    """Build a :class:`Skeleton` from array-likes (checked for shape and finiteness)."""
    arrs = []
    for name, a, n in (
        ("body_offsets", body_offsets, NUM_BODIES),
        ("hinge_axes", hinge_axes, NUM_BODIES),
        ("point_offsets", point_offsets, NUM_JOINTS),
    ):
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (n, 3) or not np.all(np.isfinite(a)):
            raise ValueError(f"Skeleton.{name}: expected finite ({n}, 3), got {a.shape}")
        arrs.append(jnp.asarray(a, dtype=dtype))
    return Skeleton(*arrs)


def skeleton_to_numpy(skeleton: Skeleton) -> dict[str, np.ndarray]:
    """The skeleton as plain float64 arrays (for .npz files)."""
    return {k: np.asarray(v, dtype=np.float64) for k, v in skeleton._asdict().items()}


# An average adult (mm): the mean of the five HDM05 actors' ASF skeletons mapped onto this tree
# (rest pose = the ASF rest pose: T-pose, legs 20 degrees apart; facing +X, left towards +Y,
# Z up; standing height about 1.68 m). Regenerate with ``gcmfa.tracking.mocap.datasets`` (mean of
# ``load_clip(...).skeleton`` over one clip per actor).
_DEFAULT_BODY_OFFSETS = (
    (0.0, 0.0, 0.0),  # pelvis (unused: the pelvis position is an FK argument)
    (0.0, 0.0, 0.0),  # spine1 starts at the pelvis (ASF lowerback)
    (-15.1, 0.6, 139.2),  # spine2
    (-6.2, 0.0, 141.9),  # chest
    (-0.1, -0.2, 143.5),  # neck1 = thorax
    (-0.5, -2.3, 88.9),  # neck2
    (-7.4, 4.9, 88.0),  # head base
    (-12.7, 233.9, 178.3),  # l_upper_arm (l shoulder) in the chest frame
    (0.0, 278.9, 0.0),  # l_forearm (l elbow)
    (6.6, -230.2, 164.2),  # r_upper_arm
    (0.0, -277.0, 0.0),  # r_forearm
    (43.7, 86.4, -104.7),  # l_thigh (l hip) in the pelvis frame
    (0.0, 140.0, -384.8),  # l_shin (l knee)
    (43.7, -83.4, -104.7),  # r_thigh
    (0.0, -138.9, -381.5),  # r_shin
)
# flexion is positive: elbows bend the forearm forward, knees bend the shin backward
_DEFAULT_HINGE = {
    8: (0.5, 0.0, -0.866),
    10: (-0.5, 0.0, 0.866),
    12: (0.0, 0.9397, 0.342),
    14: (0.0, 0.9397, -0.342),
}
_DEFAULT_POINTS = {
    "l_wrist": (-0.6, 187.1, 1.0),
    "r_wrist": (-0.1, -180.9, 0.2),
    "l_ankle": (0.0, 146.6, -402.8),
    "r_ankle": (0.0, -148.5, -408.1),
    "head": (-2.8, 1.8, 91.6),
    "l_toe": (130.1, 168.8, -463.7),
    "r_toe": (131.8, -170.1, -467.4),
}


def default_skeleton(dtype=jnp.float32) -> Skeleton:
    """An average adult skeleton (the HDM05 actors' mean, about 1.68 m), for tests and defaults."""
    hinge = np.zeros((NUM_BODIES, 3))
    for b, ax in _DEFAULT_HINGE.items():
        hinge[b] = ax
    points = np.zeros((NUM_JOINTS, 3))
    for name, off in _DEFAULT_POINTS.items():
        points[JOINT_NAMES.index(name)] = off
    return make_skeleton(np.asarray(_DEFAULT_BODY_OFFSETS), hinge, points, dtype=dtype)
