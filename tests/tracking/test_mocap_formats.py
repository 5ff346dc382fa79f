"""The one format table: suffixes, the registry's sources, frame windows, cheap frame counts."""

import numpy as np
import pytest

from gcmfa.errors import InputError
from gcmfa.tracking.mocap import datasets, formats

ROOT = datasets.data_root()
# (format, motion file, skeleton file) of a short clip per format
FILES = {
    "bvh": ("cmu_bvh_mb_subject143/143_25.bvh", None),
    "asf_amc": ("cmu_asf_amc_subject02/02_01.amc", "cmu_asf_amc_subject02/02.asf"),
    "deepmimic": ("deepmimic_pybullet/humanoid3d_punch.txt", "deepmimic_pybullet/humanoid.urdf"),
}


@pytest.mark.parametrize(
    "name, fmt",
    [("a.bvh", "bvh"), ("A.BVH", "bvh"), ("x.amc", "asf_amc"), ("c.txt", "deepmimic"),
     ("c.json", "deepmimic")],
)  # fmt: skip
def test_format_from_suffix(name, fmt):
    assert formats.format_of(name).name == fmt
    assert set(formats.MOCAP_SUFFIXES) == {".bvh", ".amc", ".txt", ".json"}


def test_unknown_suffix_is_one_line_input_error():
    with pytest.raises(InputError, match=r"unknown mocap format '\.c3d'"):
        formats.format_of("walk.c3d")


def test_every_registry_clip_has_a_format_and_its_skeleton_file():
    for spec in datasets.all_clips().values():
        fmt = formats.FORMATS[formats.SOURCE_FORMATS[spec.source]]
        assert any(spec.path.endswith(s) for s in fmt.suffixes), spec.clip_id
        assert (spec.skeleton_file is None) == (fmt.name == "bvh"), spec.clip_id
        if spec.skeleton_file is not None:
            assert (ROOT / spec.skeleton_file).exists(), spec.clip_id


@pytest.mark.parametrize("fmt", sorted(FILES))
def test_a_frame_window_is_those_frames_of_the_whole_clip(fmt):
    path, skel = FILES[fmt]
    skel = None if skel is None else ROOT / skel
    whole = formats.read_rig(ROOT / path, skel)
    part = formats.read_rig(ROOT / path, skel, fmt=fmt, frames=(3, 17), name="part")
    assert part.name == "part" and whole.name == (ROOT / path).name
    assert part.source == whole.source and part.fps == whole.fps
    for k in whole.points:
        np.testing.assert_array_equal(part.points[k], whole.points[k][3:17])
        np.testing.assert_array_equal(part.rest_points[k], whole.rest_points[k])
    for k in whole.rots:
        np.testing.assert_array_equal(part.rots[k], whole.rots[k][3:17])


def test_skeleton_files_of_a_file_named_on_its_own(tmp_path, monkeypatch):
    amc = ROOT / FILES["asf_amc"][0]
    with pytest.raises(InputError, match="pass --asf"):
        formats.format_of(amc).find_skeleton(amc, None)
    with pytest.raises(InputError, match="no such ASF file"):
        formats.format_of(amc).find_skeleton(amc, tmp_path / "no.asf")
    clip = tmp_path / "clips" / "walk.txt"
    clip.parent.mkdir()
    clip.write_text("{}")
    dm = formats.FORMATS["deepmimic"]
    with pytest.raises(InputError, match="needs humanoid.urdf"):
        dm.find_skeleton(clip, None)
    (tmp_path / "humanoid.urdf").write_text("")  # the folder above the clip's
    assert dm.find_skeleton(clip, None) == tmp_path / "humanoid.urdf"
    monkeypatch.setenv("GCMFA_DEEPMIMIC_URDF", str(ROOT / FILES["deepmimic"][1]))
    assert dm.find_skeleton(clip, None) == ROOT / FILES["deepmimic"][1]


def test_cheap_count_of_a_window():
    path = ROOT / "cmu_asf_amc_subject02/02_05.amc"
    n, fps = formats.count_frames(path, "asf_amc")
    assert fps == 120.0 and formats.count_frames(path, "asf_amc", (1300, None)) == (n - 1300, fps)


def test_an_asf_for_a_bvh_or_deepmimic_file_is_refused():
    bvh = ROOT / FILES["bvh"][0]
    with pytest.raises(InputError, match="--asf: only for an AMC motion"):
        formats.format_of(bvh).find_skeleton(bvh, ROOT / FILES["asf_amc"][1])
    dm = ROOT / FILES["deepmimic"][0]
    with pytest.raises(InputError, match="--asf: only for an AMC motion"):
        formats.format_of(dm).find_skeleton(dm, ROOT / FILES["asf_amc"][1])


@pytest.mark.parametrize(
    "header", ["Frames: 12\nFrame Time: abc\n", "Frames:\nFrame Time: 0.01\n", "Frames: 3\n"]
)
def test_cheap_count_of_a_bad_bvh_header_is_one_input_error(tmp_path, header):
    text = (ROOT / FILES["bvh"][0]).read_text(encoding="latin-1")
    bad = tmp_path / "bad.bvh"
    bad.write_text(text[: text.index("MOTION")] + "MOTION\n" + header, encoding="latin-1")
    with pytest.raises(InputError, match=r"bad\.bvh: (missing or bad|frame time)"):
        formats.count_frames(bad, "bvh_mb")


def test_a_window_with_one_frame_is_refused_before_conversion():
    path, skel = FILES["asf_amc"]
    with pytest.raises(InputError, match=r"1 usable frame .*window 3:4.*at least 2"):
        formats.read_rig(ROOT / path, ROOT / skel, frames=(3, 4))
