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


# ----------------------------------------------------------------------------- hostile results


def _result(t=5, **changes):
    m = _markers(t)
    arrays = {
        "header": np.asarray(json.dumps({"format": "gcmfa-track-result", "format_version": 1})),
        "method": np.asarray("mht"),
        "markers": m,
        "pose": np.zeros((t, 36)),
        "pelvis": np.zeros((t, 3)),
        "heading": np.zeros(t),
        "frames": np.arange(t),
        "observed": np.ones(t, bool),
        "seconds": np.full(t, 0.1),
        "seconds_per_frame": np.asarray(0.1),
        "setup_seconds": np.asarray(1.0),
    }
    for k, v in changes.items():
        if v is ...:
            arrays.pop(k)
        else:
            arrays[k] = v
    return arrays


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"markers": ...}, "expected an array 'markers'"),
        ({"markers": np.full((5, 15, 3), "x")}, "'markers' must be a real number array"),
        ({"markers": np.zeros((5, 15, 3), bool)}, "'markers' must be a real number array"),
        ({"markers": np.full((5, 15, 3), np.nan)}, "'markers' holds 225 NaN"),
        ({"markers": np.full((5, 15, 3), -np.inf)}, "NaN or infinite"),
        ({"markers": np.full((5, 15, 3), 1e200)}, "beyond"),
        ({"markers": np.zeros((0, 15, 3))}, "no frame"),
        ({"frames": np.arange(5.0)}, "'frames' must be an integer array"),
        ({"frames": np.array([0, 1, 1, 2, 3])}, "increasing"),
        ({"frames": np.array([-1, 0, 1, 2, 3])}, "below 0"),
        ({"frames": np.arange(4)}, "'frames' must have shape \\(5,\\)"),
        ({"pose": np.full((5, 36), np.nan)}, "'pose' holds"),
        ({"pose": np.zeros((5, 35))}, "'pose' must have shape \\(5, 36\\)"),
        ({"pelvis": np.zeros((5, 2))}, "'pelvis' must have shape"),
        ({"observed": np.ones(5)}, "'observed' must be a boolean array"),
        ({"seconds": np.full(5, -1.0)}, "'seconds' holds values below 0"),
        ({"header": np.asarray("{not json")}, "not a gcmfa-track-result file"),
        ({"header": np.asarray("[1]")}, "not a gcmfa-track-result file"),
        ({"header": np.asarray(json.dumps({"format": "other"}))}, "not a gcmfa-track-result"),
        (
            {
                "header": np.asarray(
                    json.dumps({"format": "gcmfa-track-result", "format_version": 9})
                )
            },
            "format_version 9",
        ),
        ({"header": np.arange(3)}, "'header' must be a string array"),
    ],
)
def test_result_defects_are_refused(tmp_path, changes, match):
    from gcmfa.tracking.evaluate import load_result

    np.savez(tmp_path / "r.npz", **_result(**changes))
    with pytest.raises(InputError, match=match):
        load_result(tmp_path / "r.npz")


def test_unreadable_result_files_are_refused(tmp_path):
    from gcmfa.tracking.evaluate import load_result

    np.savez(tmp_path / "r.npz", **_result())
    assert load_result(tmp_path / "r.npz")["markers"].shape == (5, 15, 3)
    raw = (tmp_path / "r.npz").read_bytes()
    for cut in (10, len(raw) // 2, len(raw) - 10):  # zipfile.BadZipFile and friends
        (tmp_path / "cut.npz").write_bytes(raw[:cut])
        with pytest.raises(InputError, match="cannot read this result file"):
            load_result(tmp_path / "cut.npz")
    np.savez(tmp_path / "obj.npz", markers=np.array([None] * 3, dtype=object))
    with pytest.raises(InputError, match="holds Python objects"):
        load_result(tmp_path / "obj.npz")
    np.save(tmp_path / "one.npy", np.zeros((5, 15, 3)))
    with pytest.raises(InputError, match="cannot read this result file"):
        load_result(tmp_path / "one.npy")
    with pytest.raises(InputError, match="not a file"):
        load_result(tmp_path)


def _gt_folder(path, markers):
    path.mkdir()
    t = len(markers)
    np.savez(path / "groundtruth.npz", markers=markers, marker_names=np.array(["m"] * 15),
             pose=np.zeros((t, 36)), heading=np.zeros(t), pelvis=np.zeros((t, 3)))  # fmt: skip
    return path


def test_evaluate_cli_refuses_frames_without_any_marker(tmp_path, capsys):
    from gcmfa.cli import main

    m = _markers(5)
    m[:2] = np.nan  # the result's frames 0 and 1 have no ground-truth marker
    seq = _gt_folder(tmp_path / "seq", m)
    np.savez(tmp_path / "r.npz", **_result(2))
    assert main(["evaluate", str(tmp_path / "r.npz"), str(seq)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no marker in the frames" in err[0]


def test_evaluate_cli_checks_a_sequence_folder_whole(tmp_path, capsys):
    from gcmfa.cli import main

    seq = _gt_folder(tmp_path / "seq", _markers(5))
    np.savez(tmp_path / "r.npz", **_result())
    assert main(["evaluate", str(tmp_path / "r.npz"), str(seq)]) == 0  # groundtruth.npz alone
    capsys.readouterr()
    (seq / "meta.json").write_text(json.dumps({"fps": 60, "frames": 5, "cameras": ["C1"],
                                               "width": 16, "height": 12}))  # fmt: skip
    assert main(["evaluate", str(tmp_path / "r.npz"), str(seq)]) == 2  # no calibration, PNGs
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "C1.cal: calibration file missing" in err[0]
    assert main(["evaluate", str(tmp_path / "r.npz"), str(tmp_path / "nope")]) == 2
    assert "not a sequence folder" in capsys.readouterr().err
