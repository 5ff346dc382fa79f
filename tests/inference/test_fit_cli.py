"""`gcmfa fit / embed / reconstruct`: a small fit end to end, and bad inputs (exit 2, one line,
no output file)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcmfa.cli import main
from gcmfa.inference.io import load_model
from gcmfa.models.synthetic import random_params, sample_gcmfa
from gcmfa.models.types import GCMFAConfig

jax.config.update("jax_enable_x64", True)


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    # the same shapes as the recovery test (N=450, D=10, K=d=5, float64): jit caches are shared
    true = random_params(jax.random.PRNGKey(0), GCMFAConfig(3, 2, 10), dtype=jnp.float64)
    x, _, _ = sample_gcmfa(jax.random.PRNGKey(1), true, 450)
    d = tmp_path_factory.mktemp("cli")
    path = d / "x.npy"
    np.save(path, np.asarray(x))
    return d, path, np.asarray(x)


def test_fit_embed_reconstruct(data_file, capsys):
    d, path, x = data_file
    model = d / "model.npz"
    rc = main(
        [
            "fit",
            str(path),
            "--out",
            str(model),
            "--components",
            "5",
            "--latent-dim",
            "5",
            "--init",
            "pca",
            "--max-iter",
            "40",
            "--dtype",
            "float64",
            "--json",
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in (
        "num_components",
        "latent_dim",
        "elbo",
        "elbo_trace",
        "iterations",
        "seconds",
        "splits_tried",
        "splits_accepted",
        "merges_tried",
        "merges_accepted",
    ):
        assert key in summary
    assert summary["splits_tried"] == 0 and summary["iterations"] >= 1
    assert summary["elbo"] == pytest.approx(summary["elbo_trace"][-1])
    fitted = load_model(model)
    assert fitted.meta["method"] == "vbgcmfa" and fitted.meta["obs_dim"] == 10
    assert main(["embed", str(model), str(path), "--out", str(d / "g.npy"), "--json"]) == 0
    g = np.load(d / "g.npy")
    assert g.shape == (450, fitted.params.latent_dim)
    assert main(["reconstruct", str(model), str(d / "g.npy"), "--out", str(d / "xr.npy")]) == 0
    xr = np.load(d / "xr.npy")
    assert xr.shape == x.shape
    # the reconstruction is much closer to the data than the data's spread
    assert np.sqrt(np.mean((xr - x) ** 2)) < 0.5 * np.sqrt(np.mean((x - x.mean(0)) ** 2))


def test_npz_pose_layout_is_carried(data_file, capsys):
    d, _, x = data_file
    layout = [{"name": "root", "start": 0, "stop": 10, "kind": "expmap"}]
    np.savez(d / "poses.npz", pose=x[:60, :4], pose_layout=np.asarray(json.dumps(layout)))
    out = d / "pc.npz"
    rc = main(
        [
            "fit",
            str(d / "poses.npz"),
            "--out",
            str(out),
            "--method",
            "post-coordination",
            "--components",
            "2",
            "--latent-dim",
            "1",
            "--max-iter",
            "30",
            "--dtype",
            "float64",
        ]
    )
    assert rc == 0
    fitted = load_model(out)
    assert fitted.meta["pose_layout"] == layout
    assert fitted.meta["method"] == "post-coordination"
    assert fitted.params.latent_variances.shape == (2, 1, 1)


@pytest.mark.parametrize("merge_tries", [None, 0])
def test_merge_tries_reaches_the_search(data_file, capsys, merge_tries):
    # With S capped at 2 the split search stops at S = 2, so the merge pass has one pair to try:
    # the default (3) tries it, --merge-tries 0 (Beal's search) must not.
    d, path, _ = data_file
    argv = ["fit", str(path), "--out", str(d / f"m{merge_tries}.npz"), "--max-components", "2"]
    argv += ["--max-latent-dim", "2", "--init", "pca", "--max-iter", "30", "--dtype", "float64"]
    argv += ["--json"] + ([] if merge_tries is None else ["--merge-tries", str(merge_tries)])
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["num_components"] == 2
    if merge_tries == 0:
        assert summary["merges_tried"] == 0
    else:
        assert summary["merges_tried"] >= 1


def _bad(capsys, argv, out):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and "error" in err[0]
    assert not out.exists()
    return err[0]


def test_bad_inputs(tmp_path, capsys, data_file):
    out = tmp_path / "m.npz"
    np.save(tmp_path / "one_d.npy", np.zeros(50))
    _bad(capsys, ["fit", str(tmp_path / "one_d.npy"), "--out", str(out)], out)
    x = np.random.default_rng(0).standard_normal((50, 3))
    x[3, 1] = np.nan
    np.save(tmp_path / "nan.npy", x)
    assert "NaN" in _bad(capsys, ["fit", str(tmp_path / "nan.npy"), "--out", str(out)], out)
    x[3, 1] = np.inf
    np.savetxt(tmp_path / "inf.csv", x, delimiter=",")
    _bad(capsys, ["fit", str(tmp_path / "inf.csv"), "--out", str(out)], out)
    np.save(tmp_path / "few.npy", np.zeros((5, 3)))
    assert "too few rows" in _bad(
        capsys, ["fit", str(tmp_path / "few.npy"), "--out", str(out)], out
    )
    (tmp_path / "junk.npy").write_bytes(b"garbage")
    _bad(capsys, ["fit", str(tmp_path / "junk.npy"), "--out", str(out)], out)
    np.savez(tmp_path / "nox.npz", Y=np.zeros((50, 3)))
    _bad(capsys, ["fit", str(tmp_path / "nox.npz"), "--out", str(out)], out)
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}] * 30, dtype=object))
    _bad(capsys, ["fit", str(tmp_path / "obj.npy"), "--out", str(out)], out)
    _bad(capsys, ["fit", str(tmp_path / "missing.npy"), "--out", str(out)], out)
    _bad(capsys, ["fit", str(data_file[1]), "--out", str(out), "--components", "3"], out)
    _bad(capsys, ["fit", str(data_file[1]), "--out", str(out), "--method", "nope"], out)
    assert "--restarts" in _bad(
        capsys, ["fit", str(data_file[1]), "--out", str(out), "--restarts", "0"], out
    )
    assert "--merge-tries" in _bad(
        capsys, ["fit", str(data_file[1]), "--out", str(out), "--merge-tries", "-1"], out
    )


def test_bad_model_and_latents(tmp_path, capsys, data_file):
    d, path, _ = data_file
    out = tmp_path / "g.npy"
    (tmp_path / "model.npz").write_bytes(b"PK\x03\x04 truncated")
    _bad(capsys, ["embed", str(tmp_path / "model.npz"), str(path), "--out", str(out)], out)
    # a model file from another format version
    from gcmfa.inference.io import FittedModel, save_model
    from gcmfa.models.types import GCMFAParams

    rng = np.random.default_rng(0)
    p = GCMFAParams(
        np.ones(1),
        rng.random((1, 10)),
        rng.random((1, 10, 2)),
        np.zeros((1, 2)),
        np.ones((1, 2)),
        np.ones(10),
    )
    save_model(tmp_path / "ok.npz", FittedModel(params=p))
    with np.load(tmp_path / "ok.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(str(arrays["header"]))
    header["format_version"] = 99
    arrays["header"] = np.array(json.dumps(header))
    np.savez(tmp_path / "v99.npz", **arrays)
    assert "format_version" in _bad(
        capsys, ["embed", str(tmp_path / "v99.npz"), str(path), "--out", str(out)], out
    )
    # wrong number of columns for the model
    np.save(tmp_path / "x3.npy", np.zeros((30, 3)))
    _bad(
        capsys,
        ["embed", str(tmp_path / "ok.npz"), str(tmp_path / "x3.npy"), "--out", str(out)],
        out,
    )
    np.save(tmp_path / "g3.npy", np.zeros((30, 3)))
    _bad(
        capsys,
        ["reconstruct", str(tmp_path / "ok.npz"), str(tmp_path / "g3.npy"), "--out", str(out)],
        out,
    )


def test_a_coordinate_left_as_noise_is_named(tmp_path, capsys):
    """An axis-aligned coordinate the latent space does not carry (independent of the curve the
    components follow) is absorbed by the diagonal Psi: the fit says so, and names it."""
    rng = np.random.default_rng(0)
    t = rng.uniform(-2, 2, 300)
    curve = np.stack([t, t**2], 1) + 0.03 * rng.standard_normal((300, 2))
    x = np.column_stack([curve, rng.uniform(0, 1, 300)])  # coordinate 2: independent
    np.save(tmp_path / "x.npy", x)
    argv = ["fit", str(tmp_path / "x.npy"), "--components", "2", "--latent-dim", "1", "--json"]
    assert main([*argv, "--noise", "diagonal", "--out", str(tmp_path / "a.npz")]) == 0
    out, err = capsys.readouterr()
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["noise_warning"] == [2] and summary["noise_share"][2] > 0.9
    assert "warning" in err and "2: " in err and "--noise auto" in err
    # the default compares sigma^2 I by F; an independent coordinate is noise, so diagonal stays
    assert main([*argv, "--out", str(tmp_path / "d.npz")]) == 0
    out, err = capsys.readouterr()
    choice = json.loads(out.strip().splitlines()[-1])["noise_choice"]
    assert choice["flagged"] == [2] and choice["chosen"] == "diagonal"
    assert choice["elbo"]["diagonal"] > choice["elbo"]["isotropic"]
    assert "warning" in err and "--noise auto" not in err
    np.save(tmp_path / "c.npy", curve)  # the curve alone is explained: no warning
    assert main(["fit", str(tmp_path / "c.npy"), "--components", "2", "--latent-dim", "1",
                 "--json", "--out", str(tmp_path / "b.npz")]) == 0  # fmt: skip
    out, err = capsys.readouterr()
    assert json.loads(out.strip().splitlines()[-1])["noise_warning"] == [] and "warning" not in err


def test_more_latent_dimensions_than_data_dimensions_is_refused_in_one_line(tmp_path, capsys):
    np.save(tmp_path / "x.npy", np.random.default_rng(0).standard_normal((60, 3)))
    for init in ("lle", "isomap"):
        argv = ["fit", str(tmp_path / "x.npy"), "--max-latent-dim", "4", "--init", init, "--out",
                str(tmp_path / "m.npz")]  # fmt: skip
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "at most 3" in err[0] and not (tmp_path / "m.npz").exists()


def test_a_noise_structure_the_method_cannot_fit_is_refused_in_one_line(tmp_path, capsys):
    np.save(tmp_path / "x.npy", np.random.default_rng(0).standard_normal((60, 3)))
    out = tmp_path / "m.npz"
    argv = ["fit", str(tmp_path / "x.npy"), "--method", "post-coordination", "--noise",
            "component", "--out", str(out)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--noise component" in err[0] and not out.exists()
