"""``gcmfa compare`` and ``gcmfa fit --method svi`` through the command line."""

import json

import numpy as np
import pytest

from gcmfa.cli import main


@pytest.fixture
def small_data(tmp_path):
    rng = np.random.default_rng(0)
    g = rng.normal(size=(80, 1))
    x = np.hstack([g, 0.5 * g, -g]) + 0.05 * rng.normal(size=(80, 3))
    path = tmp_path / "x.npy"
    np.save(path, x)
    return path


def test_compare_rejects_half_a_structure(small_data, capsys):
    assert main(["compare", str(small_data), "--components", "2"]) == 2
    assert "--components and --latent-dim" in capsys.readouterr().err


def test_compare_rejects_unknown_guide(small_data, capsys):
    args = ["compare", str(small_data), "--components", "1", "--latent-dim", "1"]
    assert main(args + ["--guides", "autodelta"]) == 2
    assert "--guides" in capsys.readouterr().err


def test_fit_svi_needs_a_fixed_structure(small_data, tmp_path, capsys):
    out = tmp_path / "m.npz"
    assert (
        main(["fit", str(small_data), "--out", str(out), "--method", "svi", "--init", "pca"]) == 2
    )
    assert "--method svi" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_compare_json(small_data, capsys):
    args = ["compare", str(small_data), "--components", "2", "--latent-dim", "1"]
    assert main(args + ["--steps", "200", "--particles", "20", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("cavi_elbo", "cavi_seconds", "mc_elbo_at_cavi", "mc_elbo_se", "traces"):
        assert key in result
    assert set(result["svi_elbo"]) == set(result["svi_seconds"]) == {"meanfield", "autonormal"}
    assert abs(result["mc_elbo_at_cavi"] - result["cavi_elbo"]) < 4 * result["mc_elbo_se"] + 1e-9
    assert result["traces"]["cavi"]["elbo"][-1] == pytest.approx(result["cavi_elbo"])


@pytest.mark.slow
def test_fit_method_svi_writes_a_model(small_data, tmp_path, capsys):
    out = tmp_path / "m.npz"
    args = ["fit", str(small_data), "--out", str(out), "--method", "svi", "--init", "pca"]
    assert main(args + ["--components", "2", "--latent-dim", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["method"] == "svi" and summary["num_components"] == 2
    from gcmfa.inference.io import load_model

    fitted = load_model(out)
    assert fitted.params.loadings.shape == (2, 3, 1)
    assert np.all(np.isfinite(fitted.params.means))
