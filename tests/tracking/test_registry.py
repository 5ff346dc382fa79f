"""The tracker registry: a fourth tracker is one module and one line away from ``gcmfa track``
and ``gcmfa evaluate``; names, roles and configs are checked."""

import json
from dataclasses import replace

import constant_tracker
import numpy as np
import pytest

from gcmfa.cli import main
from gcmfa.errors import InputError
from gcmfa.tracking.evaluate import per_frame_error
from gcmfa.tracking.filters import registry
from gcmfa.tracking.filters.apf import APFConfig
from gcmfa.tracking.filters.mht import MHTConfig


@pytest.fixture(scope="module")
def small_setup(tmp_path_factory):
    from tracker_fixtures import write_walk_setup

    root = tmp_path_factory.mktemp("registry")
    return (*write_walk_setup(root, num_frames=4), root)


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_a_fourth_tracker_is_tracked_and_evaluated(small_setup, monkeypatch, capsys):
    model, seq, root = small_setup
    monkeypatch.setitem(registry.TRACKERS, "constant", constant_tracker.SPEC)  # the one line
    out = root / "constant.npz"
    argv = ["track", str(model), str(seq), "--method", "constant", "--init-from-groundtruth"]
    assert main([*argv, "--out", str(out), "--json"]) == 0
    summary = _last_json(capsys)
    assert summary["method"] == "constant" and summary["frames"] == 4
    assert main(["evaluate", str(out), str(seq), "--json"]) == 0
    ev = _last_json(capsys)
    # the error of repeating frame 0's true markers, computed from the ground truth alone
    gt = np.load(seq / "groundtruth.npz")["markers"]
    held = per_frame_error(np.repeat(gt[:1], len(gt), axis=0), gt)
    np.testing.assert_allclose(ev["per_frame_mm"], held, atol=0.05)
    assert ev["per_frame_mm"][0] < 0.05 and ev["mean_mm"] == pytest.approx(summary["mean_mm"])
    with np.load(out, allow_pickle=False) as z:
        assert str(z["method"]) == "constant" and np.ptp(z["pose"], axis=0).max() == 0.0
    # from the silhouettes: the mean training pose at the triangulated body centre
    again = ["track", str(model), str(seq), "--method", "constant", "--out", str(out)]
    assert main(again) == 2  # RESULT exists: replaced only with --force
    assert main([*again, "--force"]) == 0
    with np.load(out, allow_pickle=False) as z:
        pelvis = z["pelvis"]
    truth = np.load(seq / "groundtruth.npz")["pelvis"][0]
    assert np.linalg.norm(pelvis[0] - truth) < 400.0 and np.ptp(pelvis, axis=0).max() == 0.0


def test_the_cli_lists_the_registry(monkeypatch, capsys):
    argv = ["track", "m.npz", "s", "--method", "constant", "--out", "x.npz"]
    assert main(argv) == 2
    assert "invalid choice: 'constant'" in capsys.readouterr().err
    monkeypatch.setitem(registry.TRACKERS, "constant", constant_tracker.SPEC)
    monkeypatch.setenv("COLUMNS", "400")  # one help line per option
    assert main(["track", "--help"]) == 0
    text = capsys.readouterr().out
    assert "constant: frame 0, held" in text and "mht: the latent-space" in text


def test_names_roles_and_registration():
    assert registry.names() == ("mht", "apf", "gplvm")
    assert registry.names("ours") == ("mht",) and registry.names("baseline") == ("apf", "gplvm")
    with pytest.raises(ValueError, match="registered already"):
        registry.register(registry.get("apf"))
    with pytest.raises(ValueError, match="ours already"):
        registry.register(replace(constant_tracker.SPEC, role="ours"))
    with pytest.raises(ValueError, match="role"):
        registry.register(replace(constant_tracker.SPEC, role="other"))
    with pytest.raises(InputError, match="unknown tracker 'nope'; choose one of mht, apf, gplvm"):
        registry.get("nope")
    try:
        assert registry.register(constant_tracker.SPEC) is constant_tracker.SPEC
        assert registry.names()[-1] == "constant"
    finally:
        del registry.TRACKERS["constant"]


def test_particles_apply_to_configs_that_have_them():
    assert registry.config_for("apf", num_particles=64) == APFConfig(num_particles=64)
    assert registry.config_for("gplvm", num_particles=64).num_particles == 64
    mht = MHTConfig(max_modes=3)
    assert registry.config_for("mht", mht, num_particles=64) is mht
    assert registry.config_for("mht") == MHTConfig()
    with pytest.raises(TypeError, match="MHTConfig"):
        registry.config_for("mht", APFConfig())
