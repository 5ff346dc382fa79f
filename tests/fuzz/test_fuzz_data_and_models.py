"""Hostile data matrices, model files, flags and output paths through fit, embed, reconstruct,
compare, data export, render, track, evaluate and demo: one error line, exit 2, nothing left.

Each strategy draws inputs that are invalid by construction (a wrong shape, a non-finite, complex,
string or huge value, a truncated or doctored file, a flag out of its range, an output path where
the command may not write), so every example must be refused.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from harness import PROFILES, refused, snapshot
from hypothesis import given
from hypothesis import strategies as st

from gcmfa.inference.io import FittedModel, save_model
from gcmfa.models.types import GCMFAParams

VALID_ROWS, VALID_COLS = 30, 4


def _params(s=2, d=2, dd=VALID_COLS):
    rng = np.random.default_rng(0)
    return GCMFAParams(
        weights=np.full(s, 1.0 / s),
        means=rng.standard_normal((s, dd)),
        loadings=rng.standard_normal((s, dd, d)),
        centres=rng.standard_normal((s, d)),
        latent_variances=rng.random((s, d)) + 0.5,
        noise_variances=rng.random(dd) + 0.1,
    )


@pytest.fixture
def scratch(tmp_path):
    """A scratch folder with a valid model, valid data and latent points, and a user's file."""
    save_model(tmp_path / "model.npz", FittedModel(params=_params()))
    np.save(tmp_path / "x.npy", np.random.default_rng(1).standard_normal((VALID_ROWS, VALID_COLS)))
    np.save(tmp_path / "g.npy", np.zeros((5, 2)))
    (tmp_path / "notes.txt").write_text("the user's own file")
    (tmp_path / "user_folder").mkdir()
    (tmp_path / "user_folder" / "thesis.tex").write_text("do not lose me")
    return tmp_path


# ----------------------------------------------------------------------------- data matrices


def _bad_matrix():
    shapes = st.sampled_from([(VALID_ROWS,), (VALID_ROWS, 0), (3, VALID_COLS), (0, VALID_COLS),
                              (VALID_ROWS, VALID_COLS, 2)])  # fmt: skip
    wrong_shape = shapes.map(lambda s: np.ones(s))
    poison = st.tuples(
        st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e200]),
        st.integers(0, VALID_ROWS - 1),
        st.integers(0, VALID_COLS - 1),
    ).map(_poisoned)
    typed = st.sampled_from(["complex", "str", "bool"]).map(_typed)
    return st.one_of(wrong_shape, poison, typed)


def _poisoned(arg):
    value, i, j = arg
    x = np.random.default_rng(2).standard_normal((VALID_ROWS, VALID_COLS))
    x[i, j] = value
    return x


def _typed(kind):
    x = np.random.default_rng(3).standard_normal((VALID_ROWS, VALID_COLS))
    if kind == "complex":
        return x + 1j * x
    if kind == "str":
        return x.astype(str)
    return x > 0


def _write_matrix(folder, x, fmt):
    path = folder / f"bad.{fmt}"
    if fmt == "npy":
        np.save(path, x)
    elif fmt == "npz":
        np.savez(path, X=x)
    else:
        path.write_text("\n".join(",".join(map(str, row)) for row in np.atleast_2d(x)))
    return path


def _data_refused(scratch, x, fmt, verb):
    if verb == "embed" and x.ndim == 2 and 0 < x.shape[0] < VALID_ROWS and x.shape[1] > 0:
        x = np.ones((0, x.shape[1]))  # a few rows are valid to embed (only training needs many)
    path = _write_matrix(scratch, x, fmt)
    try:
        argv = {
            "fit": ["fit", path, "--out", "m_new.npz"],
            "embed": ["embed", "model.npz", path, "--out", "g_new.npy"],
            "compare": ["compare", path, "--components", "1", "--latent-dim", "1"],
        }[verb]
        refused(argv, scratch)
    finally:
        path.unlink()


@pytest.mark.parametrize("profile", PROFILES)
def test_bad_matrices_are_refused(scratch, profile):
    @profile
    @given(x=_bad_matrix(), fmt=st.sampled_from(["npy", "npz", "csv"]),
           verb=st.sampled_from(["fit", "embed", "compare"]))  # fmt: skip
    def check(x, fmt, verb):
        if fmt == "csv" and x.dtype.kind in "cbU":
            return  # a CSV has no dtype: these are the npy/npz cases
        _data_refused(scratch, x, fmt, verb)

    check()


def test_unreadable_data_files(scratch):
    (scratch / "trunc.npz").write_bytes((scratch / "model.npz").read_bytes()[:100])
    refused(["fit", "trunc.npz", "--out", "m.npz"], scratch)
    (scratch / "junk.npy").write_bytes(b"\x93NUMPY garbage")
    refused(["fit", "junk.npy", "--out", "m.npz"], scratch)
    refused(["fit", "user_folder", "--out", "m.npz"], scratch)
    refused(["fit", "notes.txt", "--out", "m.npz"], scratch)
    refused(["reconstruct", "model.npz", "x.npy", "--out", "x2.npy"], scratch)  # 4 columns, d = 2


# ----------------------------------------------------------------------------- model files


def _doctor(arrays: dict, header: dict, how: str, value) -> None:
    if how == "drop":
        arrays.pop(sorted(k for k in arrays if k.startswith("params."))[value % 6])
    elif how == "poison":
        key = sorted(k for k in arrays if k.startswith("params."))[value % 6]
        a = arrays[key].copy()
        a.flat[value % a.size] = (
            [np.nan, np.inf, -1.0][value % 3] if "noise" in key or "latent" in key else np.nan
        )
        arrays[key] = a
    elif how == "dtype":
        key = sorted(k for k in arrays if k.startswith("params."))[value % 6]
        arrays[key] = arrays[key].astype([np.int64, np.complex64, str][value % 3])
    elif how == "header":
        field, bad = [("format_version", 99), ("format_version", "2"), ("num_components", -1),
                      ("latent_dim", 0), ("obs_dim", "four"), ("num_components", 3.5),
                      ("history", "x"), ("posterior", [1, 2]),
                      ("posterior", {"type": "system", "fields": {}}),
                      ("posterior", {"class": ["gcmfa.atomic", "shutil.rmtree"], "fields": {}})][value % 10]  # fmt: skip
        header[field] = bad
    elif how == "weights":
        arrays["params.weights"] = arrays["params.weights"] * [0.0, 2.0, -1.0][value % 3]


def _doctored_model(folder, how, value):
    with np.load(folder / "model.npz", allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(str(arrays["header"]))
    _doctor(arrays, header, how, value)
    arrays["header"] = np.array(json.dumps(header))
    path = folder / "doctored.npz"
    np.savez(path, **arrays)
    return path


def _model_refused(scratch, how, value, verb):
    path = _doctored_model(scratch, how, value)
    try:
        argv = {
            "embed": ["embed", path, "x.npy", "--out", "g_new.npy"],
            "reconstruct": ["reconstruct", path, "g.npy", "--out", "x_new.npy"],
            "track": ["track", path, "user_folder", "--out", "r.npz"],
        }[verb]
        refused(argv, scratch)
    finally:
        path.unlink()


MODEL_EDITS = st.sampled_from(["drop", "poison", "dtype", "header", "weights"])


@pytest.mark.parametrize("profile", PROFILES)
def test_doctored_model_files_are_refused(scratch, profile):
    @profile
    @given(how=MODEL_EDITS, value=st.integers(0, 1000),
           verb=st.sampled_from(["embed", "reconstruct", "track"]))  # fmt: skip
    def check(how, value, verb):
        _model_refused(scratch, how, value, verb)

    check()


@pytest.mark.parametrize("profile", PROFILES)
def test_truncated_model_files_are_refused(scratch, profile):
    @profile
    @given(cut=st.floats(0.0, 0.999))
    def check(cut):
        raw = (scratch / "model.npz").read_bytes()
        (scratch / "cut.npz").write_bytes(raw[: int(cut * len(raw))])
        try:
            refused(["embed", "cut.npz", "x.npy", "--out", "g_new.npy"], scratch)
        finally:
            (scratch / "cut.npz").unlink()

    check()


def test_a_single_array_as_the_model(scratch):
    refused(["embed", "x.npy", "x.npy", "--out", "g_new.npy"], scratch)
    refused(["embed", "user_folder", "x.npy", "--out", "g_new.npy"], scratch)


# ----------------------------------------------------------------------------- flags


BAD_FLAGS = [
    ["fit", "x.npy", "--out", "m.npz", "--seed", "-1"],
    ["fit", "x.npy", "--out", "m.npz", "--max-components", "0"],
    ["fit", "x.npy", "--out", "m.npz", "--max-latent-dim", "-2"],
    ["fit", "x.npy", "--out", "m.npz", "--components", "2"],
    ["fit", "x.npy", "--out", "m.npz", "--tol", "0"],
    ["fit", "x.npy", "--out", "m.npz", "--tol", "nan"],
    ["fit", "x.npy", "--out", "m.npz", "--tol", "-1e-3"],
    ["fit", "x.npy", "--out", "m.npz", "--restarts", "0"],
    ["fit", "x.npy", "--out", "m.npz", "--merge-tries", "-1"],
    ["fit", "x.npy", "--out", "m.npz", "--max-iter", "0"],
    ["fit", "x.npy", "--out", "m.npz", "--method", "svi"],
    ["fit", "x.npy", "--out", "m.npz", "--method", "nope"],
    ["fit", "x.npy", "--out", "m.npz", "--init", "nope"],
    ["fit", "x.npy", "--out", "m.npz", "--seed", "abc"],
    ["embed", "model.npz", "x.npy", "--out", "g2.npy", "--seed", "-5"],
    ["compare", "x.npy", "--steps", "0"],
    ["compare", "x.npy", "--lr", "-0.1"],
    ["compare", "x.npy", "--guides", ","],
    ["compare", "x.npy", "--seed", "-1"],
    ["fit", "x.npy", "--out", "m_new.npz", "--max-latent-dim", "5"],  # more than D = 4
    ["compare", "x.npy", "--components", "2", "--latent-dim", "5", "--init", "lle"],
    ["render", "walk:0", "--out", "seq", "--fps", "0"],
    ["render", "walk:0", "--out", "seq", "--fps", "nan"],
    ["render", "walk:0", "--out", "seq", "--fps", "-60"],
    ["render", "walk:0", "--out", "seq", "--seed", "-1"],
    ["render", "walk:0", "--out", "seq", "--width", "0"],
    ["render", "walk:0", "--out", "seq", "--body-variation", "-1"],
    ["render", "walk:0", "--out", "seq", "--body-variation", "nan"],
    ["render", "walk:0", "--out", "seq", "--frames", "5:2"],
    ["render", "walk:0", "--out", "seq", "--frames", "a:b"],
    ["render", "walk:0", "--out", "seq", "--noise", "awful"],
    ["track", "model.npz", "user_folder", "--out", "r.npz", "--frames", "0"],
    ["track", "model.npz", "user_folder", "--out", "r.npz", "--particles", "1"],
    ["track", "model.npz", "user_folder", "--out", "r.npz", "--seed", "-1"],
    ["track", "model.npz", "user_folder", "--out", "r.npz", "--method", "nope"],
    ["demo", "--stages", ","],
    ["demo", "--stages", "data,nope"],
    ["demo", "--seed", "-1"],
    ["data", "export", "walk", "--out", "w.npz"],
    ["data", "export", "walk", "--split", "train", "--out", "w.csv"],
    ["data", "export", "nope", "--split", "train", "--out", "w.npz"],
    ["evaluate", "r.npz", "user_folder", "--seed", "-1"],
]


@pytest.mark.parametrize("argv", BAD_FLAGS, ids=[" ".join(a) for a in BAD_FLAGS])
def test_bad_flags_are_refused(scratch, argv):
    refused(argv, scratch)


# ----------------------------------------------------------------------------- output paths


OUT_VERBS = {
    "fit": ["fit", "x.npy", "--out"],
    "embed": ["embed", "model.npz", "x.npy", "--out"],
    "reconstruct": ["reconstruct", "model.npz", "g.npy", "--out"],
    "export": ["data", "export", "walk", "--split", "train", "--out"],
    "track": ["track", "model.npz", "user_folder", "--out"],
}


@pytest.mark.parametrize("verb", sorted(OUT_VERBS))
@pytest.mark.parametrize("target", ["notes.txt", "user_folder", "notes.txt/inside.npz"])
def test_outputs_never_replace_what_the_user_made(scratch, verb, target):
    refused(OUT_VERBS[verb] + [target], scratch)


@pytest.mark.parametrize("force", [False, True])
@pytest.mark.parametrize("verb", ["render", "demo"])
def test_a_folder_with_a_users_file_is_never_replaced(scratch, verb, force):
    """The issue's dangerous case: ``--out`` an existing folder with a user file in it."""
    argv = ["render", "walk:0", "--frames", "0:2"] if verb == "render" else ["demo"]
    argv += ["--out", "user_folder"] + (["--force"] if force else [])
    before = snapshot(scratch / "user_folder")
    refused(argv, scratch, match="did not write")
    assert snapshot(scratch / "user_folder") == before
    # ``--out .``: the current folder holds the user's files too
    dot = argv[: argv.index("--out")] + ["--out", "."] + (["--force"] if force else [])
    refused(dot, scratch, match="did not write")
