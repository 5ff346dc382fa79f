"""Per-frame preprocessing of multi-view silhouettes for the chamfer likelihood.

A tracker calls :func:`preprocess_masks` (masks in memory) or :func:`load_frame` (PNGs of a
sequence) once per frame; the result, a :class:`FrameObservation` of arrays stacked over
cameras, is what :mod:`gcmfa.tracking.observe.likelihood` consumes for every hypothesis.

Per camera it holds:

- the Euclidean **distance transform to the silhouette** (0 on foreground pixels). OpenCV's
  ``cv2.distanceTransform`` measures the distance to the nearest *zero* pixel, so it is applied to
  the inverted mask (foreground = 0), with ``DIST_MASK_PRECISE`` (exact);
- a fixed-size random **sample of silhouette pixels**, half from the silhouette contour and half
  from its interior by default, drawn with replacement when the silhouette is small, so the
  shapes never depend on the data;
- a **valid** flag.

Bad cameras are a *documented skip*, not an error, because they happen in real data: a missing
PNG (dropped frame), an empty silhouette (the subject left the view or background subtraction
failed) and an all-foreground one (a lighting change: no information) make that camera invalid,
and the likelihood ignores it. When no camera of a frame is valid, :func:`preprocess_masks` and
:func:`load_frame` return ``None`` and the tracker should predict without an update. With
``on_bad="raise"`` those cases raise :class:`~gcmfa.errors.InputError` instead. An unreadable,
damaged or 16-bit PNG or a PNG of the wrong size is always an :class:`~gcmfa.errors.InputError`
(:func:`read_mask`; :func:`gcmfa.tracking.observe.sequence.open_sequence` has checked every PNG's
structure up front, this checks the image data as the frame is read).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.observe.pngfile import check_png, read_png_bytes
from gcmfa.tracking.observe.sequence import Sequence, open_sequence, silhouette_path

#: Default number of silhouette samples per camera.
DEFAULT_NUM_SAMPLES = 192


class FrameObservation(NamedTuple):
    """One frame of C cameras, ready for the likelihood.

    Attributes:
      distance: (C, H, W) float32, distance (px) from each pixel to the nearest silhouette pixel.
      samples: (C, S, 2) float32 pixel coordinates (u, v) of silhouette samples.
      valid: (C,) float32, 1 for a usable camera, 0 for a skipped one.
    """

    distance: np.ndarray
    samples: np.ndarray
    valid: np.ndarray


def foreground_fraction_bounds() -> tuple[float, float]:
    """A mask is usable if its foreground fraction lies strictly inside these bounds."""
    return (0.0, 0.98)


def _check_mask(mask, name: str):
    """Return a reason why a mask is unusable, or ``None``."""
    frac = float(np.count_nonzero(mask)) / mask.size
    lo, hi = foreground_fraction_bounds()
    if frac <= lo:
        return f"{name}: empty silhouette (no foreground pixel)"
    if frac >= hi:
        return f"{name}: all-foreground silhouette ({100 * frac:.1f}% foreground)"
    return None


def distance_to_silhouette(mask: np.ndarray) -> np.ndarray:
    """Euclidean distance (px) of every pixel to the nearest foreground pixel, (H, W) float32."""
    background = (mask == 0).astype(np.uint8)  # foreground -> 0: the pixels measured *to*
    return cv2.distanceTransform(background, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def sample_silhouette(
    mask: np.ndarray, num_samples: int, rng: np.random.Generator, contour_fraction: float = 0.5
) -> np.ndarray:
    """A fixed-size sample of silhouette pixels: (num_samples, 2) float32 (u, v).

    ``contour_fraction`` of them come from the boundary pixels of the silhouette (foreground
    pixels with a background 4-neighbour), the rest from all foreground pixels.
    """
    fg = (mask > 0).astype(np.uint8)
    eroded = cv2.erode(fg, np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8))
    vc, uc = np.nonzero(fg - eroded)
    vf, uf = np.nonzero(fg)
    n_contour = int(round(contour_fraction * num_samples)) if uc.size else 0
    ic = rng.integers(0, max(uc.size, 1), n_contour)
    iff = rng.integers(0, uf.size, num_samples - n_contour)
    u = np.concatenate([uc[ic], uf[iff]]).astype(np.float32)
    v = np.concatenate([vc[ic], vf[iff]]).astype(np.float32)
    return np.stack([u, v], axis=1)


def preprocess_masks(
    masks,
    num_samples: int = DEFAULT_NUM_SAMPLES,
    rng: np.random.Generator | int | None = 0,
    contour_fraction: float = 0.5,
    width: int | None = None,
    height: int | None = None,
    on_bad: str = "skip",
    names=None,
) -> FrameObservation | None:
    """Distance transforms and silhouette samples of one frame.

    Args:
      masks: sequence of C masks (H, W) (nonzero = foreground), or ``None`` for a missing one.
      num_samples: silhouette samples S per camera.
      rng: a NumPy generator or a seed.
      contour_fraction: share of the samples taken on the silhouette contour.
      width, height: expected image size (taken from the first mask if not given).
      on_bad: ``"skip"`` (documented skip, see the module docstring) or ``"raise"``.
      names: C names for messages (default ``camera 0``, ...).

    Returns:
      A :class:`FrameObservation`, or ``None`` when no camera is usable.
    """
    if on_bad not in ("skip", "raise"):
        raise ValueError(f"on_bad must be 'skip' or 'raise', got {on_bad!r}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    masks = list(masks)
    names = list(names) if names is not None else [f"camera {c}" for c in range(len(masks))]
    if height is None or width is None:
        first = next((m for m in masks if m is not None), None)
        if first is None:
            if on_bad == "raise":
                raise InputError("frame: every camera's silhouette is missing")
            return None
        height, width = np.shape(first)[:2]
    dist = np.full((len(masks), height, width), float(width + height), np.float32)
    samples = np.zeros((len(masks), num_samples, 2), np.float32)
    valid = np.zeros(len(masks), np.float32)
    for c, m in enumerate(masks):
        if m is None:
            if on_bad == "raise":
                raise InputError(f"{names[c]}: silhouette missing")
            continue
        m = np.asarray(m)
        if m.ndim != 2 or m.shape != (height, width):
            raise InputError(
                f"{names[c]}: silhouette is {m.shape[1] if m.ndim > 1 else '?'}x{m.shape[0]}, "
                f"expected {width}x{height}"
            )
        reason = _check_mask(m, names[c])
        if reason is not None:
            if on_bad == "raise":
                raise InputError(reason)
            continue
        dist[c] = distance_to_silhouette(m)
        samples[c] = sample_silhouette(m, num_samples, rng, contour_fraction)
        valid[c] = 1.0
    if not valid.any():
        return None
    return FrameObservation(distance=dist, samples=samples, valid=valid)


def read_mask(path: str | os.PathLike, width: int | None = None, height: int | None = None):
    """Read one silhouette PNG as an (H, W) uint8 mask; ``None`` if the file does not exist.

    Foreground is a value above 127 (or 1 in a 0/1 mask); colour images are read as grey. The
    file is checked before it is decoded (:func:`~gcmfa.tracking.observe.pngfile.check_png`
    and its image data), so a damaged PNG is refused with one message.

    Raises:
      InputError: the file exists but is not a readable 8-bit PNG, or has the wrong size.
    """
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return None
    data = read_png_bytes(path)
    info = check_png(data, path, width, height)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    except cv2.error as err:
        raise InputError(f"{path}: not a readable image ({err})") from None
    if img is None or img.ndim != 2 or img.dtype != np.uint8:
        raise InputError(f"{path}: not a readable image")
    if img.shape != (info.height, info.width):
        raise InputError(f"{path}: not a readable image (decoded as {img.shape})")
    threshold = 0 if img.max() == 1 else 127  # accept 0/1 masks as well as 0/255
    return np.where(img > threshold, 255, 0).astype(np.uint8)


def load_frame(
    seq,
    frame: int,
    num_samples: int = DEFAULT_NUM_SAMPLES,
    seed: int = 0,
    contour_fraction: float = 0.5,
    on_bad: str = "skip",
) -> FrameObservation | None:
    """Read and preprocess the silhouettes of one frame of a sequence.

    Args:
      seq: a :class:`gcmfa.tracking.observe.sequence.Sequence` or a sequence folder.
      frame: the frame index (PNG ``%06d``).
      num_samples, contour_fraction, on_bad: as :func:`preprocess_masks`.
      seed: silhouette samples are drawn from ``default_rng((seed, frame))`` (reproducible).

    Returns:
      A :class:`FrameObservation`, or ``None`` if no camera of this frame is usable.
    """
    if not isinstance(seq, Sequence):
        seq = open_sequence(seq)
    masks = [
        read_mask(silhouette_path(seq.root, name, frame), seq.width, seq.height)
        for name in seq.camera_names
    ]
    return preprocess_masks(
        masks,
        num_samples=num_samples,
        rng=np.random.default_rng((seed, frame)),
        contour_fraction=contour_fraction,
        width=seq.width,
        height=seq.height,
        on_bad=on_bad,
        names=[str(silhouette_path(seq.root, n, frame)) for n in seq.camera_names],
    )
