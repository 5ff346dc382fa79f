"""Forward kinematics of the shared skeleton in JAX, and exp-map <-> rotation helpers.

``forward_kinematics(pose, heading, pelvis, skeleton) -> joints (NUM_JOINTS, 3)`` (mm, world
frame Z up) is the one function the mocap pipeline, the body model and the trackers share. It is
pure and jit/vmap-able; the loop over the 15 bodies is unrolled at trace time (no loop over
frames). The pose layout is documented in :mod:`gcmfa.tracking.mocap.skeleton`. A skeleton's rest
pose (:func:`rest_joints`) and the lengths of its drawn segments (:func:`bone_lengths`) come
from the same function.

Exponential maps (Grassia 1998): ``exp_map_to_matrix`` is Rodrigues' formula with Taylor
expansions near 0 (safe values and gradients); ``matrix_to_exp_map`` is the log map with
``|r| <= pi``; ``exp_map_continuity`` (numpy, over a sequence) replaces ``v`` by
``v (1 - 2 pi / |v|)`` where that is closer to the previous frame's vector, so that a sequence has
no jumps of 2 pi.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.tracking.mocap.skeleton import (
    BODY_DOF,
    BODY_PARENTS,
    JOINT_BODY,
    JOINT_IS_POINT,
    MARKER_INDEX,
    NUM_BODIES,
    SEGMENT_NAMES,
    SEGMENTS,
    Skeleton,
    pose_layout,
)


# --- rotations ------------------------------------------------------------------------------
def _skew(v):
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)], -2
    )


def exp_map_to_matrix(r: jnp.ndarray) -> jnp.ndarray:
    """Rodrigues' formula ``R = I + a [r]x + b [r]x^2`` with ``a = sin t / t``, ``b = (1 - cos t)/t^2``.

    Args:
      r: (..., 3) exponential map (axis * angle, radians).

    Returns:
      (..., 3, 3) rotation matrices. Values and gradients are finite at r = 0.
    """
    t2 = jnp.sum(r * r, axis=-1)
    small = t2 < 1e-8
    t2s = jnp.where(small, 1.0, t2)
    t = jnp.sqrt(t2s)
    a = jnp.where(small, 1.0 - t2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - t2 / 24.0, (1.0 - jnp.cos(t)) / t2s)
    k = _skew(r)
    eye = jnp.eye(3, dtype=r.dtype)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def rotation_z(angle: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) rotation about the world Z axis by ``angle`` (radians)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack(
        [jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2
    )


def matrix_to_exp_map(R: np.ndarray) -> np.ndarray:
    """Log map of rotation matrices (numpy, float64), ``|r| <= pi``.

    Args:
      R: (..., 3, 3) rotation matrices.

    Returns:
      (..., 3) exponential maps. Accurate near 0 and near pi (uses the quaternion route).
    """
    q = matrix_to_quaternion(R)
    return quaternion_to_exp_map(q)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) unit quaternions (w, x, y, z), w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack(
        [
            np.stack(
                [
                    1 + tr,
                    R[..., 2, 1] - R[..., 1, 2],
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 1, 0] - R[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 2, 1] - R[..., 1, 2],
                    1 + m00 - m11 - m22,
                    R[..., 0, 1] + R[..., 1, 0],
                    R[..., 0, 2] + R[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 0, 1] + R[..., 1, 0],
                    1 - m00 + m11 - m22,
                    R[..., 1, 2] + R[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 1, 0] - R[..., 0, 1],
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 1, 2] + R[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        -2,
    )  # (..., 4, 4): row k is 4 q_k q
    diag = np.stack([1 + tr, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    k = np.argmax(diag, axis=-1)
    row = np.take_along_axis(cand, k[..., None, None], axis=-2)[..., 0, :]
    q = row / np.linalg.norm(row, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quaternion_to_exp_map(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) -> (..., 3) exp-maps with ``|r| <= pi``."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0, -q, q)
    w = np.clip(q[..., 0], -1.0, 1.0)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / np.maximum(w, 1e-12))
    return v * scale[..., None]


def axis_angle_to_matrix_np(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations by ``angle`` (...,) radians about unit ``axis`` (..., 3) or (3,) -> (..., 3, 3)."""
    half = 0.5 * angle
    q = np.concatenate([np.cos(half)[..., None], np.sin(half)[..., None] * axis], axis=-1)
    return quaternion_to_matrix(q)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) -> (..., 3, 3) (numpy; normalises first)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def exp_map_continuity(r: np.ndarray, axis: int = 0, max_step: float = 1.0) -> np.ndarray:
    """Remove 2 pi jumps from a sequence of exp-maps (Grassia 1998), numpy, vectorised.

    A frame's vector v and ``v (1 - 2 pi / |v|)`` are the same rotation. The sequence is made
    continuous by making its quaternions sign-continuous (``q_t . q_{t-1} >= 0``, a cumulative
    product of signs) with the first frame at ``|r| <= pi``; the exp-map of a quaternion with
    w < 0 is the flipped vector (``|r| > pi``). So values stay at ``|r| <= pi`` unless the motion
    itself turns past pi, and never jump there. Rotations are represented up to an angle of
    2 pi (a turn past a full circle cannot be told apart from the log map; local joint rotations
    never come near it, and the heading is kept apart and unwrapped).

    Args:
      r: (T, ..., 3) exp-maps, frames along ``axis``.
      max_step: a frame whose rotation differs from the previous one's by more than this
        (radians) is a jump in the data itself; the sequence restarts there at |r| <= pi.

    Returns:
      Array of the same shape.
    """
    r = np.moveaxis(np.asarray(r, dtype=np.float64), axis, 0)
    q = exp_map_to_quaternion(r)
    if q.shape[0] == 0:
        return np.moveaxis(r, 0, axis)
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    d = np.where(dots < 0, -1.0, 1.0)
    # a jump of the rotation itself (a glitch in the data, not a 2 pi wrap of the chart) resets
    # to the canonical |r| <= pi representation instead of carrying the flip along
    reset = np.abs(dots) < np.cos(0.5 * max_step)
    d = np.where(reset, 1.0, d)
    head = np.ones((1,) + q.shape[1:-1])  # the first frame (so that T = 1 works too)
    c = np.cumprod(np.concatenate([head, d], axis=0), axis=0)
    start = np.concatenate([head.astype(bool), reset], axis=0)  # segment starts
    canon = np.where(q[..., 0] < 0, -1.0, 1.0)
    # per segment: the factor that makes its first frame canonical, taken at every frame from
    # the segment's first frame (the latest start at or before it): one pass, however many
    # segments (a hostile clip may jump at every frame)
    base = np.where(start, canon / c, 0.0)
    frame = np.arange(q.shape[0]).reshape((-1,) + (1,) * (start.ndim - 1))
    first = np.maximum.accumulate(np.where(start, frame, 0), axis=0)
    factor = np.take_along_axis(base, first, axis=0)
    q = q * (c * factor)[..., None]
    w = q[..., 0]
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    safe = s > 1e-12
    scale = np.where(safe, angle / np.where(safe, s, 1.0), 2.0 / np.where(w > 0, w, 1.0))
    out = v * scale[..., None]
    # where the rotation is the identity itself and w < 0 (angle 2 pi), keep the input
    out = np.where((~safe & (w < 0))[..., None], r, out)
    return np.moveaxis(out, 0, axis)


def exp_map_to_quaternion(r: np.ndarray) -> np.ndarray:
    """(..., 3) exp-maps -> (..., 4) unit quaternions (w, x, y, z), numpy."""
    r = np.asarray(r, dtype=np.float64)
    t = np.linalg.norm(r, axis=-1)
    half = 0.5 * t
    k = np.where(t > 1e-12, np.sin(half) / np.where(t > 1e-12, t, 1.0), 0.5 - t * t / 48.0)
    return np.concatenate([np.cos(half)[..., None], r * k[..., None]], axis=-1)


def exp_map_to_matrix_np(r: np.ndarray) -> np.ndarray:
    """Numpy float64 version of :func:`exp_map_to_matrix`."""
    return quaternion_to_matrix(exp_map_to_quaternion(r))


def rotation_z_np(angle: np.ndarray) -> np.ndarray:
    """Numpy float64 version of :func:`rotation_z`."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


def swing_twist_z(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split rotations as ``R = Rz(heading) @ exp([sx, sy, 0])`` (numpy).

    Returns:
      heading (...,) radians in (-pi, pi] and swing (..., 2), the x/y components of the swing's
      exp-map.
    """
    q = matrix_to_quaternion(R)
    heading = 2.0 * np.arctan2(q[..., 3], q[..., 0])
    heading = np.arctan2(np.sin(heading), np.cos(heading))
    Rz = rotation_z_np(heading)
    swing = np.swapaxes(Rz, -1, -2) @ R
    r = matrix_to_exp_map(swing)
    return heading, r[..., :2]


# --- forward kinematics ---------------------------------------------------------------------
def _local_rotations(pose, skeleton, heading_in_pose):
    """Local rotation of every body from the pose vector: list of (3, 3)."""
    layout = pose_layout(heading_in_pose)
    rots = []
    for b in range(NUM_BODIES):
        sl = layout[b][1]
        p = pose[sl]
        if b == 0:
            if heading_in_pose:
                rots.append(exp_map_to_matrix(p))
            else:
                rots.append(exp_map_to_matrix(jnp.concatenate([p, jnp.zeros((1,), p.dtype)])))
        elif BODY_DOF[b] == 1:
            rots.append(exp_map_to_matrix(p[0] * skeleton.hinge_axes[b]))
        else:
            rots.append(exp_map_to_matrix(p))
    return rots


def body_transforms(
    pose: jnp.ndarray,
    heading: jnp.ndarray,
    pelvis: jnp.ndarray,
    skeleton: Skeleton,
    heading_in_pose: bool = False,
) -> tuple[jnp.ndarray, jnp.ndarray]:
    """World rotations (NUM_BODIES, 3, 3) and origins (NUM_BODIES, 3) mm of every body.

    Args: see :func:`forward_kinematics`.
    """
    dtype = skeleton.body_offsets.dtype
    pose = jnp.asarray(pose, dtype)
    pelvis = jnp.asarray(pelvis, dtype)
    local = _local_rotations(pose, skeleton, heading_in_pose)
    rot = [None] * NUM_BODIES
    pos = [None] * NUM_BODIES
    rot[0] = rotation_z(jnp.asarray(heading, dtype)) @ local[0]
    pos[0] = pelvis
    for b in range(1, NUM_BODIES):
        p = BODY_PARENTS[b]
        rot[b] = rot[p] @ local[b]
        pos[b] = pos[p] + rot[p] @ skeleton.body_offsets[b]
    return jnp.stack(rot), jnp.stack(pos)


@functools.partial(jax.jit, static_argnames=("heading_in_pose",))
def forward_kinematics(
    pose: jnp.ndarray,
    heading: jnp.ndarray,
    pelvis: jnp.ndarray,
    skeleton: Skeleton,
    heading_in_pose: bool = False,
) -> jnp.ndarray:
    """Joint positions of the shared skeleton.

    Args:
      pose: (POSE_DIM,) pose vector (``POSE_DIM_HEADING`` if ``heading_in_pose``), layout in
        :mod:`gcmfa.tracking.mocap.skeleton`.
      heading: () yaw of the pelvis about world Z (radians).
      pelvis: (3,) pelvis position (mm, world frame, Z up).
      skeleton: the subject's :class:`Skeleton` (mm).
      heading_in_pose: the pose's first block is the full root exp-map (then heading is applied
        on top of it; pass 0).

    Returns:
      (NUM_JOINTS, 3) joint positions (mm), in the order of ``JOINT_NAMES`` (the first 15 are the
      HumanEva markers). vmap over leading axes for sequences or hypotheses.
    """
    rot, pos = body_transforms(pose, heading, pelvis, skeleton, heading_in_pose)
    body = jnp.asarray(JOINT_BODY)
    is_point = jnp.asarray(JOINT_IS_POINT)
    pts = pos[body] + jnp.einsum("jab,jb->ja", rot[body], skeleton.point_offsets)
    return jnp.where(is_point[:, None], pts, pos[body])


def markers_from_joints(joints: jnp.ndarray) -> jnp.ndarray:
    """The 15 HumanEva markers (``MARKER_NAMES`` order) from joints (..., NUM_JOINTS, 3)."""
    return joints[..., jnp.asarray(MARKER_INDEX), :]


def rest_joints(skeleton: Skeleton) -> jnp.ndarray:
    """Joint positions of the rest pose (all-zero pose, heading 0, pelvis at the origin)."""
    dim = pose_layout(False)[-1][1].stop
    dtype = skeleton.body_offsets.dtype
    return forward_kinematics(
        jnp.zeros((dim,), dtype), jnp.zeros((), dtype), jnp.zeros((3,), dtype), skeleton
    )


def bone_lengths(skeleton: Skeleton) -> dict[str, float]:
    """Rest-pose lengths (mm) of the drawn segments (``SEGMENT_NAMES``), from :func:`rest_joints`."""
    j = np.asarray(rest_joints(skeleton))
    return {
        name: float(np.linalg.norm(j[a] - j[b]))
        for name, (a, b) in zip(SEGMENT_NAMES, SEGMENTS, strict=True)
    }
