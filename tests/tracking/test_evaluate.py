"""HumanEva error.m: 0 mm on the ground truth, a known offset gives that offset; the CLI."""

import json

import numpy as np
import pytest

from gcmfa.errors import InputError
from gcmfa.tracking.evaluate import error_summary, evaluate_result, sequence_error


def _markers(t=7, seed=0):
    return np.random.default_rng(seed).normal(size=(t, 15, 3)) * 300 + [0, 0, 1000]


def test_zero_error_on_ground_truth():
    m = _markers()
    err = sequence_error(m, m.copy())
    assert err.mean_mm == 0.0 and err.sd_mm == 0.0
    np.testing.assert_array_equal(err.per_frame_mm, np.zeros(7))


def test_known_offset_gives_that_offset():
    m = _markers()
    direction = np.array([3.0, -4.0, 12.0]) / 13.0
    err = sequence_error(m + 25.0 * direction, m)
    np.testing.assert_allclose(err.per_frame_mm, 25.0, rtol=1e-12)
    np.testing.assert_allclose(err.mean_mm, 25.0) and np.testing.assert_allclose(
        err.sd_mm, 0, atol=1e-9
    )
    # a per-frame offset growing with t: mean and (population) sd of 0, 10, ..., 60
    ramp = m + (10.0 * np.arange(7))[:, None, None] * direction
    e2 = sequence_error(ramp, m)
    np.testing.assert_allclose(e2.mean_mm, 30.0)
    np.testing.assert_allclose(e2.sd_mm, np.std(10.0 * np.arange(7)))


def test_one_marker_off_is_averaged_over_fifteen():
    m = _markers()
    est = m.copy()
    est[:, 4] += [0.0, 150.0, 0.0]
    np.testing.assert_allclose(sequence_error(est, m).per_frame_mm, 10.0)


def test_missing_markers_are_skipped():
    m = _markers()
    gt = m.copy()
    gt[2, 3] = np.nan
    gt[4] = np.nan  # a frame with no ground truth at all
    est = m + [0.0, 0.0, 15.0]
    err = sequence_error(est, gt)
    assert np.isnan(err.per_frame_mm[4])
    np.testing.assert_allclose(np.delete(err.per_frame_mm, 4), 15.0)
    assert err.mean_mm == pytest.approx(15.0)
    s = error_summary(err)
    assert s["per_frame_mm"][4] is None and json.dumps(s)


def test_shape_mismatch_is_an_input_error():
    with pytest.raises(InputError):
        evaluate_result({"markers": np.zeros((3, 14, 3))}, {"markers": np.zeros((3, 15, 3))})
    with pytest.raises(InputError):
        evaluate_result({"markers": np.zeros((5, 15, 3))}, {"markers": np.zeros((3, 15, 3))})


def test_evaluate_cli_json(tmp_path, capsys):
    from gcmfa.cli import main

    m = _markers(5)
    seq = tmp_path / "seq"
    seq.mkdir()
    np.savez(
        seq / "groundtruth.npz",
        markers=m,
        marker_names=np.array(["m"] * 15),
        pose=np.zeros((5, 36)),
        heading=np.zeros(5),
        pelvis=np.zeros((5, 3)),
    )
    res = tmp_path / "r.npz"
    np.savez(res, markers=m + [0.0, 7.0, 0.0])
    assert main(["evaluate", str(res), str(seq), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out) >= {"mean_mm", "sd_mm", "per_frame_mm", "frames"}
    assert out["mean_mm"] == pytest.approx(7.0) and out["frames"] == [0, 1, 2, 3, 4]
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    assert main(["evaluate", str(bad), str(seq)]) == 2
