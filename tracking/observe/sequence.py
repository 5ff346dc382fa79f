"""The on-disk layout of a multi-view silhouette sequence (issue 5, item 4).

::

    SEQ/meta.json                 {"fps", "frames", "cameras": ["C1", "C2", "C3"], "width",
                                   "height", "noise", "source", ...}
    SEQ/calibration/C1.cal ...    HumanEva .cal format, mm
    SEQ/silhouettes/C1/000000.png 8-bit masks, 255 = foreground, one per frame and camera
    SEQ/groundtruth.npz           markers (T, 15, 3) mm world, marker_names (15,), pose (T, D),
                                  heading (T,), pelvis (T, 3) [optional: joints (T, J, 3)]

``gcmfa render`` writes it; ``gcmfa track`` and ``gcmfa evaluate`` read it. A user with real
HumanEva data converts to it (``groundtruth.npz`` is optional for tracking). A missing PNG is a
missing (dropped) frame of that camera; readers cope with it
(:func:`gcmfa.tracking.observe.observations.load_frame`).
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gcmfa.atomic import atomic_dir
from gcmfa.errors import InputError
from gcmfa.tracking.observe.camera import (
    Camera,
    read_cal,
    stack_cameras,
    unstack_cameras,
    write_cal,
)

FORMAT = "gcmfa-silhouette-sequence"
FORMAT_VERSION = 1
GROUNDTRUTH_KEYS = ("markers", "marker_names", "pose", "heading", "pelvis")


class Sequence(NamedTuple):
    """An opened sequence folder (calibration read, silhouettes not).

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


def check_camera_names(names, where: str) -> list:
    """Camera names are used as file and folder names: letters, digits, ``_`` and ``-`` only."""
    names = list(names)
    bad = [n for n in names if not isinstance(n, str) or not re.fullmatch(r"[A-Za-z0-9_-]+", n)]
    if bad or not names or len(set(names)) != len(names):
        raise InputError(
            f"{where}: camera names must be distinct [A-Za-z0-9_-]+ names, got {names}"
        )
    return names


def silhouette_path(root, camera_name: str, frame: int) -> Path:
    """Path of the PNG of one camera and frame: ``root/silhouettes/<camera>/%06d.png``."""
    return Path(root) / "silhouettes" / camera_name / f"{int(frame):06d}.png"


def open_sequence(path: str | os.PathLike) -> Sequence:
    """Open a sequence folder: read and check ``meta.json`` and the calibration files.

    Raises:
      InputError: not a folder, missing or malformed ``meta.json``, missing or bad ``.cal``.
    """
    root = Path(path)
    if not root.is_dir():
        raise InputError(f"{root}: not a sequence folder")
    meta_path = root / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise InputError(f"{meta_path}: missing (not a sequence folder?)") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{meta_path}: not valid JSON ({err})") from err
    if not isinstance(meta, dict):
        raise InputError(f"{meta_path}: expected a JSON object")
    for key in ("fps", "frames", "cameras", "width", "height"):
        if key not in meta:
            raise InputError(f"{meta_path}: missing key {key!r}")
    names = meta["cameras"]
    if not isinstance(names, list):
        raise InputError(f"{meta_path}: 'cameras' must be a list of names")
    names = check_camera_names(names, str(meta_path))
    try:
        width, height, frames = int(meta["width"]), int(meta["height"]), int(meta["frames"])
        fps = float(meta["fps"])
    except (TypeError, ValueError) as err:
        raise InputError(f"{meta_path}: bad width/height/frames/fps ({err})") from err
    if width <= 1 or height <= 1 or frames < 0 or not fps > 0:
        raise InputError(f"{meta_path}: bad width/height/frames/fps")
    cams = []
    for n in names:
        cal = root / "calibration" / f"{n}.cal"
        if not cal.exists():
            raise InputError(f"{cal}: calibration file missing")
        cams.append(read_cal(cal))
    return Sequence(root, meta, list(names), stack_cameras(cams), width, height, fps, frames)


def read_groundtruth(seq) -> dict | None:
    """The arrays of ``groundtruth.npz`` (``None`` if the sequence has no ground truth).

    Raises:
      InputError: unreadable file or inconsistent shapes.
    """
    root = seq.root if isinstance(seq, Sequence) else Path(seq)
    path = root / "groundtruth.npz"
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            gt = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise InputError(f"{path}: cannot read ({err})") from err
    missing = [k for k in GROUNDTRUTH_KEYS if k not in gt]
    if missing:
        raise InputError(f"{path}: missing arrays {missing}")
    t = gt["markers"].shape[0]
    if gt["markers"].ndim != 3 or gt["markers"].shape[2] != 3:
        raise InputError(f"{path}: markers must be (T, M, 3), got {gt['markers'].shape}")
    for k in ("pose", "heading", "pelvis"):
        if gt[k].shape[0] != t:
            raise InputError(f"{path}: {k} has {gt[k].shape[0]} frames, markers have {t}")
    return gt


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
) -> dict:
    """Write a sequence folder atomically (nothing is left behind if anything fails).

    Args:
      path: the folder SEQ (replaced if it exists).
      camera_names: C names; cameras: stacked cameras (C, ...).
      width, height, fps: image size and frame rate.
      silhouettes: iterable over frames of C masks (H, W) uint8 each, or ``None`` for a dropped
        camera frame (no PNG is written).
      groundtruth: arrays of ``groundtruth.npz`` (keys :data:`GROUNDTRUTH_KEYS`, more allowed).
      noise, source: recorded in ``meta.json``; extra_meta: more keys for ``meta.json``.

    Returns:
      The ``meta.json`` content (with ``"frames"`` and ``"dropped"`` counted while writing).
    """
    import cv2

    names = check_camera_names(camera_names, "camera names")
    cams = unstack_cameras(cameras)
    if len(cams) != len(names):
        raise InputError(f"cameras: {len(cams)} cameras for {len(names)} names")
    with atomic_dir(path) as tmp:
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
        if groundtruth is not None:
            missing = [k for k in GROUNDTRUTH_KEYS if k not in groundtruth]
            if missing:
                raise InputError(f"groundtruth: missing arrays {missing}")
            arrays = {k: np.asarray(v) for k, v in groundtruth.items()}
            if arrays["markers"].shape[0] != frames:
                raise InputError(
                    f"groundtruth: {arrays['markers'].shape[0]} frames, silhouettes {frames}"
                )
            np.savez(tmp / "groundtruth.npz", **arrays)
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta
