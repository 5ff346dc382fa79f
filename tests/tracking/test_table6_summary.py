"""The Table 6 experiment's bookkeeping: trials are summarised and printed as documented."""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from gcmfa.errors import InputError
from gcmfa.experiments.table6 import (
    QUICK_CONFIGS,
    run_table6,
    summarise_trials,
    tracker_configs,
)
from gcmfa.experiments.table6_report import format_tables, targets
from gcmfa.tracking.evaluate import SequenceError
from gcmfa.tracking.filters.apf import APFConfig
from gcmfa.tracking.filters.mht import MHTConfig


def _run(per_frame, spf):
    e = np.asarray(per_frame, float)
    err = SequenceError(e, float(np.nanmean(e)), float(np.nanstd(e)), np.arange(len(e)))
    return SimpleNamespace(seconds_per_frame=spf, setup_seconds=1.0), err


def test_trials_are_averaged_per_sequence_and_per_frame():
    runs = [_run([10, 30], 0.1), _run([20, np.nan], 0.3), _run([40, 60], 0.2)]
    m = summarise_trials(runs)
    np.testing.assert_allclose(m["trial_mean_mm"], [20.0, 20.0, 50.0])
    np.testing.assert_allclose(m["mean_mm"], 30.0)
    np.testing.assert_allclose(m["sd_mm"], (10.0 + 0.0 + 10.0) / 3)
    np.testing.assert_allclose(m["per_frame_mm"], [70 / 3, 45.0])  # NaN frames left out
    assert m["seconds_per_frame"] == 0.2  # the median trial


def test_table_shows_the_range_of_trial_means():
    entry = summarise_trials([_run([10, 30], 0.1), _run([40, 60], 0.2)])
    one = summarise_trials([_run([10, 30], 0.1)])
    result = {
        "settings": dict(frames=2, init="groundtruth", particles=5, seed=0, quick=True, trials=2),
        "actions": {
            "walk": {
                "test_clip": "c",
                "protocol": "same subject",
                "note": "",
                "methods": {"mht": entry, "apf": one, "gplvm": one},
                "targets": {"ratio_mht_apf": 1.75, "ratio_mht_gplvm": 1.75},
                "table5": dict(num_components=2, latent_dim=1, train_frames=3, fit_seconds=1.0),
            }
        },
    }
    text = format_tables(result)
    assert "35.0 (10.0) [20-50]" in text and "| 20.0 (10.0) |" in text
    assert "mean over 2 tracker seeds" in text


def test_targets_compare_ours_with_each_baseline_under_the_committed_keys():
    m = {
        "mht": {"mean_mm": 30.0, "seconds_per_frame": 0.1},
        "apf": {"mean_mm": 60.0, "seconds_per_frame": 0.2},
        "gplvm": {"mean_mm": 25.0, "seconds_per_frame": 0.05},
    }
    t = targets(m)
    assert t == {  # the keys (and their order) of the committed table6.json files
        "mht_le_0.6_apf": True,
        "mht_lt_gplvm": False,
        "mht_faster_than_apf": True,
        "ratio_mht_apf": 0.5,
        "ratio_mht_gplvm": 1.2,
        "speedup_vs_apf": 2.0,
    }
    assert list(t) == [
        "mht_le_0.6_apf", "mht_lt_gplvm", "mht_faster_than_apf", "ratio_mht_apf",
        "ratio_mht_gplvm", "speedup_vs_apf",
    ]  # fmt: skip


def test_tracker_configs_of_a_run():
    quick = tracker_configs(True, 200)
    assert (
        quick["mht"]
        == QUICK_CONFIGS["mht"]
        == MHTConfig(max_modes=4, hypotheses_per_mode=32, seeds_per_mode=1)
    )
    assert quick["apf"].num_particles == quick["gplvm"].num_particles == 200
    full = tracker_configs(False, 500, overrides={"mht": {"cluster_weight": 0.0}})
    assert full["mht"] == MHTConfig(cluster_weight=0.0) and full["apf"] == APFConfig()
    given = tracker_configs(True, 200, configs={"apf": APFConfig(num_layers=3)})
    assert given["apf"] == APFConfig(num_layers=3)  # a given config is used as it is
    with pytest.raises(InputError, match="unknown tracker"):
        tracker_configs(True, 200, configs={"nope": APFConfig()})
    with pytest.raises(InputError, match="unknown APFConfig field"):
        tracker_configs(True, 200, overrides={"apf": {"layers": 3}})


def test_trials_must_be_positive(tmp_path):
    with pytest.raises(InputError, match="trials"):
        run_table6(tmp_path, trials=0)


@pytest.mark.parametrize("action", ["walk", "gesture"])
def test_table6_tracks_a_trial_of_a_training_subject(action):
    from gcmfa.experiments.table6 import choose_test_clip
    from gcmfa.tracking.mocap.datasets import action_clips

    clip, protocol, held_out = choose_test_clip(action)
    train = action_clips(action, "train")
    if action == "walk":  # the registry has a same-subject test trial: nothing is held out
        assert protocol == "same subject" and held_out == ()
        assert clip in action_clips(action, "test")
        assert clip.subject in {c.subject for c in train}
    else:  # HDM05 tests only actor tr: a training trial of the test clip's class is held out
        assert protocol == "held-out trial" and held_out == (clip.clip_id,)
        assert clip in train and "rotateArmsBothBackward" in clip.clip_id
        rest = [c for c in train if c.subject == clip.subject and c.clip_id != clip.clip_id]
        assert any("rotateArmsBothBackward" in c.clip_id for c in rest)


def test_unknown_mht_override_is_refused_before_any_work(tmp_path):
    with pytest.raises(InputError, match="unknown MHTConfig field"):
        run_table6(tmp_path / "out", mht={"cluster_weigth": 0.0})
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("sd", [-0.1, float("nan")])
def test_bad_body_variation_is_refused_before_any_work(tmp_path, sd):
    with pytest.raises(InputError, match="body variation must be"):
        run_table6(tmp_path / "out", body_variation=sd)
    assert not (tmp_path / "out").exists()


def test_unknown_noise_level_is_refused_before_any_work(tmp_path):
    with pytest.raises(InputError, match="unknown level 'hevay'"):
        run_table6(tmp_path / "out", noise="hevay")
    assert not (tmp_path / "out").exists()


def test_test_clip_is_rendered_at_the_requested_noise_level(tmp_path):
    from gcmfa.experiments.table6 import _render_test, choose_test_clip
    from gcmfa.tracking.observe.sequence import open_sequence

    clip = choose_test_clip("walk")[0]
    fg = {}
    for level in ("none", "heavy"):
        seq = open_sequence(_render_test("walk", clip, tmp_path / level, 2, 0, noise=level))
        assert seq.meta["noise"] == level
        fg[level] = {
            p.relative_to(seq.root): cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 0
            for p in seq.root.rglob("*.png")
        }
    both = set(fg["none"]) & set(fg["heavy"])  # a heavy camera frame may be dropped
    assert len(both) >= 3
    # Heavy noise moves many pixels of the clean silhouettes (shadows, ragged edges, blobs, ...).
    assert np.mean([np.mean(fg["none"][k] != fg["heavy"][k]) for k in both]) > 1e-3
