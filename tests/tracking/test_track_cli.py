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


# ----------------------------------------------------------------------------- hostile inputs
# Refused with one line before any tracking work, and nothing written: each was a traceback, a
# silent success or a file left behind before the readers checked it.


def _pose_model(path):
    rng = np.random.default_rng(0)
    s, d, dim = 2, 2, 36
    params = GCMFAParams(np.ones(s) / s, rng.normal(size=(s, dim)), rng.normal(size=(s, dim, d)),
                         rng.normal(size=(s, d)), np.ones((s, d)), np.ones(dim))  # fmt: skip
    save_model(path, FittedModel(params=params))
    return path


def _tiny_seq(path, frames=4):
    from gcmfa.tracking.observe.camera import default_rig
    from gcmfa.tracking.observe.sequence import write_sequence

    names, cams = default_rig(32, 24)
    m = np.zeros((24, 32), np.uint8)
    m[5:20, 12:20] = 255
    gt = {"markers": np.zeros((frames, 15, 3)), "marker_names": np.array(["m"] * 15),
          "pose": np.zeros((frames, 36)), "heading": np.zeros(frames),
          "pelvis": np.zeros((frames, 3))}  # fmt: skip
    write_sequence(path, camera_names=names, cameras=cams, width=32, height=24, fps=60.0,
                   silhouettes=[[m, m, m]] * frames, groundtruth=gt)  # fmt: skip
    return path


@pytest.fixture
def small(tmp_path):
    model = _pose_model(tmp_path / "m.npz")
    seq = _tiny_seq(tmp_path / "seq")
    t = 10
    rng = np.random.default_rng(1)
    np.savez(tmp_path / "train.npz", pose=rng.normal(size=(t, 36)) * 0.1,
             pelvis=np.cumsum(rng.normal(size=(t, 3)), 0), heading=np.zeros(t))  # fmt: skip
    return tmp_path, model, seq


def _refused(capsys, argv, match):
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert match in err[0], err[0]


def _train_file(path, **arrays):
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    "arrays, match",
    [
        ({"pose": np.full((10, 36), "a")}, "'pose' must be a real number array"),
        ({"pose": np.zeros((1, 36))}, "no clip has 2 frames"),
        ({"pose": np.zeros((10, 36)), "pelvis": np.zeros((10, 3))}, "give both 'pelvis'"),
        (
            {"pose": np.zeros((10, 36)), "pelvis": np.zeros((9, 3)), "heading": np.zeros(10)},
            "'pelvis' must have shape (10, 3)",
        ),  # fmt: skip
        (
            {"pose": np.zeros((2, 36)), "pelvis": np.zeros((2, 3)), "heading": np.zeros(2)},
            "no clip has 3 frames",
        ),  # fmt: skip
    ],
)
def test_bad_training_npz_is_refused_and_no_cache_written(small, capsys, arrays, match):
    root, model, seq = small
    bad = _train_file(root / "bad.npz", **arrays)
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz", "--train", bad], match)
    assert not (root / "r.npz").exists() and not (root / "m.tracking.npz").exists()


def test_training_files_of_other_pose_sizes_or_truncated(small, capsys):
    root, model, seq = small
    a = _train_file(root / "a.npz", pose=np.zeros((10, 36)))
    b = _train_file(root / "b.npz", pose=np.zeros((10, 30)))
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz", "--train", a, b],
             "'pose' must have shape (T, 36)")  # fmt: skip
    (root / "cut.npz").write_bytes((root / "train.npz").read_bytes()[:200])
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz", "--train", root / "cut.npz"],
             "cannot read this training .npz")  # fmt: skip
    assert not (root / "m.tracking.npz").exists()


def test_a_bad_sequence_is_refused_before_the_training_cache_is_written(small, capsys):
    root, model, seq = small
    (seq / "groundtruth.npz").rename(root / "gt.npz")
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz", "--train", root / "train.npz",
                      "--init-from-groundtruth"], "needs groundtruth.npz")  # fmt: skip
    (seq / "calibration" / "C2.cal").write_text("1 2 3")
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz", "--train", root / "train.npz"],
             "22 numbers")  # fmt: skip
    assert not (root / "m.tracking.npz").exists()


def _cache(root, change):
    from gcmfa.tracking.filters.base import save_tracking_prior, tracking_prior_from_clips

    with np.load(root / "train.npz") as z:
        prior = tracking_prior_from_clips([z["pose"]], [z["pelvis"]], [z["heading"]])
    save_tracking_prior(root / "m.tracking.npz", prior)
    with np.load(root / "m.tracking.npz") as z:
        arrays = {k: z[k] for k in z.files}
    header = json.loads(str(arrays["header"]))
    change(arrays, header)
    arrays["header"] = arrays.pop("raw_header", np.asarray(json.dumps(header)))
    np.savez(root / "m.tracking.npz", **arrays)


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda a, h: a.update(raw_header=np.asarray("3")), "not a tracking prior file"),
        (lambda a, h: a.update(raw_header=np.arange(3)), "not a tracking prior file"),
        (lambda a, h: h.update(format_version=2), "format_version 2"),
        (lambda a, h: h.update(stride=0), "'stride' must be a positive integer"),
        (lambda a, h: h.update(stride="2"), "'stride' must be a positive integer"),
        (lambda a, h: h["root"].update(pelvis_damping=[2.0, 1, 1]), "values above 1"),
        (lambda a, h: h["root"].update(heading_noise_std=[1, 2]), "must have shape (1,)"),
        (lambda a, h: h["root"].update(pelvis_noise_std=["x"] * 3), "malformed root dynamics"),
        (lambda a, h: a.update(pose_step_std=a["pose_step_std"] * np.nan), "NaN"),
        (lambda a, h: a.update(pose_low=a["pose_high"] + 1), "pose_low > pose_high"),
        (lambda a, h: a.update(poses=a["poses"][:, :5]), "'poses' must have shape"),
        (lambda a, h: a.update(clip_ids=a["clip_ids"] - 1), "'clip_ids' holds values below 0"),
        (lambda a, h: a.update(clip_ids=a["clip_ids"] * 1.0), "'clip_ids' must be an integer"),
    ],
)
def test_bad_tracking_prior_cache_is_refused(small, capsys, change, match):
    root, model, seq = small
    _cache(root, change)
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz"], match)
    assert not (root / "r.npz").exists()


def test_truncated_tracking_prior_cache_is_refused(small, capsys):
    root, model, seq = small
    _cache(root, lambda a, h: None)
    raw = (root / "m.tracking.npz").read_bytes()
    (root / "m.tracking.npz").write_bytes(raw[: len(raw) // 2])
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz"],
             "cannot read this tracking prior file")  # fmt: skip


def test_frames_beyond_the_sequence_and_too_many_particles(small, capsys):
    root, model, seq = small
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz", "--frames", "5"],
             "--frames: 5, but")  # fmt: skip
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz", "--particles", "10000000"],
             "--particles: must be in")  # fmt: skip


def test_non_finite_estimates_are_never_written(small, capsys, monkeypatch):
    """A diverged tracker: the result is checked before it is written (here a stub tracker)."""
    import gcmfa.commands.track as cmd
    from gcmfa.tracking.track import TrackedSequence

    root, model, seq = small
    t = 4

    def diverged(*args, **kwargs):
        markers = np.zeros((t, 15, 3))
        markers[2] = np.nan
        return TrackedSequence(markers, np.zeros((t, 36)), np.zeros((t, 3)), np.zeros(t),
                               np.arange(t), np.ones(t, bool), np.asarray(0.1),
                               np.full(t, 0.1), np.asarray(0.0))  # fmt: skip

    monkeypatch.setattr(cmd, "track_sequence", diverged)
    _refused(capsys, ["track", model, seq, "--out", root / "r.npz", "--train", root / "train.npz"],
             "nothing written")  # fmt: skip
    assert not (root / "r.npz").exists() and not (root / "m.tracking.npz").exists()


def test_out_may_not_be_an_input(small, capsys):
    root, model, seq = small
    before = model.read_bytes()
    _refused(capsys, ["track", model, seq, "--out", model, "--force"], "is an input")
    _refused(capsys, ["track", model, seq, "--out", root / "train.npz", "--force", "--train",
                      root / "train.npz"], "is an input")  # fmt: skip
    assert model.read_bytes() == before
