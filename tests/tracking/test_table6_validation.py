"""The capacity validation: its clips and its refusals (its round trip: test_latent_floor.py)."""

import pytest

from gcmfa.errors import InputError
from gcmfa.experiments.table6 import CAPACITIES, CAPACITY, choose_test_clip
from gcmfa.experiments.table6_validation import VALIDATION_CLIPS, run_validation
from gcmfa.tracking.mocap.datasets import action_clips


def test_validation_clips_are_not_the_table6_clips():
    for action, (clip, start, held) in VALIDATION_CLIPS.items():
        test_clip = choose_test_clip(action)[0].clip_id
        # a different clip, or later frames of the same one (box: Table 6 tracks frames 0-199)
        assert clip != test_clip or start >= 200, action
        # a training clip used for validation is held out of the validation fits
        train = {c.clip_id for c in action_clips(action, "train")}
        assert clip not in train or clip in held, action
        assert CAPACITY[action] in CAPACITIES


@pytest.mark.parametrize("kwargs", [dict(actions=["walk", "swim"]), dict(frames=0), dict(trials=0)])
def test_bad_settings_are_refused_before_any_work(tmp_path, kwargs):
    out = tmp_path / "v"
    with pytest.raises(InputError):
        run_validation(out, **kwargs)
    assert not out.exists()
