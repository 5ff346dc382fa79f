"""The capacity validation's coverage measure: the round trip f_g->x(f_x->g(pose)) in mm."""

import numpy as np
import pytest

from gcmfa.errors import InputError
from gcmfa.experiments.table6 import CAPACITIES, CAPACITY, choose_test_clip
from gcmfa.experiments.table6_validation import VALIDATION_CLIPS, round_trip_mm, run_validation
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.datasets import action_clips
from gcmfa.tracking.poses import POSE_DIM
from gcmfa.tracking.skeleton import default_skeleton


def test_round_trip_is_zero_on_the_model_and_grows_off_it():
    # One factor analyser with negligible noise: poses in its span embed to their own g and come
    # back unchanged (0 mm); poses moved off the span come back to the span, by a visible amount.
    rng = np.random.default_rng(0)
    d = 3
    lam = rng.normal(size=(1, POSE_DIM, d)) * 0.1
    mu = rng.normal(size=(1, POSE_DIM)) * 0.1
    params = GCMFAParams(
        np.ones(1), mu, lam, np.zeros((1, d)), np.ones((1, d)), np.full(POSE_DIM, 1e-8)
    )
    g = rng.normal(size=(20, d))
    pose = mu[0] + g @ lam[0].T
    heading, pelvis = np.zeros(20), np.tile([0.0, 0.0, 900.0], (20, 1))
    skel = default_skeleton()
    assert round_trip_mm(params, pose, heading, pelvis, skel) < 1.0
    off = pose + rng.normal(size=pose.shape) * 0.1
    assert round_trip_mm(params, off, heading, pelvis, skel) > 20.0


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
