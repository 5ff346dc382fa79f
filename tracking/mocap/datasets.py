"""The dataset registry: actions -> clips, with the train/test split of issue 2 item 7.

Data root: ``<checkout>/data`` (``Path(__file__).resolve().parents[2] / "data"``), or the folder
named by the environment variable ``GCMFA_DATA``. Every clip is converted onto the shared
skeleton (:mod:`gcmfa.tracking.mocap.conversion`, read through the format table of
:mod:`gcmfa.tracking.mocap.formats`) and resampled to 60 Hz (every second frame of the 120 Hz
clips; the 60 Hz CMU 143 clips as they are). Parsed clips are cached in memory.

Splits (HumanEva trains and tests on the same subjects with different trials; we mirror that and
add cross-subject tests):

* HDM05 classes: train on actors bd, bk, dg, mm; test on all clips of actor tr.
* walk: train CMU 07_01-07_10, 08_01-08_09; test 07_11, 07_12, 08_10, 08_11 (same subjects) and
  02_01, 02_02, 05_01, 06_01, 10_04, 12_01-12_03 (other subjects), 143_32 (extra).
* jog: train HDM05 jogging (bd..mm) and CMU runs 09_01-09_09; test HDM05 tr, 09_11, 02_03,
  143_01 (extra). The issue also names 09_10, but its Daz BVH is corrupt (legs splayed
  sideways, ankles about 1.8 m apart); it is kept in the data folder, out of the registry.
* box: train CMU 02_05 frames 0-1299 (120 Hz numbering); test 02_05 frames 1300-1853 and 143_23.
* throw_catch: train HDM05 throwBasketball; test HDM05 tr and CMU 143_20 (catch and throw).
* gesture: train HDM05 rotateArmsBothBackward1Reps and grabHighR; test tr and CMU 143_25.
"""

from __future__ import annotations

import functools
import os
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

from gcmfa.errors import InputError
from gcmfa.tracking.mocap import formats, poses
from gcmfa.tracking.mocap.conversion import Motion, rig_to_motion
from gcmfa.tracking.mocap.skeleton import MARKER_NAMES, Skeleton

TARGET_FPS = 60.0
HDM05_TRAIN_ACTORS = ("bd", "bk", "dg", "mm")
HDM05_TEST_ACTORS = ("tr",)


def data_root() -> Path:
    """The data folder: ``$GCMFA_DATA`` or ``<checkout>/data``."""
    env = os.environ.get("GCMFA_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "data"


class ClipSpec(NamedTuple):
    """One registry entry.

    Attributes:
      clip_id: e.g. ``cmu_daz/07_01``, ``hdm05/HDM_tr_throwBasketball_012``,
        ``cmu_asf/02_05[1300:]``.
      path: motion file relative to the data root.
      skeleton_file: the skeleton file the motion needs, relative to the data root: the ASF of
        an AMC motion, the URDF of a DeepMimic clip (None for BVH).
      source: ``bvh_daz``, ``bvh_mb``, ``asf_amc``, ``deepmimic`` (its format:
        ``formats.SOURCE_FORMATS``).
      subject: subject / actor id.
      frames: (start, stop) native-rate frame range or None (stop None = to the end).
      description: what the clip shows.
    """

    clip_id: str
    path: str
    skeleton_file: str | None
    source: str
    subject: str
    frames: tuple | None
    description: str


class ActionSpec(NamedTuple):
    name: str
    train: tuple
    test: tuple
    note: str


def _daz(cid, desc):
    subj = cid.split("_")[0]
    return ClipSpec(f"cmu_daz/{cid}", f"cmu_bvh_daz_subset/{subj}/{cid}.bvh", None, "bvh_daz",
                    f"cmu{subj}", None, desc)  # fmt: skip


def _mb(cid, desc):
    return ClipSpec(f"cmu_mb/{cid}", f"cmu_bvh_mb_subject143/{cid}.bvh", None, "bvh_mb", "cmu143",
                    None, desc)  # fmt: skip


def _hdm05(cls, actors, desc):
    root = data_root() / "hdm05_cut_subset" / cls
    out = []
    files = sorted(root.glob("*.amc")) if root.is_dir() else []
    for f in files:
        m = re.match(r"HDM_(\w\w)_.*_(\d+)_120\.amc$", f.name)
        if not m or m.group(1) not in actors:
            continue
        out.append(
            ClipSpec(
                f"hdm05/{f.stem.removesuffix('_120')}",
                f"hdm05_cut_subset/{cls}/{f.name}",
                f"hdm05_cut_subset/asf/HDM_{m.group(1)}.asf",
                "asf_amc",
                f"hdm05_{m.group(1)}",
                None,
                desc,
            )  # fmt: skip
        )
    return tuple(out)


def _cmu02(cid, frames, desc):
    tag = "" if frames is None else f"[{frames[0]}:{'' if frames[1] is None else frames[1]}]"
    return ClipSpec(f"cmu_asf/{cid}{tag}", f"cmu_asf_amc_subject02/{cid}.amc",
                    "cmu_asf_amc_subject02/02.asf", "asf_amc", "cmu02", frames, desc)  # fmt: skip


def _deepmimic(name, desc):
    return ClipSpec(f"deepmimic/{name}", f"deepmimic_pybullet/humanoid3d_{name}.txt",
                    "deepmimic_pybullet/humanoid.urdf", "deepmimic", "deepmimic", None,
                    desc)  # fmt: skip


@functools.lru_cache(maxsize=4)
def _registry(root: str) -> dict[str, ActionSpec]:
    walk_train = tuple(_daz(f"07_{i:02d}", "walk") for i in range(1, 11)) + tuple(
        _daz(f"08_{i:02d}", "walk") for i in range(1, 10)
    )
    walk_test = tuple(
        _daz(c, "walk")
        for c in (
            "07_11",
            "07_12",
            "08_10",
            "08_11",
            "02_01",
            "02_02",
            "05_01",
            "06_01",
            "10_04",
            "12_01",
            "12_02",
            "12_03",
        )  # fmt: skip
    ) + (_mb("143_32", "walk"),)
    jog = "jogLeftCircle4StepsRstart"
    jog_train = _hdm05(jog, HDM05_TRAIN_ACTORS, "jog in a left circle") + tuple(
        _daz(f"09_{i:02d}", "run") for i in range(1, 10)
    )
    jog_test = (
        _hdm05(jog, HDM05_TEST_ACTORS, "jog in a left circle")
        + (_daz("09_11", "run"),)
        + (_daz("02_03", "run/jog"), _mb("143_01", "run"))
    )
    throw = "throwBasketball"
    gest = ("rotateArmsBothBackward1Reps", "grabHighR")
    return {
        "walk": ActionSpec(
            "walk",
            walk_train,
            walk_test,
            "CMU walks (Daz-friendly BVH: one retargeted skeleton for all subjects); test: the "
            "same subjects' other trials and six other subjects; 143_32 (MotionBuilder BVH, own "
            "skeleton) as an extra cross-subject test.",
        ),  # fmt: skip
        "jog": ActionSpec(
            "jog",
            jog_train,
            jog_test,
            "HDM05 jogging in a left circle (like HumanEva's jog) and CMU runs 09_*; test: HDM05 "
            "actor tr, CMU 09_11, 02_03 (subject 02) and 143_01 (extra). CMU 09_10 is left out: "
            "its Daz BVH is corrupt (legs splayed sideways, ankles about 1.8 m apart, thighs "
            "raised 120 degrees, shins twisted by 175 degrees).",
        ),  # fmt: skip
        "throw_catch": ActionSpec(
            "throw_catch",
            _hdm05(throw, HDM05_TRAIN_ACTORS, "throw a basketball"),
            _hdm05(throw, HDM05_TEST_ACTORS, "throw a basketball")
            + (_mb("143_20", "catch and throw"),),
            "Stand-in: HDM05 throwBasketball has throws but no catch. The only real catch and "
            "throw is the CMU 143_20 test clip.",
        ),  # fmt: skip
        "gesture": ActionSpec(
            "gesture",
            sum((_hdm05(g, HDM05_TRAIN_ACTORS, "arm gesture stand-in") for g in gest), ()),
            sum((_hdm05(g, HDM05_TEST_ACTORS, "arm gesture stand-in") for g in gest), ())
            + (_mb("143_25", "waving"),),
            "Stand-in: HDM05 rotateArmsBothBackward (arm circling) and grabHighR (reaching up) "
            "stand in for gestures; the only real gesture (waving) is the CMU 143_25 test clip.",
        ),  # fmt: skip
        "box": ActionSpec(
            "box",
            (_cmu02("02_05", (0, 1300), "punch/strike"),),
            (_cmu02("02_05", (1300, None), "punch/strike"), _mb("143_23", "punching")),
            "One training subject: CMU 02_05 (punch/strike) is split in time, frames 0-1299 "
            "(120 Hz numbering) for training and 1300-1853 for testing (within-subject, as "
            "HumanEva splits trials); CMU 143_23 (punching) is a cross-subject test.",
        ),  # fmt: skip
    }


ACTIONS = ("walk", "jog", "throw_catch", "gesture", "box")
#: short fixtures outside the action registry (for tests)
EXTRA_CLIPS = {
    c.clip_id: c
    for c in (
        _cmu02("02_01", None, "walk (original CMU ASF/AMC)"),
        _deepmimic("walk", "walk cycle"),
        _deepmimic("run", "run cycle"),
        _deepmimic("punch", "punch"),
        _deepmimic("kick", "kick"),
    )
}


def registry() -> dict[str, ActionSpec]:
    """Actions -> :class:`ActionSpec` (train and test clips, note)."""
    return _registry(str(data_root()))


def all_clips() -> dict[str, ClipSpec]:
    """Every known clip id -> :class:`ClipSpec` (actions' clips and the extra fixtures)."""
    out = {}
    for spec in registry().values():
        for c in spec.train + spec.test:
            out[c.clip_id] = c
    out.update(EXTRA_CLIPS)
    return out


def _freeze(m: Motion) -> Motion:
    for a in (m.pose, m.heading, m.pelvis, m.source_markers, *m.skeleton):
        a.flags.writeable = False
    return m


def _clip_file(clip_id: str, root: Path) -> tuple[ClipSpec, Path]:
    """The registry entry of a clip and its motion file (InputError: unknown id, missing file)."""
    spec = all_clips().get(clip_id)
    if spec is None:
        raise InputError(f"{clip_id}: unknown clip id (see `gcmfa data list`)")
    path = root / spec.path
    if not path.exists():
        raise InputError(f"{path}: missing data file (set GCMFA_DATA to the data folder)")
    return spec, path


@functools.lru_cache(maxsize=256)
def _load(clip_id: str, root: str, target_fps: float | None) -> Motion:
    spec, path = _clip_file(clip_id, Path(root))
    skeleton_file = None if spec.skeleton_file is None else Path(root) / spec.skeleton_file
    rig = formats.read_rig(path, skeleton_file, fmt=formats.SOURCE_FORMATS[spec.source],
                           frames=spec.frames, name=clip_id)  # fmt: skip
    motion = rig_to_motion(rig)
    if target_fps is not None:
        motion = poses.resample(motion, target_fps)
    return _freeze(poses.check_frames(motion, path))


def clip_num_frames(clip_id: str, target_fps: float | None = TARGET_FPS) -> int:
    """Number of frames :func:`load_clip` returns, from a cheap scan of the file (no conversion)."""
    spec, path = _clip_file(clip_id, data_root())
    n, fps = formats.count_frames(path, spec.source, spec.frames)
    k = 1 if target_fps is None else max(1, int(round(fps / target_fps)))
    return len(range(n)[::k])


def load_clip(clip_id: str, target_fps: float | None = TARGET_FPS) -> Motion:
    """Load one clip on the shared skeleton (cached; arrays are read-only).

    Args:
      clip_id: a registry id (``gcmfa data list``).
      target_fps: resample to this rate (None: native rate).
    """
    return _load(clip_id, str(data_root()), target_fps)


class ActionData(NamedTuple):
    """Frames of one action and split, concatenated over clips.

    Attributes:
      pose: (N, D) pose vectors (D = POSE_DIM, or POSE_DIM_HEADING with the heading inside).
      heading: (N,) heading (radians; continuous within a clip).
      pelvis: (N, 3) mm.
      markers: (N, 15, 3) mm, ``MARKER_NAMES`` order.
      clip_index: (N,) index into ``clip_ids``.
      clip_ids: (C,) clip ids.
      fps: (C,) frame rate of each clip.
      skeletons: (C,) per-clip :class:`Skeleton` (numpy).
      heading_in_pose: whether ``pose`` holds the full root exp-map.
    """

    pose: np.ndarray
    heading: np.ndarray
    pelvis: np.ndarray
    markers: np.ndarray
    clip_index: np.ndarray
    clip_ids: tuple
    fps: np.ndarray
    skeletons: tuple
    heading_in_pose: bool


def motions_to_data(motions, clip_ids, heading_in_pose: bool = False) -> ActionData:
    """Concatenate :class:`~gcmfa.tracking.mocap.conversion.Motion` objects into :class:`ActionData`."""
    ps = []
    for m in motions:
        ps.append(poses.heading_into_pose(m.pose, m.heading) if heading_in_pose else m.pose)
    return ActionData(
        pose=np.concatenate(ps, 0),
        heading=np.concatenate([m.heading for m in motions]),
        pelvis=np.concatenate([m.pelvis for m in motions], 0),
        markers=np.concatenate([m.source_markers for m in motions], 0),
        clip_index=np.concatenate(
            [np.full(m.num_frames, i, dtype=np.int64) for i, m in enumerate(motions)]
        ),
        clip_ids=tuple(clip_ids),
        fps=np.asarray([m.fps for m in motions], dtype=np.float64),
        skeletons=tuple(m.skeleton for m in motions),
        heading_in_pose=heading_in_pose,
    )


def action_clips(action: str, split: str) -> tuple[ClipSpec, ...]:
    """The clips of an action's ``train`` or ``test`` split."""
    reg = registry()
    if action not in reg:
        raise InputError(f"{action}: unknown action (one of {', '.join(ACTIONS)})")
    if split not in ("train", "test"):
        raise InputError(f"{split}: split must be train or test")
    return getattr(reg[action], split)


def load_action(action: str, split: str, heading_in_pose: bool = False) -> ActionData:
    """All frames of an action's split at 60 Hz (see the module docstring for the splits)."""
    clips = action_clips(action, split)
    if not clips:
        raise InputError(f"{action}/{split}: no clips found under {data_root()}")
    motions = [load_clip(c.clip_id) for c in clips]
    return motions_to_data(motions, [c.clip_id for c in clips], heading_in_pose)


def stack_skeletons(skeletons) -> dict[str, np.ndarray]:
    """Per-clip skeletons stacked: ``skeleton_<field>`` -> (C, ..., 3) float64."""
    return {
        f"skeleton_{k}": np.stack([np.asarray(getattr(s, k), dtype=np.float64) for s in skeletons])
        for k in Skeleton._fields
    }


__all__ = [
    "ACTIONS",
    "ActionData",
    "ClipSpec",
    "MARKER_NAMES",
    "action_clips",
    "all_clips",
    "data_root",
    "load_action",
    "clip_num_frames",
    "load_clip",
    "motions_to_data",
    "registry",
    "stack_skeletons",
]
