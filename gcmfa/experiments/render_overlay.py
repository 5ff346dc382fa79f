"""Render a held-out clip into a silhouette sequence and save overlay figures (paper Figs. 5-9).

Used by the demo: ``run(out_dir)`` renders ``clip`` (``ACTION:CLIP`` or a registry clip id; by
default the first test clip of ``walk``) with the default rig and a noise level, then draws the
ground-truth body over the silhouettes of all cameras for a few frames. A tracker's estimate can
be drawn later with :func:`gcmfa.tracking.observe.overlay.save_sequence_overlay` (``estimate=``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gcmfa.tracking.mocap import datasets
from gcmfa.tracking.mocap.lookup import resolve_clip
from gcmfa.tracking.observe.overlay import save_sequence_overlay
from gcmfa.tracking.observe.render import render_sequence


def run(
    out_dir,
    clip: str = "walk:0",
    frames: tuple[int, int] = (0, 120),
    noise: str = "realistic",
    seed: int = 0,
    overlay_frames=None,
) -> dict:
    """Render and overlay; returns a JSON-able summary with the paths written.

    Args:
      out_dir: folder for ``seq/`` (the sequence) and ``overlay.png``.
      clip: ``ACTION:CLIP`` or a clip id of :mod:`gcmfa.tracking.mocap.datasets`.
      frames: (start, stop) frames of the clip at 60 Hz.
      noise: noise level (``none``, ``light``, ``realistic``, ``heavy``).
      seed: noise seed.
      overlay_frames: frames of the sequence to draw (default: first, middle, last).
    """
    out_dir = Path(out_dir)
    clip_id = resolve_clip(clip)
    motion = datasets.load_clip(clip_id)
    start, stop = frames
    stop = min(stop, motion.num_frames)
    meta = render_sequence(
        out_dir / "seq",
        np.asarray(motion.pose)[start:stop],
        np.asarray(motion.heading)[start:stop],
        np.asarray(motion.pelvis)[start:stop],
        motion.skeleton,
        fps=float(motion.fps),
        noise=noise,
        seed=seed,
        source=clip_id,
        first_frame=start,
        force=True,  # this experiment's own sequence, rendered again by every run
    )
    n = meta["frames"]
    if overlay_frames is None:
        overlay_frames = sorted({0, n // 2, n - 1})
    png = save_sequence_overlay(out_dir / "overlay.png", out_dir / "seq", overlay_frames)
    return {
        "clip": clip_id,
        "sequence": str(out_dir / "seq"),
        "overlay": str(png),
        "frames": n,
        "noise": noise,
        "dropped": meta["dropped"],
    }
