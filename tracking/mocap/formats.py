"""The one table of motion-capture file formats: from a file to a :class:`Rig`.

Both ways into the mocap, a file named by the user (:func:`gcmfa.tracking.mocap.poses.load_file`)
and a clip of the dataset registry (:mod:`gcmfa.tracking.mocap.datasets`), read through
:func:`read_rig`; they differ only in where the skeleton file comes from (the user's ``--asf``,
or for DeepMimic a ``humanoid.urdf`` found next to the clip, against the registry's own entry)
and in their error messages for missing files.

==========  ===================  =====================  ===========================================
format      motion file          skeleton file          reader -> rig
==========  ===================  =====================  ===========================================
bvh         ``.bvh``             (none)                 :func:`~.bvh.read_bvh` -> :func:`~.rigs.rig_from_bvh`
asf_amc     ``.amc``             ASF (``--asf``)        :func:`~.asfamc.read_amc` -> :func:`~.rigs.rig_from_amc`
deepmimic   ``.txt``, ``.json``  ``humanoid.urdf``      :func:`~.deepmimic.read_deepmimic` -> :func:`~.rigs.rig_from_deepmimic`
==========  ===================  =====================  ===========================================
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from gcmfa.errors import InputError
from gcmfa.tracking.mocap import asfamc, bvh, deepmimic, rigs
from gcmfa.tracking.mocap.conversion import Rig
from gcmfa.tracking.mocap.text import read_text


class MocapFormat(NamedTuple):
    """One file format of motion capture.

    Attributes:
      name: ``bvh``, ``asf_amc`` or ``deepmimic``.
      suffixes: the motion files' suffixes (lower case).
      find_skeleton: ``(motion path, asf or None) -> skeleton file or None`` for a file named on
        its own; InputError when the format needs a skeleton file that is not there.
      read: ``(motion path, skeleton file, frames: slice, drop_first, name) -> Rig``.
      count: ``(motion path, source kind) -> (frames read_rig keeps, native fps)`` from a cheap
        scan of the file (no conversion), for ``gcmfa data list``.
    """

    name: str
    suffixes: tuple[str, ...]
    find_skeleton: Callable[[Path, str | os.PathLike | None], Path | None]
    read: Callable[..., Rig]
    count: Callable[[Path, str], tuple[int, float]]


# --- BVH ------------------------------------------------------------------------------------
def _no_skeleton(path, asf):
    if asf is not None:
        raise InputError(f"--asf: only for an AMC motion ({path} is a BVH file)")
    return None


def _read_bvh(path, skeleton_file, frames, drop_first, name):
    return rigs.rig_from_bvh(bvh.read_bvh(path), name, drop_first, frames)


def _count_bvh(path, source):
    """From the ``Frames:`` and ``Frame Time:`` lines (the file is read up to the line after)."""
    try:
        with open(path, encoding="latin-1") as fh:
            head = fh.read(1 << 16)
            while not re.search(r"Frame Time[^\n]*\n", head):
                chunk = fh.read(1 << 16)
                if not chunk:
                    break
                head += chunk
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror or type(err).__name__})") from err
    n, frame_time = bvh.frame_header(head, str(path))
    return max(0, n - rigs.BVH_SKIP_FRAMES[source]), 1.0 / frame_time


# --- ASF/AMC --------------------------------------------------------------------------------
def _given_asf(path, asf):
    if asf is None:
        raise InputError(f"{path}: an AMC motion needs its skeleton: pass --asf FILE.asf")
    if not Path(asf).exists():
        raise InputError(f"{asf}: no such ASF file")
    return Path(asf)


def _read_amc(path, skeleton_file, frames, drop_first, name):
    amc = asfamc.read_amc(path, asfamc.read_asf(skeleton_file))
    return rigs.rig_from_amc(amc, name, frames)


def _count_amc(path, source):
    text = read_text(path)
    return sum(1 for ln in text.splitlines() if ln.strip().isdigit()), 120.0


# --- DeepMimic ------------------------------------------------------------------------------
def _urdf_near(path, asf):
    """``$GCMFA_DEEPMIMIC_URDF``, else ``humanoid.urdf`` in the clip's folder or the one above."""
    if asf is not None:
        raise InputError(f"--asf: only for an AMC motion ({path} is a DeepMimic clip)")
    urdf = Path(os.environ.get("GCMFA_DEEPMIMIC_URDF", path.parent / "humanoid.urdf"))
    if not urdf.exists():
        urdf = path.parent.parent / "humanoid.urdf"
    if not urdf.exists():
        raise InputError(f"{path}: DeepMimic clip needs humanoid.urdf next to it")
    return urdf


def _read_deepmimic(path, skeleton_file, frames, drop_first, name):
    motion = deepmimic.read_deepmimic(path)
    return rigs.rig_from_deepmimic(motion, deepmimic.read_urdf(skeleton_file), name, frames)


def _count_deepmimic(path, source):
    dm = deepmimic.read_deepmimic(path)
    return dm.num_frames, dm.fps


FORMATS = {
    f.name: f
    for f in (
        MocapFormat("bvh", (".bvh",), _no_skeleton, _read_bvh, _count_bvh),
        MocapFormat("asf_amc", (".amc",), _given_asf, _read_amc, _count_amc),
        MocapFormat("deepmimic", (".txt", ".json"), _urdf_near, _read_deepmimic, _count_deepmimic),
    )
}
#: the registry's source kinds (``ClipSpec.source``, ``Motion.source``) -> their format
SOURCE_FORMATS = {"bvh_daz": "bvh", "bvh_mb": "bvh", "asf_amc": "asf_amc", "deepmimic": "deepmimic"}
MOCAP_SUFFIXES = tuple(s for f in FORMATS.values() for s in f.suffixes)


def format_of(path: str | os.PathLike) -> MocapFormat:
    """The format of a motion file, from its suffix; InputError for an unknown one."""
    suffix = Path(path).suffix.lower()
    for f in FORMATS.values():
        if suffix in f.suffixes:
            return f
    raise InputError(f"{path}: unknown mocap format {suffix!r} (expected .bvh, .amc, .txt)")


def _window(frames) -> slice:
    return slice(None) if frames is None else slice(*frames)


def read_rig(
    path: Path,
    skeleton_file: Path | None = None,
    *,
    fmt: str | None = None,
    frames: tuple | None = None,
    drop_first: bool = True,
    name: str | None = None,
) -> Rig:
    """Read a motion file and reduce it to a :class:`Rig`.

    Args:
      path: the motion file.
      skeleton_file: the ASF of an AMC motion, the URDF of a DeepMimic clip (BVH: unused).
      fmt: a :data:`FORMATS` name (default: from the suffix, :func:`format_of`).
      frames: (start, stop) frames to keep (Python slice bounds, native rate, counted after the
        BVH T-pose frames), or None for all.
      drop_first: BVH only: drop the leading T-pose frames (``rigs.BVH_SKIP_FRAMES``).
      name: the clip's name (default: the file name).
    """
    f = format_of(path) if fmt is None else FORMATS[fmt]
    return f.read(path, skeleton_file, _window(frames), drop_first, name)


def count_frames(path: Path, source: str, frames: tuple | None = None) -> tuple[int, float]:
    """(frames :func:`read_rig` keeps at the native rate, native fps rounded to 0.01) of a file
    of the registry's ``source`` kind, from a cheap scan (no conversion)."""
    n, fps = FORMATS[SOURCE_FORMATS[source]].count(path, source)
    return len(range(n)[_window(frames)]), round(fps, 2)
