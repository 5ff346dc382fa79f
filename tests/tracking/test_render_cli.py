"""``gcmfa render``: the sequence layout end to end, reading it back, and bad input."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from gcmfa.cli import main
from gcmfa.tracking.observe import camera as cm
from gcmfa.tracking.observe import observations as ob
from gcmfa.tracking.observe import sequence as sq

REPO = Path(__file__).resolve().parents[2]
CLIP = "cmu_bvh_daz_subset/07/07_11.bvh"


def _data_root() -> Path:
    from gcmfa.tracking.mocap.datasets import data_root

    root = data_root()
    assert (root / CLIP).exists(), f"mocap clip {CLIP} missing under {root}"
    return root


def _clip() -> Path:
    return _data_root() / CLIP


def _render(tmp_path, capsys, name, *extra):
    out = tmp_path / name
    rc = main(["render", str(_clip()), "--out", str(out), "--json", *extra])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    return out, summary


@pytest.fixture(scope="module")
def clean_seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "clean"
    assert (
        main(["render", str(_clip()), "--out", str(out), "--frames", "10:14", "--noise", "none"])
        == 0
    )
    return out


def test_layout_and_markers_inside_clean_silhouettes(clean_seq):
    seq = sq.open_sequence(clean_seq)
    meta = seq.meta
    assert meta["frames"] == 4 and meta["cameras"] == ["C1", "C2", "C3"]
    assert (meta["width"], meta["height"], meta["noise"]) == (640, 480, "none")
    assert abs(meta["fps"] - 60.0) < 1e-3 and meta["first_frame"] == 10
    names, rig = cm.default_rig()
    for a, b in zip(seq.cameras, rig, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)
    gt = sq.read_groundtruth(seq)
    assert gt["markers"].shape == (4, 15, 3) and len(gt["marker_names"]) == 15
    assert gt["pose"].shape[0] == 4 and gt["heading"].shape == (4,) and gt["pelvis"].shape == (4, 3)
    # centred in the capture area, on the floor
    assert np.all(np.abs(gt["pelvis"][:, :2]) < 1500) and 700 < gt["pelvis"][:, 2].mean() < 1200
    for t in range(4):
        uv = np.asarray(cm.project_all(seq.cameras, jnp.asarray(gt["markers"][t])))
        for c, n in enumerate(seq.camera_names):
            m = ob.read_mask(sq.silhouette_path(clean_seq, n, t), 640, 480)
            ij = np.round(uv[c]).astype(int)
            assert np.all(m[ij[:, 1], ij[:, 0]] == 255), (t, n)


def test_missing_pngs_are_missing_frames(clean_seq, tmp_path):
    import shutil

    seq_dir = tmp_path / "copy"
    shutil.copytree(clean_seq, seq_dir)
    obs = ob.load_frame(seq_dir, 1)
    assert obs.distance.shape == (3, 480, 640) and list(obs.valid) == [1, 1, 1]
    sq.silhouette_path(seq_dir, "C2", 1).unlink()
    assert list(ob.load_frame(seq_dir, 1).valid) == [1, 0, 1]
    for n in ("C1", "C3"):
        sq.silhouette_path(seq_dir, n, 1).unlink()
    assert ob.load_frame(seq_dir, 1) is None
    with pytest.raises(sq.InputError):
        ob.load_frame(seq_dir, 1, on_bad="raise")
    # an unreadable PNG is an error, not a skip
    sq.silhouette_path(seq_dir, "C1", 2).write_bytes(b"garbage")
    with pytest.raises(sq.InputError, match="not a readable image"):
        ob.load_frame(seq_dir, 2)


def test_noise_is_seeded(tmp_path, capsys):
    args = ("--frames", "0:3", "--noise", "heavy", "--width", "320", "--height", "240")
    a, sa = _render(tmp_path, capsys, "a", *args, "--seed", "5")
    b, _ = _render(tmp_path, capsys, "b", *args, "--seed", "5")
    c, _ = _render(tmp_path, capsys, "c", *args, "--seed", "6")
    assert sa["noise"] == "heavy" and sa["frames"] == 3 and sa["width"] == 320
    pa = sorted(p.relative_to(a) for p in a.rglob("*.png"))
    pb = sorted(p.relative_to(b) for p in b.rglob("*.png"))
    assert pa == pb
    same = all((a / p).read_bytes() == (b / p).read_bytes() for p in pa)
    assert same
    differ = any(not (c / p).exists() or (a / p).read_bytes() != (c / p).read_bytes() for p in pa)
    assert differ


def test_body_variation_renders_a_body_the_trackers_do_not_know(tmp_path, capsys):
    """Radii scaled by exp(sd z) per part (both ends alike), seeded; silhouettes change."""
    args = ("--frames", "0:2", "--noise", "none", "--width", "320", "--height", "240")
    a, sa = _render(tmp_path, capsys, "a", *args, "--seed", "3")
    b, sb = _render(tmp_path, capsys, "b", *args, "--seed", "3", "--body-variation", "0.3")
    assert sa["body_variation"] == 0.0 and sb["body_variation"] == 0.3
    ra, rb = (json.loads((p / "meta.json").read_text())["body_radii_mm"] for p in (a, b))
    z = np.random.default_rng((3, 2**31 - 1)).standard_normal(len(ra["start"]))
    for end in ("start", "end"):
        np.testing.assert_allclose(np.array(rb[end]) / ra[end], np.exp(0.3 * z), rtol=1e-9)
    pngs = sorted(p.relative_to(a) for p in a.rglob("*.png"))
    assert any((a / p).read_bytes() != (b / p).read_bytes() for p in pngs)


def test_registry_clip(tmp_path, capsys, monkeypatch):
    """MOCAP as ACTION:CLIP from the dataset registry (a suffix of the clip id is enough)."""
    monkeypatch.setenv("GCMFA_DATA", str(_data_root()))
    out = tmp_path / "walk"
    assert main(["render", "walk:07_11", "--out", str(out), "--frames", "0:2", "--json",
                 "--noise", "none", "--width", "160", "--height", "120"]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["source"] == "cmu_daz/07_11" and summary["frames"] == 2
    assert sq.open_sequence(out).width == 160
    assert main(["render", "walk:nope", "--out", str(tmp_path / "x")]) == 2
    assert "no clip" in capsys.readouterr().err


def test_overlay_png(clean_seq, tmp_path):
    from gcmfa.tracking.observe.overlay import save_sequence_overlay

    gt = sq.read_groundtruth(clean_seq)
    path = save_sequence_overlay(
        tmp_path / "ov.png", clean_seq, [0, 3], estimate=gt["joints"][[0, 3]] + 50.0
    )
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--frames", "5:2"], "selects no frame"),
        (["--frames", "x"], "expected A:B"),
        (["--cameras", "BAD"], "22 numbers"),
        (["--body-variation", "-0.1"], "body variation must be"),
        (["--body-variation", "nan"], "body variation must be"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, extra, message):
    if "BAD" in extra:
        bad = tmp_path / "C1.cal"
        bad.write_text("1 2 3\n")
        extra = ["--cameras", str(bad)]
    out = tmp_path / "seq"
    rc = main(["render", str(_clip()), "--out", str(out), *extra])
    assert rc == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_missing_mocap_exits_2(tmp_path, capsys):
    rc = main(["render", str(tmp_path / "nope.bvh"), "--out", str(tmp_path / "s")])
    assert rc == 2 and "no such file" in capsys.readouterr().err


def _tiny_sequence(path, frames=2, gt=True):
    names, cams = cm.default_rig()
    m = np.zeros((12, 16), np.uint8)
    m[3:9, 5:10] = 255
    groundtruth = None
    if gt:
        groundtruth = {
            "markers": np.zeros((frames, 15, 3)),
            "marker_names": np.array(["m"] * 15),
            "pose": np.zeros((frames, 36)),
            "heading": np.zeros(frames),
            "pelvis": np.zeros((frames, 3)),
        }
    return sq.write_sequence(
        path, camera_names=names, cameras=cams, width=16, height=12, fps=60.0,
        silhouettes=[[m, None, m]] * frames, groundtruth=groundtruth, noise="none",
    )  # fmt: skip


def test_sequence_round_trip_and_bad_folders(tmp_path):
    meta = _tiny_sequence(tmp_path / "s")
    assert meta["frames"] == 2 and meta["dropped"] == 2
    seq = sq.open_sequence(tmp_path / "s")
    assert seq.camera_names == ["C1", "C2", "C3"] and (seq.width, seq.height) == (16, 12)
    assert not sq.silhouette_path(seq.root, "C2", 0).exists()
    assert list(ob.load_frame(seq, 0, num_samples=8).valid) == [1, 0, 1]
    assert sq.read_groundtruth(seq)["markers"].shape == (2, 15, 3)
    _tiny_sequence(tmp_path / "nogt", gt=False)
    assert sq.read_groundtruth(tmp_path / "nogt") is None
    # a failed write leaves nothing behind
    with pytest.raises(sq.InputError, match="groundtruth: 2 frames"):
        names, cams = cm.default_rig()
        m = np.zeros((12, 16), np.uint8)
        sq.write_sequence(
            tmp_path / "fail", camera_names=names, cameras=cams, width=16, height=12, fps=60,
            silhouettes=[[m, m, m]], groundtruth=sq.read_groundtruth(seq),
        )  # fmt: skip
    assert not (tmp_path / "fail").exists()
    # bad folders
    with pytest.raises(sq.InputError, match="not a sequence folder"):
        sq.open_sequence(tmp_path / "none")
    (tmp_path / "s" / "calibration" / "C3.cal").unlink()
    with pytest.raises(sq.InputError, match="calibration file missing"):
        sq.open_sequence(tmp_path / "s")
    (tmp_path / "s" / "meta.json").write_text('{"fps": 60, "frames": 2, "cameras": ["../x"], '
                                              '"width": 16, "height": 12}')  # fmt: skip
    with pytest.raises(sq.InputError, match="camera names"):
        sq.open_sequence(tmp_path / "s")
    (tmp_path / "s" / "meta.json").write_text("{not json")
    with pytest.raises(sq.InputError, match="not valid JSON"):
        sq.open_sequence(tmp_path / "s")
    (tmp_path / "s" / "groundtruth.npz").write_bytes(b"garbage")
    with pytest.raises(sq.InputError, match="cannot read"):
        sq.read_groundtruth(tmp_path / "s")


# ----------------------------------------------------------------------------- hostile folders
# Each class below was accepted (or crashed with a traceback) before the readers checked it.


def _png(width=16, height=12, dtype=np.uint8):
    import cv2

    m = np.zeros((height, width), dtype)
    m[3:9, 5:10] = np.iinfo(dtype).max
    return cv2.imencode(".png", m)[1].tobytes()


def _set_meta(seq, **changes):
    meta = json.loads((seq / "meta.json").read_text())
    for k, v in changes.items():
        if v is ...:
            meta.pop(k)
        else:
            meta[k] = v
    (seq / "meta.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"width": 16.5}, "'width' must be an integer"),
        ({"width": "16"}, "'width' must be an integer"),
        ({"height": 12.0}, "'height' must be an integer"),
        ({"width": 10**9}, "'width' must be in"),
        ({"frames": 2.0}, "'frames' must be an integer"),
        ({"frames": 0}, "'frames' must be in"),
        ({"fps": float("inf")}, "'fps' must be a finite number"),
        ({"fps": "60"}, "'fps' must be a number"),
        ({"fps": True}, "'fps' must be a number"),
        ({"format": "something-else"}, "'format' must be"),
        ({"format_version": 2}, "format_version 2"),
    ],
)
def test_meta_json_with_wrong_types_or_ranges_is_refused(tmp_path, changes, match):
    _tiny_sequence(tmp_path / "s")
    _set_meta(tmp_path / "s", **changes)
    with pytest.raises(sq.InputError, match=match):
        sq.open_sequence(tmp_path / "s")


def test_meta_json_that_is_not_an_object_is_refused(tmp_path):
    _tiny_sequence(tmp_path / "s")
    for text, match in [("[1, 2]", "expected a JSON object"), ("[" * 100000, "not valid JSON")]:
        (tmp_path / "s" / "meta.json").write_text(text)
        with pytest.raises(sq.InputError, match=match):
            sq.open_sequence(tmp_path / "s")
    (tmp_path / "s" / "meta.json").unlink()
    (tmp_path / "s" / "meta.json").mkdir()
    with pytest.raises(sq.InputError, match="not a file"):
        sq.open_sequence(tmp_path / "s")


def test_silhouette_folders_are_checked_up_front(tmp_path):
    import shutil

    _tiny_sequence(tmp_path / "ok")

    def fresh():
        shutil.rmtree(tmp_path / "s", ignore_errors=True)
        shutil.copytree(tmp_path / "ok", tmp_path / "s")
        return tmp_path / "s"

    shutil.rmtree(fresh() / "silhouettes" / "C3")
    with pytest.raises(sq.InputError, match="C3: camera folder missing"):
        sq.open_sequence(tmp_path / "s")
    shutil.rmtree(fresh() / "silhouettes")
    with pytest.raises(sq.InputError, match="silhouettes folder"):
        sq.open_sequence(tmp_path / "s")
    for png in (fresh() / "silhouettes").glob("*/*.png"):
        png.unlink()
    with pytest.raises(sq.InputError, match="no silhouette PNG"):
        sq.open_sequence(tmp_path / "s")
    (fresh() / "silhouettes" / "C1" / "000002.png").write_bytes(_png())  # frames = 2
    with pytest.raises(sq.InputError, match="000002.png: frame 2, but meta.json says"):
        sq.open_sequence(tmp_path / "s")
    # PNGs of the wrong size or depth, truncated or with one bit changed: before any decoding
    good = sq.silhouette_path(fresh(), "C1", 1).read_bytes()
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0x10
    for data, match in [
        (_png(20, 12), "image is 20x12, expected 16x12"),
        (_png(dtype=np.uint16), "16-bit image"),
        (good[: len(good) - 5], "not a readable image \\(truncated\\)"),
        (bytes(flipped), "not a readable image \\(damaged"),
        (b"", "not a readable image \\(not a PNG file\\)"),
    ]:
        sq.silhouette_path(fresh(), "C1", 1).write_bytes(data)
        with pytest.raises(sq.InputError, match=match):
            sq.open_sequence(tmp_path / "s")
    path = sq.silhouette_path(fresh(), "C3", 0)
    path.unlink()
    path.mkdir()
    with pytest.raises(sq.InputError, match="not a file"):
        sq.open_sequence(tmp_path / "s")


def test_read_mask_refuses_16_bit_and_damaged_image_data(tmp_path):
    import struct
    import zlib

    (tmp_path / "deep.png").write_bytes(_png(dtype=np.uint16))
    with pytest.raises(sq.InputError, match="16-bit"):
        ob.read_mask(tmp_path / "deep.png", 16, 12)
    # valid chunk CRCs around a zlib stream of too few rows: refused by its length, not libpng
    data = _png()
    pos = data.index(b"IDAT") - 4
    (length,) = struct.unpack(">I", data[pos : pos + 4])
    body = zlib.compress(b"\x00" * 17 * 5)  # 5 rows of 16 pixels + filter bytes: too short
    chunk = struct.pack(">I", len(body)) + b"IDAT" + body
    chunk += struct.pack(">I", zlib.crc32(b"IDAT" + body))
    (tmp_path / "short.png").write_bytes(data[:pos] + chunk + data[pos + 12 + length :])
    with pytest.raises(sq.InputError, match="image data of the wrong length"):
        ob.read_mask(tmp_path / "short.png", 16, 12)
    with pytest.raises(sq.InputError, match="image data of the wrong length"):
        sq.check_png((tmp_path / "short.png").read_bytes(), "short.png")  # what open_sequence runs


def _doctor_groundtruth(seq, **changes):
    with np.load(seq / "groundtruth.npz") as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is ...:
            arrays.pop(k)
        else:
            arrays[k] = v
    np.savez(seq / "groundtruth.npz", **arrays)


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"markers": np.full((2, 15, 3), "a")}, "'markers' must be a real number array"),
        ({"markers": np.zeros((2, 15, 3), bool)}, "'markers' must be a real number array"),
        ({"markers": np.zeros((2, 15, 3), complex)}, "'markers' must be a real number array"),
        ({"markers": np.full((2, 15, 3), np.inf)}, "'markers' holds 90 infinite"),
        ({"markers": np.full((2, 15, 3), np.nan)}, "every marker is NaN"),
        ({"markers": np.full((2, 15, 3), 1e300)}, "'markers' holds values beyond"),
        ({"pose": np.full((2, 36), np.nan)}, "'pose' holds 72 NaN"),
        ({"pose": np.zeros((2, 35))}, "'pose' must have shape \\(2, 36\\)"),
        ({"heading": np.zeros((2, 1))}, "'heading' must have shape \\(2,\\)"),
        ({"pelvis": np.full((2, 3), -np.inf)}, "'pelvis' holds 6 NaN or infinite"),
        ({"marker_names": np.arange(15)}, "'marker_names' must be a string array"),
        ({"marker_names": np.array(["m"] * 14)}, "'marker_names' must have shape \\(15,\\)"),
        ({"joints": np.zeros((2, 4))}, "'joints' must have shape"),
        ({"skeleton_hinge_axes": np.zeros((15, 3))}, "a skeleton needs all of"),
    ],
)
def test_groundtruth_defects_are_refused(tmp_path, changes, match):
    _tiny_sequence(tmp_path / "s")
    _doctor_groundtruth(tmp_path / "s", **changes)
    with pytest.raises(sq.InputError, match=match):
        sq.read_groundtruth(sq.open_sequence(tmp_path / "s"))


def test_groundtruth_frames_must_match_the_sequence(tmp_path):
    _tiny_sequence(tmp_path / "s")
    t3 = {"markers": np.zeros((3, 15, 3)), "pose": np.zeros((3, 36)), "heading": np.zeros(3),
          "pelvis": np.zeros((3, 3))}  # fmt: skip
    _doctor_groundtruth(tmp_path / "s", **t3)
    assert sq.read_groundtruth(tmp_path / "s")["markers"].shape == (3, 15, 3)  # a bare folder
    with pytest.raises(sq.InputError, match="3 frames of markers, but the sequence has 2"):
        sq.read_groundtruth(sq.open_sequence(tmp_path / "s"))


def test_unreadable_groundtruth_files_are_refused(tmp_path):
    _tiny_sequence(tmp_path / "s")
    gt = tmp_path / "s" / "groundtruth.npz"
    raw = gt.read_bytes()
    gt.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(sq.InputError, match="cannot read this ground truth file"):
        sq.read_groundtruth(tmp_path / "s")
    np.savez(gt, markers=np.array([{"a": 1}] * 2, dtype=object))
    with pytest.raises(sq.InputError, match="holds Python objects"):
        sq.read_groundtruth(tmp_path / "s")
    gt.unlink()
    gt.mkdir()
    with pytest.raises(sq.InputError, match="not a file"):
        sq.read_groundtruth(tmp_path / "s")


def test_write_sequence_writes_nothing_non_finite(tmp_path):
    names, cams = cm.default_rig()
    m = np.zeros((12, 16), np.uint8)
    gt = {"markers": np.zeros((1, 15, 3)), "marker_names": np.array(["m"] * 15),
          "pose": np.full((1, 36), np.nan), "heading": np.zeros(1), "pelvis": np.zeros((1, 3))}  # fmt: skip
    kwargs = dict(camera_names=names, cameras=cams, width=16, height=12, silhouettes=[[m, m, m]])
    with pytest.raises(sq.InputError, match="'pose' holds 36 NaN"):
        sq.write_sequence(tmp_path / "a", fps=60.0, groundtruth=gt, **kwargs)
    with pytest.raises(sq.InputError, match="'fps' must be a finite number"):
        sq.write_sequence(tmp_path / "b", fps=float("nan"), groundtruth=None, **kwargs)
    with pytest.raises(sq.InputError, match="cannot be written"):
        sq.write_sequence(tmp_path / "c", fps=60.0, groundtruth=None,
                          extra_meta={"offset": float("inf")}, **kwargs)  # fmt: skip
    bad = cams._replace(T=cams.T * np.nan)
    with pytest.raises(sq.InputError, match="NaN or inf"):
        sq.write_sequence(tmp_path / "d", fps=60.0, groundtruth=None,
                          **{**kwargs, "cameras": bad})  # fmt: skip
    assert not any(tmp_path.iterdir())
