"""MOCAP named by a string: registry clip ids, ACTION:CLIP, mocap files, one-line errors."""

import pytest

from gcmfa.errors import InputError
from gcmfa.tracking.mocap import datasets, lookup


@pytest.mark.parametrize(
    "spec, clip_id",
    [
        ("walk:0", datasets.registry()["walk"].test[0].clip_id),
        ("walk:07_11", "cmu_daz/07_11"),
        ("walk:cmu_daz/07_11", "cmu_daz/07_11"),
        ("box:1", "cmu_mb/143_23"),
        ("cmu_asf/02_05[1300:]", "cmu_asf/02_05[1300:]"),
        ("deepmimic/walk", "deepmimic/walk"),
    ],
)
def test_resolve_clip(spec, clip_id):
    assert lookup.resolve_clip(spec) == clip_id


@pytest.mark.parametrize(
    "spec, message",
    [
        ("walk:99", "walk has 13 test clips"),
        ("nope:x", "unknown action 'nope'"),
        ("walk:zzz", "no clip 'zzz' in action 'walk'"),
        ("walk:_01", "'_01' is ambiguous: cmu_daz/02_01, "),
        ("cmu_daz/99_99", "unknown clip id"),
    ],
)
def test_resolve_clip_errors(spec, message):
    with pytest.raises(InputError, match=message):
        lookup.resolve_clip(spec)


def test_load_motion_reads_files_and_clips(tmp_path):
    motion, source = lookup.load_motion("deepmimic/punch", None, 60.0)
    assert source == "deepmimic/punch" and motion.source == "deepmimic"
    path = datasets.data_root() / "deepmimic_pybullet/humanoid3d_punch.txt"
    from_file, source = lookup.load_motion(str(path), None, 60.0)
    assert source == str(path) and from_file.num_frames == motion.num_frames
    with pytest.raises(InputError, match="no such file"):
        lookup.load_motion(str(tmp_path / "gone.bvh"), None, 60.0)
    with pytest.raises(InputError, match="not ACTION:CLIP"):
        lookup.load_motion("walk", None, 60.0)
