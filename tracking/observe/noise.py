"""A background-subtraction noise model for rendered silhouettes.

Real silhouettes (HumanEva's ``BackgroundSubtraction.m``: a per-pixel Gaussian-mixture background,
a likelihood threshold, then connected components of at least ``min_area = 10`` pixels; see
``notes/tracking_anchors.md`` §2.4) differ from the exact body outline in a few typical ways.
:func:`corrupt_silhouettes` applies them, in this order, to each camera's mask:

1. **shadow**: a flat dark region on the floor under the feet is classified foreground
   (the polygon comes from :func:`gcmfa.tracking.observe.render.shadow_outlines`);
2. **ragged edges**: the boundary moves in and out by a spatially correlated random amount
   (threshold of the signed distance plus a smoothed random field);
3. **missing parts**: a disc of the body whose colour matches the background disappears
   (an arm or a lower leg goes missing);
4. **merged parts**: a morphological closing in a local window joins nearby limbs
   (arms against the torso, the two legs);
5. **holes** inside the body and **spurious blobs** in the background (flicker, reflections);
6. small connected components (< ``min_area`` pixels) are removed, as HumanEva does;
7. **dropped frame**: the camera's frame is lost (returned as ``None``; on disk: no PNG).

Every amount is a field of the frozen dataclass :class:`NoiseParams`; :data:`NOISE_LEVELS`
holds the documented levels ``none``, ``light``, ``realistic`` and ``heavy``. Counts are Poisson
per camera frame, sizes uniform in the given pixel ranges (at 640 x 480; they scale with
the image width).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from gcmfa.errors import InputError


@dataclasses.dataclass(frozen=True)
class NoiseParams:
    """Amounts of each corruption (per camera frame; pixel sizes are for a 640-pixel-wide image).

    Attributes:
      shadow_prob: probability that the floor shadow under the feet is foreground.
      shadow_scale: (low, high) scale of the shadow ellipse relative to ``shadow_outlines``'s.
      edge_amplitude: standard deviation (px) of the boundary displacement; 0 = crisp edges.
      edge_scale: correlation length (px) of the boundary displacement.
      missing_prob: probability that a part of the body goes missing.
      missing_radius: (low, high) radius (px) of the missing disc.
      merge_prob: probability of one merge (local closing) event.
      merge_kernel: (low, high) size (px) of the closing kernel.
      holes_mean: mean number of holes inside the body.
      hole_radius: (low, high) hole radius (px).
      blobs_mean: mean number of spurious background blobs.
      blob_radius: (low, high) blob radius (px).
      blob_near_body: fraction of blobs placed near the body (within ~1.5 body widths).
      min_area: connected components below this many pixels are removed (HumanEva: 10); 0 = off.
      drop_prob: probability that a camera frame is dropped.
    """

    shadow_prob: float = 0.0
    shadow_scale: tuple[float, float] = (0.6, 1.0)
    edge_amplitude: float = 0.0
    edge_scale: float = 3.0
    missing_prob: float = 0.0
    missing_radius: tuple[float, float] = (8.0, 18.0)
    merge_prob: float = 0.0
    merge_kernel: tuple[float, float] = (7.0, 15.0)
    holes_mean: float = 0.0
    hole_radius: tuple[float, float] = (2.0, 6.0)
    blobs_mean: float = 0.0
    blob_radius: tuple[float, float] = (2.0, 8.0)
    blob_near_body: float = 0.5
    min_area: int = 0
    drop_prob: float = 0.0

    def is_clean(self) -> bool:
        """True when this level changes nothing."""
        return self == NoiseParams()


#: The amounts of the documented levels, one row per field: (light, realistic, heavy). Fields
#: not listed keep their defaults at every level; ``none`` is all defaults (clean).
_LEVEL_NAMES = ("light", "realistic", "heavy")
_LEVEL_AMOUNTS = {
    "shadow_prob": (0.2, 0.6, 0.9),
    "shadow_scale": ((0.4, 0.7), (0.6, 1.0), (0.8, 1.3)),
    "edge_amplitude": (0.7, 1.5, 2.5),
    "edge_scale": (3.0, 4.0, 5.0),
    "missing_prob": (0.0, 0.15, 0.4),
    "missing_radius": ((8.0, 18.0), (8.0, 16.0), (12.0, 24.0)),
    "merge_prob": (0.05, 0.25, 0.5),
    "merge_kernel": ((5.0, 9.0), (7.0, 13.0), (9.0, 19.0)),
    "holes_mean": (1.0, 4.0, 10.0),
    "hole_radius": ((1.5, 3.5), (2.0, 6.0), (3.0, 9.0)),
    "blobs_mean": (1.0, 3.0, 8.0),
    "blob_radius": ((1.5, 4.0), (2.0, 8.0), (3.0, 14.0)),
    "min_area": (10, 10, 10),
    "drop_prob": (0.0, 0.01, 0.04),
}
#: The documented noise levels of ``gcmfa render --noise``.
NOISE_LEVELS: dict[str, NoiseParams] = {
    "none": NoiseParams(),
    **{
        name: NoiseParams(**{field: amounts[i] for field, amounts in _LEVEL_AMOUNTS.items()})
        for i, name in enumerate(_LEVEL_NAMES)
    },
}


def noise_params(level: str | NoiseParams) -> NoiseParams:
    """The :class:`NoiseParams` of a level name (``none``, ``light``, ``realistic``, ``heavy``)."""
    if isinstance(level, NoiseParams):
        return level
    try:
        return NOISE_LEVELS[level]
    except KeyError:
        raise InputError(
            f"--noise: unknown level {level!r}; choose one of {', '.join(NOISE_LEVELS)}"
        ) from None


def _ellipse(mask, centre, radius, rng, value):
    axes = (max(1, int(round(radius))), max(1, int(round(radius * rng.uniform(0.5, 1.0)))))
    cv2.ellipse(
        mask,
        (int(round(centre[0])), int(round(centre[1]))),
        axes,
        float(rng.uniform(0, 180)),
        0,
        360,
        int(value),
        -1,
    )


def _random_field(shape, scale, rng):
    """Smooth Gaussian random field of unit standard deviation and correlation length ``scale``."""
    field = rng.standard_normal(shape).astype(np.float32)
    sigma = max(scale, 0.5)
    field = cv2.GaussianBlur(field, (0, 0), sigma)
    sd = float(field.std())
    return field / sd if sd > 0 else field


def _signed_distance(mask):
    fg = (mask > 0).astype(np.uint8)
    inside = cv2.distanceTransform(fg, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    outside = cv2.distanceTransform(1 - fg, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return inside - outside  # > 0 inside, < 0 outside


def corrupt_silhouette(
    mask: np.ndarray, params: NoiseParams, rng: np.random.Generator, shadow_polygon=None
) -> np.ndarray | None:
    """Corrupt one clean mask the way background subtraction would.

    Args:
      mask: (H, W) uint8 clean silhouette, 255 = foreground.
      params: the :class:`NoiseParams`.
      rng: a NumPy random generator (the caller seeds it, e.g. per frame and camera).
      shadow_polygon: optional (N, 2) pixel polygon of the floor shadow.

    Returns:
      The corrupted (H, W) uint8 mask, or ``None`` when the frame is dropped.
    """
    if params.is_clean():
        return mask.copy()
    h, w = mask.shape
    s = w / 640.0  # pixel sizes are given for 640-wide images
    out = (mask > 0).astype(np.uint8) * 255
    if rng.uniform() < params.drop_prob:
        return None
    ys, xs = np.nonzero(out)
    has_body = xs.size > 0
    # 1. shadow under the feet
    if shadow_polygon is not None and rng.uniform() < params.shadow_prob:
        poly = np.asarray(shadow_polygon, np.float64)
        k = rng.uniform(*params.shadow_scale)
        c = poly.mean(axis=0)
        poly = c + k * (poly - c)
        if np.all(np.isfinite(poly)) and np.abs(poly).max() < 1e6:
            hull = cv2.convexHull(poly.astype(np.float32)).reshape(-1, 2)
            cv2.fillConvexPoly(out, np.round(hull * 16).astype(np.int32), 255, cv2.LINE_8, 4)
    # 2. ragged edges
    if params.edge_amplitude > 0 and has_body:
        sdf = _signed_distance(out)
        field = _random_field((h, w), params.edge_scale * s, rng)
        out = ((sdf + params.edge_amplitude * s * field) > 0).astype(np.uint8) * 255
    # 3. a missing part (a disc of the body lost)
    if has_body and rng.uniform() < params.missing_prob:
        i = rng.integers(xs.size)
        _ellipse(out, (xs[i], ys[i]), s * rng.uniform(*params.missing_radius), rng, 0)
    # 4. merged parts (a local morphological closing)
    if has_body and rng.uniform() < params.merge_prob:
        i = rng.integers(xs.size)
        k = max(3, int(round(s * rng.uniform(*params.merge_kernel))) | 1)
        half = int(3 * k)
        y0, y1 = max(0, ys[i] - half), min(h, ys[i] + half)
        x0, x1 = max(0, xs[i] - half), min(w, xs[i] + half)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        out[y0:y1, x0:x1] = cv2.morphologyEx(out[y0:y1, x0:x1], cv2.MORPH_CLOSE, kernel)
    # 5. holes inside the body and blobs in the background
    if has_body:
        for _ in range(rng.poisson(params.holes_mean)):
            i = rng.integers(xs.size)
            _ellipse(out, (xs[i], ys[i]), s * rng.uniform(*params.hole_radius), rng, 0)
        x_lo, x_hi, y_lo, y_hi = xs.min(), xs.max(), ys.min(), ys.max()
    for _ in range(rng.poisson(params.blobs_mean)):
        if has_body and rng.uniform() < params.blob_near_body:
            bw, bh = x_hi - x_lo + 1, y_hi - y_lo + 1
            cx = rng.uniform(x_lo - 0.75 * bw, x_hi + 0.75 * bw)
            cy = rng.uniform(y_lo - 0.25 * bh, y_hi + 0.25 * bh)
        else:
            cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        _ellipse(out, (cx, cy), s * rng.uniform(*params.blob_radius), rng, 255)
    # 6. connected-component filtering, as HumanEva's BackgroundSubtraction.m
    if params.min_area > 0:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(out, connectivity=8)
        small = np.nonzero(stats[1:, cv2.CC_STAT_AREA] < params.min_area)[0] + 1
        if small.size:
            out[np.isin(labels, small)] = 0
    return out


def corrupt_silhouettes(
    masks: np.ndarray, params: NoiseParams, rng: np.random.Generator, shadow_polygons=None
) -> list[np.ndarray | None]:
    """Corrupt the masks of all cameras of one frame: (C, H, W) -> list of C masks or ``None``."""
    return [
        corrupt_silhouette(m, params, rng, None if shadow_polygons is None else shadow_polygons[c])
        for c, m in enumerate(masks)
    ]
