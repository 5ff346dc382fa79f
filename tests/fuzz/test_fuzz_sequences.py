"""Hostile sequence folders, tracking results, calibration files, training sources and tracking
priors through ``gcmfa evaluate``, ``gcmfa track`` and ``gcmfa render --cameras``: one error line,
exit 2, nothing left or changed.

One small valid sequence (3 frames, 3 cameras, 64 x 48, rendered once per module), one valid
RESULT, a valid model of the skeleton's pose size, a training ``.npz`` and a tracking prior are
copied into a fresh folder for each example, which mutates the copies. The mutations of the
``refused`` tests are invalid by construction; ``gcmfa track`` gets only those (it would otherwise
start tracking, which is slow), each refused before any tracking work. The ``tolerated`` tests
draw edits that may leave a valid input (a dropped PNG, NaN markers in the ground truth, any JSON
value for any ``meta.json`` key): a clean refusal or exit 0, never a traceback.
"""

from __future__ import annotations

import json
import math
import shutil
import struct
import zlib

import cv2
import numpy as np
import pytest
from harness import PROFILES, refused, refused_or_done, run
from hypothesis import given
from hypothesis import strategies as st

from gcmfa.inference.io import FittedModel, save_model
from gcmfa.models.types import GCMFAParams
from gcmfa.tracking.filters.base import save_tracking_prior, tracking_prior_from_clips
from gcmfa.tracking.mocap.datasets import data_root
from gcmfa.tracking.mocap.skeleton import POSE_DIM

# a NumPy RuntimeWarning (overflow, invalid value) would print more lines on stderr: an error
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

CLIP = "cmu_bvh_daz_subset/07/07_11.bvh"
FRAMES, WIDTH, HEIGHT, CAMERAS = 3, 64, 48, ("C1", "C2", "C3")
TRACK = ["track", "model.npz", "seq", "--out", "r_new.npz"]
EVALUATE = ["evaluate", "r.npz", "seq"]


# ----------------------------------------------------------------------------- the valid inputs


def _model():
    rng = np.random.default_rng(0)
    s, d = 2, 2
    return GCMFAParams(
        weights=np.full(s, 1.0 / s),
        means=rng.standard_normal((s, POSE_DIM)) * 0.1,
        loadings=rng.standard_normal((s, POSE_DIM, d)) * 0.1,
        centres=rng.standard_normal((s, d)),
        latent_variances=rng.random((s, d)) + 0.5,
        noise_variances=rng.random(POSE_DIM) * 0.01 + 0.01,
    )


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The valid inputs, made once: ``seq/``, ``r.npz``, ``model.npz``, ``train.npz``,
    ``prior.npz`` (a tracking prior, copied to ``model.tracking.npz`` where a test needs one)."""
    root = tmp_path_factory.mktemp("fuzz_sequences")
    argv = ["render", data_root() / CLIP, "--out", "seq", "--frames", f"0:{FRAMES}",
            "--width", WIDTH, "--height", HEIGHT, "--noise", "none"]  # fmt: skip
    status, _, err = run(argv, root)
    assert status == 0, err
    with np.load(root / "seq" / "groundtruth.npz") as z:
        gt = {k: z[k] for k in z.files}
    header = {"format": "gcmfa-track-result", "format_version": 1, "method": "mht"}
    np.savez(
        root / "r.npz",
        header=np.asarray(json.dumps(header)),
        method=np.asarray("mht"),
        markers=gt["markers"] + 5.0,
        pose=gt["pose"],
        pelvis=gt["pelvis"],
        heading=gt["heading"],
        frames=np.arange(FRAMES),
        observed=np.ones(FRAMES, bool),
        seconds=np.full(FRAMES, 0.01),
        seconds_per_frame=np.asarray(0.01),
        setup_seconds=np.asarray(0.1),
    )
    save_model(root / "model.npz", FittedModel(params=_model()))
    np.savez(root / "train.npz", pose=gt["pose"], pelvis=gt["pelvis"], heading=gt["heading"])
    prior = tracking_prior_from_clips([gt["pose"]], [gt["pelvis"]], [gt["heading"]])
    save_tracking_prior(root / "prior.npz", prior)
    status, out, err = run([*EVALUATE, "--json"], root)
    assert status == 0, err
    assert json.loads(out.strip().splitlines()[-1])["mean_mm"] == pytest.approx(5.0 * math.sqrt(3))
    return root


@pytest.fixture
def fresh(base, tmp_path):
    """``fresh()``: a new copy of the valid inputs for one example (hypothesis reuses a
    function-scoped fixture across examples, so every example starts from here)."""

    def make():
        ex = tmp_path / "ex"
        if ex.exists():
            shutil.rmtree(ex)
        shutil.copytree(base, ex)
        return ex

    return make


def _edit_npz(path, edit):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    np.savez(path, **arrays)


# ----------------------------------------------------------------------------- strategies

JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=6,
)  # fmt: skip


def _is_int(v, value):
    return type(v) is int and v == value


def _valid_fps(v):
    return type(v) in (int, float) and math.isfinite(v) and 0 < v <= 1e4


def _valid_cameras(v):
    return (isinstance(v, list) and v and all(isinstance(n, str) for n in v)
            and len(set(v)) == len(v) and set(v) <= set(CAMERAS))  # fmt: skip


#: meta.json edits that must be refused: (key, value), value ``...`` = drop the key.
BAD_META = st.one_of(
    st.tuples(st.sampled_from(["fps", "frames", "cameras", "width", "height"]), st.just(...)),
    st.tuples(st.just("width"), JSON.filter(lambda v: not _is_int(v, WIDTH))),
    st.tuples(st.just("height"), JSON.filter(lambda v: not _is_int(v, HEIGHT))),
    st.tuples(st.just("frames"), JSON.filter(lambda v: not _is_int(v, FRAMES))),
    st.tuples(st.just("fps"), JSON.filter(lambda v: not _valid_fps(v))),
    st.tuples(st.just("fps"), st.sampled_from([0, -60, 1e5, float("nan"), float("inf"), True])),
    st.tuples(st.just("cameras"), JSON.filter(lambda v: not _valid_cameras(v))),
    st.tuples(st.just("cameras"), st.sampled_from([["C1", "C1"], ["C4"], ["../C1"], [], ["C 1"]])),
    st.tuples(st.just("format"), JSON.filter(lambda v: v != "gcmfa-silhouette-sequence")),
    st.tuples(st.just("format_version"), JSON.filter(lambda v: v != 1 or type(v) is bool)),
)


def _bad_meta_file(meta_text: str):
    """Whole-file replacements of meta.json that are never a valid one."""
    cut = meta_text.rindex("}")
    not_objects = JSON.filter(lambda v: not isinstance(v, dict)).map(json.dumps)
    return st.one_of(
        st.integers(0, cut - 1).map(lambda n: meta_text[:n]),  # truncated
        not_objects,
        st.binary(max_size=40).map(lambda b: b.decode("latin-1")),
        st.just("[" * 50000),
    )


CAL_TOKENS = st.sampled_from(["nan", "inf", "-inf", "1e300", "-1e300", "abc", "0x10", "1e99999"])


@st.composite
def bad_cal_text(draw, valid: str):
    """A .cal text that must be refused: a number poisoned, removed or added, junk bytes."""
    nums = valid.split()
    how = draw(st.sampled_from(["poison", "drop", "add", "junk", "empty", "negative_focal"]))
    if how == "poison":
        nums[draw(st.integers(0, 21))] = draw(CAL_TOKENS)
    elif how == "drop":
        del nums[draw(st.integers(0, 21))]
    elif how == "add":
        nums.insert(draw(st.integers(0, 22)), draw(st.sampled_from(["0", "1.5", "-3"])))
    elif how == "junk":
        return draw(st.binary(min_size=1, max_size=60))
    elif how == "empty":
        return b""
    else:
        nums[draw(st.integers(0, 1))] = draw(st.sampled_from(["0", "-800", "-1e-9"]))
    return "\n".join(nums).encode()


def _png(width, height, dtype=np.uint8):
    m = np.zeros((height, width), dtype)
    m[height // 4 : 3 * height // 4, width // 3 : 2 * width // 3] = np.iinfo(dtype).max
    return cv2.imencode(".png", m)[1].tobytes()


@st.composite
def bad_png(draw, valid: bytes):
    """Bytes of a PNG that must be refused (each damage is caught before decoding)."""
    how = draw(st.sampled_from(["truncate", "flip", "junk", "size", "deep", "idat"]))
    if how == "truncate":
        return valid[: draw(st.integers(0, len(valid) - 1))]
    if how == "flip":
        data = bytearray(valid)
        data[draw(st.integers(0, len(valid) - 1))] ^= 1 << draw(st.integers(0, 7))
        return bytes(data)
    if how == "junk":
        return draw(st.binary(max_size=100))
    if how == "size":
        w, h = draw(
            st.tuples(st.integers(1, 80), st.integers(1, 60)).filter(lambda s: s != (WIDTH, HEIGHT))
        )
        return _png(w, h)
    if how == "deep":
        return _png(WIDTH, HEIGHT, np.uint16)
    # valid chunk CRCs around image data of the wrong size (inflated by the up-front check)
    rows = draw(st.integers(0, HEIGHT - 1))
    body = zlib.compress(b"\x00" * (WIDTH + 1) * rows)
    start = valid.index(b"IDAT") - 4
    (length,) = struct.unpack(">I", valid[start : start + 4])
    chunk = (
        struct.pack(">I", len(body))
        + b"IDAT"
        + body
        + struct.pack(">I", zlib.crc32(b"IDAT" + body))
    )
    return valid[:start] + chunk + valid[start + 12 + length :]


GT_REQUIRED = ("markers", "marker_names", "pose", "heading", "pelvis")
GT_NUMERIC = ("markers", "pose", "heading", "pelvis", "joints", "skeleton_body_offsets",
              "skeleton_hinge_axes", "skeleton_point_offsets")  # fmt: skip


@st.composite
def bad_array_edit(draw, numeric, required, texts=(), tolerate_nan=(), per_frame=False):
    """An edit of an .npz's arrays that must be refused: (kind, key, edit function).

    Args:
      numeric: keys of real arrays (retyped, reshaped, poisoned, made huge); required: keys
        that may not be dropped; texts: keys of string arrays (retyped to numbers);
      tolerate_nan: keys where NaN is allowed (poisoned with infinities only);
      per_frame: also grow or shrink every per-frame array by one frame (the frame count of
        ``meta.json`` then disagrees).
    """
    kinds = ["drop", "dtype", "shape", "poison", "huge"] + (["frames"] if per_frame else [])
    how = draw(st.sampled_from(kinds))
    key = draw(st.sampled_from({"drop": required, "dtype": numeric + texts}.get(how, numeric)))
    if how == "drop":
        return how, key, lambda a: a.pop(key)
    if how == "dtype":
        if key in texts:
            return (
                how,
                key,
                lambda a: a.__setitem__(key, np.arange(a[key].size).reshape(a[key].shape)),
            )
        kind = draw(st.sampled_from(["str", "bool", "complex"]))

        def retype(a):
            a[key] = {"str": a[key].astype(str), "bool": a[key] > 0, "complex": a[key] + 1j}[kind]

        return how, key, retype
    if how == "shape":
        cut = draw(st.sampled_from(["row", "column", "flat", "extra"]))

        def reshape(a):
            x = a[key]
            a[key] = {"row": x[:-1] if x.ndim and len(x) > 1 else x[None],
                      "column": x[..., :-1] if x.ndim > 1 else x[:, None],
                      "flat": x.reshape(-1) if x.ndim > 1 else x.reshape(-1, 1),
                      "extra": x[..., None]}[cut]  # fmt: skip

        return how, key, reshape
    if how == "frames":
        grow = draw(st.booleans())

        def frames(a):
            for k in ("markers", "pose", "heading", "pelvis", "joints"):
                a[k] = np.concatenate([a[k], a[k][:1]]) if grow else a[k][:-1]

        return how, key, frames
    if how == "poison":
        value = draw(
            st.sampled_from([np.inf, -np.inf] if key in tolerate_nan else [np.nan, np.inf, -np.inf])
        )
    else:
        value = draw(st.sampled_from([1e300, -1e30, 1e20]))
    index = draw(st.integers(0, 10**6))

    def poison(a):
        x = a[key].astype(np.float64)
        x.flat[index % x.size] = value
        a[key] = x

    return how, key, poison


# ----------------------------------------------------------------------------- sequence folders


SEQUENCE_PARTS = ("meta", "meta_file", "cal", "folders", "png", "gt", "gt_file")


def _mutate_sequence(seq, draw, part):
    """One must-refuse mutation of ``part`` of the sequence folder ``seq``."""
    cam = draw(st.sampled_from(CAMERAS))
    if part == "meta":
        key, value = draw(BAD_META)
        meta = json.loads((seq / "meta.json").read_text())
        if value is ...:
            meta.pop(key)
        else:
            meta[key] = value
        (seq / "meta.json").write_text(json.dumps(meta))
    elif part == "meta_file":
        text = draw(_bad_meta_file((seq / "meta.json").read_text()))
        (seq / "meta.json").write_bytes(text.encode("utf-8", "surrogatepass"))
    elif part == "cal":
        cal = seq / "calibration" / f"{cam}.cal"
        how = draw(st.sampled_from(["text", "delete", "folder"]))
        if how == "text":
            cal.write_bytes(draw(bad_cal_text(cal.read_text())))
        else:
            cal.unlink()
            if how == "folder":
                cal.mkdir()
    elif part == "folders":
        how = draw(st.sampled_from(["camera", "silhouettes", "all_pngs", "beyond", "png_folder"]))
        sil = seq / "silhouettes"
        if how == "camera":
            shutil.rmtree(sil / cam)
        elif how == "silhouettes":
            shutil.rmtree(sil)
        elif how == "all_pngs":
            for png in sil.glob("*/*.png"):
                png.unlink()
        elif how == "beyond":
            frame = draw(st.integers(FRAMES, 999_999))
            shutil.copy(sil / cam / "000000.png", sil / cam / f"{frame:06d}.png")
        else:
            png = sil / cam / f"{draw(st.integers(0, FRAMES - 1)):06d}.png"
            png.unlink()
            png.mkdir()
    elif part == "png":
        png = seq / "silhouettes" / cam / f"{draw(st.integers(0, FRAMES - 1)):06d}.png"
        png.write_bytes(draw(bad_png(png.read_bytes())))
    elif part == "gt":
        _, _, edit = draw(bad_array_edit(GT_NUMERIC, GT_REQUIRED, texts=("marker_names",),
                                         tolerate_nan=("markers",), per_frame=True))  # fmt: skip
        _edit_npz(seq / "groundtruth.npz", edit)
    else:
        gt = seq / "groundtruth.npz"
        raw = gt.read_bytes()
        how = draw(st.sampled_from(["truncate", "junk", "folder", "object"]))
        if how == "truncate":
            gt.write_bytes(raw[: draw(st.integers(0, len(raw) - 1))])
        elif how == "junk":
            gt.write_bytes(draw(st.binary(max_size=200)))
        elif how == "folder":
            gt.unlink()
            gt.mkdir()
        else:
            _edit_npz(gt, lambda a: a.__setitem__("pose", np.array([None] * FRAMES, dtype=object)))
    return part


def _sequence_refused(fresh, data, part, verb):
    ex = fresh()
    _mutate_sequence(ex / "seq", data.draw, part)
    refused(TRACK if verb == "track" else EVALUATE, ex)


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("part", SEQUENCE_PARTS)
def test_damaged_sequences_are_refused(fresh, part, profile):
    @profile
    @given(data=st.data(), verb=st.sampled_from(["evaluate", "track"]))
    def check(data, verb):
        _sequence_refused(fresh, data, part, verb)

    check()


def _tolerated(fresh, data):
    """Edits that may leave a valid sequence: evaluate succeeds or refuses cleanly."""
    ex = fresh()
    seq = ex / "seq"
    how = data.draw(st.sampled_from(["meta_any", "drop_png", "nan_markers", "extra_files"]))
    if how == "meta_any":
        meta = json.loads((seq / "meta.json").read_text())
        key = data.draw(st.sampled_from([*meta, "new_key"]) | st.text(max_size=6))
        meta[key] = data.draw(JSON)
        (seq / "meta.json").write_text(json.dumps(meta))
    elif how == "drop_png":  # a dropped camera frame, tolerated by design
        pngs = sorted(seq.glob("silhouettes/*/*.png"))
        for i in data.draw(st.sets(st.integers(0, len(pngs) - 1), max_size=len(pngs) - 1)):
            pngs[i].unlink()
    elif how == "nan_markers":  # HumanEva's disabled markers
        cells = data.draw(st.lists(st.integers(0, FRAMES * 15 - 1), min_size=1, max_size=60))

        def disable(a):
            m = a["markers"].reshape(-1, 3)
            m[cells] = np.nan

        _edit_npz(seq / "groundtruth.npz", disable)
    else:
        (seq / "silhouettes" / "C1" / "notes.txt").write_text("a user's note")
        (seq / "calibration" / "README").write_bytes(data.draw(st.binary(max_size=20)))
        (seq / "silhouettes" / "C9").mkdir()
    refused_or_done(EVALUATE, ex)


@pytest.mark.parametrize("profile", PROFILES)
def test_tolerated_sequence_edits(fresh, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _tolerated(fresh, data)

    check()


# ----------------------------------------------------------------------------- RESULT files

RESULT_NUMERIC = ("markers", "pose", "pelvis", "heading", "seconds", "frames")


RESULT_EDITS = ("arrays", "frames", "header", "markers", "file")


@st.composite
def bad_result_edit(draw, how):
    if how == "arrays":
        _, key, edit = draw(bad_array_edit(RESULT_NUMERIC, ("markers",)))
        if key != "frames" and draw(st.booleans()):  # the same with frames given implicitly
            return lambda a: (edit(a), a.pop("frames", None))
        return edit
    if how == "frames":
        frames = draw(st.sampled_from([
            np.array([0, 1, 3]), np.array([-1, 0, 1]), np.array([0, 0, 1]), np.array([2, 1, 0]),
            np.array([0.0, 1.0, 2.0]), np.array([0, 1]), np.array([[0, 1, 2]]),
            np.array([0, 1, 2**63 - 1], np.int64), np.array([0, 1, 2], np.uint64) + 2**63,
            np.array(["0", "1", "2"]), np.array([True, True, False]),
        ]))  # fmt: skip
        return lambda a: a.__setitem__("frames", frames)
    if how == "header":
        text = draw(st.one_of(
            JSON.filter(lambda v: not isinstance(v, dict)).map(json.dumps),
            st.dictionaries(st.sampled_from(["format", "format_version"]), JSON).map(json.dumps)
            .filter(lambda t: json.loads(t).get("format") != "gcmfa-track-result"
                    or json.loads(t).get("format_version") != 1),
            st.text(max_size=20).filter(lambda t: not t.strip().startswith("{")),
        ))  # fmt: skip
        header = draw(st.sampled_from([np.asarray(text), np.arange(3), np.asarray([text, text])]))
        return lambda a: a.__setitem__("header", header)
    if how == "markers":  # more frames or other marker counts than the ground truth
        extra = draw(st.sampled_from(["frames", "markers"]))

        def grow(a):
            m = a["markers"]
            if extra == "frames":
                a["markers"] = np.concatenate([m, m[:1]])
                for k in ("pose", "pelvis", "heading", "observed", "seconds", "frames"):
                    a.pop(k)
            else:
                a["markers"] = m[:, :-1]

        return grow
    return draw(st.sampled_from(["truncate", "junk", "folder", "npy", "object"]))


def _result_refused(fresh, data, how):
    ex = fresh()
    edit = data.draw(bad_result_edit(how))
    path = ex / "r.npz"
    if edit == "truncate":
        raw = path.read_bytes()
        path.write_bytes(raw[: data.draw(st.integers(0, len(raw) - 1))])
    elif edit == "junk":
        path.write_bytes(data.draw(st.binary(max_size=300)))
    elif edit == "folder":
        path.unlink()
        path.mkdir()
    elif edit == "npy":
        with open(path, "wb") as f:
            np.save(f, np.zeros((FRAMES, 15, 3)))
    elif edit == "object":
        np.savez(path, markers=np.array([None] * FRAMES, dtype=object))
    else:
        _edit_npz(path, edit)
    refused(EVALUATE, ex)


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("how", RESULT_EDITS)
def test_damaged_results_are_refused(fresh, how, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _result_refused(fresh, data, how)

    check()


# ----------------------------------------------------------------------------- --train, prior


def _train_refused(fresh, data, which):
    """``--train`` sources and the ``MODEL.tracking.npz`` cache: refused before tracking."""
    ex = fresh()
    if which == "train":
        path, argv = ex / "train.npz", [*TRACK, "--train", "train.npz"]
        how = data.draw(st.sampled_from(["arrays", "file", "half_root", "short"]))
        if how == "arrays":
            _, _, edit = data.draw(bad_array_edit(("pose", "pelvis", "heading"), ("pose",)))
            _edit_npz(path, edit)
        elif how == "half_root":
            _edit_npz(path, lambda a: a.pop(data.draw(st.sampled_from(["pelvis", "heading"]))))
        elif how == "short":  # too few frames for the pose change or the root dynamics
            n = data.draw(st.integers(0, 2))
            _edit_npz(path, lambda a: a.update({k: v[:n] for k, v in a.items()}))
        else:
            raw = path.read_bytes()
            path.write_bytes(raw[: data.draw(st.integers(0, len(raw) - 1))])
    else:
        path, argv = ex / "model.tracking.npz", TRACK
        shutil.copy(ex / "prior.npz", path)
        how = data.draw(st.sampled_from(["arrays", "header", "root", "stride", "file"]))
        if how == "arrays":
            _, _, edit = data.draw(bad_array_edit(
                ("pose_step_std", "pose_low", "pose_high", "poses"),
                ("pose_step_std", "pose_low", "pose_high", "poses", "clip_ids", "header"),
            ))  # fmt: skip
            _edit_npz(path, edit)
        elif how in ("header", "root", "stride"):
            with np.load(path) as z:
                header = json.loads(str(z["header"]))
            if how == "header":
                key = data.draw(st.sampled_from(["format", "format_version"]))
                header[key] = data.draw(JSON.filter(lambda v, k=key: v != header[k]))
            elif how == "root":
                field = data.draw(st.sampled_from(sorted(header["root"])))
                size = len(header["root"][field])
                header["root"][field] = data.draw(
                    JSON.filter(lambda v, f=field, n=size: not _valid_root(v, f, n))
                )
            else:
                header["stride"] = data.draw(JSON.filter(lambda v: not (type(v) is int and v >= 1)))
            _edit_npz(path, lambda a: a.__setitem__("header", np.asarray(json.dumps(header))))
        else:
            raw = path.read_bytes()
            path.write_bytes(raw[: data.draw(st.integers(0, len(raw) - 1))])
    refused(argv, ex)


@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("which", ["train", "cache"])
def test_bad_training_sources_and_priors_are_refused(fresh, which, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _train_refused(fresh, data, which)

    check()


def _valid_root(v, field, size):
    """Would ``v`` be a valid value of the root-dynamics field ``field`` (``size`` numbers)?"""
    if not (isinstance(v, list) and len(v) == size):
        return False
    if not all(type(x) in (int, float) and math.isfinite(x) for x in v):
        return False
    return (
        all(0 <= x <= 1 for x in v) if field.endswith("damping") else all(0 < x <= 1e7 for x in v)
    )


# ----------------------------------------------------------------------------- render --cameras


def _cal_refused(fresh, data):
    ex = fresh()
    valid = (ex / "seq" / "calibration" / "C1.cal").read_text()
    bad = ex / "C7.cal"
    how = data.draw(st.sampled_from(["text", "folder", "missing"]))
    if how == "text":
        bad.write_bytes(data.draw(bad_cal_text(valid)))
    elif how == "folder":
        bad.mkdir()
    shutil.copy(ex / "seq" / "calibration" / "C2.cal", ex / "C2.cal")
    argv = ["render", data_root() / CLIP, "--frames", "0:2", "--width", WIDTH, "--height", HEIGHT,
            "--out", "seq_new", "--cameras", "C2.cal", "C7.cal"]  # fmt: skip
    refused(argv, ex)


@pytest.mark.parametrize("profile", PROFILES)
def test_bad_calibration_files_are_refused_by_render(fresh, profile):
    @profile
    @given(data=st.data())
    def check(data):
        _cal_refused(fresh, data)

    check()
