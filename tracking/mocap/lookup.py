"""Motion capture named by a string: a mocap file, ``ACTION:CLIP`` or a registry clip id.

The one reading of the MOCAP argument of ``gcmfa render`` and of the clips the experiments name
(``walk:0`` is the first test clip of ``walk``).
"""

from __future__ import annotations

from pathlib import Path

from gcmfa.errors import InputError
from gcmfa.tracking.mocap import datasets, formats, poses
from gcmfa.tracking.mocap.conversion import Motion


def resolve_clip(spec: str) -> str:
    """``ACTION:CLIP`` (or a bare registry clip id) -> a clip id of the registry.

    CLIP is a full clip id (``walk:cmu_daz/07_11``), a suffix that names one clip of the action
    (``walk:07_11``), or an index into the action's test clips (``walk:0``).
    """
    clips = datasets.all_clips()
    if spec in clips:
        return spec
    if ":" not in spec:
        raise InputError(f"{spec}: unknown clip id (see `gcmfa data list`)")
    action, clip = spec.split(":", 1)
    reg = datasets.registry()
    if action not in reg:
        raise InputError(
            f"{spec}: unknown action {action!r} (one of {', '.join(reg)}), and not a clip id"
        )
    candidates = reg[action].test + reg[action].train
    if clip.isdigit():
        test = reg[action].test
        if int(clip) >= len(test):
            raise InputError(f"{spec}: {action} has {len(test)} test clips")
        return test[int(clip)].clip_id
    exact = [c.clip_id for c in candidates if c.clip_id == clip]
    if exact:
        return exact[0]
    match = sorted({c.clip_id for c in candidates if c.clip_id.endswith(clip)})
    if len(match) == 1:
        return match[0]
    if not match:
        raise InputError(f"{spec}: no clip {clip!r} in action {action!r} (see `gcmfa data list`)")
    raise InputError(f"{spec}: {clip!r} is ambiguous: {', '.join(match)}")


def load_motion(spec: str, asf: str | None, fps: float) -> tuple[Motion, str]:
    """A file path or ``ACTION:CLIP`` / clip id -> (Motion at ``fps``, the source's name).

    Args:
      spec: the MOCAP string.
      asf: the ASF skeleton of an AMC file (unused for a registry clip).
      fps: the frame rate to resample to.
    """
    path = Path(spec)
    if path.exists() or path.suffix.lower() in formats.MOCAP_SUFFIXES:
        return poses.load_file(path, asf=asf, target_fps=fps), str(path)
    if ":" in spec or "/" in spec:
        clip_id = resolve_clip(spec)
        return datasets.load_clip(clip_id, target_fps=fps), clip_id
    raise InputError(f"{spec}: no such mocap file, and not ACTION:CLIP")
