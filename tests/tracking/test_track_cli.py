"""``gcmfa track``: wrong pose dimension refused; missing frames tracked through; RESULT layout."""

import json

import numpy as np
import pytest

from gcmfa.cli import main
from gcmfa.inference.io import FittedModel, save_model
from gcmfa.models.types import GCMFAParams


@pytest.fixture(scope="module")
def walk_setup(tmp_path_factory):
    from tracker_fixtures import write_walk_setup

    root = tmp_path_factory.mktemp("track")
    model, seq = write_walk_setup(root, num_frames=6)
    for png in (seq / "silhouettes").glob("*/000002.png"):  # frame 2: every camera missing
        png.unlink()
    return model, seq, root


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_wrong_pose_dimension_is_refused(tmp_path, capsys):
    seq = tmp_path / "seq"  # refused before the sequence is read
    rng = np.random.default_rng(0)
    s, d, dim = 2, 2, 5
    bad = GCMFAParams(
        np.ones(s) / s,
        rng.normal(size=(s, dim)),
        rng.normal(size=(s, dim, d)),
        rng.normal(size=(s, d)),
        np.ones((s, d)),
        np.ones(dim),
    )
    path = tmp_path / "bad.npz"
    save_model(path, FittedModel(params=bad))
    out = tmp_path / "r.npz"
    assert main(["track", str(path), str(seq), "--method", "mht", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "pose dimension 5" in err and "36" in err
    assert not out.exists()


def test_missing_frames_are_tracked_through(walk_setup, capsys):
    """The MHT on 6 clean frames of a *training* clip (07_01) from the true initial state, with
    frame 2 missing in every camera: tracked through, and within the stated 80 mm mean error."""
    model, seq, root = walk_setup
    out = root / "mht.npz"
    code = main(
        [
            "track",
            str(model),
            str(seq),
            "--method",
            "mht",
            "--init-from-groundtruth",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    summary = _last_json(capsys)
    assert summary["frames"] == 6 and summary["predicted_only_frames"] == 1
    with np.load(out, allow_pickle=False) as z:
        r = {k: z[k] for k in z.files}
    assert r["markers"].shape == (6, 15, 3) and np.all(np.isfinite(r["markers"]))
    assert r["pose"].shape == (6, 36) and r["pelvis"].shape == (6, 3) and r["heading"].shape == (6,)
    assert list(r["observed"]) == [True, True, False, True, True, True]
    assert float(r["seconds_per_frame"]) > 0
    assert summary["mean_mm"] < 80.0, summary
    assert main(["evaluate", str(out), str(seq), "--json"]) == 0
    ev = _last_json(capsys)
    assert ev["mean_mm"] == pytest.approx(summary["mean_mm"]) and len(ev["per_frame_mm"]) == 6


@pytest.mark.slow
def test_default_initialises_from_silhouettes(walk_setup, capsys):
    model, seq, root = walk_setup
    out = root / "apf_sil.npz"
    code = main(
        [
            "track",
            str(model),
            str(seq),
            "--method",
            "apf",
            "--particles",
            "64",
            "--frames",
            "2",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    summary = _last_json(capsys)
    assert summary["init"] == "silhouettes" and summary["frames"] == 2
    with np.load(out, allow_pickle=False) as z:
        pelvis = z["pelvis"]
    gt = np.load(seq / "groundtruth.npz")["pelvis"][:2]
    # the silhouette triangulation puts the pelvis near the body (a generous, stated bound)
    assert np.all(np.linalg.norm(pelvis - gt, axis=1) < 400.0)


def test_bad_method_and_missing_sequence(walk_setup, tmp_path, capsys):
    model, _, _ = walk_setup
    code = main(["track", str(model), str(tmp_path), "--method", "nope", "--out", "x.npz"])
    err = capsys.readouterr().err.strip().splitlines()  # argparse refuses it: one line, status 2
    assert code == 2 and len(err) == 1 and "invalid choice: 'nope'" in err[0]
    assert (
        main(["track", str(model), str(tmp_path / "none"), "--out", str(tmp_path / "r.npz")]) == 2
    )
