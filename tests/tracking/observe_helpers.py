"""Shared helpers of the observation-side tests: a standing subject given as joint positions.

The tests of camera/body/render/likelihood do not need the pose vector: they work on joints
(J, 3) directly, and perturb them by rotating whole sub-trees about their parent joints (bone
lengths preserved) plus a global translation.
"""

from __future__ import annotations

import numpy as np

JOINT_NAMES = (
    "pelvis",
    "neck",
    "head",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_hip",
    "r_knee",
    "r_ankle",
    "r_toe",
    "l_hip",
    "l_knee",
    "l_ankle",
    "l_toe",
)
PARENTS = (-1, 0, 1, 1, 3, 4, 1, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15)
SEGMENTS = tuple((p, j) for j, p in enumerate(PARENTS) if p >= 0)


def standing_joints(x=0.0, y=0.0, yaw_deg=0.0) -> np.ndarray:
    """A 1.75 m subject mid-stride, arms slightly off the body, (17, 3) mm, Z up."""
    j = np.array(
        [
            [0, 0, 980],  # pelvis
            [0, 10, 1480],  # neck
            [0, 20, 1750],  # head top
            [-180, 0, 1440],  # r shoulder
            [-230, 60, 1160],  # r elbow
            [-250, 180, 930],  # r wrist
            [180, 0, 1440],  # l shoulder
            [240, -80, 1170],  # l elbow
            [260, -60, 920],  # l wrist
            [-95, 0, 930],  # r hip
            [-110, 140, 540],  # r knee
            [-120, 60, 110],  # r ankle
            [-125, 230, 40],  # r toe
            [95, 0, 930],  # l hip
            [105, -100, 530],  # l knee
            [110, -180, 110],  # l ankle
            [115, -20, 40],  # l toe
        ],
        np.float64,
    )
    a = np.deg2rad(yaw_deg)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    return j @ R.T + np.array([x, y, 0.0])


def _rotation(axis, angle):
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _subtree(j):
    out = [j]
    for k, p in enumerate(PARENTS):
        if p == j:
            out += _subtree(k)
    return out


def perturb(joints, scale, rng, translation_mm=60.0) -> np.ndarray:
    """Rotate every sub-tree about its parent joint by ~scale rad and translate by ~scale*60 mm."""
    out = np.array(joints, np.float64)
    for j in range(1, len(PARENTS)):
        p = PARENTS[j]
        R = _rotation(rng.standard_normal(3), scale * rng.standard_normal())
        idx = _subtree(j)
        out[idx] = (out[idx] - out[p]) @ R.T + out[p]
    return out + scale * translation_mm * rng.standard_normal(3)


def scaled_rig(scale=0.5):
    """The default rig at a reduced image size (same views): (names, cameras, width, height)."""
    from gcmfa.tracking.observe import camera as cm

    w, h = int(cm.DEFAULT_WIDTH * scale), int(cm.DEFAULT_HEIGHT * scale)
    names, cams = cm.default_rig(w, h)
    return names, cams, w, h
