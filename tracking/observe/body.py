"""The body model: Sidenbladh-style tapered capsules on the 13-body skeleton.

Each rigid part is a *tapered capsule*: the convex hull of two spheres centred on the part's
axis, of radius ``radius_start`` and ``radius_end``. It is the truncated cone of Sidenbladh et
al. (2000) with rounded ends; its projection is (to first order) a 2-D tapered capsule, which
makes the render-free likelihood's "distance to the nearest projected limb" exact for the union of
parts (``notes/tracking_anchors.md`` §3.4). The axis of part p runs between two joints of the
skeleton (``gcmfa.tracking.mocap.skeleton.SEGMENTS``), shortened at either end by the fractions
``trim_start`` / ``trim_end`` of its length, so that e.g. the head's sphere ends at the head top.

Radii are fixed fractions of each segment's rest length (Sidenbladh's cylinders are sized from the
subject's limb lengths the same way), looked up by the names of the segment's joints
(:data:`RADIUS_FRACTIONS`). Everything here takes joint positions (..., J, 3) in mm, so it works
with any forward kinematics; :func:`body_parts_from_pose` is the thin wrapper around
``gcmfa.tracking.mocap.kinematics.forward_kinematics``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap.kinematics import forward_kinematics, rest_joints
from gcmfa.tracking.mocap.skeleton import JOINT_NAMES, SEGMENTS


class BodyModel(NamedTuple):
    """Static description of the capsules (NumPy arrays; P parts).

    Attributes:
      joint_start: (P,) int, index of the joint where the part's axis starts.
      joint_end: (P,) int, index of the joint where it ends.
      radius_start: (P,) mm, sphere radius at the start of the axis.
      radius_end: (P,) mm, sphere radius at the end.
      trim_start: (P,) fraction of the joint-to-joint segment cut from the start of the axis.
      trim_end: (P,) fraction cut from the end.
    """

    joint_start: np.ndarray
    joint_end: np.ndarray
    radius_start: np.ndarray
    radius_end: np.ndarray
    trim_start: np.ndarray
    trim_end: np.ndarray


class BodyParts(NamedTuple):
    """Posed capsules: start (..., P, 3), end (..., P, 3) mm; radius_start, radius_end (P,) mm."""

    start: jax.Array
    end: jax.Array
    radius_start: jax.Array
    radius_end: jax.Array


# (keyword of the end joint, keyword of the start joint or "", radius at start, radius at end,
#  both as fractions of the segment length, and whether the end sphere stops at the end joint).
# The first matching rule wins; keywords are matched case-insensitively against joint names
# (those of gcmfa.tracking.mocap.skeleton: e.g. the pelvis part runs l_hip -> r_hip, the torso
# pelvis -> thorax, the head thorax -> head top). Typical adult values (mm) that these give for
# the default skeleton: pelvis 95, torso 125 -> 115, neck/head 60 -> 95, upper arm 46 -> 36,
# forearm 35 -> 26, thigh 80 -> 55, shin 51 -> 37, foot 38 -> 30.
RADIUS_FRACTIONS = (
    ("hip", "hip", 0.5, 0.5, False),  # pelvis: hip to hip
    ("knee", "", 0.19, 0.13, False),  # thigh
    ("ankle", "", 0.125, 0.09, False),  # shin
    ("toe", "", 0.25, 0.2, True),  # foot
    ("foot", "", 0.25, 0.2, True),
    ("elbow", "", 0.16, 0.125, False),  # upper arm
    ("wrist", "", 0.145, 0.11, False),  # forearm
    ("hand", "", 0.4, 0.3, True),
    ("head", "", 0.17, 0.26, True),  # neck and head: thorax (or neck) to head top
    ("shoulder", "", 0.3, 0.26, False),  # clavicle / shoulder girdle
    ("hip", "pelvis", 0.9, 0.9, False),  # pelvis-to-hip: a hip "ball"
    ("hip", "root", 0.9, 0.9, False),
    ("neck", "", 0.27, 0.25, False),  # torso: pelvis (or spine) to neck / thorax
    ("thorax", "", 0.36, 0.33, False),
    ("chest", "", 0.27, 0.27, False),
    ("spine", "", 0.3, 0.3, False),
)
DEFAULT_FRACTION = 0.15


def _rule_for(start_name: str, end_name: str):
    s, e = start_name.lower(), end_name.lower()
    for end_kw, start_kw, r0, r1, stop in RADIUS_FRACTIONS:
        if end_kw in e and start_kw in s:
            return r0, r1, stop
    return DEFAULT_FRACTION, DEFAULT_FRACTION, False


def body_from_joints(
    rest_joints, segments, joint_names=None, radius_fractions=None, min_radius_mm=15.0
) -> BodyModel:
    """Size the capsules from the subject's bone lengths.

    Args:
      rest_joints: (J, 3) joint positions of the subject in any pose (only lengths are used), mm.
      segments: sequence of P (joint_start, joint_end) index pairs.
      joint_names: J names used to pick each part's radius fractions (:data:`RADIUS_FRACTIONS`);
        without names every part gets :data:`DEFAULT_FRACTION`.
      radius_fractions: optional (P, 2) array overriding the fractions (start, end).
      min_radius_mm: lower bound on any radius.

    Returns:
      A :class:`BodyModel`.
    """
    rest = np.asarray(rest_joints, np.float64)
    seg = np.asarray(segments, np.int64).reshape(-1, 2)
    if rest.ndim != 2 or rest.shape[1] != 3:
        raise InputError(f"rest_joints: expected shape (J, 3), got {rest.shape}")
    if seg.size == 0 or seg.min() < 0 or seg.max() >= rest.shape[0]:
        raise InputError("segments: joint indices out of range")
    lengths = np.linalg.norm(rest[seg[:, 1]] - rest[seg[:, 0]], axis=1)
    if np.any(lengths <= 1e-6):
        raise InputError("segments: a segment has zero length")
    r0 = np.empty(len(seg))
    r1 = np.empty(len(seg))
    stop = np.zeros(len(seg), bool)
    for p, (a, b) in enumerate(seg):
        if joint_names is not None:
            r0[p], r1[p], stop[p] = _rule_for(joint_names[a], joint_names[b])
        else:
            r0[p], r1[p] = DEFAULT_FRACTION, DEFAULT_FRACTION
    if radius_fractions is not None:
        rf = np.asarray(radius_fractions, np.float64).reshape(len(seg), 2)
        r0, r1 = rf[:, 0], rf[:, 1]
    rad0 = np.maximum(r0 * lengths, min_radius_mm)
    rad1 = np.maximum(r1 * lengths, min_radius_mm)
    # A part whose end is a body extremity (head top, toe, hand tip) stops its sphere there.
    trim_end = np.where(stop, np.minimum(rad1 / lengths, 0.45), 0.0)
    trim_start = np.zeros(len(seg))
    return BodyModel(
        joint_start=seg[:, 0],
        joint_end=seg[:, 1],
        radius_start=rad0,
        radius_end=rad1,
        trim_start=trim_start,
        trim_end=trim_end,
    )


def body_parts(joints: jax.Array, body: BodyModel) -> BodyParts:
    """Pose the capsules from joint positions.

    Args:
      joints: (..., J, 3) joint positions, mm (any leading batch shape).
      body: the :class:`BodyModel`.

    Returns:
      :class:`BodyParts` with start, end (..., P, 3) and the radii (P,).
    """
    a = jnp.take(joints, body.joint_start, axis=-2)
    b = jnp.take(joints, body.joint_end, axis=-2)
    d = b - a
    t0 = jnp.asarray(body.trim_start, joints.dtype)[:, None]
    t1 = jnp.asarray(body.trim_end, joints.dtype)[:, None]
    return BodyParts(
        start=a + t0 * d,
        end=b - t1 * d,
        radius_start=jnp.asarray(body.radius_start, joints.dtype),
        radius_end=jnp.asarray(body.radius_end, joints.dtype),
    )


def body_parts_from_pose(pose, heading, pelvis, skeleton, body: BodyModel) -> BodyParts:
    """Pose the capsules from a pose vector via the shared forward kinematics (one pose).

    Args:
      pose: (D,) pose vector; heading: () radians; pelvis: (3,) mm; skeleton: the subject's
        ``gcmfa.tracking.mocap.skeleton.Skeleton``; body: the :class:`BodyModel`.
    """
    return body_parts(forward_kinematics(pose, heading, pelvis, skeleton), body)


def body_from_skeleton(skeleton, radius_fractions=None) -> BodyModel:
    """Size the capsules of :data:`gcmfa.tracking.mocap.skeleton.SEGMENTS` from a subject's skeleton."""
    rest = np.asarray(rest_joints(skeleton), np.float64)
    return body_from_joints(rest, SEGMENTS, JOINT_NAMES, radius_fractions)


def check_body_variation(sd: float) -> float:
    """``sd`` of :func:`vary_body` as a float, or a one-line :class:`InputError`."""
    sd = float(sd)
    if not np.isfinite(sd) or sd < 0:
        raise InputError(f"body variation must be a finite number >= 0, got {sd}")
    return sd


def vary_body(body: BodyModel, sd: float, rng: np.random.Generator) -> BodyModel:
    """A subject whose flesh and clothes differ from the tracker's capsules.

    Each part's two radii are scaled by one factor ``exp(sd z)``, ``z ~ N(0, 1)`` independently
    per part (left and right too: clothes and muscle are not symmetric), so the rendered
    silhouettes come from a body the trackers do not know, as on real video where the capsule
    model is fitted by hand. Axis lengths stay those of the skeleton (HumanEva measures them).

    Args:
      body: the capsules of :func:`body_from_skeleton`.
      sd: standard deviation of the log scale factor (0: ``body`` unchanged).
      rng: the generator of the factors.
    """
    if check_body_variation(sd) == 0:
        return body
    f = np.exp(sd * rng.standard_normal(len(body.radius_start)))
    return body._replace(radius_start=body.radius_start * f, radius_end=body.radius_end * f)


def sample_surface_points(parts: BodyParts, num_along: int = 5, num_around: int = 8):
    """Points on the capsules' surfaces (for tests: every one must fall inside the silhouette).

    Returns:
      (..., P * num_along * num_around, 3) mm.
    """
    t = jnp.linspace(0.0, 1.0, num_along)
    axis = parts.end - parts.start
    length = jnp.linalg.norm(axis, axis=-1, keepdims=True)
    u = axis / jnp.maximum(length, 1e-9)
    helper = jnp.where(
        jnp.abs(u[..., 2:3]) < 0.9, jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0, 0])
    )
    e1 = jnp.cross(u, helper)
    e1 = e1 / jnp.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = jnp.cross(u, e1)
    ang = jnp.linspace(0.0, 2 * jnp.pi, num_around, endpoint=False)
    centres = parts.start[..., None, :] + t[:, None] * axis[..., None, :]  # (..., P, A, 3)
    radii = parts.radius_start[:, None] + t * (parts.radius_end - parts.radius_start)[:, None]
    ring = (
        jnp.cos(ang)[:, None] * e1[..., None, None, :]
        + jnp.sin(ang)[:, None] * e2[..., None, None, :]
    )  # (..., P, 1, K, 3)
    pts = centres[..., None, :] + radii[..., None, None] * ring
    return pts.reshape(*pts.shape[:-4], -1, 3)
