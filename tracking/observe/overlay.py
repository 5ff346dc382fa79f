"""Overlay figures: the projected body over the silhouettes of every camera (paper Figs. 5-9).

One row per chosen frame, one column per camera. Each panel shows the observed silhouette (grey;
a dropped camera frame is blank and labelled), the outline of the projected capsule body of the
reference pose (green; usually the ground truth) and optionally of a second, estimated pose
(red; a tracker's output), with the skeleton's segments drawn as lines. Panels are cropped around
the subject unless ``crop=False``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError
from gcmfa.tracking.mocap.skeleton import make_skeleton
from gcmfa.tracking.observe.body import BodyModel, body_from_skeleton
from gcmfa.tracking.observe.camera import Camera, project_all
from gcmfa.tracking.observe.observations import read_mask
from gcmfa.tracking.observe.render import convex_hulls, outline_points
from gcmfa.tracking.observe.sequence import (
    Sequence,
    open_sequence,
    read_groundtruth,
    silhouette_path,
)

REFERENCE_COLOUR = "#1b9e4b"
ESTIMATE_COLOUR = "#d62728"


def overlay_figure(
    masks,
    cameras: Camera,
    body: BodyModel,
    joints,
    estimate=None,
    camera_names=None,
    frame_labels=None,
    crop: bool = True,
    margin_px: float = 40.0,
    panel_inches: float = 2.4,
):
    """Build the overlay figure.

    Args:
      masks: (F, C, H, W) silhouettes (a ``None`` entry per camera frame is allowed in a list).
      cameras: stacked cameras (C, ...).
      body: the capsule :class:`~gcmfa.tracking.observe.body.BodyModel`.
      joints: (F, J, 3) reference poses (mm).
      estimate: optional (F, J, 3) second poses drawn in red.
      camera_names: C names; frame_labels: F labels (e.g. frame numbers).
      crop: crop each panel around the projected subject.

    Returns:
      A matplotlib ``Figure``.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    joints = np.asarray(joints, np.float64)
    num_frames, num_cams = joints.shape[0], len(masks[0])
    names = camera_names or [f"C{c + 1}" for c in range(num_cams)]
    labels = frame_labels if frame_labels is not None else list(range(num_frames))
    ref_out = outline_points(joints, body, cameras)  # (F, C, P, K, 2)
    est_out = outline_points(np.asarray(estimate), body, cameras) if estimate is not None else None
    uv_ref = np.asarray(project_all(cameras, joints))  # (C, F, J, 2)
    uv_est = (
        np.asarray(project_all(cameras, np.asarray(estimate))) if estimate is not None else None
    )
    fig, axes = plt.subplots(
        num_frames,
        num_cams,
        figsize=(panel_inches * num_cams, panel_inches * 1.25 * num_frames),
        squeeze=False,
    )
    seg = list(zip(body.joint_start, body.joint_end, strict=True))
    for f in range(num_frames):
        for c in range(num_cams):
            ax = axes[f, c]
            m = masks[f][c]
            if m is None:
                h, w = np.shape(next(x for x in masks[f] if x is not None))
                ax.imshow(np.full((h, w), 0.9), cmap="gray", vmin=0, vmax=1)
                ax.text(0.5, 0.5, "dropped", transform=ax.transAxes, ha="center", color="k")
            else:
                h, w = np.shape(m)
                ax.imshow(
                    np.asarray(m) > 0, cmap="gray_r", vmin=0, vmax=3.0, interpolation="nearest"
                )
            sets = [(ref_out, uv_ref, REFERENCE_COLOUR)]
            if est_out is not None:
                sets.append((est_out, uv_est, ESTIMATE_COLOUR))
            for outl, uv, colour in sets:
                for hull in convex_hulls(outl[f, c]):
                    closed = np.vstack([hull, hull[:1]])
                    ax.plot(closed[:, 0], closed[:, 1], color=colour, lw=0.8)
                for a, b in seg:
                    ax.plot(uv[c, f, [a, b], 0], uv[c, f, [a, b], 1], color=colour, lw=1.2)
            if crop:
                pts = ref_out[f, c].reshape(-1, 2)
                lo, hi = pts.min(axis=0) - margin_px, pts.max(axis=0) + margin_px
                ax.set_xlim(max(lo[0], 0), min(hi[0], w - 1))
                ax.set_ylim(min(hi[1], h - 1), max(lo[1], 0))
            else:
                ax.set_xlim(0, w - 1)
                ax.set_ylim(h - 1, 0)
            ax.set_xticks([])
            ax.set_yticks([])
            if f == 0:
                ax.set_title(names[c], fontsize=9)
            if c == 0:
                ax.set_ylabel(f"frame {labels[f]}", fontsize=9)
    fig.tight_layout()
    return fig


def save_sequence_overlay(
    path: str | os.PathLike,
    seq,
    frames,
    estimate=None,
    body: BodyModel | None = None,
    crop: bool = True,
    dpi: int = 110,
) -> Path:
    """Overlay the ground-truth body (and optionally an estimate) on a sequence's silhouettes.

    Args:
      path: the PNG to write (atomically).
      seq: a :class:`gcmfa.tracking.observe.sequence.Sequence` or its folder.
      frames: the frame indices to show (rows).
      estimate: optional (len(frames), J, 3) estimated joints for those frames.
      body: the capsule model (default: from the ground truth's skeleton).

    Returns:
      The path written.
    """
    import matplotlib.pyplot as plt

    if not isinstance(seq, Sequence):
        seq = open_sequence(seq)
    gt = read_groundtruth(seq)
    if gt is None or "joints" not in gt:
        raise InputError(f"{seq.root}: the overlay needs groundtruth.npz with joints")
    frames = [int(f) for f in frames]
    if any(f < 0 or f >= seq.num_frames for f in frames):
        raise InputError(f"frames: out of range 0..{seq.num_frames - 1}")
    if body is None:
        skel = make_skeleton(
            gt["skeleton_body_offsets"], gt["skeleton_hinge_axes"], gt["skeleton_point_offsets"]
        )
        body = body_from_skeleton(skel)
    masks = [
        [
            read_mask(silhouette_path(seq.root, n, f), seq.width, seq.height)
            for n in seq.camera_names
        ]
        for f in frames
    ]
    fig = overlay_figure(
        masks,
        seq.cameras,
        body,
        gt["joints"][frames],
        estimate=estimate,
        camera_names=seq.camera_names,
        frame_labels=frames,
        crop=crop,
    )
    path = Path(path)
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    return path
