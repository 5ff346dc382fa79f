"""HumanEva's 3D error (``error.m``): mean Euclidean distance (mm) over the 15 markers per frame.

``@body_pose/error.m`` (Sigal & Black; ``notes/tracking_anchors.md`` §2.1) averages, per frame, the
distances between the true and the estimated positions of 15 virtual markers (thorax, pelvis,
shoulders, elbows, wrists, hips, knees, ankles, head), skipping a marker that either pose lacks;
the sequence score is the mean and standard deviation of the per-frame errors. On a tree model the
"mean of two distances" of thorax/elbows/knees reduces to one distance because proximal and
distal points coincide; the markers here come from
``gcmfa.tracking.mocap.kinematics.markers_from_joints`` in the order of ``MARKER_NAMES``.

A marker that is NaN in either array is skipped (HumanEva's disabled joints); a frame with no
usable marker is left out of the sequence statistics and reported as NaN (``null`` in JSON).
The standard deviation is the population one (``np.std``, ddof=0), as Matlab's ``std(x, 1)``;
HumanEva's example scripts print ``mean`` and ``std`` of the per-frame errors.

A RESULT file is read once, by :func:`load_result` (:func:`check_result`: finite markers, the
optional arrays of :data:`RESULT_ARRAYS` of the right dtype, shape and range, increasing frames,
a header of this format); ``gcmfa track`` checks what it writes with the same function.
:func:`evaluate_result` refuses a result whose marker count differs from the ground truth's or
whose frames do not index it.
"""

from __future__ import annotations

import json
from typing import NamedTuple

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap.skeleton import POSE_DIM
from gcmfa.tracking.observe.arrays import (
    MAX_ANGLE_RAD,
    MAX_FRAMES,
    MAX_WORLD_MM,
    check_array,
    read_npz,
)


class SequenceError(NamedTuple):
    """Error statistics of one tracked sequence.

    Attributes:
      per_frame_mm: (T,) mean marker error of each frame (NaN where no marker is usable).
      mean_mm: mean of the finite per-frame errors.
      sd_mm: their standard deviation (ddof=0).
      frames: (T,) frame indices.
    """

    per_frame_mm: np.ndarray
    mean_mm: float
    sd_mm: float
    frames: np.ndarray


def per_frame_error(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """HumanEva ``error.m``: per-frame mean over markers of the 3D Euclidean distance.

    Args:
      estimate: (T, M, 3) mm estimated marker positions (M = 15 for HumanEva).
      truth: (T, M, 3) mm true positions.

    Returns:
      (T,) mm; NaN for a frame where no marker is finite in both.
    """
    estimate = np.asarray(estimate, np.float64)
    truth = np.asarray(truth, np.float64)
    if estimate.shape != truth.shape or estimate.ndim != 3 or estimate.shape[-1] != 3:
        raise InputError(
            f"markers: estimate {estimate.shape} and ground truth {truth.shape} must both be "
            "(T, M, 3)"
        )
    dist = np.linalg.norm(estimate - truth, axis=-1)  # (T, M)
    ok = np.isfinite(dist)
    count = ok.sum(axis=1)
    total = np.where(ok, dist, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def sequence_error(
    estimate: np.ndarray, truth: np.ndarray, frames: np.ndarray | None = None
) -> SequenceError:
    """Per-frame errors and their sequence mean and standard deviation (Table 6's numbers).

    Args:
      estimate: (T, M, 3) mm.
      truth: (T, M, 3) mm.
      frames: (T,) frame indices (default 0..T-1).

    Returns:
      :class:`SequenceError`.
    """
    err = per_frame_error(estimate, truth)
    frames = np.arange(err.shape[0]) if frames is None else np.asarray(frames)
    good = err[np.isfinite(err)]
    mean = float(good.mean()) if good.size else float("nan")
    sd = float(good.std()) if good.size else float("nan")
    return SequenceError(err, mean, sd, frames)


def error_summary(err: SequenceError) -> dict:
    """JSON-able summary: ``mean_mm``, ``sd_mm``, ``per_frame_mm`` (NaN -> null), ``frames``."""

    def clean(x):
        return None if not np.isfinite(x) else float(x)

    return {
        "mean_mm": clean(err.mean_mm),
        "sd_mm": clean(err.sd_mm),
        "per_frame_mm": [clean(x) for x in err.per_frame_mm],
        "frames": [int(f) for f in err.frames],
    }


RESULT_FORMAT = "gcmfa-track-result"
RESULT_FORMAT_VERSION = 1
MAX_SECONDS = 1e9  # a wall time (s) no run reaches: 31 years

#: The arrays of a RESULT file (``gcmfa track``) besides ``markers`` (T, M, 3), each optional:
#: key -> (kind, shape, bounds) as :func:`gcmfa.tracking.observe.arrays.check_array` takes.
RESULT_ARRAYS = {
    "frames": ("int", ("T",), {"low": 0, "high": MAX_FRAMES - 1}),
    "pose": ("real", ("T", POSE_DIM), {"bound": MAX_ANGLE_RAD}),
    "pelvis": ("real", ("T", 3), {"bound": MAX_WORLD_MM}),
    "heading": ("real", ("T",), {"bound": MAX_ANGLE_RAD}),
    "observed": ("bool", ("T",), {}),
    "seconds": ("real", ("T",), {"low": 0, "high": MAX_SECONDS}),
    "seconds_per_frame": ("real", (), {"low": 0, "high": MAX_SECONDS}),
    "setup_seconds": ("real", (), {"low": 0, "high": MAX_SECONDS}),
    "method": ("str", (), {}),
}


def check_result(result, where: str) -> dict:
    """Check a tracking result (a RESULT file's arrays, or what ``gcmfa track`` is about to write)
    and return its arrays converted.

    ``markers`` (T, M, 3) is required and must be finite (a tracker estimates every marker of
    every frame; HumanEva's disabled markers are NaN in the ground truth, never in a result).
    The arrays of :data:`RESULT_ARRAYS` are optional but checked when present; ``frames`` are
    distinct and increasing. A ``header`` must be the JSON object of this format and version.
    Other arrays are passed through unchecked.

    Args:
      result: a mapping of arrays or a NamedTuple (``TrackedSequence``).
      where: the file, for messages.

    Raises:
      InputError: a missing ``markers``, a wrong dtype or shape, non-finite or out-of-range
        values, frames out of order, or a header of another format.
    """
    if hasattr(result, "_asdict"):  # a NamedTuple
        result = result._asdict()
    if "markers" not in result:
        raise InputError(f"{where}: expected an array 'markers' of shape (T, M, 3)")
    out = dict(result)
    dims = {}
    out["markers"] = check_array(result["markers"], "markers", where, shape=("T", "M", 3),
                                 dims=dims, bound=MAX_WORLD_MM)  # fmt: skip
    if dims["T"] < 1 or dims["M"] < 1:
        raise InputError(f"{where}: 'markers' has no frame or no marker, shape {dims}")
    for key, (kind, shape, bounds) in RESULT_ARRAYS.items():
        if key in result:
            out[key] = check_array(result[key], key, where, kind=kind, shape=shape, dims=dims,
                                   **bounds)  # fmt: skip
    if "frames" in out and np.any(np.diff(out["frames"]) <= 0):
        raise InputError(f"{where}: 'frames' must be increasing frame indices")
    if "header" in result:
        header = check_array(result["header"], "header", where, kind="str")
        try:
            meta = json.loads(str(header))
        except (ValueError, RecursionError):
            meta = None
        if not isinstance(meta, dict) or meta.get("format") != RESULT_FORMAT:
            raise InputError(f"{where}: not a {RESULT_FORMAT} file (its header)")
        version = meta.get("format_version")
        if isinstance(version, bool) or version != RESULT_FORMAT_VERSION:
            raise InputError(
                f"{where}: result format_version {version!r}, this gcmfa reads "
                f"{RESULT_FORMAT_VERSION}"[:300]
            )
    return out


def load_result(path) -> dict:
    """Read and check a tracking result ``.npz`` (:func:`check_result`).

    Raises:
      InputError: no such file, unreadable or truncated, or what :func:`check_result` refuses.
    """
    return check_result(read_npz(path, "result file"), str(path))


def evaluate_result(result, groundtruth: dict, source: str = "result") -> SequenceError:
    """Compare a result with a sequence's ground truth over their common frames.

    Args:
      result: a RESULT file's arrays (a mapping, as :func:`load_result` reads them) or a tracked
        sequence (a NamedTuple with ``markers`` and ``frames``, as
        :func:`gcmfa.tracking.track.track_sequence` returns).
      groundtruth: the sequence's ``groundtruth.npz`` arrays (``markers``).
      source: the result's name in error messages.

    The result's ``frames`` (if present) index the ground truth; otherwise frame t of the result
    is frame t of the sequence.

    Raises:
      InputError: the marker counts differ, or the result has more frames than the ground truth.
    """
    if hasattr(result, "_asdict"):  # a NamedTuple
        result = result._asdict()
    est = np.asarray(result["markers"], np.float64)
    gt = np.asarray(groundtruth["markers"], np.float64)
    frames = np.asarray(result.get("frames", np.arange(est.shape[0])), np.int64)
    if est.shape[1:] != gt.shape[1:]:
        raise InputError(
            f"{source}: markers are {est.shape[1:]}, ground truth markers are {gt.shape[1:]}"
        )
    if frames.ndim != 1 or frames.shape[0] != est.shape[0]:
        raise InputError(f"{source}: {frames.shape} frames for {est.shape[0]} estimates")
    if frames.size and (frames.min() < 0 or frames.max() >= gt.shape[0]):
        raise InputError(
            f"{source}: frames {frames.min()}..{frames.max()} do not index the ground truth "
            f"({gt.shape[0]} frames)"
        )
    return sequence_error(est, gt[frames], frames)
