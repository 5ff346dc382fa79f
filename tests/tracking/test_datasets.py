"""The dataset registry and its train/test split (issue 2 item 7)."""

import numpy as np
import pytest

from gcmfa.errors import InputError
from gcmfa.tracking.mocap import datasets
from gcmfa.tracking.mocap.skeleton import POSE_DIM


def _ids(action, split):
    return [c.clip_id for c in datasets.action_clips(action, split)]


def test_split_is_the_issues():
    assert set(datasets.registry()) == set(datasets.ACTIONS)
    walk_test = {f"cmu_daz/{c}" for c in ("07_11", "07_12", "08_10", "08_11", "02_01", "02_02",
                                          "05_01", "06_01", "10_04", "12_01", "12_02", "12_03")}  # fmt: skip
    assert walk_test <= set(_ids("walk", "test"))
    assert set(_ids("walk", "train")) == {f"cmu_daz/07_{i:02d}" for i in range(1, 11)} | {
        f"cmu_daz/08_{i:02d}" for i in range(1, 10)
    }
    assert {"cmu_daz/09_11", "cmu_daz/02_03"} <= set(_ids("jog", "test"))
    assert "cmu_daz/09_10" not in datasets.all_clips()  # corrupt: see the registry note
    assert "cmu_asf/02_05[0:1300]" in _ids("box", "train")
    assert {"cmu_asf/02_05[1300:]", "cmu_mb/143_23"} == set(_ids("box", "test"))
    assert "cmu_mb/143_20" in _ids("throw_catch", "test")
    assert "cmu_mb/143_25" in _ids("gesture", "test")
    for action, spec in datasets.registry().items():
        train, test = set(_ids(action, "train")), set(_ids(action, "test"))
        assert train and test and not train & test
        # every HDM05 clip of actor tr is a test clip; no tr clip trains
        assert not any("HDM_tr_" in c for c in train)
        for c in spec.train + spec.test:
            assert (datasets.data_root() / c.path).exists(), c.path
        assert spec.note
    assert sum("HDM_tr_" in c for c in _ids("jog", "test")) == 4
    assert sum("HDM_tr_" in c for c in _ids("throw_catch", "test")) == 3
    assert sum("HDM_tr_" in c for c in _ids("gesture", "test")) == 3 + 7
    assert "no catch" in datasets.registry()["throw_catch"].note
    assert "stand in" in datasets.registry()["gesture"].note


def test_box_split_in_time_and_cache():
    train = datasets.load_clip("cmu_asf/02_05[0:1300]")
    test = datasets.load_clip("cmu_asf/02_05[1300:]")
    assert train.num_frames == 650 and test.num_frames == 277 and train.fps == 60
    full = datasets.load_clip("cmu_asf/02_05[0:1300]", target_fps=None)
    assert full.num_frames == 1300 and full.fps == 120
    assert datasets.load_clip("cmu_asf/02_05[0:1300]") is train  # cached
    assert not train.pose.flags.writeable
    data = datasets.load_action("box", "train")
    assert data.pose.shape == (650, POSE_DIM) and data.markers.shape == (650, 15, 3)
    assert np.all(data.clip_index == 0) and data.clip_ids == ("cmu_asf/02_05[0:1300]",)
    with pytest.raises(InputError):
        datasets.load_clip("nosuch/clip")
    with pytest.raises(InputError):
        datasets.load_action("dance", "train")


@pytest.mark.parametrize(
    "clip_id",
    [
        "cmu_asf/02_05[1300:]",
        "cmu_daz/07_12",
        "cmu_mb/143_23",
        "deepmimic/punch",
        "hdm05/HDM_tr_rotateArmsBothBackward1Reps_016",
    ],  # fmt: skip
)
def test_cheap_frame_count_matches_the_loader(clip_id):
    assert datasets.clip_num_frames(clip_id) == datasets.load_clip(clip_id).num_frames
    n = datasets.load_clip(clip_id, target_fps=None).num_frames
    assert datasets.clip_num_frames(clip_id, target_fps=None) == n


def test_data_root_env_override(monkeypatch, tmp_path):
    monkeypatch.setenv("GCMFA_DATA", str(tmp_path))
    assert datasets.data_root() == tmp_path
    with pytest.raises(InputError, match="missing data file"):
        datasets.load_clip("cmu_daz/07_01")


@pytest.mark.slow
@pytest.mark.parametrize("action", datasets.ACTIONS)
@pytest.mark.parametrize("split", ("train", "test"))
def test_every_action_exports_finite_arrays(action, split):
    data = datasets.load_action(action, split)
    for a in (data.pose, data.heading, data.pelvis, data.markers):
        assert np.all(np.isfinite(a))
    assert data.pose.shape[0] == data.markers.shape[0] == data.clip_index.shape[0] > 100
    assert set(np.round(data.fps)) == {60}
