"""The S-curve experiment (paper Sect. 5.3, Table 4): generators, noise floors, and a small fit
whose reconstruct(embed(x)) is close to x. The full Table 4 run is ``slow``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gcmfa.experiments import scurve as S
from gcmfa.inference.fit import FitOptions, fit_post_coordination, fit_vbgcmfa

jax.config.update("jax_enable_x64", True)
SIGMA = 0.06


@pytest.mark.parametrize("generator", S.GENERATORS)
def test_generators_and_noise_floor(generator):
    noisy, clean, t = S.make_data(generator, 1200, SIGMA, seed=3)
    assert noisy.shape == clean.shape == (1200, 3) and t.shape == (1200,)
    np.testing.assert_allclose(np.std(noisy - clean, axis=0), SIGMA, rtol=0.1)
    h = 5.0 if generator == "roweis" else 2.0
    assert 0 <= clean[:, 1].min() and clean[:, 1].max() <= h
    # clean points lie on unit circles of the S (in the x-z plane)
    if generator == "roweis":
        first = np.arange(600)
        np.testing.assert_allclose(clean[first, 0] ** 2 + clean[first, 2] ** 2, 1.0, atol=1e-12)
    floor = S.noise_floor(generator, noisy, clean)
    # normal noise ~ sigma/sqrt(3) overall, in-surface noise ~ sigma*sqrt(2/3) (module docstring)
    assert floor["overall_vs_noisy"] == pytest.approx(SIGMA / np.sqrt(3), rel=0.1)
    assert floor["overall_vs_clean"] == pytest.approx(SIGMA * np.sqrt(2 / 3), rel=0.1)
    assert floor["vs_clean"][1] == pytest.approx(SIGMA, rel=0.1)  # height is all in-surface


def test_reconstruction_error_definition():
    rng = np.random.default_rng(0)
    target = rng.standard_normal((100, 3))
    err = S.reconstruction_errors(target + np.array([0.1, 0.0, -0.2]), target)
    np.testing.assert_allclose(err["rmse"], [0.1, 0.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(err["abs_var"], 0.0, atol=1e-12)


def _pca_rmse(noisy):
    xc = noisy - noisy.mean(0)
    _, _, vt = np.linalg.svd(xc, full_matrices=False)
    pca = xc @ vt[:2].T @ vt[:2] + noisy.mean(0)
    return np.sqrt(np.mean((pca - noisy) ** 2))


def test_post_coordination_reconstructs_better_than_pca():
    """reconstruct(embed(x)) through the shared mappings (Eq. 6 then Eq. 7), full latent covs.

    Isotropic noise (the S-curve's own): a diagonal Psi absorbs the axis-aligned height (report).
    """
    noisy, clean, _ = S.make_data("sklearn", 400, SIGMA, seed=0)
    options = FitOptions(components=8, latent_dim=2, dtype=jnp.float64, noise="isotropic",
                         max_iter=200, tol=1e-6)  # fmt: skip
    out = fit_post_coordination(noisy, options)
    ev = S.evaluate(out.fitted.params, noisy, clean)
    assert ev["vs_noisy"]["overall_rmse"] < 0.5 * _pca_rmse(noisy)


@pytest.mark.slow
def test_vbgcmfa_small_fit_reconstructs_better_than_pca():
    """A small VBGCMFA fit (LLE init, S = 8, d = 2) reconstructs better than 2-D PCA."""
    noisy, clean, _ = S.make_data("sklearn", 400, SIGMA, seed=0)
    options = FitOptions(components=8, latent_dim=2, init="lle", eigen_solver="dense",
                         dtype=jnp.float64, max_iter=150, tol=1e-6, noise="isotropic")  # fmt: skip
    out = fit_vbgcmfa(noisy, options)
    ev = S.evaluate(out.fitted.params, noisy, clean)
    assert ev["vs_noisy"]["overall_rmse"] < 0.5 * _pca_rmse(noisy)


@pytest.mark.slow
def test_table4_done_when(tmp_path):
    """Issue 3's "Done when": d = 2 chosen, within 1.3x the floor and below post-coordination on
    every coordinate (against the noise-free points), 5 seeds, Roweis generator."""
    result = S.run(tmp_path, generators=("roweis",), seeds=(0, 1, 2, 3, 4))
    entry = result["table"]["roweis"]
    ours, post = entry["vbgcmfa"], entry["post-coordination"]
    assert all(d == 2 for d in ours["latent_dim"])
    assert np.all(np.array(ours["ratio_to_floor_vs_clean"]) <= 1.3)
    assert np.all(np.array(ours["rmse_vs_clean_mean"]) < np.array(post["rmse_vs_clean_mean"]))
    assert (tmp_path / "scurve.json").exists() and (tmp_path / "scurve_roweis.png").exists()
