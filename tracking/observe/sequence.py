"""The on-disk layout of a multi-view silhouette sequence (issue 5, item 4), and its readers.

::

    SEQ/meta.json                 {"fps", "frames", "cameras": ["C1", "C2", "C3"], "width",
                                   "height", "noise", "source", ...}
    SEQ/calibration/C1.cal ...    HumanEva .cal format, mm
    SEQ/silhouettes/C1/000000.png 8-bit masks, 255 = foreground, one per frame and camera
    SEQ/groundtruth.npz           markers (T, 15, 3) mm world, marker_names (15,), pose (T, D),
                                  heading (T,), pelvis (T, 3) [optional: joints (T, J, 3),
                                  joint_names (J,), skeleton_* (the subject's Skeleton)]

``gcmfa render`` writes it; ``gcmfa track`` and ``gcmfa evaluate`` read it. A user with real
HumanEva data converts to it (``groundtruth.npz`` is optional for tracking).

What a reader refuses and what it tolerates (every refusal is one
:class:`~gcmfa.errors.InputError` naming the file and the defect):

- :func:`open_sequence` checks the whole folder up front, before any tracking work: ``meta.json``
  (a JSON object; ``fps`` a finite positive number, ``frames``, ``width``, ``height`` integers in
  range, ``cameras`` distinct file-safe names; ``format``/``format_version``, when present, this
  format), one readable ``.cal`` per camera (:func:`gcmfa.tracking.observe.camera.read_cal`), the
  ``silhouettes/<camera>/`` folder of every camera, and the structure of every PNG there (the
  signature, every chunk's CRC, an IHDR of the sequence's size and 8-bit depth, IEND, the image
  data inflated to its size: :func:`check_png`), at least one PNG in all, and no PNG of a frame
  beyond ``frames``. It inflates each image (about 1 ms for 640 x 480) but decodes none;
  :func:`gcmfa.tracking.observe.observations.read_mask` checks a frame's PNGs again when it is
  read (a file changed since) and refuses what fails then.
- Tolerated by design: a **missing PNG** is a dropped camera frame (the renderer writes none; a
  frame with no PNG in any camera is tracked by prediction alone); colour PNGs are read as grey;
  files in the folders whose names are not ``%06d.png`` / ``<camera>.cal``, unknown keys of
  ``meta.json``, extra arrays of ``groundtruth.npz`` and extra camera folders are ignored; a
  folder without ``groundtruth.npz`` can be tracked (not evaluated); NaN **markers** in the ground
  truth are HumanEva's disabled markers, which the error skips (:mod:`gcmfa.tracking.evaluate`).
- :func:`read_groundtruth` refuses an unreadable or truncated file, a missing array, a string,
  boolean, complex or object array, a wrong shape, a frame count other than ``meta.json``'s, an
  infinite marker, a NaN or infinite pose, heading, pelvis, joint or skeleton value, and values
  beyond :data:`MAX_WORLD_MM` (positions) or :data:`MAX_ANGLE_RAD` (angles).

:func:`gcmfa.tracking.observe.arrays.read_npz` and ``check_array`` read and check the arrays;
:func:`gcmfa.tracking.observe.pngfile.check_png` the PNGs.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from gcmfa.atomic import atomic_dir
from gcmfa.errors import InputError
from gcmfa.tracking.mocap.skeleton import NUM_BODIES, NUM_JOINTS, POSE_DIM
from gcmfa.tracking.observe.arrays import (
    MAX_ANGLE_RAD,
    MAX_FRAMES,
    MAX_WORLD_MM,
    check_array,
    read_npz,
)
from gcmfa.tracking.observe.camera import (
    Camera,
    read_cal,
    stack_cameras,
    unstack_cameras,
    write_cal,
)
from gcmfa.tracking.observe.pngfile import check_png, read_png_bytes

FORMAT = "gcmfa-silhouette-sequence"
FORMAT_VERSION = 1
GROUNDTRUTH_KEYS = ("markers", "marker_names", "pose", "heading", "pelvis")

#: Bounds of what a sequence may declare: image sides (px), frames, cameras and frame rate (Hz).
MAX_SIDE = 8192
MAX_CAMERAS = 64
MAX_FPS = 10_000.0
#: The largest ``meta.json`` accepted.
MAX_META_BYTES = 16 * 2**20

_PNG_NAME = re.compile(r"(\d{6})\.png")


class Sequence(NamedTuple):
    """An opened sequence folder (meta, calibration and image structure checked; no image read).

    Attributes:
      root: the folder.
      meta: the parsed ``meta.json``.
      camera_names: C names, e.g. ["C1", "C2", "C3"].
      cameras: stacked :class:`~gcmfa.tracking.observe.camera.Camera` (C, ...).
      width, height: image size in pixels.
      fps: frame rate.
      num_frames: T.
    """

    root: Path
    meta: dict
    camera_names: list
    cameras: Camera
    width: int
    height: int
    fps: float
    num_frames: int


# ----------------------------------------------------------------------------- meta.json


def check_camera_names(names, where: str) -> list:
    """Camera names are used as file and folder names: letters, digits, ``_`` and ``-`` only."""
    names = list(names)
    bad = [n for n in names if not isinstance(n, str) or not re.fullmatch(r"[A-Za-z0-9_-]+", n)]
    if bad or not names or len(set(names)) != len(names):
        raise InputError(
            f"{where}: camera names must be distinct [A-Za-z0-9_-]+ names, got {names}"
        )
    if len(names) > MAX_CAMERAS:
        raise InputError(f"{where}: {len(names)} cameras (at most {MAX_CAMERAS})")
    return names


def _meta_int(meta: dict, key: str, where: str, low: int, high: int) -> int:
    value = meta[key]
    if isinstance(value, bool) or not isinstance(value, int):
        raise InputError(f"{where}: {key!r} must be an integer, got {value!r}"[:300])
    if not low <= value <= high:
        raise InputError(f"{where}: {key!r} must be in [{low}, {high}], got {value}")
    return value


def check_meta(meta, where: str) -> tuple[list, int, int, float, int]:
    """Check the ``meta.json`` content of a sequence.

    Returns:
      (camera names, width, height, fps, frames).

    Raises:
      InputError: not a JSON object, a required key missing, a value of the wrong type or out of
        range, or another format or format version.
    """
    if not isinstance(meta, dict):
        raise InputError(f"{where}: expected a JSON object, got {type(meta).__name__}")
    for key in ("fps", "frames", "cameras", "width", "height"):
        if key not in meta:
            raise InputError(f"{where}: missing key {key!r}")
    if "format" in meta and meta["format"] != FORMAT:
        raise InputError(f"{where}: 'format' must be {FORMAT!r}, got {meta['format']!r}"[:300])
    if "format_version" in meta and (
        isinstance(meta["format_version"], bool) or meta["format_version"] != FORMAT_VERSION
    ):
        raise InputError(
            f"{where}: format_version {meta['format_version']!r}, this gcmfa reads "
            f"{FORMAT_VERSION}"[:300]
        )
    names = meta["cameras"]
    if not isinstance(names, list):
        raise InputError(f"{where}: 'cameras' must be a list of names")
    names = check_camera_names(names, where)
    width = _meta_int(meta, "width", where, 2, MAX_SIDE)
    height = _meta_int(meta, "height", where, 2, MAX_SIDE)
    frames = _meta_int(meta, "frames", where, 1, MAX_FRAMES)
    fps = meta["fps"]
    if isinstance(fps, bool) or not isinstance(fps, int | float):
        raise InputError(f"{where}: 'fps' must be a number, got {fps!r}"[:300])
    if not (math.isfinite(fps) and 0 < fps <= MAX_FPS):
        raise InputError(f"{where}: 'fps' must be a finite number in (0, {MAX_FPS:g}], got {fps}")
    return names, width, height, float(fps), frames


def _read_meta(path: Path):
    if not path.exists():
        raise InputError(f"{path}: missing (not a sequence folder?)")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    if path.stat().st_size > MAX_META_BYTES:
        raise InputError(f"{path}: larger than {MAX_META_BYTES} bytes; not a sequence meta.json")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError
        reason = str(err).splitlines()[0] if str(err).strip() else type(err).__name__
        raise InputError(f"{path}: not valid JSON ({reason})") from None


# ----------------------------------------------------------------------------- PNGs


def silhouette_path(root, camera_name: str, frame: int) -> Path:
    """Path of the PNG of one camera and frame: ``root/silhouettes/<camera>/%06d.png``."""
    return Path(root) / "silhouettes" / camera_name / f"{int(frame):06d}.png"


def _check_silhouettes(root: Path, names: list, width: int, height: int, frames: int) -> int:
    """The structure of every PNG of the sequence; returns how many there are."""
    folder = root / "silhouettes"
    if not folder.is_dir():
        raise InputError(f"{folder}: missing (a sequence has a silhouettes folder)")
    count = 0
    for name in names:
        cam = folder / name
        if not cam.is_dir():
            raise InputError(f"{cam}: camera folder missing (meta.json lists camera {name!r})")
        try:
            entries = sorted(os.scandir(cam), key=lambda e: e.name)
        except OSError as err:
            raise InputError(f"{cam}: cannot list ({err.strerror or err})") from None
        for entry in entries:
            match = _PNG_NAME.fullmatch(entry.name)
            if match is None:
                continue  # not a frame: ignored
            path = cam / entry.name
            t = int(match.group(1))
            if t >= frames:
                raise InputError(
                    f"{path}: frame {t}, but meta.json says the sequence has {frames} frames"
                )
            check_png(read_png_bytes(path), path, width, height)
            count += 1
    if count == 0:
        raise InputError(f"{folder}: no silhouette PNG in any camera folder")
    return count


# ----------------------------------------------------------------------------- reading


def open_sequence(path: str | os.PathLike | Sequence) -> Sequence:
    """Open a sequence folder, checking all of its structure (module docstring); an open
    :class:`Sequence` is returned as it is.

    Raises:
      InputError: not a folder, a missing or malformed ``meta.json``, a missing or bad ``.cal``,
        a missing camera folder, a damaged PNG, one of the wrong size or depth, one beyond the
        last frame, or no PNG at all.
    """
    if isinstance(path, Sequence):
        return path
    root = Path(path)
    if not root.is_dir():
        raise InputError(f"{root}: not a sequence folder")
    meta_path = root / "meta.json"
    meta = _read_meta(meta_path)
    names, width, height, fps, frames = check_meta(meta, str(meta_path))
    cams = []
    for n in names:
        cal = root / "calibration" / f"{n}.cal"
        if not cal.exists():
            raise InputError(f"{cal}: calibration file missing")
        cams.append(read_cal(cal))
    _check_silhouettes(root, names, width, height, frames)
    return Sequence(root, meta, list(names), stack_cameras(cams), width, height, fps, frames)


def check_groundtruth(gt: dict, where: str, num_frames: int | None = None) -> dict:
    """Check the arrays of a ground truth (module docstring) and return them converted.

    Args:
      gt: the arrays (keys :data:`GROUNDTRUTH_KEYS`, optional ``joints``, ``joint_names``,
        ``skeleton_*``; any others are passed through unchecked).
      where: the file, for messages.
      num_frames: the sequence's frame count T, if known.

    Raises:
      InputError: see the module docstring.
    """
    missing = [k for k in GROUNDTRUTH_KEYS if k not in gt]
    if missing:
        raise InputError(f"{where}: missing arrays {missing}")
    dims = {} if num_frames is None else {"T": int(num_frames)}
    t = np.shape(gt["markers"])[0] if np.ndim(gt["markers"]) else None
    if num_frames is not None and t is not None and t != num_frames:
        raise InputError(f"{where}: {t} frames of markers, but the sequence has {num_frames}")
    out = dict(gt)
    out["markers"] = check_array(
        gt["markers"], "markers", where, shape=("T", "M", 3), dims=dims, allow_nan=True,
        bound=MAX_WORLD_MM,
    )  # fmt: skip
    if dims["T"] < 1 or dims["M"] < 1:
        raise InputError(
            f"{where}: 'markers' has no frame or no marker, shape {gt['markers'].shape}"
        )
    if not np.isfinite(out["markers"]).any():
        raise InputError(f"{where}: every marker is NaN (no ground truth)")
    out["marker_names"] = check_array(gt["marker_names"], "marker_names", where, kind="str",
                                      shape=("M",), dims=dims)  # fmt: skip
    out["pose"] = check_array(gt["pose"], "pose", where, shape=("T", POSE_DIM), dims=dims,
                              bound=MAX_ANGLE_RAD)  # fmt: skip
    out["heading"] = check_array(gt["heading"], "heading", where, shape=("T",), dims=dims,
                                 bound=MAX_ANGLE_RAD)  # fmt: skip
    out["pelvis"] = check_array(gt["pelvis"], "pelvis", where, shape=("T", 3), dims=dims,
                                bound=MAX_WORLD_MM)  # fmt: skip
    if "joints" in gt:
        out["joints"] = check_array(gt["joints"], "joints", where, shape=("T", "J", 3),
                                    dims=dims, bound=MAX_WORLD_MM)  # fmt: skip
    if "joint_names" in gt:
        out["joint_names"] = check_array(gt["joint_names"], "joint_names", where, kind="str",
                                         shape=("J",), dims=dims)  # fmt: skip
    skeleton = {"skeleton_body_offsets": NUM_BODIES, "skeleton_hinge_axes": NUM_BODIES,
                "skeleton_point_offsets": NUM_JOINTS}  # fmt: skip
    present = [k for k in skeleton if k in gt]
    if present and len(present) != len(skeleton):
        raise InputError(
            f"{where}: a skeleton needs all of {sorted(skeleton)}, found only {present}"
        )
    for key in present:
        out[key] = check_array(gt[key], key, where, shape=(skeleton[key], 3), bound=MAX_WORLD_MM)
    return out


def read_groundtruth(seq) -> dict | None:
    """The checked arrays of ``groundtruth.npz`` (``None`` if the sequence has no ground truth).

    Args:
      seq: an open :class:`Sequence` (its frame count is checked too) or a folder (a folder
        with a ``groundtruth.npz`` and nothing else can be evaluated against).

    Raises:
      InputError: see :func:`check_groundtruth`; an unreadable or truncated file.
    """
    root = seq.root if isinstance(seq, Sequence) else Path(seq)
    path = root / "groundtruth.npz"
    if not path.exists():
        return None
    arrays = read_npz(path, "ground truth file")
    return check_groundtruth(
        arrays, str(path), seq.num_frames if isinstance(seq, Sequence) else None
    )


# ----------------------------------------------------------------------------- writing


def write_sequence(
    path: str | os.PathLike,
    *,
    camera_names,
    cameras: Camera,
    width: int,
    height: int,
    fps: float,
    silhouettes,
    groundtruth: dict | None,
    noise: str = "none",
    source: str = "",
    extra_meta: dict | None = None,
    force: bool = False,
) -> dict:
    """Write a sequence folder atomically (nothing is left behind if anything fails).

    What is written passes the readers' checks (:func:`check_meta`, :func:`check_groundtruth`,
    :func:`gcmfa.tracking.observe.camera.write_cal`): nothing non-finite is written.

    Args:
      path: the folder SEQ: new or empty, or (with ``force``) an earlier ``gcmfa render`` output,
        which is replaced (:func:`gcmfa.atomic.atomic_dir`; any other folder is refused).
      camera_names: C names; cameras: stacked cameras (C, ...).
      width, height, fps: image size and frame rate.
      silhouettes: iterable over frames of C masks (H, W) uint8 each, or ``None`` for a dropped
        camera frame (no PNG is written).
      groundtruth: arrays of ``groundtruth.npz`` (keys :data:`GROUNDTRUTH_KEYS`, more allowed).
      noise, source: recorded in ``meta.json``; extra_meta: more keys for ``meta.json``.
      force: replace an earlier output of ``gcmfa render`` at ``path``.

    Returns:
      The ``meta.json`` content (with ``"frames"`` and ``"dropped"`` counted while writing).
    """
    names = check_camera_names(camera_names, "camera names")
    cams = unstack_cameras(cameras)
    if len(cams) != len(names):
        raise InputError(f"cameras: {len(cams)} cameras for {len(names)} names")
    check_meta({"fps": fps, "frames": 1, "cameras": names, "width": width, "height": height},
               "sequence")  # fmt: skip
    with atomic_dir(path, command="render", force=force) as tmp:
        (tmp / "calibration").mkdir()
        for n, cam in zip(names, cams, strict=True):
            write_cal(tmp / "calibration" / f"{n}.cal", cam)
            (tmp / "silhouettes" / n).mkdir(parents=True)
        frames, dropped = 0, 0
        for t, masks in enumerate(silhouettes):
            if len(masks) != len(names):
                raise InputError(f"frame {t}: {len(masks)} masks for {len(names)} cameras")
            for n, m in zip(names, masks, strict=True):
                if m is None:
                    dropped += 1
                    continue
                if m.shape != (height, width):
                    raise InputError(f"frame {t}, {n}: mask {m.shape}, expected {(height, width)}")
                if not cv2.imwrite(str(silhouette_path(tmp, n, t)), np.asarray(m, np.uint8)):
                    raise OSError(f"cannot write {silhouette_path(path, n, t)}")
            frames += 1
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "fps": float(fps),
            "frames": frames,
            "cameras": names,
            "width": int(width),
            "height": int(height),
            "noise": noise,
            "source": source,
            "dropped": dropped,
        }
        meta.update(extra_meta or {})
        check_meta(meta, "sequence")
        if groundtruth is not None:
            missing = [k for k in GROUNDTRUTH_KEYS if k not in groundtruth]
            if missing:
                raise InputError(f"groundtruth: missing arrays {missing}")
            arrays = {k: np.asarray(v) for k, v in groundtruth.items()}
            if arrays["markers"].shape[0] != frames:
                raise InputError(
                    f"groundtruth: {arrays['markers'].shape[0]} frames, silhouettes {frames}"
                )
            check_groundtruth(arrays, "groundtruth", frames)
            np.savez(tmp / "groundtruth.npz", **arrays)
        try:
            text = json.dumps(meta, indent=2, allow_nan=False)
        except (TypeError, ValueError) as err:
            raise InputError(f"meta.json: cannot be written ({err})") from None
        (tmp / "meta.json").write_text(text + "\n")
    return meta
